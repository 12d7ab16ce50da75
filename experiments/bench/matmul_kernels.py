"""XLA's CPU dot kernels on the on-device loop's matmul shape: GFLOP/s of a jitted chain of
``[R, 128, 256] x [R, 256, 256]`` products (the probe of ``ondevice_speed.py``), compiled
once per kernel choice with ``compiler_options`` and timed in interleaved rounds, beside
numpy's (OpenBLAS) rate on the same batched products and on one 2048 x 2048 x 2048
product, a BLAS's most favourable shape. Each round starts with another kernel,
so none always runs first.

Usage:
    python experiments/bench/matmul_kernels.py [--rounds 5] [--runs 8] [--out FILE.json]

An option this jaxlib does not know is reported as such and skipped. The options only
choose the kernel that runs the dot (and may round differently); none changes what is
computed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

# name -> the compiler_options of the compile
KERNELS = {
    "default": {},  # this jaxlib: YNNPACK for most dots, Eigen for the rest
    "xnnpack": {"xla_cpu_use_xnnpack": True},
    "onednn": {"xla_cpu_use_onednn": True},
    "ynn dot fusion": {"xla_cpu_experimental_ynn_fusion_type": "LIBRARY_FUSION_TYPE_DOT"},
    "ynn individual dot": {"xla_cpu_experimental_ynn_fusion_type": "LIBRARY_FUSION_TYPE_INDIVIDUAL_DOT"},
    "xnn dot fusion": {"xla_cpu_experimental_xnn_fusion_type": "LIBRARY_FUSION_TYPE_DOT"},
    "xnn individual dot": {"xla_cpu_experimental_xnn_fusion_type": "LIBRARY_FUSION_TYPE_INDIVIDUAL_DOT"},
    "xnn graph fusion": {"xla_cpu_experimental_xnn_graph_fusion_mode": "XNN_GRAPH_FUSION_MODE_GREEDY"},
}


def numpy_batched_gflops(x, w, length: int) -> float:
    """numpy's rate on ``length`` products ``x @ w`` of the probe's shape."""
    import numpy as np

    np.matmul(x, w)
    t0 = time.perf_counter()
    for _ in range(length):
        np.matmul(x, w)
    seconds = time.perf_counter() - t0
    time.sleep(0.5)  # let the BLAS threads park before XLA's next call
    return length * x.shape[0] * 2 * x.shape[1] * x.shape[2] * w.shape[2] / seconds / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--runs", type=int, default=8)
    parser.add_argument("--length", type=int, default=100, help="products per timed call")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "matmul_kernels.json")
    args = parser.parse_args()
    import jax
    import numpy as np
    from ondevice_speed import blas_gflops, matmul_probe

    chain, x, w, flop = matmul_probe(args.runs, args.length)

    compiled, skipped = {}, {}
    for name, options in KERNELS.items():
        try:
            fn = jax.jit(chain).lower(x, w).compile(compiler_options=options)
        except Exception as error:  # an option this jaxlib lacks, or a value it refuses
            skipped[name] = str(error).splitlines()[0][:200]
            continue
        fn(x, w).block_until_ready()
        compiled[name] = fn
    rates: dict[str, list[float]] = {name: [] for name in compiled}
    rates["numpy, same shape"], rates["numpy 2048-cubed"] = [], []
    xs, ws = np.asarray(x), np.asarray(w)
    names = list(compiled)
    for r in range(args.rounds):
        for name in names[r % len(names):] + names[:r % len(names)]:  # each round starts elsewhere
            fn = compiled[name]
            t0 = time.perf_counter()
            fn(x, w).block_until_ready()
            rates[name].append(flop / (time.perf_counter() - t0) / 1e9)
        rates["numpy, same shape"].append(numpy_batched_gflops(xs, ws, args.length))
        rates["numpy 2048-cubed"].append(blas_gflops())
        print(f"round {r + 1}/{args.rounds}: " + ", ".join(f"{k} {v[-1]:.0f}" for k, v in rates.items()), flush=True)
    med = {k: float(np.median(v)) for k, v in rates.items()}
    out = {"machine": {"processor": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
                       "load_average": os.getloadavg()},
           "jax": jax.__version__, "runs": args.runs, "rounds": args.rounds,
           "median_gflops": med, "all": rates, "options": {k: KERNELS[k] for k in compiled}, "skipped": skipped}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    base = med["default"]
    print(f"\n{'kernel':<24}{'median GFLOP/s':>16}{'max':>8}{'vs default':>12}")
    print("-" * 60)
    for name, values in rates.items():
        print(f"{name:<24}{med[name]:>16.0f}{max(values):>8.0f}{med[name] / base:>11.2f}x")
    for name, why in skipped.items():
        print(f"skipped {name}: {why}")
    print(f"load average {out['machine']['load_average']}; wrote {args.out}")


if __name__ == "__main__":
    main()
