"""The final-return experiment's report: every ablation row over its 10 seeds, with IQMs
and 95% bootstrap CIs, learning curves, and a reading of the final policies.

Usage:
    python experiments/final_return/analyze.py

Reads the run directories of ``ablate.py`` (and of ``preset.py``'s host-loop runs when
present) and writes summary.json, table.md, curves.png and td3_steps.png here. The run
directories are not committed: a row whose runs are not on disk keeps the figures that
the committed summary.json holds for it (a figure whose rows lack their curves there is
left as committed).

Per run, from its evaluation curve (10 fixed starts every 1 000 steps, deterministic;
the device's JAX Pendulum for on-device runs) and eval.json (the final policy in real
Gymnasium): steps to -200 and to -150 (first evaluation at or above; a run that never
gets there counts as 21 000, and the table says how many), the final return, whether the
run dips below -200 after first reaching it, its worst evaluation after 8 000 steps, and
whether its final policy takes an extra swing (a second start below -200). ``POOLED``
rows join a preset's three sets of 10 seeds.

Per final policy (of every row, or the rows named in ``POLICY_ROWS``), in Gymnasium from
the same 10 starts: the return of the first 100 steps (the swing-up) and of the last 100
(holding), the mean |θ| while holding, and the critic's Q(s, μ(s)) at the upright state
against the discounted return the policy really collects from there (γ = 0.99, 1 000
steps without the time limit).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.run import load_run
from ddpg_jax.runlog import read_metrics
from ddpg_jax.stats import bootstrap_ci, first_step_at_or_above, iqm, iqm_curve_band

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
from ablate import GROUPS, RUNS  # noqa: E402

NEVER = 21_000
SEEDS = list(range(10))
HOST_SEEDS = 100  # preset.py's rows: any seeds below this
POLICY_ROWS = None  # every row
# curves_first.png, committed, shows the first analysis's curves: the defaults, nstep3, the
# first preset (critic_lr and n_step only) and cleanrl_like, whose runs are not on disk.
CURVE_ROWS = ("defaults_alone", "tutorial_defaults", "cleanrl_like", "pendulum_tuned_const_lr",
              "pendulum_tuned_no_warmup", "pendulum_tuned")
# Rows pooled over their seed sets (0-9, 10-19, 20-29): row -> the rows it joins.
POOLED = {
    f"{preset}_seeds0-29": (preset, f"{preset}_seeds10-19", f"{preset}_seeds20-29")
    for preset in ("pendulum_tuned", "pendulum_tuned_no_warmup")
}
TD3_ROWS = ("defaults_alone", "twin_critics", "twin_smoothing", "td3")
# Names the committed summary.json used before: the first preset (critic_lr = 3e-4 and
# n_step = 3 only, host loop) was the row "preset".
RENAMED = {"preset": "nstep3_critic_lr_3e-4_host"}


def rows() -> dict[str, Path]:
    """Row name -> its group's directory, for every row that has runs."""
    out = {}
    for group, members in GROUPS.items():
        for row in members:
            if (RUNS / group / f"{row}-seed0" / "eval.json").exists():
                out[row] = RUNS / group
    for preset in sorted((HERE / "runs").glob("*_host")):  # preset.py's host-loop runs
        if any(preset.glob("preset-seed*/eval.json")):  # seeds 0-9, or others (e.g. 10-19)
            out[preset.name.removesuffix("_host")] = preset
    # The defaults again, trained as the 10-run batch of experiments/reproducibility.
    again = HERE.parent / "reproducibility" / "runs" / "trials" / "trial-0000"
    if (again / "seed0" / "eval.json").exists():
        out["defaults_again"] = again
    return out


def run_dir(group_dir: Path, row: str, seed: int) -> Path:
    if row == "defaults_again":
        return group_dir / f"seed{seed}"
    if group_dir.name.endswith("_host"):
        return group_dir / f"preset-seed{seed}"
    return group_dir / f"{row}-seed{seed}"


def seeds_of(group_dir: Path, row: str) -> list[int]:
    """The seeds of a row whose runs have finished (10 for most, 5 for the TD3 steps; a
    host row may hold seeds beyond 0-9, e.g. 10-19)."""
    candidates = range(HOST_SEEDS) if group_dir.name.endswith("_host") else SEEDS
    return [s for s in candidates if (run_dir(group_dir, row, s) / "eval.json").exists()]


def run_figures(path: Path) -> dict:
    evals = [r for r in read_metrics(path) if r["kind"] == "eval"]
    steps = [e["step"] for e in evals]
    returns = [e["mean_return"] for e in evals]
    final = json.loads((path / "eval.json").read_text())
    to200 = first_step_at_or_above(steps, returns, -200.0)
    after = [r for s, r in zip(steps, returns, strict=True) if to200 is not None and s > to200]
    return {"steps": steps, "returns": returns, "final_return": final["mean_return"],
            "final_upright_share": final.get("pendulum_upright_share"),
            "to200": to200, "to150": first_step_at_or_above(steps, returns, -150.0),
            "dips": bool(after) and min(after) < -200.0,
            # Start 6 of the 10 fixed starts needs a second swing (below -200 in all 240 runs
            # on disk when this was written); a second start below -200 is an extra swing.
            "starts_below_-200": sum(r < -200.0 for r in final["returns"]),
            "worst_after_8000": min(r for s, r in zip(steps, returns, strict=True) if s > 8000)}


def summarize(figures: list[dict]) -> dict:
    def stat(values):
        return {"iqm": iqm(values), "ci95": list(bootstrap_ci(values, iqm))}

    to200 = [NEVER if f["to200"] is None else f["to200"] for f in figures]
    to150 = [NEVER if f["to150"] is None else f["to150"] for f in figures]
    finals = [f["final_return"] for f in figures]
    return {"steps_to_-200": stat(to200), "never_-200": sum(f["to200"] is None for f in figures),
            "steps_to_-150": stat(to150), "never_-150": sum(f["to150"] is None for f in figures),
            "final_return": stat(finals), "dips": sum(f["dips"] for f in figures),
            "extra_swings": sum(f.get("starts_below_-200", 0) > 1 for f in figures),
            "below_-150_after_8000": sum(f["worst_after_8000"] < -150 for f in figures),
            "worst_after_8000": min(f["worst_after_8000"] for f in figures), "runs": len(figures)}


def policy_reading(path: Path, gamma_horizon: int = 1000) -> dict:
    """The final policy in Gymnasium: swing-up vs holding, the angle it holds, Q vs the
    return it really gets from upright."""
    config, ts, state = load_run(path)
    agent = state.agent
    act = jax.jit(ts.agent.act)
    env = gym.make("Pendulum-v1")
    first, last, hold = [], [], []
    for i in range(config.eval_episodes):
        obs, _ = env.reset(seed=config.eval_seed + i)
        rewards, thetas = [], []
        for _ in range(200):
            a = np.asarray(act(agent.actor_params, jnp.asarray(obs, jnp.float32))) * 2.0
            obs, r, *_ = env.step(a)
            rewards.append(r)
            thetas.append(np.arctan2(obs[1], obs[0]))
        first.append(sum(rewards[:100]))
        last.append(sum(rewards[100:]))
        hold.append(float(np.mean(np.abs(thetas[100:]))))
    env.close()
    # From upright at rest, without the time limit: the discounted return really collected.
    pend = gym.make("Pendulum-v1").unwrapped
    pend.reset(seed=0)
    pend.state = np.array([0.0, 0.0])
    obs = np.array([1.0, 0.0, 0.0], np.float32)
    upright = obs.copy()
    ret, discount = 0.0, 1.0
    for _ in range(gamma_horizon):
        a = np.asarray(act(agent.actor_params, jnp.asarray(obs, jnp.float32))) * 2.0
        obs, r, *_ = pend.step(a)
        ret += discount * r
        discount *= config.gamma
    networks = ts.agent.networks
    up = jnp.asarray(upright)[None]
    critic_1 = ts.agent.critics.member(agent.critic_params, 0)  # the critic the actor follows
    q = float(networks.critic(critic_1, up, ts.agent.act(agent.actor_params, up))[0])
    return {"first_100_steps": float(np.mean(first)), "last_100_steps": float(np.mean(last)),
            "hold_abs_theta": float(np.mean(hold)), "q_upright": q, "mc_upright": ret}


def cell(s: dict, key: str, fmt: str = "{:.0f}", never: str | None = None) -> str:
    """``IQM [low, high]`` of one row's figure (and how many runs never got there)."""
    v = s[key]
    text = f"{fmt.format(v['iqm'])} [{fmt.format(v['ci95'][0])}, {fmt.format(v['ci95'][1])}]"
    return text + (f" ({s[never]} never)" if never and s[never] else "")


def main() -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-policies", action="store_true", help="skip reading the final policies")
    parser.add_argument("--policies", default=None, help="comma-separated rows whose policies to read (default: all)")
    args = parser.parse_args()
    chosen = args.policies.split(",") if args.policies else POLICY_ROWS
    found = rows()
    per_row, per_run, readings, recorded = {}, {}, {}, set()
    # Rows whose run directories are not on disk (they are not committed) keep the figures
    # the committed summary.json recorded for them, so that the table stays whole.
    summary_path = HERE / "summary.json"
    if summary_path.exists():
        old = json.loads(summary_path.read_text())
        for row, summary in old["rows"].items():
            name = RENAMED.get(row, row)
            if name not in found and name not in POOLED:  # (pooled rows are recomputed)
                per_row[name], per_run[name] = summary, old["runs"][row]
                recorded.add(name)
        for row, rs in old["policies"].items():
            readings[RENAMED.get(row, row)] = rs
    for row, group_dir in found.items():
        figures = [run_figures(run_dir(group_dir, row, s)) for s in seeds_of(group_dir, row)]
        per_run[row] = figures
        per_row[row] = summarize(figures)
        for figure, seed in zip(figures, seeds_of(group_dir, row), strict=True):
            figure["seed"] = seed
    for row, members in POOLED.items():
        if all(m in per_run for m in members):
            per_row[row] = summarize([f for m in members for f in per_run[m]])
    for row in [] if args.no_policies else found if chosen is None else chosen:
        if row in found:
            readings[row] = [policy_reading(run_dir(found[row], row, s)) for s in seeds_of(found[row], row)]
    if recorded:
        print(f"kept from summary.json (no runs on disk): {', '.join(sorted(recorded))}")
    summary_path.write_text(json.dumps(
        {"rows": per_row, "policies": readings, "runs": per_run}, indent=2) + "\n")
    lines = ["| row | steps to -200 | steps to -150 | final return | dips below -200 | runs below -150 after 8 000 | runs with an extra swing |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for row, s in per_row.items():
        lines.append(f"| {row} | {cell(s, 'steps_to_-200', never='never_-200')} | "
                     f"{cell(s, 'steps_to_-150', never='never_-150')} | {cell(s, 'final_return', '{:.1f}')} | "
                     f"{s['dips']} / {s['runs']} | {s['below_-150_after_8000']} / {s['runs']} | "
                     f"{s['extra_swings'] if 'extra_swings' in s else '-'} |")
    if readings:
        lines += ["", "| row | seed | final return | first 100 steps | last 100 steps | hold mean abs θ (rad) | Q(upright) | true discounted return from upright |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|"]
        for row, rs in readings.items():
            for seed, (r, f) in enumerate(zip(rs, per_run[row], strict=True)):
                seed = f.get("seed", seed)
                lines.append(f"| {row} | {seed} | {f['final_return']:.1f} | {r['first_100_steps']:.1f} | "
                             f"{r['last_100_steps']:.2f} | {r['hold_abs_theta']:.4f} | {r['q_upright']:.2f} | {r['mc_upright']:.2f} |")
    (HERE / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    plot(per_run, CURVE_ROWS, "curves.png")
    plot(per_run, TD3_ROWS, "td3_steps.png")


def plot(per_run: dict[str, list[dict]], rows_shown, name: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = [row for row in rows_shown if row in per_run]
    missing = [row for row in shown if "returns" not in per_run[row][0]]
    if not shown or missing:  # a recorded row without its curves: keep the committed figure
        print(f"{name} not redrawn" + (f": no curves for {', '.join(missing)}" if missing else ""))
        return
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    for row in rows_shown:
        if row not in per_run:
            continue
        steps = per_run[row][0]["steps"]
        curves = np.array([f["returns"] for f in per_run[row]])
        mid, lo, hi = iqm_curve_band(curves)
        for ax in axes:
            ax.plot(steps, mid, label=row)
            ax.fill_between(steps, lo, hi, alpha=0.2)
    axes[0].set_title("IQM evaluation return across seeds, 95% bootstrap band")
    axes[1].set_title("the same, from 5 000 steps")
    axes[1].set_xlim(5000, 20000)
    axes[1].set_ylim(-200, -95)
    for ax in axes:
        ax.set_xlabel("env steps")
        ax.set_ylabel("evaluation return")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(HERE / name, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
