"""Why late evaluations swing: ablations of the tutorial's defaults over 10 seeds each.

Usage:
    XLA_FLAGS=--xla_force_host_platform_device_count=2 \
        python experiments/final_return/ablate.py [--rows NAME,...] [--seeds 0-9]

Each row is the defaults with a few fields changed (``ROWS``). Rows that differ from their
group's first row only in float hyperparameters train together, as one batch of the
on-device loop (``ondevice.driver.train_runs``): seeds x rows runs in one compiled call.
Run directories go to experiments/final_return/runs/GROUP/ROW-seedS (not committed); a
group whose runs all have their eval.json is not trained again. ``analyze.py`` reads them.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ddpg_jax.config import Config
from ddpg_jax.ondevice.driver import train_runs
from ddpg_jax.seed_ranges import parse_seeds

HERE = Path(__file__).parent
RUNS = HERE / "runs"

CLEANRL = dict(actor_lr=3e-4, critic_lr=3e-4, noise="gaussian", noise_scale=0.1,
               buffer_size=1_000_000, learning_starts=1000, warmup_steps=1000)

# group -> {row: overrides of the defaults}; the rows of a group differ only in floats.
GROUPS: dict[str, dict[str, dict]] = {
    "floats": {
        "defaults": {},
        "critic_lr_3e-4": dict(critic_lr=3e-4),
        "actor_lr_3e-4": dict(actor_lr=3e-4),
        "both_lr_3e-4": dict(actor_lr=3e-4, critic_lr=3e-4),
        "ou_sigma_0.1": dict(noise_scale=0.1),
    },
    # 3-step returns: the best variant of experiments/per_nstep (5 seeds), here over 10.
    "nstep3": {
        "nstep3": dict(n_step=3),
        "nstep3_critic_lr_3e-4": dict(n_step=3, critic_lr=3e-4),
    },
    # ... with TD3's clipped double Q: the critic overestimates Q at the upright state.
    "nstep3_twin": {
        "nstep3_twin": dict(n_step=3, twin_critics=True),
        "nstep3_critic_lr_3e-4_twin": dict(n_step=3, critic_lr=3e-4, twin_critics=True),
    },
    # The defaults once more, as a batch of their own 10 runs (the shape of "twin" below):
    # the row TD3's steps are compared with, and whose final policies analyze.py reads.
    "defaults_alone": {"defaults_alone": {}},
    # TD3's clipped double Q alone.
    "twin": {"twin_critics": dict(twin_critics=True)},
    # DDPG turned into TD3 a step at a time (with "defaults" and "twin" above), 5 seeds.
    "td3_smoothing": {"twin_smoothing": dict(twin_critics=True, target_policy_noise=0.2)},
    "td3": {"td3": dict(twin_critics=True, target_policy_noise=0.2, policy_delay=2)},
    "cleanrl": {"cleanrl_like": CLEANRL},
    "noise_decay": {"ou_decay_10k": dict(noise_decay_steps=10_000, noise_final_fraction=0.1)},
    "nstep3_noise_decay": {
        "nstep3_ou_decay_10k": dict(n_step=3, noise_decay_steps=10_000, noise_final_fraction=0.1),
        "nstep3_critic_lr_3e-4_ou_decay_10k": dict(n_step=3, critic_lr=3e-4, noise_decay_steps=10_000,
                                                   noise_final_fraction=0.1),
    },
    "batch_256": {"batch_256": dict(batch_size=256)},
    "warmup_1000": {"warmup_1000": dict(warmup_steps=1000)},
    "learning_starts_1000": {"learning_starts_1000": dict(learning_starts=1000)},
    "gaussian": {"gaussian_0.1": dict(noise="gaussian", noise_scale=0.1)},
    # No buffer-size row: 20 000 steps never fill the default buffer of 100 000, and a
    # run with buffer_size 1 000 000 is the same run bit for bit (README.md).
}


# Groups trained on fewer seeds than --seeds.
GROUP_SEEDS = {"td3_smoothing": "0-4", "td3": "0-4"}


def row_configs(overrides: dict, seeds: list[int], total_steps: int) -> list[Config]:
    return [Config(total_steps=total_steps, seed=s, **overrides) for s in seeds]


def done(group_dir: Path, names: list[str]) -> bool:
    return all((group_dir / n / "eval.json").exists() for n in names)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--groups", default=",".join(GROUPS), help="comma-separated GROUPS keys")
    parser.add_argument("--seeds", default="0-9")
    parser.add_argument("--total-steps", type=int, default=20_000)
    args = parser.parse_args()
    for group in args.groups.split(","):
        rows = GROUPS[group]
        seeds = parse_seeds(GROUP_SEEDS.get(group, args.seeds))
        configs, names = [], []
        for row, overrides in rows.items():
            configs += row_configs(overrides, seeds, args.total_steps)
            names += [f"{row}-seed{s}" for s in seeds]
        group_dir = RUNS / group
        if done(group_dir, names):
            print(f"{group}: done already", flush=True)
            continue
        t0 = time.perf_counter()
        train_runs(configs, group_dir, names, overwrite=True, quiet=True, progress=False)
        print(f"{group}: {len(configs)} runs in {time.perf_counter() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    main()
