"""CleanRL's DDPG on the same environment, one seed on this machine: the anchor row beside
the project's own rows.

Usage:
    git clone https://github.com/vwxyzjn/cleanrl /tmp/cleanrl
    git -C /tmp/cleanrl checkout fe8d8a03c41a7ef5b523e2e354bd01c363e786bb
    python experiments/envs/cleanrl_anchor.py run --cleanrl /tmp/cleanrl \
        [--env-id HalfCheetah-v5] [--seed 0] [--total-steps 300000]
    python experiments/envs/cleanrl_anchor.py summarize   # from the log written so far,
        # beside the rows of rows.py on the same environment: compare.md and compare.png

It runs CleanRL's ``cleanrl/ddpg_continuous_action_jax.py`` (the JAX file, so both sides use
the same XLA on the same cores) with its own defaults (Adam 3e-4, batch 256, tau 0.005,
Gaussian 0.1, 25 000 random steps, the actor every 2nd update) and only ``--env-id``,
``--seed`` and ``--total-timesteps`` set. That file reads Gymnasium 0.29's info keys; under
the Gymnasium 1.x this project pins it stops at the first episode's end, so
``cleanrl_anchor/gymnasium1.patch`` moves it to Gymnasium 1.x's ``SAME_STEP`` autoreset
(the old behaviour: ``final_obs`` in the info, the reset observation returned) and leaves
the algorithm alone. The patch is applied to the clone, which must be at the commit above.

CleanRL logs the return of each training episode (with its exploration noise), not a
deterministic evaluation, so the comparison is training-episode returns on both sides
(``episodes.csv`` of the project's runs, same noise scale). The log goes to
experiments/envs/runs/cleanrl/ENV-seedS.log (not committed); the summary to
experiments/envs/cleanrl_anchor/ENV-seedS.json, and ``compare.md`` / ``compare.png`` put it
beside the project's rows (``COMPARE``): the mean training-episode return over each
100 000-step window, per seed, and the curves.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).parent
COMMIT = "fe8d8a03c41a7ef5b523e2e354bd01c363e786bb"
SCRIPT = "cleanrl/ddpg_continuous_action_jax.py"
PATCH = HERE / "cleanrl_anchor" / "gymnasium1.patch"
COMPARE = {"HalfCheetah-v5": {"DDPG's defaults (halfcheetah_host)": HERE / "runs" / "host" / "halfcheetah",
                              "TD3's switches (halfcheetah_td3_host)": HERE / "runs" / "host" / "halfcheetah_td3"}}
WINDOW = 100_000
LINE = re.compile(r"^global_step=(\d+), episodic_return=(-?[\d.eE+-]+)")
SPS = re.compile(r"^SPS: (\d+)")


def log_path(env_id: str, seed: int) -> Path:
    return HERE / "runs" / "cleanrl" / f"{env_id}-seed{seed}.log"


def prepare(clone: Path) -> None:
    if not (clone / SCRIPT).exists():
        raise SystemExit(f"--cleanrl {clone}: no {SCRIPT} there; clone https://github.com/vwxyzjn/cleanrl")
    head = subprocess.run(["git", "-C", str(clone), "rev-parse", "HEAD"], capture_output=True, text=True,
                          check=True).stdout.strip()
    if head != COMMIT:
        raise SystemExit(f"--cleanrl {clone}: at {head[:10]}, the patch is for {COMMIT[:10]}; "
                         f"run git -C {clone} checkout {COMMIT}")
    applied = subprocess.run(["git", "-C", str(clone), "apply", "--reverse", "--check", str(PATCH.resolve())],
                             capture_output=True).returncode == 0
    if not applied:
        subprocess.run(["git", "-C", str(clone), "apply", str(PATCH.resolve())], check=True)


def run(args: argparse.Namespace) -> None:
    clone = Path(args.cleanrl).resolve()
    prepare(clone)
    log = log_path(args.env_id, args.seed)
    log.parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, SCRIPT, "--env-id", args.env_id, "--seed", str(args.seed),
           "--total-timesteps", str(args.total_steps)]
    env = dict(os.environ, PYTHONPATH=str(clone))
    t0 = time.perf_counter()
    with log.open("w") as out:
        code = subprocess.call(cmd, cwd=clone, stdout=out, stderr=subprocess.STDOUT, env=env)
    print(f"exit {code} after {time.perf_counter() - t0:.0f} s; log {log}", flush=True)
    summarize(args.env_id, args.seed, wall_s=time.perf_counter() - t0, total_steps=args.total_steps)
    if code:
        raise SystemExit(code)


def summarize(env_id: str, seed: int, wall_s: float | None = None, total_steps: int | None = None) -> dict:
    episodes, sps = [], []
    for line in log_path(env_id, seed).read_text().splitlines():
        if m := LINE.match(line):
            episodes.append({"step": int(m.group(1)) + 1, "return": float(m.group(2))})
        elif m := SPS.match(line):
            sps.append(int(m.group(1)))
    out = {"source": f"github.com/vwxyzjn/cleanrl@{COMMIT[:10]} {SCRIPT} + {PATCH.name}",
           "env_id": env_id, "seed": seed, "episodes": episodes,
           "steps_so_far": episodes[-1]["step"] if episodes else 0,
           "last_sps": sps[-1] if sps else None}
    path = HERE / "cleanrl_anchor" / f"{env_id}-seed{seed}.json"
    if wall_s is not None:
        out.update(wall_s=round(wall_s, 1), total_steps=total_steps)
    elif path.exists():  # a later summary keeps the run's own wall time
        earlier = json.loads(path.read_text())
        out.update({k: earlier[k] for k in ("wall_s", "total_steps") if k in earlier})
    last10 = [e["return"] for e in episodes[-10:]]
    if last10:
        out["mean_of_last_10_episodes"] = sum(last10) / len(last10)
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"{env_id} seed {seed}: {len(episodes)} episodes, {out['steps_so_far']} steps, "
          f"mean of the last 10 episodes {out.get('mean_of_last_10_episodes', float('nan')):.1f}; {path}")
    compare(env_id, seed, out)
    return out


def read_episodes(run_dir: Path) -> list[dict]:
    with (run_dir / "episodes.csv").open() as f:
        return [{"step": int(r["step"]), "return": float(r["return"])} for r in csv.DictReader(f)]


def windows(episodes: list[dict], total: int) -> list[float | None]:
    out = []
    for lo in range(0, total, WINDOW):
        rs = [e["return"] for e in episodes if lo < e["step"] <= lo + WINDOW]
        out.append(sum(rs) / len(rs) if rs else None)
    return out


def compare(env_id: str, seed: int, anchor: dict) -> None:
    rows = {"CleanRL's DDPG (JAX file, its defaults)": {f"seed{seed}": anchor["episodes"]}}
    for name, root in COMPARE.get(env_id, {}).items():
        manifest = root / "vector.json"
        if manifest.exists():
            rows[name] = {d: read_episodes(root / d) for d in json.loads(manifest.read_text())["runs"]
                          if (root / d / "episodes.csv").exists()}
    total = max((e[-1]["step"] for r in rows.values() for e in r.values() if e), default=0)
    heads = [f"{lo // 1000}k-{(lo + WINDOW) // 1000}k" for lo in range(0, total, WINDOW)]
    lines = [f"Mean training-episode return (exploration noise on) per {WINDOW // 1000}k-step window, "
             f"{env_id}:", "", "| row | seed | " + " | ".join(heads) + " |", "|---|---|" + "---:|" * len(heads)]
    for name, seeds in rows.items():
        for s_name, eps in seeds.items():
            cells = ["" if v is None else f"{v:.0f}" for v in windows(eps, total)]
            lines.append(f"| {name} | {s_name} | " + " | ".join(cells) + " |")
    (HERE / "cleanrl_anchor" / "compare.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for i, (name, seeds) in enumerate(rows.items()):
        for j, eps in enumerate(seeds.values()):
            steps, rets = [e["step"] for e in eps], [e["return"] for e in eps]
            k = 10  # a running mean over 10 episodes
            smooth = [sum(rets[max(0, n - k + 1):n + 1]) / len(rets[max(0, n - k + 1):n + 1])
                      for n in range(len(rets))]
            ax.plot(steps, smooth, color=f"C{i}", lw=1.2 if i == 0 else 0.8, alpha=1 if i == 0 else 0.6,
                    label=name if j == 0 else None)
    ax.set(xlabel="environment steps", ylabel="training-episode return (10-episode mean)", title=env_id)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(HERE / "cleanrl_anchor" / "compare.png", dpi=110)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--cleanrl", required=True, help="a clone of CleanRL at the commit above")
    s = sub.add_parser("summarize")
    for q in (r, s):
        q.add_argument("--env-id", default="HalfCheetah-v5")
        q.add_argument("--seed", type=int, default=0)
    r.add_argument("--total-steps", type=int, default=300_000)
    args = p.parse_args()
    if args.cmd == "run":
        run(args)
    else:
        summarize(args.env_id, args.seed)


if __name__ == "__main__":
    main()
