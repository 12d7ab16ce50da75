"""Shared test settings: CPU only, hypothesis profiles sized for a 2-core machine, and the
workers' compilation caches."""

import os
import shutil

import pytest

os.environ.setdefault("JAX_PLATFORMS", "cpu")

from hypothesis import HealthCheck, settings  # noqa: E402

settings.register_profile(
    "default", deadline=None, max_examples=40,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
settings.load_profile("default")

# JAX's persistent compilation cache, as `ddpg-jax train` uses it (DDPG_JAX_CACHE_DIR=off
# turns it off): a second run of the suite loads most executables instead of compiling.
from ddpg_jax import compile_cache  # noqa: E402

# JAX puts a GPU autotuning directory under the cache directory into every compile's
# options, and so into every cache key: the same program would have another key in each
# worker's directory. On the CPU that directory is unused; without it a key is the
# program's alone, and the entries one worker wrote serve the other (pytest_sessionfinish).
os.environ.setdefault("JAX_PERSISTENT_CACHE_ENABLE_XLA_CACHES", "none")  # the subprocesses
import jax  # noqa: E402

jax.config.update("jax_persistent_cache_enable_xla_caches", os.environ["JAX_PERSISTENT_CACHE_ENABLE_XLA_CACHES"])

# Under pytest-xdist (`-n 2`) each worker keeps a cache directory of its own: JAX writes an
# entry in place, and a worker must not read one that the other is still writing. The
# variable is inherited by the CLI subprocesses the tests start.
_worker, _cache = os.environ.get("PYTEST_XDIST_WORKER"), compile_cache.cache_dir()
if _worker and _cache is not None:
    os.environ[compile_cache.ENV_VAR] = str(_cache / f"pytest-{_worker}")
compile_cache.enable()


@pytest.hookimpl(trylast=True)
def pytest_sessionfinish(session):
    """After an xdist run, each worker's cache gets the entries only the other wrote.

    ``--dist loadscope`` sends a module to whichever worker is free, so a module that ran on
    gw0 last time may run on gw1 now and compile again there. The workers have finished by
    now; an entry is copied under a temporary name and renamed, so a reader sees all of it
    or nothing.
    """
    if _worker or _cache is None or not getattr(session.config.option, "numprocesses", None):
        return
    dirs = sorted(p for p in _cache.glob("pytest-gw*") if p.is_dir())
    names = {d: {f.name for f in d.iterdir() if f.name.endswith("-cache")} for d in dirs}
    for dest in dirs:
        for src in dirs:
            for name in names[src] - names[dest]:
                tmp = dest / f".{name}.{os.getpid()}.tmp"
                try:
                    shutil.copyfile(src / name, tmp)
                    os.replace(tmp, dest / name)
                except OSError:  # a cache is an optimisation: a failed copy compiles next time
                    tmp.unlink(missing_ok=True)
            names[dest] |= names[src]
