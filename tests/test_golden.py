"""Golden runs: the SHA-256 of a run's metrics files, fixed before a restructuring.

A refactoring of the train step, the loop or the replay buffers must not change a single
number. These runs pin what the code wrote when the golden file was made: if one fails,
the change altered the arithmetic or the order of random draws. A change that alters the
numbers on purpose regenerates the file in the same commit (``python
tests/test_golden.py --write``) and shows, over 5 seeds, that learning is unchanged.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import pytest

GOLDEN = Path(__file__).with_name("golden") / "runs.json"
FILES = ("metrics.jsonl", "episodes.csv", "eval.json")
# name -> config changes (3 000 steps each, otherwise the defaults)
CASES = {
    "seed0": {"seed": 0},
    "seed1": {"seed": 1},
    "per_nstep3_seed0": {"seed": 0, "buffer": "prioritized", "n_step": 3},
}
STEPS = 3_000


def run_hashes(name: str, run_dir: Path) -> dict[str, str]:
    from ddpg_jax.config import Config
    from ddpg_jax.loop import train

    config = Config(total_steps=STEPS, **CASES[name])
    train(config, run_dir, quiet=True, progress=False)
    return {f: hashlib.sha256((run_dir / f).read_bytes()).hexdigest() for f in FILES}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CASES))
def test_golden_run(name, tmp_path):
    golden = json.loads(GOLDEN.read_text())
    assert run_hashes(name, tmp_path / name) == golden[name]


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python tests/test_golden.py --write   (regenerates tests/golden/runs.json)")
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        out = {name: run_hashes(name, Path(tmp) / name) for name in sorted(CASES)}
    GOLDEN.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {GOLDEN}")
