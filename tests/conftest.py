"""Shared test settings: CPU only, and hypothesis profiles sized for a 2-core machine."""

import os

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

# Under pytest-xdist (`-n 2`) each worker keeps a cache directory of its own: JAX writes an
# entry in place, and a worker must not read one that the other is still writing. The
# variable is inherited by the CLI subprocesses the tests start.
_worker, _cache = os.environ.get("PYTEST_XDIST_WORKER"), compile_cache.cache_dir()
if _worker and _cache is not None:
    os.environ[compile_cache.ENV_VAR] = str(_cache / f"pytest-{_worker}")
compile_cache.enable()
