"""MountainCarContinuous-v0 on the on-device loop: the host loop's row and the cures for a
saturated actor, 8 seeds each, every row one batch in one command.

Usage:
    python experiments/envs/mountaincar_cures.py run [ROW ...]     # the rows in order
    python experiments/envs/mountaincar_cures.py summarize        # from what exists so far

``run`` trains each row (default: all, in ``ROWS`` order) with
``ddpg-jax train --on-device --config experiments/envs/mountaincar.toml --seeds 0-7``
plus the row's flags, into experiments/envs/runs/mountaincar_cures/ROW (not committed),
skipping a row whose every seed has its ``eval.json``, and summarizes after each row.
``summarize`` writes experiments/envs/mountaincar_cures/: ``summary.json`` (per row and
seed: the device's evaluation curve, the final evaluation in Gymnasium with its
per-episode returns), ``table.md`` and ``curves.png``. A row still training is
summarized from the evaluations it has written so far, and says so.

"Solved" is Gymnasium's threshold: the final evaluation's mean return >= 90. An episode
reached the goal exactly when its return is above 0 (the action cost sums to at most
99.9 over 999 steps).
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
CONFIG = HERE / "mountaincar.toml"
ROOT = HERE / "runs" / "mountaincar_cures"
OUT = HERE / "mountaincar_cures"
SEEDS = "0-7"
SOLVED = 90.0
ROWS = {  # name -> the flags over mountaincar.toml
    "baseline": [],
    "preact_penalty_0.01": ["--actor-preact-penalty", "0.01"],
    "actor_lr_3e-5": ["--actor-lr", "3e-5"],
    "policy_delay_2": ["--policy-delay", "2"],
    "all_three": ["--actor-preact-penalty", "0.01", "--actor-lr", "3e-5", "--policy-delay", "2"],
}


def command(row: str) -> list[str]:
    return ["ddpg-jax", "train", "--on-device", "--config", str(CONFIG.relative_to(Path.cwd())),
            "--seeds", SEEDS, "--run-dir", str((ROOT / row).relative_to(Path.cwd())),
            "--no-progress", *ROWS[row]]


def seed_dirs(row: str) -> list[Path]:
    manifest = ROOT / row / "ondevice.json"
    if not manifest.exists():
        return []
    return [ROOT / row / name for name in json.loads(manifest.read_text())["runs"]]


def finished(row: str) -> bool:
    dirs = seed_dirs(row)
    return bool(dirs) and all((d / "eval.json").exists() for d in dirs)


def run(rows: list[str]) -> None:
    for row in rows:
        if finished(row):
            print(f"{row}: done already", flush=True)
            continue
        resume = (ROOT / row / "ondevice.json").exists()
        cmd = (["ddpg-jax", "train", "--on-device", "--resume", str(ROOT / row), "--no-progress"]
               if resume else command(row))
        print(f"{row}: {shlex.join(cmd)}", flush=True)
        t0 = time.perf_counter()
        code = subprocess.call([sys.executable, "-m", "ddpg_jax.cli", *cmd[1:]])
        print(f"{row}: exit {code} after {time.perf_counter() - t0:.0f} s", flush=True)
        summarize()


def seed_summary(run_dir: Path) -> dict:
    evals = [r for r in read_metrics(run_dir) if r["kind"] == "eval"]
    final = json.loads((run_dir / "eval.json").read_text()) if (run_dir / "eval.json").exists() else None
    out = {"eval_steps": [r["step"] for r in evals], "eval_returns": [r["mean_return"] for r in evals]}
    if final is not None:
        returns = final["returns"]
        out.update(final_return=final["mean_return"], final_returns=returns,
                   goal_fraction=float(np.mean([r > 0 for r in returns])),
                   solved=final["mean_return"] >= SOLVED)
    return out


def row_summary(row: str) -> dict | None:
    dirs = seed_dirs(row)
    if not dirs:
        return None
    seeds = {d.name: seed_summary(d) for d in dirs}
    done = all("final_return" in s for s in seeds.values())
    summary = {"flags": ROWS[row], "command": shlex.join(command(row)), "finished": done,
               "steps_so_far": min(s["eval_steps"][-1] if s["eval_steps"] else 0 for s in seeds.values()),
               "seeds": seeds}
    timing = dirs[0] / "timing.json"
    if timing.exists():
        summary["timing"] = json.loads(timing.read_text())
    # The final evaluation (Gymnasium) once finished; the last device evaluation before.
    finals = [s["final_return"] if done else s["eval_returns"][-1] for s in seeds.values()]
    summary.update(solved=int(sum(f >= SOLVED for f in finals)), iqm=iqm(finals),
                   iqm_ci=bootstrap_ci(finals, iqm))
    if done:
        summary["goal_fraction"] = float(np.mean([s["goal_fraction"] for s in seeds.values()]))
    return summary


def table(rows: dict) -> str:
    lines = ["| row | flags over mountaincar.toml | steps | solved (final ≥ 90) | episodes at the goal "
             "| IQM final return [95% CI] |", "|---|---|---:|---:|---:|---|"]
    for name, r in rows.items():
        steps = f"{r['steps_so_far']}" + ("" if r["finished"] else " (running)")
        goal = f"{r['goal_fraction']:.0%}" if r["finished"] else "-"
        lo, hi = r["iqm_ci"]
        lines.append(f"| {name} | `{' '.join(r['flags']) or '(none)'}` | {steps} | "
                     f"{r['solved']} of {len(r['seeds'])} | {goal} | {r['iqm']:.1f} [{lo:.1f}, {hi:.1f}] |")
    lines.append("\nA finished row's final return is the Gymnasium evaluation of the final actor "
                 "(5 episodes); a running row's is its last device evaluation.")
    return "\n".join(lines) + "\n"


def plot(rows: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for i, (name, r) in enumerate(rows.items()):
        curves = list(r["seeds"].values())
        n = min(len(c["eval_steps"]) for c in curves)
        if n == 0:
            continue
        steps = curves[0]["eval_steps"][:n]
        mid, lo, hi = iqm_curve_band(np.array([c["eval_returns"][:n] for c in curves]))
        state = "solved" if r["finished"] else f"at or above 90 at {r['steps_so_far']}, running"
        ax.plot(steps, mid, color=f"C{i}", lw=2, label=f"{name} ({r['solved']}/{len(curves)} {state})")
        ax.fill_between(steps, lo, hi, color=f"C{i}", alpha=0.15)
    host = HERE / "mountaincar" / "summary.json"  # the host loop's row, for comparison
    if host.exists():
        seeds = list(json.loads(host.read_text())["per_seed"].values())
        curve = [iqm(c) for c in np.array([s["eval_returns"] for s in seeds]).T]
        ax.plot(seeds[0]["eval_steps"], curve, color="black", ls=":", lw=1.5,
                label=f"host loop, baseline ({len(seeds)} seeds, IQM)")
    ax.axhline(SOLVED, color="gray", ls="--", lw=0.8, label=f"solved ({SOLVED:g})")
    ax.set(xlabel="environment steps", ylabel="deterministic evaluation return (IQM, 95% CI)",
           title="MountainCarContinuous-v0, on-device loop, 8 seeds per row")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def summarize() -> None:
    rows = {name: s for name in ROWS if (s := row_summary(name)) is not None}
    if not rows:
        print("no rows yet")
        return
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "summary.json").write_text(json.dumps({"solved_at": SOLVED, "rows": rows}, indent=1) + "\n")
    (OUT / "table.md").write_text(table(rows))
    plot(rows, OUT / "curves.png")
    print(table(rows), flush=True)


def main() -> None:
    if len(sys.argv) < 2 or sys.argv[1] not in ("run", "summarize"):
        raise SystemExit(__doc__)
    unknown = [r for r in sys.argv[2:] if r not in ROWS]
    if unknown:
        raise SystemExit(f"unknown row {unknown[0]!r}; allowed: {', '.join(ROWS)}")
    if sys.argv[1] == "run":
        run(sys.argv[2:] or list(ROWS))
    else:
        summarize()


if __name__ == "__main__":
    main()
