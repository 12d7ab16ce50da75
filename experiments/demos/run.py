"""Steps to -200 on Pendulum-v1 with 0, 1 and 5 demonstration episodes in the replay
buffer's demo part (``train --demos``), 10 seeds each, host loop; then IQM and 95%
bootstrap CIs (``ddpg_jax.stats``) into summary.json and table.md.

The runs are interleaved by seed (seed 0 of every row, then seed 1, ...), so that a
partial run still compares the rows on the same seeds. Only the steps to -200 are
measured, so a run stops at its first evaluation at or above -200 (the metrics files up
to there are those of the full run; eval.json is written only by a run that never gets
there); a run whose metrics.jsonl already holds such an evaluation, or that has an
eval.json, is kept. ``--analyze`` only reads the runs.

    python experiments/demos/run.py                 # train what is missing, then analyze
    python experiments/demos/run.py --analyze       # the table from the runs on disk
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROWS = {"no_demos": None, "demos_1_episode": HERE / "demos_1ep.npz",
        "demos_5_episodes": HERE / "demos_5ep.npz"}
SETTINGS = dict(total_steps=4000, eval_every=250, checkpoint_every=0, log_every=1000)
NEVER = SETTINGS["total_steps"] + SETTINGS["eval_every"]  # a run that never gets to -200


def run_dir(row: str, seed: int) -> Path:
    return HERE / "runs" / row / f"seed{seed}"


class Reached(Exception):
    """Raised from the evaluation that first reaches the level: the run stops there."""


def stop_at(level: float) -> None:
    """Makes the host loop stop a run after its first evaluation at or above ``level``."""
    from ddpg_jax import loop

    evaluate = loop._Run.evaluate

    def evaluate_then_stop(self, step: int) -> None:
        evaluate(self, step)
        if self.c.evals[-1]["mean_return"] >= level:
            self.log.flush()
            raise Reached(step)

    loop._Run.evaluate = evaluate_then_stop


def finished(out: Path) -> bool:
    from ddpg_jax.runlog import read_metrics

    if (out / "eval.json").exists():
        return True
    if not (out / "metrics.jsonl").exists():
        return False
    return any(r["kind"] == "eval" and r["mean_return"] >= -200.0 for r in read_metrics(out))


def train_missing(seeds: list[int], rows: dict[str, Path | None], extra: dict) -> None:
    from ddpg_jax import compile_cache
    from ddpg_jax.config import Config
    from ddpg_jax.loop import train

    compile_cache.enable(None)
    stop_at(-200.0)
    for seed in seeds:
        for row, demos in rows.items():
            out = run_dir(row, seed)
            if finished(out):
                continue
            config = Config(seed=seed, demos=str(demos) if demos else "", **SETTINGS,
                            **(extra.get(row, {}) if demos else {}))
            try:
                result = train(config, out, overwrite=True, quiet=True, progress=False)
                print(f"{row} seed {seed}: never -200, final {result['mean_return']:.1f}", flush=True)
            except Reached as e:
                print(f"{row} seed {seed}: -200 at step {e.args[0]}", flush=True)


def analyze(seeds: list[int], rows: list[str]) -> dict:
    from ddpg_jax.runlog import read_metrics
    from ddpg_jax.stats import bootstrap_ci, first_step_at_or_above, iqm

    summary = {"settings": SETTINGS, "never": NEVER, "rows": {}}
    for row in rows:
        done = [s for s in seeds if finished(run_dir(row, s))]
        to200 = {}
        for s in done:
            evals = [r for r in read_metrics(run_dir(row, s)) if r["kind"] == "eval"]
            step = first_step_at_or_above([e["step"] for e in evals],
                                          [e["mean_return"] for e in evals], -200.0)
            to200[s] = NEVER if step is None else step
        values = list(to200.values())
        summary["rows"][row] = {
            "seeds": done, "steps_to_-200": to200,
            "iqm": iqm(values) if values else None,
            "ci95": list(bootstrap_ci(values, iqm)) if values else None,
            "never": sum(v == NEVER for v in values)}
    return summary


def table(summary: dict) -> str:
    lines = ["| row | runs | steps to -200, IQM [95% CI] | never reached (counted as 4 250) |",
             "|---|---:|---:|---:|"]
    for row, s in summary["rows"].items():
        if s["iqm"] is None:
            continue
        lines.append(f"| {row} | {len(s['seeds'])} | {s['iqm']:.0f} [{s['ci95'][0]:.0f}, "
                     f"{s['ci95'][1]:.0f}] | {s['never']} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    parser.add_argument("--analyze", action="store_true")
    parser.add_argument("--bc", type=float, default=0.0, help=(
        "train the rows with --bc-weight W (decayed over 2 000 updates) instead"))
    parser.add_argument("--episodes", type=int, nargs="+", default=[1, 5], help="with --bc: these rows")
    args = parser.parse_args()
    rows, extra = dict(ROWS), {}
    if args.bc:
        rows = {}
        for n in args.episodes:
            name = f"demos_{n}_episode{'s' if n > 1 else ''}"
            rows[f"{name}_bc{args.bc:g}"] = ROWS[name]
            extra[f"{name}_bc{args.bc:g}"] = {"bc_weight": args.bc, "bc_steps": 2000}
    if not args.analyze:
        train_missing(args.seeds, rows, extra)
    rows = {**ROWS, **{r.name: None for r in sorted((HERE / "runs").glob("*_bc*"))}}
    present = [r for r in rows if (HERE / "runs" / r).exists()] or list(rows)
    summary = analyze(args.seeds, present)
    (HERE / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    (HERE / "table.md").write_text(table(summary))
    print(table(summary))


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
