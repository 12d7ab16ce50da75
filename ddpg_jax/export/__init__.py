"""A trained actor as a controller outside JAX: ONNX, a NumPy controller, TorchScript.

``export_run(run_dir, fmt)`` reads a finished run's final checkpoint (the one at its
``total_steps``) and writes, into ``RUN_DIR/export/`` by default:

- ``onnx``: ``actor.onnx`` (``onnx_graph``: built with ``onnx.helper``, which needs only
  ``onnx``; jax2onnx pins jax versions and ``torch.onnx`` needs torch and onnxscript, and
  could not carry the batch-norm actor the torch reference lacks);
- ``numpy``: ``actor.npz`` and ``controller.py`` (``controller``: ``act(weights, obs)``
  in a few lines of numpy);
- ``torch``: ``actor.pt``, TorchScript of the torch reference's ``Actor`` (``torchscript``);

and a ``README.md`` beside them that says which checkpoint they hold and how to call each.

Every form maps an observation to the environment's action, ``low + (a + 1)/2 (high -
low)`` for the actor's ``a`` in [-1, 1]; the project normalises no observations, so the
actor reads them as the environment gives them. Every actor the config allows is
exported (with ``batch_norm``, its batch norms with their running statistics), except: a
pixel run (its convolutional encoder is not exported, in any format) and a batch-norm
actor as TorchScript (the torch reference has no batch norms): one line each.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

FORMATS = ("onnx", "numpy", "torch")
FILES = {"onnx": ("actor.onnx",), "numpy": ("actor.npz", "controller.py"), "torch": ("actor.pt",)}
README = "README.md"
EXPORT_DIR = "export"
_NEEDS = {"onnx": "onnx", "torch": "torch"}  # format -> the package it needs


class ExportedActor(NamedTuple):
    """What every format is written from: the actor's float32 ``arrays`` (``fcK.kernel
    [fan_in, fan_out]``, ``fcK.bias``, ``bnK.{mean,var,scale,bias}``; ``action_low`` and
    ``action_high`` in float64) and where they came from."""

    arrays: dict[str, np.ndarray]
    config: Any  # the run's Config
    checkpoint: Path
    step: int
    obs_dim: int
    act_dim: int


def _allowed(name: str, value: Any, allowed: str) -> ValueError:
    return ValueError(f"{name}={value!r} is invalid; allowed: {allowed}")


def check_format(fmt: str) -> None:
    """Raises a one-line ``ValueError`` unless ``fmt`` is a format whose package is installed."""
    if fmt not in FORMATS:
        raise _allowed("format", fmt, " or ".join(repr(f) for f in FORMATS))
    if fmt in _NEEDS:
        import importlib.util

        if importlib.util.find_spec(_NEEDS[fmt]) is None:
            raise ValueError(f"format={fmt!r} needs the {_NEEDS[fmt]} package, which is not "
                             f"installed; allowed: pip install 'ddpg_jax[export]' (or another format)")


def run_config(run_dir: Path, fmt: str):
    """The run's config, once it is known that its final checkpoint exists and that ``fmt``
    can carry its actor; reads only ``config.json`` and the checkpoints' names.

    Raises:
      ValueError: not a run directory, no checkpoint at the run's ``total_steps``, a pixel
        run, or a batch-norm actor as TorchScript.
    """
    from ddpg_jax.run.rundir import final_checkpoint

    config, _ = final_checkpoint(run_dir)
    if config.pixels:
        raise _allowed("pixels", True, "a run with pixels=false (a pixel run's convolutional "
                       "encoder is not exported)")
    if fmt == "torch" and config.batch_norm:
        raise _allowed("batch_norm", True, "a run with batch_norm=false for --format torch (the "
                       "torch reference's actor has no batch norms); --format onnx or numpy carry them")
    return config


def load_actor(run_dir: str | Path, fmt: str = "numpy") -> ExportedActor:
    """The actor of the run's final checkpoint (``run_config``'s checks first).

    Raises:
      ValueError: as ``run_config``, or a checkpoint that cannot be loaded.
    """
    from ddpg_jax import load_run
    from ddpg_jax.checkpoint import checkpoint_path
    from ddpg_jax.envs import make_env
    from ddpg_jax.run.rundir import CHECKPOINT_DIR

    run_dir = Path(run_dir)
    run_config(run_dir, fmt)
    config, ts, state = load_run(run_dir)
    env, spec = make_env(config.gym_id)
    env.close()
    policy = ts.agent.policy_of(state.agent)
    params, stats = (policy, {}) if isinstance(policy, dict) else (policy.params, policy.stats)
    arrays = {f"{layer}.{part}": np.asarray(value, np.float32)
              for tree in (params, stats) for layer, parts in tree.items() for part, value in parts.items()}
    arrays["action_low"] = np.asarray(spec.action_low, np.float64)
    arrays["action_high"] = np.asarray(spec.action_high, np.float64)
    step = int(state.env_steps)
    return ExportedActor(arrays, config, checkpoint_path(run_dir / CHECKPOINT_DIR, step), step,
                         spec.obs_dim, spec.act_dim)


def readme(actor: ExportedActor, run_dir: Path) -> str:
    """The exported directory's README: the run, the forward pass, how to call each form."""
    c = actor.config
    norms = "with batch norms (running statistics)" if c.batch_norm else "without batch norms"
    return f"""# A DDPG actor exported by `ddpg-jax export`

- run: `{run_dir.resolve()}`, checkpoint `{actor.checkpoint.name}` (step {actor.step})
- environment: `{c.gym_id}`; observation `[{actor.obs_dim}]`, action `[{actor.act_dim}]` in
  [{', '.join(map(str, actor.arrays['action_low']))}] .. [{', '.join(map(str, actor.arrays['action_high']))}]
- actor: hidden layers {list(c.hidden_sizes)}, {norms}

Forward pass (float32): `x = bn0(obs)` (batch norms only where the actor has them:
`bn(x) = (x - mean) / sqrt(var + 1e-5) * scale + bias`); each hidden layer
`x = relu(bnK(x @ fcK.kernel + fcK.bias))`; `a = tanh(x @ fcN.kernel + fcN.bias)` in [-1, 1];
the environment's action `low + (a + 1) / 2 * (high - low)`. Observations are used as the
environment gives them (no normalisation).

| file | call |
| --- | --- |
| `actor.npz`, `controller.py` | `from controller import load, act; act(load("actor.npz"), obs)` (numpy only) |
| `actor.onnx` | `onnxruntime.InferenceSession("actor.onnx").run(None, {{"obs": obs[None]}})[0]` |
| `actor.pt` | `torch.jit.load("actor.pt")(torch.from_numpy(obs))`; `.actor` is the [-1, 1] actor |
"""


def _check_out(out: Path, fmt: str, text: str, overwrite: bool) -> None:
    if out.exists() and not out.is_dir():
        raise _allowed("out", str(out), "a directory (this is a file)")
    taken = [name for name in FILES[fmt] if (out / name).exists()]
    readme_path = out / README
    if readme_path.exists() and (not readme_path.is_file() or readme_path.read_text(errors="replace") != text):
        taken.append(f"{README} of another export")
    if taken and not overwrite:
        raise ValueError(f"out={str(out)!r} already holds {taken[0]}; allowed: another --out "
                         "directory, or --overwrite")


def export_run(run_dir: str | Path, fmt: str, out: str | Path | None = None,
               overwrite: bool = False) -> list[Path]:
    """Exports the actor of the run's final checkpoint in format ``fmt``.

    Args:
      run_dir: a run directory written by ``ddpg-jax train`` that finished training.
      fmt: ``"onnx"``, ``"numpy"`` or ``"torch"``.
      out: the directory to write (default: ``RUN_DIR/export``).
      overwrite: replace the files of an earlier export there.

    Returns:
      The paths written: the format's files, then ``README.md``.

    Raises:
      ValueError: one line (the field, the value, what is allowed) for an unknown format
        or one whose package is missing, a run without a final checkpoint, an actor the
        format cannot carry, or an ``out`` that holds an earlier export; nothing is written.
    """
    from ddpg_jax.atomic import atomic_path, write_atomic

    check_format(fmt)
    run_dir = Path(run_dir)
    out = run_dir / EXPORT_DIR if out is None else Path(out)
    actor = load_actor(run_dir, fmt)
    text = readme(actor, run_dir)
    _check_out(out, fmt, text, overwrite)
    out.mkdir(parents=True, exist_ok=True)
    written = [out / name for name in FILES[fmt]]
    for path in written:
        with atomic_path(path, suffix=path.suffix) as tmp:
            _write(fmt, path.name, tmp, actor)
    return [*written, write_atomic(out / README, text)]


def _write(fmt: str, name: str, tmp: Path, actor: ExportedActor) -> None:
    """Writes the file ``name`` of format ``fmt`` to the temporary ``tmp``."""
    if name == "actor.npz":
        with tmp.open("wb") as f:
            np.savez(f, **actor.arrays)
    elif name == "controller.py":
        tmp.write_text((Path(__file__).parent / "controller.py").read_text())
    elif fmt == "onnx":
        from ddpg_jax.export.onnx_graph import write_onnx

        write_onnx(tmp, actor.arrays, actor.obs_dim, actor.act_dim)
    else:
        from ddpg_jax.export.torchscript import write_torchscript

        write_torchscript(tmp, actor.arrays, actor.obs_dim, actor.act_dim, actor.config.hidden_sizes)
