"""``ddpg-jax sweep FILE`` and ``ddpg-jax report SWEEP_DIR``."""

from __future__ import annotations

import json
import shlex
import sys
from pathlib import Path

from ddpg_jax.cli.args import _Parser


def _need_optuna() -> None:
    try:
        import optuna  # noqa: F401
    except ModuleNotFoundError:
        raise ValueError('sweeps need Optuna, which is not installed; allowed: pip install '
                         '"ddpg_jax[sweep]"') from None


def _sweep(argv: list[str]) -> int:
    parser = _Parser(prog="ddpg-jax sweep", description=(
        "Run (or continue) the hyperparameter sweep written down in FILE: trials from Optuna, "
        "each trial's seeds trained together on the device where they can be, one run "
        "directory per trial and seed. Rerun the same command to continue after a stop; "
        "start it on other machines with the same --storage to share the work."))
    parser.add_argument("file", type=Path, metavar="FILE", help="the sweep file (TOML; see experiments/sweeps/)")
    parser.add_argument("--dir", type=Path, default=None, metavar="DIR",
                        help="the sweep's directory: run directories, study.db (default: sweeps/NAME)")
    parser.add_argument("--storage", default=None, metavar="URL",
                        help="Optuna storage URL without its password, e.g. postgresql://USER@HOST/DB "
                             "(default: sqlite:///DIR/study.db); the password comes from "
                             "$DDPG_JAX_STORAGE_PASSWORD or --storage-password-file; a lost "
                             "connection is retried for $DDPG_JAX_STORAGE_RETRY_SECONDS (default: 300)")
    parser.add_argument("--storage-password-file", type=Path, default=None, metavar="FILE",
                        help="a file holding the storage's password (one line)")
    parser.add_argument("--study", default=None, metavar="NAME", help="the study's name (default: the sweep's name)")
    parser.add_argument("--workers", type=int, default=1, metavar="N",
                        help="worker processes on this machine (default: 1)")
    parser.add_argument("--stale-seconds", type=float, default=None, metavar="S",
                        help="take over another worker's trials after S seconds without its "
                             "heartbeat (default: 120; a worker of this machine whose process "
                             "has ended at once)")
    parser.add_argument("--compile-cache", default=None, metavar="DIR|off",
                        help="JAX's persistent compilation cache (as for train)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--quiet", action="store_true", help="print only the final line")
    args = parser.parse_args(argv)
    if args.workers < 1:
        raise ValueError(f"--workers={args.workers} is invalid; allowed: a positive integer")
    if args.stale_seconds is not None and not args.stale_seconds > 0:
        raise ValueError(f"--stale-seconds={args.stale_seconds} is invalid; allowed: a positive number")
    from ddpg_jax import host_devices

    host_devices.configure()  # before jax is imported: batches shard over the cores
    _need_optuna()
    from ddpg_jax.sweep.spec import load_spec
    from ddpg_jax.sweep.storage import resolve_url

    spec = load_spec(args.file)  # every check before anything runs
    sweep_dir = args.dir or Path("sweeps") / spec.name
    url = resolve_url(args.storage, sweep_dir, args.storage_password_file)
    from ddpg_jax import compile_cache

    compile_cache.enable(args.compile_cache)
    from ddpg_jax.console import TrainingInterrupted
    from ddpg_jax.sweep.children import WorkersFailed
    from ddpg_jax.sweep.worker import run_sweep

    try:
        result = run_sweep(spec, sweep_dir, url, study_name=args.study, workers=args.workers,
                           progress=False if args.no_progress else None, quiet=args.quiet,
                           stale_seconds=args.stale_seconds, password_file=args.storage_password_file)
    except WorkersFailed as e:
        print(f"ddpg-jax sweep: error: {e}", file=sys.stderr)
        return 1
    except TrainingInterrupted as e:
        print(f"ddpg-jax sweep: interrupted: {e}; the trials in progress run again from their "
              f"start; continue with the same command: {shlex.join(['ddpg-jax', 'sweep', *argv])}",
              file=sys.stderr)
        return e.exit_code
    best = result["best"]
    text = (f"best trial {best['number']}: {best['value']:.2f} with "
            + ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in best["params"].items())
            if best else "no trial completed")
    print(f"sweep {result['study']}: {result['complete']} trials complete, {result['failed']} "
          f"failed; {text}; wrote {sweep_dir} (report: ddpg-jax report {sweep_dir})")
    return 0


def _report(argv: list[str]) -> int:
    parser = _Parser(prog="ddpg-jax report", description=(
        "Write a Markdown report of a sweep (README.md, curves.png, params.png): every trial "
        "with its 95% CI, the best trials' IQM learning curves with bootstrap bands, each "
        "parameter against the metric, and the sweep's throughput."))
    parser.add_argument("sweep_dir", type=Path, metavar="SWEEP_DIR")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help="where to write (default: SWEEP_DIR/report)")
    parser.add_argument("--storage", default=None, metavar="URL",
                        help="the sweep's storage, without its password (default: the one its "
                             "sweep.json names)")
    parser.add_argument("--storage-password-file", type=Path, default=None, metavar="FILE",
                        help="a file holding the storage's password (one line; or "
                             "$DDPG_JAX_STORAGE_PASSWORD)")
    parser.add_argument("--study", default=None, metavar="NAME")
    parser.add_argument("--curves", type=int, default=3, metavar="N",
                        help="learning curves of the N best trials (default: 3)")
    parser.add_argument("--notes", type=Path, default=None, metavar="FILE",
                        help="a Markdown file (a reading of the results) to put in after the summary")
    args = parser.parse_args(argv)
    if args.notes is not None and not args.notes.is_file():
        raise ValueError(f"--notes {str(args.notes)!r} is not a file")
    if args.curves < 1:
        raise ValueError(f"--curves={args.curves} is invalid; allowed: a positive integer")
    _need_optuna()
    from ddpg_jax.sweep.report import write_report
    from ddpg_jax.sweep.storage import resolve_url

    url = resolve_url(args.storage, args.sweep_dir, args.storage_password_file) if args.storage else None
    path = write_report(args.sweep_dir, args.out, url=url, study_name=args.study, curves=args.curves,
                        notes=args.notes, password_file=args.storage_password_file)
    print(json.dumps({"report": str(path)}))
    return 0
