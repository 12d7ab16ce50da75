"""The host device count a batched command sets before jax is imported: from the cores,
never over the user's ``XLA_FLAGS``, never for another platform; and the CLI sets it for
the batched commands only (a subprocess, as jax is imported once per process)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ddpg_jax.host_devices import FLAG, Choice, choose, configure, describe, host_device_count

ROOT = Path(__file__).resolve().parents[1]


def test_count_follows_the_cores_up_to_two():
    assert [host_device_count(c) for c in (1, 2, 3, 16)] == [1, 2, 2, 2]


@pytest.mark.parametrize(("environ", "cores", "expected"), [
    ({}, 2, Choice(2, "chosen: 2 cores; XLA_FLAGS not set", True)),
    ({}, 1, Choice(1, "chosen: 1 core; XLA_FLAGS not set", False)),
    ({"XLA_FLAGS": "--xla_cpu_enable_fast_math=false"}, 2,
     Choice(2, "chosen: 2 cores; XLA_FLAGS not set", True)),
    ({"XLA_FLAGS": f"{FLAG}=1"}, 2, Choice(1, "set by XLA_FLAGS")),
    ({"XLA_FLAGS": f"--foo {FLAG}=4"}, 2, Choice(4, "set by XLA_FLAGS")),
    ({"JAX_PLATFORMS": "cuda"}, 2, Choice(None, "JAX_PLATFORMS=cuda: not the CPU")),
    ({"JAX_PLATFORMS": "tpu,cpu"}, 2, Choice(None, "JAX_PLATFORMS=tpu,cpu: not the CPU")),
    ({"JAX_PLATFORMS": "cpu"}, 2, Choice(2, "chosen: 2 cores; XLA_FLAGS not set", True)),
])
def test_choose(environ, cores, expected):
    assert choose(environ, cores) == expected


def test_configure_adds_the_flag_and_keeps_the_users():
    environ = {"XLA_FLAGS": "--xla_cpu_enable_fast_math=false"}
    assert configure(environ, cores=2, jax_imported=False).set
    assert environ["XLA_FLAGS"] == f"--xla_cpu_enable_fast_math=false {FLAG}=2"
    again = configure(environ, cores=2, jax_imported=False)  # a child process sees it as the user's
    assert again == Choice(2, "set by XLA_FLAGS") and environ["XLA_FLAGS"].count(FLAG) == 1
    for environ in ({"XLA_FLAGS": f"{FLAG}=1"}, {"JAX_PLATFORMS": "gpu"}):
        before = dict(environ)
        assert not configure(environ, cores=2, jax_imported=False).set and environ == before
    assert describe(Choice(2, "chosen: 2 cores; XLA_FLAGS not set")) == "2 (chosen: 2 cores; XLA_FLAGS not set)"
    assert describe(Choice(None, "JAX_PLATFORMS=cuda: not the CPU")) == "1 (JAX_PLATFORMS=cuda: not the CPU)"


def test_once_jax_is_imported_nothing_is_set():
    import jax  # noqa: F401 (imported by the test session anyway)

    environ: dict[str, str] = {}
    assert configure(environ, cores=2) == configure(environ, cores=2, jax_imported=True) == Choice(None, "jax was imported before the count could be set")
    assert environ == {}


_PROBE = """
import json, sys
from ddpg_jax.cli import main
from ddpg_jax.cli import train as train_cli
calls = []
def stop(name):
    def record(*args):
        calls.append(name)
        raise ValueError("stop here")
    return record
train_cli._run_host, train_cli._device_runs = stop("host"), stop("device")
main(sys.argv[1:])
import os, jax
print(json.dumps({"calls": calls, "devices": len(jax.devices()), "flags": os.environ.get("XLA_FLAGS")}))
"""


def _probe(*argv, **env):
    environ = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_PLATFORMS")}
    environ.update(PYTHONPATH=str(ROOT), **env)
    out = subprocess.run([sys.executable, "-c", _PROBE, *argv], env=environ, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs 2 cores")
def test_the_cli_sets_it_for_batched_commands_only():
    batched = _probe("train", "--on-device", "--seeds", "0-1")
    assert batched["calls"] == ["device"] and batched["devices"] == 2 and FLAG in batched["flags"]
    host = _probe("train", "--total-steps", "10")
    assert host["calls"] == ["host"] and host["devices"] == 1 and host["flags"] is None
    users = _probe("train", "--on-device", XLA_FLAGS=f"{FLAG}=1")
    assert users["devices"] == 1 and users["flags"] == f"{FLAG}=1"
