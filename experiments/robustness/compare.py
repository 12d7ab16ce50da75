"""The robustness grids of the two batches side by side: per cell the IQM over 8 runs of
each run's mean return, its 95% bootstrap CI, and the difference randomized - nominal with
the 95% bootstrap CI of that difference (runs resampled within each batch).

    python experiments/robustness/compare.py   # reads */robustness.json, writes compare.md, compare.json
"""

import json
from pathlib import Path

import numpy as np

from ddpg_jax.stats import iqm

HERE = Path(__file__).resolve().parent
GRIDS = ("sweeps", "mass_length")


def diff_ci(a, b, reps=2000, seed=0):
    rng = np.random.default_rng(seed)
    a, b = np.asarray(a), np.asarray(b)
    stats = [iqm(b[rng.integers(0, b.size, b.size)]) - iqm(a[rng.integers(0, a.size, a.size)]) for _ in range(reps)]
    return float(np.quantile(stats, 0.025)), float(np.quantile(stats, 0.975))


def main():
    lines, out = [], {}
    for grid in GRIDS:
        nominal = json.loads((HERE / "nominal" / grid / "robustness.json").read_text())
        randomized = json.loads((HERE / "randomized" / grid / "robustness.json").read_text())
        axes = list(nominal["axes"])
        lines += [f"### {grid}: {', '.join(axes)}", "",
                  f"| {' | '.join(axes)} | no randomization | randomized | difference |",
                  "| " + " | ".join("---" for _ in range(len(axes) + 3)) + " |"]
        rows = []
        for n, r in zip(nominal["cells"], randomized["cells"], strict=True):
            assert n["condition"] == r["condition"]
            low, high = diff_ci(n["run_means"], r["run_means"])
            d = r["value"] - n["value"]
            rows.append({"condition": n["condition"], "nominal": n["value"], "randomized": r["value"],
                         "difference": d, "difference_ci": [low, high]})
            sig = "**" if low > 0 or high < 0 else ""
            lines.append(f"| {' | '.join(f'{n[a]:g}' for a in axes)} | {n['value']:.1f} [{n['ci_low']:.1f}, "
                         f"{n['ci_high']:.1f}] | {r['value']:.1f} [{r['ci_low']:.1f}, {r['ci_high']:.1f}] | "
                         f"{sig}{d:+.1f} [{low:+.1f}, {high:+.1f}]{sig} |")
        lines.append("")
        out[grid] = rows
    (HERE / "compare.md").write_text("\n".join(lines))
    (HERE / "compare.json").write_text(json.dumps(out, indent=2) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
