"""Rows of seeds beyond Pendulum, each row one batch in one command (``ddpg-jax train
--seeds``, on the device loop or the host vector loop), summarized with the IQM and a 95%
bootstrap CI over seeds.

Usage:
    python experiments/envs/rows.py run ROW [ROW ...]   # train (or resume) the rows
    python experiments/envs/rows.py summarize [ROW ...] # from what exists so far

Rows (``ROWS``), on the device loop (``--on-device``): ``idp`` (InvertedDoublePendulum-v5
through MJX, 8 seeds, 100 000 steps, steps to 9 000), ``halfcheetah`` (HalfCheetah-v5
through MJX, 4 seeds, 200 000 steps, beside the host row's first 200 000), ``pixels`` and
``pixels_drq`` (Pendulum from frames drawn in JAX, 4 seeds, 50 000 steps, without and with
DrQ's random shift). On the host vector loop (Gymnasium's environments):
``halfcheetah_host`` (HalfCheetah-v5, DDPG's defaults, 4 seeds, 300 000 steps),
``halfcheetah_td3_host`` (the same with TD3's three
switches) and ``bipedal_td3_host`` (BipedalWalker-v3 with TD3's switches, 3 seeds).
``run`` resumes a row whose batch exists (``--resume``), so a row stopped at a checkpoint
goes on where it was. The run directories are experiments/envs/runs/LOOP/DIR (not
committed); ``summarize`` writes experiments/envs/LOOP/DIR/: ``summary.json`` (each seed's
evaluation curve and the first evaluation at or above the row's threshold), ``table.md``
and ``curves.png``. A row still training is summarized from the evaluations it has so far,
and says how far.
"""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from ddpg_jax.runlog import read_metrics
from ddpg_jax.stats import bootstrap_ci, iqm, iqm_curve_band

HERE = Path(__file__).parent
TD3 = ["--twin-critics", "--target-policy-noise", "0.2", "--target-noise-clip", "0.5", "--policy-delay", "2"]
# name -> loop, run directory name, config, seeds, threshold (steps to it per seed), flags over the
# config, and optionally the row to set beside it (the same seeds on the other loop, read from
# its committed summary.json up to this row's steps)
ROWS = {
    "idp": {"loop": "device", "dir": "idp", "config": "idp.toml", "seeds": "0-7", "threshold": 9000.0,
            "flags": []},
    "halfcheetah": {"loop": "device", "dir": "halfcheetah", "config": "halfcheetah.toml", "seeds": "0-3",
                    "threshold": 3000.0, "flags": ["--total-steps", "200000"], "beside": "halfcheetah_host"},
    "pixels": {"loop": "device", "dir": "pixels", "config": "pendulum_pixels_device.toml", "seeds": "0-3",
               "threshold": -200.0, "flags": []},
    "pixels_drq": {"loop": "device", "dir": "pixels_drq", "config": "pendulum_pixels_device.toml",
                   "seeds": "0-3", "threshold": -200.0, "flags": ["--pixel-shift", "4"]},
    "halfcheetah_host": {"loop": "host", "dir": "halfcheetah", "config": "halfcheetah.toml", "seeds": "0-3",
                         "threshold": 3000.0, "flags": []},
    "halfcheetah_td3_host": {"loop": "host", "dir": "halfcheetah_td3", "config": "halfcheetah.toml",
                             "seeds": "0-3", "threshold": 3000.0, "flags": TD3},
    "bipedal_td3_host": {"loop": "host", "dir": "bipedal_td3", "config": "bipedal_td3.toml", "seeds": "0-2",
                         "threshold": 300.0, "flags": ["--total-steps", "1000000"]},
}
MANIFEST = {"device": "ondevice.json", "host": "vector.json"}


def run_dir(row: str) -> str:
    spec = ROWS[row]
    return f"experiments/envs/runs/{spec['loop']}/{spec['dir']}"


def loop_flags(row: str) -> list[str]:
    return ["--on-device"] if ROWS[row]["loop"] == "device" else []


def command(row: str) -> list[str]:
    spec = ROWS[row]
    return ["ddpg-jax", "train", *loop_flags(row), "--config", f"experiments/envs/{spec['config']}",
            "--seeds", spec["seeds"], "--run-dir", run_dir(row), "--no-progress", *spec["flags"]]


def seed_dirs(row: str) -> list[Path]:
    root = HERE.parent.parent / run_dir(row)
    manifest = root / MANIFEST[ROWS[row]["loop"]]
    if not manifest.exists():
        return []
    return [root / name for name in json.loads(manifest.read_text())["runs"]]


def run(rows: list[str]) -> None:
    for row in rows:
        dirs = seed_dirs(row)
        if dirs and all((d / "eval.json").exists() for d in dirs):
            print(f"{row}: done already", flush=True)
            continue
        cmd = (["ddpg-jax", "train", *loop_flags(row), "--resume", run_dir(row), "--no-progress"]
               if dirs else command(row))
        print(f"{row}: {shlex.join(cmd)}", flush=True)
        t0 = time.perf_counter()
        code = subprocess.call([sys.executable, "-m", "ddpg_jax.cli", *cmd[1:]])
        print(f"{row}: exit {code} after {time.perf_counter() - t0:.0f} s", flush=True)
        summarize([row])


def seed_summary(run_dir: Path, threshold: float) -> dict:
    evals = [r for r in read_metrics(run_dir / "metrics.jsonl") if r["kind"] == "eval"]
    steps, returns = [r["step"] for r in evals], [r["mean_return"] for r in evals]
    reached = next((s for s, r in zip(steps, returns, strict=True) if r >= threshold), None)
    out = {"eval_steps": steps, "eval_returns": returns, "first_at_threshold": reached,
           "best_return": max(returns, default=None)}
    final = run_dir / "eval.json"
    if final.exists():
        out["final_return"] = json.loads(final.read_text())["mean_return"]
    return out


def row_summary(row: str) -> dict | None:
    dirs = seed_dirs(row)
    if not dirs:
        return None
    spec = ROWS[row]
    seeds = {d.name: seed_summary(d, spec["threshold"]) for d in dirs}
    done = all("final_return" in s for s in seeds.values())
    last = [s["eval_returns"][-1] for s in seeds.values() if s["eval_returns"]]
    summary = {"command": shlex.join(command(row)), "threshold": spec["threshold"], "finished": done,
               "steps_so_far": min((s["eval_steps"][-1] if s["eval_steps"] else 0) for s in seeds.values()),
               "seeds": seeds}
    other = spec.get("beside")
    if other and (out_dir(other) / "summary.json").exists():
        summary["beside"] = beside_summary(other, summary["steps_so_far"])
    timing = dirs[0] / "timing.json"
    if timing.exists():
        summary["timing"] = json.loads(timing.read_text())
    finals = [s["final_return"] for s in seeds.values()] if done else last
    if finals:
        summary.update(final_iqm=iqm(finals), final_iqm_ci=bootstrap_ci(finals, iqm))
    reached = [s["first_at_threshold"] for s in seeds.values() if s["first_at_threshold"] is not None]
    summary["reached"] = len(reached)
    if reached:
        summary.update(steps_to_threshold_iqm=iqm(reached), steps_to_threshold_ci=bootstrap_ci(reached, iqm))
    return summary


def out_dir(row: str) -> Path:
    """Where ``summarize`` writes the row: experiments/envs/LOOP/DIR."""
    return HERE / ROWS[row]["loop"] / ROWS[row]["dir"]


def eval_at(curve: dict, step: int) -> float | None:
    """A seed's evaluation return at ``step`` (None where it has none)."""
    return dict(zip(curve["eval_steps"], curve["eval_returns"], strict=True)).get(step)


def beside_summary(other: str, steps: int) -> dict:
    """The other row's evaluations up to ``steps``, from its committed summary.json (its run
    directories need not exist), with the IQM over its seeds of the evaluation at ``steps``."""
    seeds = json.loads((out_dir(other) / "summary.json").read_text())["seeds"]
    curves = {name: {"eval_steps": [t for t in s["eval_steps"] if t <= steps],
                     "eval_returns": [v for t, v in zip(s["eval_steps"], s["eval_returns"], strict=True)
                                      if t <= steps]} for name, s in seeds.items()}
    at = {name: eval_at(c, steps) for name, c in curves.items()}
    reached = {name: s["first_at_threshold"] for name, s in seeds.items()}
    first = {name: f if f is not None and f <= steps else None for name, f in reached.items()}
    out = {"row": other, "loop": ROWS[other]["loop"], "at_step": steps, "seeds": curves, "at": at,
           "first_at_threshold": first}
    values = [v for v in at.values() if v is not None]
    if len(values) == len(at):
        out.update(iqm=iqm(values), iqm_ci=bootstrap_ci(values, iqm))
    return out


def table(row: str, r: dict) -> str:
    state = "finished" if r["finished"] else f"running, {r['steps_so_far']} steps so far"
    lines = [f"`{r['command']}` ({state})", "",
             f"| seed | first evaluation ≥ {r['threshold']:g} (env steps) | best evaluation | "
             "last evaluation |", "|---|---:|---:|---:|"]
    for name, s in r["seeds"].items():
        first = "never" if s["first_at_threshold"] is None else str(s["first_at_threshold"])
        last = s.get("final_return", s["eval_returns"][-1] if s["eval_returns"] else float("nan"))
        best = float("nan") if s["best_return"] is None else s["best_return"]
        lines.append(f"| {name} | {first} | {best:.1f} | {last:.1f} |")
    if "final_iqm" in r:
        lo, hi = r["final_iqm_ci"]
        lines.append(f"\nIQM of the {'final' if r['finished'] else 'last'} evaluation: "
                     f"{r['final_iqm']:.1f} [{lo:.1f}, {hi:.1f}] (95% bootstrap CI over seeds).")
    if "steps_to_threshold_iqm" in r:
        lo, hi = r["steps_to_threshold_ci"]
        lines.append(f"Steps to {r['threshold']:g}, IQM over the {r['reached']} of {len(r['seeds'])} "
                     f"seeds that reached it: {r['steps_to_threshold_iqm']:.0f} [{lo:.0f}, {hi:.0f}].")
    else:
        lines.append(f"No seed reached {r['threshold']:g}.")
    if "beside" in r:
        b = r["beside"]
        mine, theirs, step = ROWS[row]["loop"], b["loop"], b["at_step"]
        final = all("final_return" in s for s in r["seeds"].values())
        heads = [f"first ≥ {r['threshold']:g}, {mine}", f"first ≥ {r['threshold']:g}, {theirs}",
                 f"{mine} at {step}", *([f"{mine}, final (Gymnasium)"] if final else []), f"{theirs} at {step}"]
        lines += ["", f"Beside it, `{b['row']}` ({theirs} loop, the same seeds) at {step} steps (a device "
                  "row's evaluations during training run in its JAX environment, its final one in "
                  "Gymnasium):", "", "| seed | " + " | ".join(heads) + " |", "|---|" + "---:|" * len(heads)]
        for name, s in r["seeds"].items():
            cells = ["never" if f is None else str(f)
                     for f in (s["first_at_threshold"], b["first_at_threshold"].get(name))]
            values = [eval_at(s, step), *([s["final_return"]] if final else []), b["at"].get(name)]
            cells += [f"{float('nan') if v is None else v:.1f}" for v in values]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        if "iqm" in b:
            lo, hi = b["iqm_ci"]
            lines.append(f"\nIQM of `{b['row']}` at {b['at_step']} steps: {b['iqm']:.1f} [{lo:.1f}, {hi:.1f}].")
    return "\n".join(lines) + "\n"


def plot(row: str, r: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = [c for c in r["seeds"].values() if c["eval_steps"]]
    n = min((len(c["eval_steps"]) for c in curves), default=0)
    if n == 0:
        return
    fig, ax = plt.subplots(figsize=(7, 4.2))
    steps = curves[0]["eval_steps"][:n]
    for c in curves:
        ax.plot(c["eval_steps"], c["eval_returns"], color="C0", lw=0.7, alpha=0.35)
    mid, lo, hi = iqm_curve_band(np.array([c["eval_returns"][:n] for c in curves]))
    ax.plot(steps, mid, color="C0", lw=2, label=f"{row}: {ROWS[row]['loop']} loop, IQM of {len(curves)} seeds (95% CI)")
    ax.fill_between(steps, lo, hi, color="C0", alpha=0.2)
    if "beside" in r:
        b = r["beside"]
        other = [c for c in b["seeds"].values() if c["eval_steps"]]
        m = min(len(c["eval_steps"]) for c in other)
        mid, lo, hi = iqm_curve_band(np.array([c["eval_returns"][:m] for c in other]))
        ax.plot(other[0]["eval_steps"][:m], mid, color="C1", lw=2, ls="--",
                label=f"{b['row']}: {b['loop']} loop, IQM of {len(other)} seeds (95% CI)")
        ax.fill_between(other[0]["eval_steps"][:m], lo, hi, color="C1", alpha=0.15)
    ax.axhline(r["threshold"], color="gray", ls="--", lw=0.8, label=f"threshold {r['threshold']:g}")
    ax.set(xlabel="environment steps", ylabel="deterministic evaluation return",
           title=f"{row}: {ROWS[row]['loop']} loop" + ("" if r["finished"] else f" (at {r['steps_so_far']} steps)"))
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def summarize(rows: list[str]) -> None:
    for row in rows:
        r = row_summary(row)
        if r is None:
            print(f"{row}: no runs yet")
            continue
        out = out_dir(row)
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.json").write_text(json.dumps(r, indent=1) + "\n")
        text = table(row, r)
        (out / "table.md").write_text(text)
        plot(row, r, out / "curves.png")
        print(f"## {row}\n{text}", flush=True)


def main() -> None:
    if len(sys.argv) < 2 or sys.argv[1] not in ("run", "summarize"):
        raise SystemExit(__doc__)
    rows = sys.argv[2:]
    unknown = [r for r in rows if r not in ROWS]
    if unknown:
        raise SystemExit(f"unknown row {unknown[0]!r}; allowed: {', '.join(ROWS)}")
    if sys.argv[1] == "run":
        if not rows:
            raise SystemExit(f"name the rows to run; allowed: {', '.join(ROWS)}")
        run(rows)
    else:
        summarize(rows or list(ROWS))


if __name__ == "__main__":
    main()
