"""Golden runs: the SHA-256 of a run's metrics files, fixed before a restructuring.

A refactoring of the train step, the loop or the replay buffers must not change a single
number. These runs pin what the code wrote when the golden file was made: if one fails,
the change altered the arithmetic or the order of random draws. A change that alters the
numbers on purpose regenerates the file in the same commit (``python
tests/test_golden.py --write``) and shows, over 5 seeds, that learning is unchanged.

The hashes are per machine: XLA compiles for the host CPU's instruction set, and float32
sums round differently with other kernels (the same commit writes other numbers on an
AMD EPYC than on an Intel Xeon). The file keeps one set per CPU fingerprint (vendor,
model, the flags' digest, jaxlib) and names the commit whose numbers they pin
(``pinned_code``). On a machine without its own set the test skips and says how to add
one from that commit's code, so that the new set pins its numbers, not the current
code's::

    git worktree add /tmp/golden-code PINNED && python tests/test_golden.py --add-machine /tmp/golden-code

A change that alters the numbers on purpose rewrites the file with ``--write`` (the
current code, this machine's set only) and, once committed, sets ``pinned_code`` to that
commit's hash in a follow-up commit.
"""

from __future__ import annotations

import hashlib
import json
import platform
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


def machine() -> str:
    """This CPU as XLA sees it: vendor, model, a digest of its feature flags, jaxlib."""
    import jaxlib

    info = {}
    cpuinfo = Path("/proc/cpuinfo")
    for line in cpuinfo.read_text().splitlines() if cpuinfo.exists() else []:
        key, _, value = line.partition(":")
        info.setdefault(key.strip(), value.strip())
    flags = " ".join(sorted(info.get("flags", "").split()))
    digest = hashlib.sha256(flags.encode()).hexdigest()[:12]
    model = info.get("model name", platform.processor() or platform.machine())
    return f"{info.get('vendor_id', platform.machine())} | {model} | flags {digest} | jaxlib {jaxlib.__version__}"


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CASES))
def test_golden_run(name, tmp_path):
    golden = json.loads(GOLDEN.read_text())
    sets, here = golden["machines"], machine()
    if here not in sets:
        pytest.skip(f"no golden hashes for this CPU ({here}); recorded: {sorted(sets)}. Add them: "
                    f"git worktree add /tmp/golden-code {golden['pinned_code']} && "
                    "python tests/test_golden.py --add-machine /tmp/golden-code")
    assert run_hashes(name, tmp_path / name) == sets[here][name]


def _hashes_here() -> dict[str, dict[str, str]]:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        return {name: run_hashes(name, Path(tmp) / name) for name in sorted(CASES)}


if __name__ == "__main__":
    usage = ("usage: python tests/test_golden.py --write              (new numbers: this machine's set only)\n"
             "       python tests/test_golden.py --add-machine CODE   (this machine's set, from the checkout\n"
             "                                                         CODE of the pinned commit)")
    if sys.argv[1:2] == ["--add-machine"] and len(sys.argv) == 3:
        code = Path(sys.argv[2]).resolve()
        sys.path.insert(0, str(code))  # run_hashes imports ddpg_jax from the pinned checkout
        golden = json.loads(GOLDEN.read_text())
        golden["machines"][machine()] = _hashes_here()
        import ddpg_jax

        assert Path(ddpg_jax.__file__).resolve().is_relative_to(code), ddpg_jax.__file__
    elif sys.argv[1:] == ["--write"]:
        golden = {"pinned_code": "SET ME: the commit that writes this file", "machines": {machine(): _hashes_here()}}
    else:
        sys.exit(usage)
    GOLDEN.write_text(json.dumps(golden, indent=2, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN} for {machine()}")
