"""The actor as an ONNX graph, built node by node with ``onnx.helper``.

Why not jax2onnx or ``torch.onnx``: the actor is a dozen standard nodes (MatMul, Add,
Relu, Tanh; Sub and Mul for a batch norm), so writing them needs only ``onnx`` itself, covers the
batch-norm actor that the torch reference lacks, and pins no jax or torch version.

The graph maps ``obs: [N, obs_dim]`` (float32) to ``action: [N, act_dim]``, the
environment's action ``a * (high - low) / 2 + (high + low) / 2`` for the actor's
``a = tanh(...)`` in [-1, 1] (``low + (a + 1) / 2 (high - low)`` rearranged).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ddpg_jax.export.controller import BN_EPSILON

OPSET = 17


def actor_model(arrays: dict[str, np.ndarray], obs_dim: int, act_dim: int):
    """The ``onnx.ModelProto`` of the actor ``arrays`` (``controller.load``'s layout)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    inits, nodes = [], []

    def const(name: str, value: np.ndarray) -> str:
        inits.append(numpy_helper.from_array(np.asarray(value, np.float32), name))
        return name

    def batch_norm(name: str, x: str) -> str:
        if f"{name}.mean" not in arrays:
            return x
        # (x - mean) * mul + bias, mul = scale / sqrt(var + ε) in float32: the numpy
        # controller's arithmetic, step for step (onnxruntime's BatchNormalization rounds
        # another way, twice as far from the JAX actor).
        mul = arrays[f"{name}.scale"] / np.sqrt(arrays[f"{name}.var"] + np.float32(BN_EPSILON))
        nodes.append(helper.make_node("Sub", [x, const(f"{name}.mean", arrays[f"{name}.mean"])], [f"{name}.centred"]))
        nodes.append(helper.make_node("Mul", [f"{name}.centred", const(f"{name}.mul", mul)], [f"{name}.scaled"]))
        nodes.append(helper.make_node("Add", [f"{name}.scaled", const(f"{name}.bias", arrays[f"{name}.bias"])], [f"{name}.out"]))
        return f"{name}.out"

    def dense(k: int, x: str) -> str:
        w, b = const(f"fc{k}.kernel", arrays[f"fc{k}.kernel"]), const(f"fc{k}.bias", arrays[f"fc{k}.bias"])
        nodes.append(helper.make_node("MatMul", [x, w], [f"fc{k}.matmul"]))
        nodes.append(helper.make_node("Add", [f"fc{k}.matmul", b], [f"fc{k}.out"]))
        return f"fc{k}.out"

    x = batch_norm("bn0", "obs")
    layers = sum(name.endswith(".kernel") for name in arrays)
    for k in range(1, layers):
        x = batch_norm(f"bn{k}", dense(k, x))
        nodes.append(helper.make_node("Relu", [x], [f"relu{k}"]))
        x = f"relu{k}"
    nodes.append(helper.make_node("Tanh", [dense(layers, x)], ["unit_action"]))
    low, high = arrays["action_low"].astype(np.float64), arrays["action_high"].astype(np.float64)
    nodes.append(helper.make_node("Mul", ["unit_action", const("half_range", (high - low) / 2)], ["scaled"]))
    nodes.append(helper.make_node("Add", ["scaled", const("mid", (high + low) / 2)], ["action"]))
    graph = helper.make_graph(
        nodes, "ddpg_actor",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", obs_dim])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["N", act_dim])],
        inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="ddpg_jax", ir_version=8)  # opset 17's IR: older runtimes read it
    onnx.checker.check_model(model)
    return model


def write_onnx(path: Path, arrays: dict[str, np.ndarray], obs_dim: int, act_dim: int) -> None:
    """Writes the actor's ONNX model to ``path`` (a temporary the caller renames)."""
    path.write_bytes(actor_model(arrays, obs_dim, act_dim).SerializeToString())
