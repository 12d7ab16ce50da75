"""Per-step gaps of the MJX tasks against Gymnasium's MuJoCo environments: the same
qpos/qvel, the same 100 random actions, in float32 or float64 (``tests/mjx_gaps.py``).

    PYTHONPATH=$PWD python experiments/envs/mjx_gaps.py --dtype float32
    PYTHONPATH=$PWD python experiments/envs/mjx_gaps.py --dtype float64

writes ``experiments/envs/mjx_gaps/gaps_DTYPE.json`` (per step and the maxima).
"""

import argparse
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1] / "tests"))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from mjx_gaps import gaps, summary  # noqa: E402

ENV_IDS = ("InvertedDoublePendulum-v5", "HalfCheetah-v5")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--env-ids", nargs="+", default=list(ENV_IDS))
    args = parser.parse_args()
    out = {"dtype": args.dtype, "steps": args.steps, "envs": {}}
    with jax.enable_x64(args.dtype == "float64"):
        for env_id in args.env_ids:
            runs = {str(seed): gaps(env_id, jnp.dtype(args.dtype), args.steps, seed)
                    for seed in args.seeds}
            out["envs"][env_id] = {"summary": {s: summary(r) for s, r in runs.items()}, "runs": runs}
            print(env_id, json.dumps(out["envs"][env_id]["summary"]), flush=True)
    (HERE / "mjx_gaps").mkdir(exist_ok=True)
    (HERE / "mjx_gaps" / f"gaps_{args.dtype}.json").write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
