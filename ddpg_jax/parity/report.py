"""``ddpg-jax parity``: the update comparison and, optionally, a training run, as text
tables or JSON."""

from __future__ import annotations

import dataclasses
from typing import Any

from ddpg_jax.config import Config
from ddpg_jax.parity.metrics import RELATIVE
from ddpg_jax.parity.training import TrainingParity, compare_training
from ddpg_jax.parity.updates import UpdateParity, compare_updates


@dataclasses.dataclass
class ParityReport:
    """What ``ddpg-jax parity`` prints: the update comparison and, optionally, a run."""

    updates: UpdateParity
    training: TrainingParity | None = None

    @property
    def ok(self) -> bool:
        return self.updates.ok and (self.training is None or self.training.ok)

    def to_dict(self) -> dict[str, Any]:
        out = {"ok": self.ok, "updates": self.updates.to_dict()}
        if self.training is not None:
            out["training"] = self.training.to_dict()
        return out


def run_parity(config: Config, steps: int = 500, dtype: str = "float32", run_steps: int = 0) -> ParityReport:
    """``compare_updates``, then (if ``run_steps`` > 0) ``compare_training`` of that many
    environment steps, both in ``dtype``."""
    if not isinstance(run_steps, int) or run_steps < 0:
        raise ValueError(f"run_steps={run_steps!r} is invalid; allowed: an integer >= 0")
    updates = compare_updates(config, steps, dtype)
    training = compare_training(config, run_steps, dtype) if run_steps else None
    return ParityReport(updates, training)


def _fmt(x: float) -> str:
    return f"{x:9.2e}"


def format_updates(report: UpdateParity) -> str:
    """The update comparison as a text table; ``!`` marks a broken tolerance."""
    stages = list(report.tolerances)
    width = max(len(r.name) for r in report.rows)
    head = f"{'quantity':<{width}}" + "".join(f"  {'after ' + str(k):^21}" for k in stages)
    sub = " " * width + "".join(f"  {'abs':>9} {'rel':>9}  " for _ in stages)
    lines = [f"JAX vs the torch reference, {report.dtype}, {report.replay}, {report.steps} updates "
             f"on the same slots; {RELATIVE}", head, sub]
    for r in report.rows:
        cells = []
        for k in stages:
            if k not in r.stages:
                cells.append(f"  {'-':>9} {'-':>9}  ")
                continue
            a, e = r.stages[k]
            cells.append(f"  {_fmt(a)} {_fmt(e)}{'!' if e > report.tolerances[k] else ' '} ")
        lines.append(f"{r.name:<{width}}" + "".join(cells))
    lines.append(f"{'max rel':<{width}}" + "".join(f"  {'':>9} {_fmt(report.worst(k))}  " for k in stages))
    lines.append(f"{'tolerance':<{width}}" + "".join(f"  {'':>9} {_fmt(report.tolerances[k])}  " for k in stages))
    if report.draws:
        lines.append(f"prioritized draws: {report.slot_mismatches} of {report.draws} slots differ between the "
                     f"JAX sum tree and the torch cumulative sum (allowed {report.allowed_mismatches})")
    lines.append("updates: " + ("ok" if report.ok else "TOLERANCE BROKEN (marked !)"))
    return "\n".join(lines)


def format_training(report: TrainingParity) -> str:
    """The training-run comparison, episode by episode."""
    lines = [f"training run of {report.steps} environment steps, {report.dtype}, shared draws; "
             f"per-episode return, rel = |jax - torch| / |torch|",
             f"{'episode':>7}  {'jax':>14}  {'torch':>14}  {'rel':>9}"]
    for i, (a, b, e) in enumerate(zip(report.jax_returns, report.torch_returns, report.episode_rel,
                                      strict=False)):
        lines.append(f"{i + 1:>7}  {a:14.6f}  {b:14.6f}  {_fmt(e)}{'!' if e > report.tolerance else ''}")
    if len(report.jax_returns) != len(report.torch_returns):
        lines.append(f"episodes: {len(report.jax_returns)} (JAX) vs {len(report.torch_returns)} (torch)")
    if report.params:
        worst = max(report.params, key=lambda r: r.stages[report.steps][1])
        lines.append(f"final state: max rel {_fmt(worst.stages[report.steps][1])} ({worst.name})")
    if report.error:
        lines.append(f"error: {report.error}")
    lines.append(f"max rel {_fmt(max(report.episode_rel, default=0.0))}, tolerance "
                 f"{_fmt(report.tolerance)}; training run: " + ("ok" if report.ok else "TOLERANCE BROKEN"))
    return "\n".join(lines)


def format_report(report: ParityReport) -> str:
    parts = [format_updates(report.updates)]
    if report.training is not None:
        parts.append(format_training(report.training))
    return "\n\n".join(parts)
