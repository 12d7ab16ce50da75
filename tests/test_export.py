"""``ddpg-jax export``: each exported form against the JAX actor on 10 000 observations, the
NumPy controller (without jax) in a Gymnasium episode against ``ddpg-jax evaluate``, and
the bad input (one line, exit 2, nothing written).

Covers: ddpg_jax/export/__init__.py, ddpg_jax/export/controller.py
Covers: ddpg_jax/export/onnx_graph.py, ddpg_jax/export/torchscript.py
"""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from ddpg_jax.cli import main
from ddpg_jax.envs import scale_action

# Within 4e-6 of the JAX actor's output a in [-1, 1] (an environment action's error divided
# by the half range): about twice float32's floor. Each float32 form of the batch-norm actor
# (JAX, NumPy, ONNX) is within 2e-6 of the float64 forward pass of the same weights, and
# two of them differ by up to 2.2e-6 on a CPU with AVX-512 (under 1e-6 on one with AVX2
# only); a batch-norm epsilon off by a tenth is already 1e-5 away.
TOLERANCE = 4e-6
LOW, HIGH = np.array([-2.0]), np.array([2.0])  # Pendulum's torque
TINY = ["--total-steps", "300", "--hidden-sizes", "16", "16", "--eval-every", "0",
        "--eval-episodes", "1", "--learning-starts", "64", "--batch-size", "32",
        "--checkpoint-every", "100", "--no-progress"]


def _require(name: str, variable: str):
    """The module ``name``; CI sets ``variable`` so that a missing package fails there."""
    if os.environ.get(variable):
        return __import__(name)
    return pytest.importorskip(name, reason=f"pip install 'ddpg_jax[export]' ({name})")


def cli(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "ddpg_jax.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=300, **kwargs)


def _train(path, *flags):
    r = cli("train", "--run-dir", path, *TINY, *flags)
    assert r.returncode == 0, r.stderr
    return path


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A finished 300-step Pendulum run (checkpoints at steps 100, 200 and 300)."""
    return _train(tmp_path_factory.mktemp("export") / "run")


def _observations(n: int = 10_000) -> np.ndarray:
    """``n`` observations drawn uniformly from Pendulum's observation box."""
    high = np.array([1.0, 1.0, 8.0])
    return np.random.default_rng(0).uniform(-high, high, (n, 3)).astype(np.float32)


def _jax_actions(run_dir, obs: np.ndarray) -> np.ndarray:
    """The environment's actions of the JAX actor (as ``ddpg-jax evaluate`` applies them)."""
    from ddpg_jax import load_run

    _, ts, state = load_run(run_dir)
    return scale_action(np.asarray(ts.agent.act(ts.agent.policy_of(state.agent), obs)), LOW, HIGH)


def _error(actions: np.ndarray, reference: np.ndarray) -> float:
    """The largest difference, in the actor's [-1, 1] units."""
    assert actions.shape == reference.shape and actions.dtype == np.float32
    return float(np.max(np.abs(actions - reference) / ((HIGH - LOW) / 2)))


# Run where jax cannot be imported: the controller needs numpy only (and the episode
# Gymnasium). argv: the export directory, the observations' .npy, the output .npy, a seed.
WITHOUT_JAX = """
import json, sys
sys.modules["jax"] = None
out, obs, actions_path, seed = sys.argv[1:]
sys.path.insert(0, out)
import gymnasium as gym
import numpy as np
from controller import act, load
weights = load(out + "/actor.npz")
np.save(actions_path, act(weights, np.load(obs)))
env = gym.make("Pendulum-v1")
o, _ = env.reset(seed=int(seed))
total, done = 0.0, False
while not done:
    o, reward, terminated, truncated, _ = env.step(act(weights, o))
    total += float(reward)
    done = terminated or truncated
print(json.dumps({"return": total, "jax": "jax" in sys.modules and sys.modules["jax"] is not None}))
"""


def test_numpy_controller_without_jax(run, tmp_path):
    r = cli("export", run, "--format", "numpy")
    assert r.returncode == 0, r.stderr
    out = run / "export"
    assert sorted(p.name for p in out.iterdir()) == ["README.md", "actor.npz", "controller.py"]
    obs = _observations()
    np.save(tmp_path / "obs.npy", obs)
    seed = 123
    r = subprocess.run([sys.executable, "-c", WITHOUT_JAX, out, tmp_path / "obs.npy",
                        tmp_path / "actions.npy", str(seed)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    episode = json.loads(r.stdout)
    assert episode["jax"] is False
    assert _error(np.load(tmp_path / "actions.npy"), _jax_actions(run, obs)) <= TOLERANCE
    r = cli("evaluate", run, "--episodes", "1", "--eval-seed", seed, "--json")
    assert r.returncode == 0, r.stderr
    # The same start and actions within float32 rounding: the same return to 1e-6 of it.
    assert episode["return"] == pytest.approx(json.loads(r.stdout)["returns"][0], rel=1e-6)


def test_onnx_matches_jax(run, tmp_path):
    ort = _require("onnxruntime", "DDPG_JAX_REQUIRE_EXPORT")
    _require("onnx", "DDPG_JAX_REQUIRE_EXPORT")
    from ddpg_jax.export import export_run

    paths = export_run(run, "onnx", tmp_path)
    assert [p.name for p in paths] == ["actor.onnx", "README.md"]
    obs = _observations()
    actions = ort.InferenceSession(str(tmp_path / "actor.onnx")).run(None, {"obs": obs})[0]
    assert _error(actions, _jax_actions(run, obs)) <= TOLERANCE


def test_torchscript_matches_jax(run, tmp_path):
    torch = _require("torch", "DDPG_JAX_REQUIRE_TORCH")
    assert main(["export", str(run), "--format", "torch", "--out", str(tmp_path)]) == 0
    module = torch.jit.load(str(tmp_path / "actor.pt"))
    obs = _observations()
    with torch.no_grad():
        actions = module(torch.from_numpy(obs)).numpy()
        unit = module.actor(torch.from_numpy(obs)).numpy()  # the reference's Actor, in [-1, 1]
    reference = _jax_actions(run, obs)
    assert _error(actions, reference) <= TOLERANCE
    assert _error(scale_action(unit, LOW, HIGH), reference) <= TOLERANCE


@pytest.mark.slow
def test_batch_norm_actor(tmp_path):
    """Batch norms (with their running statistics) in the NumPy and ONNX forms; refused as
    TorchScript."""
    run = _train(tmp_path / "bn", "--batch-norm")
    from ddpg_jax.export import export_run
    from ddpg_jax.export.controller import act, load

    export_run(run, "numpy")
    obs = _observations()
    reference = _jax_actions(run, obs)
    assert _error(act(load(run / "export" / "actor.npz"), obs), reference) <= TOLERANCE
    ort = _require("onnxruntime", "DDPG_JAX_REQUIRE_EXPORT")
    export_run(run, "onnx")
    actions = ort.InferenceSession(str(run / "export" / "actor.onnx")).run(None, {"obs": obs})[0]
    assert _error(actions, reference) <= TOLERANCE
    with pytest.raises(ValueError, match=r"^batch_norm=True is invalid; allowed: .*--format onnx or numpy"):
        export_run(run, "torch", tmp_path / "torch")
    assert not (tmp_path / "torch").exists()


def _refused(capsys, argv, *expected):
    """``ddpg-jax export ARGV`` in this process: exit 2, one line naming ``expected``."""
    assert main(["export", *map(str, argv)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("ddpg-jax export: error: "), err
    for part in expected:
        assert part in err, err


def _copy(run, tmp_path, **config):
    """A copy of ``run`` (without its export) with some of its config.json's fields changed."""
    copy = tmp_path / "copy"
    shutil.copytree(run, copy, ignore=shutil.ignore_patterns("export"))
    values = json.loads((copy / "config.json").read_text())
    (copy / "config.json").write_text(json.dumps({**values, **config}))
    return copy


def test_a_run_without_its_final_checkpoint_is_refused(run, tmp_path, capsys):
    copy = _copy(run, tmp_path)
    (copy / "checkpoints" / "step-0000000300.npz").unlink()  # as a run stopped at step 200
    _refused(capsys, [copy, "--format", "numpy"], f"run_dir={str(copy)!r}", "total_steps=300",
             "newest is at step 200", "allowed: a run that finished training")
    shutil.rmtree(copy / "checkpoints")
    _refused(capsys, [copy, "--format", "numpy"], "no final checkpoint", "it holds none")
    _refused(capsys, [tmp_path, "--format", "numpy"], f"run_dir={str(tmp_path)!r}", "no config.json")
    assert not (copy / "export").exists()


def test_unknown_format_and_unexportable_actors_are_refused(run, tmp_path, capsys, monkeypatch):
    r = cli("export", run, "--format", "tflite", "--out", tmp_path / "out")
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "--format" in r.stderr and "'tflite'" in r.stderr and "'onnx', 'numpy', 'torch'" in r.stderr
    from ddpg_jax import export as export_module
    from ddpg_jax.export import export_run

    with pytest.raises(ValueError, match=r"^format='tflite' is invalid; allowed: 'onnx' or 'numpy' or 'torch'$"):
        export_run(run, "tflite", tmp_path / "out")
    with monkeypatch.context() as patch, pytest.raises(
            ValueError, match=r"^format='onnx' needs the no_such_package package, .*allowed: pip install"):
        patch.setitem(export_module._NEEDS, "onnx", "no_such_package")
        export_run(run, "onnx", tmp_path / "out")
    pixels = _copy(run, tmp_path, pixels=True)
    _refused(capsys, [pixels, "--format", "onnx", "--out", tmp_path / "out"], "pixels=True", "allowed: a run with pixels=false")
    assert not (tmp_path / "out").exists()


def test_an_earlier_export_is_kept_without_overwrite(run, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["export", str(run), "--format", "numpy", "--out", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    (out / "actor.npz").write_bytes(b"mine")
    _refused(capsys, [run, "--format", "numpy", "--out", out], f"out={str(out)!r}", "actor.npz", "--overwrite")
    assert (out / "actor.npz").read_bytes() == b"mine"
    assert main(["export", str(run), "--format", "numpy", "--out", str(out), "--overwrite"]) == 0
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    (out / "README.md").write_text("another run's export\n")
    _refused(capsys, [run, "--format", "onnx", "--out", out], "README.md of another export", "--overwrite")
    assert not (out / "actor.onnx").exists()
    assert main(["export", str(run), "--format", "numpy", "--out", str(out), "--overwrite"]) == 0
    _refused(capsys, [run, "--format", "numpy", "--out", out / "README.md"], "out=", "allowed: a directory")
