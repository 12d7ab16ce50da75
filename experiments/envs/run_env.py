"""Learning beyond Pendulum: one config file over several seeds in the host loop, with its
learning curves and a summary.

Usage:
    python experiments/envs/run_env.py experiments/envs/mountaincar.toml \
        [--seeds 0 1 2 3 4] [--parallel 2] [--solved 90]

Each seed is ``ddpg-jax train --config FILE --seed S`` in its own process (the command the
README gives), as many at once as ``--parallel``, into experiments/envs/runs/STEM/seedS
(not committed; STEM is the file's name). A seed whose ``eval.json`` exists is kept, so an
interrupted experiment continues where it stopped. Then it writes experiments/envs/STEM/:
``summary.json`` (per seed: the evaluation curve, the first evaluation at or above
``--solved``, the best and the final evaluation return, wall seconds), ``table.md`` and
``curves.png`` (every seed's deterministic evaluation return, and their IQM).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from ddpg_jax.runlog import read_metrics
from ddpg_jax.stats import first_step_at_or_above, iqm

HERE = Path(__file__).parent


def seed_summary(run_dir: Path, solved: float) -> dict:
    evals = [r for r in read_metrics(run_dir) if r["kind"] == "eval"]
    steps = [r["step"] for r in evals]
    returns = [r["mean_return"] for r in evals]
    timing = json.loads((run_dir / "timing.json").read_text()) if (run_dir / "timing.json").exists() else {}
    return {"steps_to_solved": first_step_at_or_above(steps, returns, solved),
            "best_return": max(returns), "final_return": returns[-1],
            "eval_steps": steps, "eval_returns": returns, "timing": timing}


def run_seeds(config: Path, root: Path, seeds: list[int], parallel: int) -> None:
    todo = [s for s in seeds if not (root / f"seed{s}" / "eval.json").exists()]
    running: list[tuple[int, float, subprocess.Popen, object]] = []

    def reap() -> None:
        seed, t0, proc, log = running.pop(0)
        code = proc.wait()
        log.close()
        print(f"seed {seed}: exit {code} after {time.perf_counter() - t0:.0f} s", flush=True)
        if code:
            raise SystemExit(f"seed {seed} failed (exit {code}); its log: {root / f'seed{seed}.log'}")

    for seed in todo:
        while len(running) >= parallel:
            reap()
        root.mkdir(parents=True, exist_ok=True)
        log = open(root / f"seed{seed}.log", "w")  # noqa: SIM115 - closed in reap()
        running.append((seed, time.perf_counter(), subprocess.Popen(
            [sys.executable, "-m", "ddpg_jax.cli", "train", "--config", str(config), "--seed", str(seed),
             "--run-dir", str(root / f"seed{seed}"), "--overwrite", "--no-progress"],
            stdout=log, stderr=subprocess.STDOUT), log))
    while running:
        reap()


def algorithm(config: dict) -> str:
    """"TD3" when all three of TD3's switches are on, "DDPG" otherwise (with pixels said)."""
    td3 = config["twin_critics"] and config["target_policy_noise"] > 0 and config["policy_delay"] > 1
    return ("TD3" if td3 else "DDPG") + (" from pixels" if config.get("pixels") else "")


def plot(out: Path, per_seed: dict, title: str, solved: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for i, (seed, s) in enumerate(per_seed.items()):
        ax.plot(s["eval_steps"], s["eval_returns"], color=f"C{i % 10}", lw=1.2, alpha=0.8,
                label=f"seed {seed}")
    lengths = {len(s["eval_steps"]) for s in per_seed.values()}
    if len(lengths) == 1 and len(per_seed) > 1:
        steps = next(iter(per_seed.values()))["eval_steps"]
        curves = np.array([s["eval_returns"] for s in per_seed.values()])
        ax.plot(steps, [iqm(c) for c in curves.T], color="black", lw=2.2, label="IQM")
    ax.axhline(solved, color="gray", ls="--", lw=0.8, label=f"solved ({solved:g})")
    ax.set(xlabel="environment steps", ylabel="deterministic evaluation return", title=title)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config", type=Path, help="a TOML config file, as `ddpg-jax train --config` reads")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--parallel", type=int, default=2)
    parser.add_argument("--solved", type=float, default=90.0,
                        help="the evaluation return that counts as solved (default 90)")
    args = parser.parse_args()
    if not args.config.is_file():
        parser.error(f"config {str(args.config)!r} is not a file")
    stem = args.config.stem
    root = HERE / "runs" / stem
    t0 = time.perf_counter()
    run_seeds(args.config.resolve(), root, args.seeds, args.parallel)
    per_seed = {s: seed_summary(root / f"seed{s}", args.solved) for s in args.seeds}
    config = json.loads((root / f"seed{args.seeds[0]}" / "config.json").read_text())
    solved = [s for s, v in per_seed.items() if v["steps_to_solved"] is not None]
    out = HERE / stem
    out.mkdir(parents=True, exist_ok=True)
    summary = {"config_file": str(args.config), "env_id": config["env_id"],
               "total_steps": config["total_steps"], "seeds": args.seeds, "solved_at": args.solved,
               "seeds_solved": solved, "command": "python " + " ".join(sys.argv),
               "wall_seconds_this_call": time.perf_counter() - t0, "per_seed": per_seed}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    lines = [f"| seed | first evaluation ≥ {args.solved:g} (env steps) | best evaluation | final evaluation |",
             "|---:|---:|---:|---:|"]
    for seed, s in per_seed.items():
        lines.append(f"| {seed} | {s['steps_to_solved'] if s['steps_to_solved'] is not None else 'never'} | "
                     f"{s['best_return']:.1f} | {s['final_return']:.1f} |")
    lines.append(f"\n{len(solved)} of {len(args.seeds)} seeds solved ({config['env_id']}, "
                 f"{config['total_steps']} env steps).")
    (out / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    plot(out / "curves.png", per_seed, f"{algorithm(config)} on {config['env_id']} ({stem})", args.solved)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
