"""Weights and Adam states between the torch reference and the JAX agent, both ways.

Layer ``fcK`` of a flax MLP holds ``kernel: [fan_in, fan_out]`` and ``bias: [fan_out]``;
the torch module with the same layer holds ``fcK.weight = kernel.T`` and ``fcK.bias``. A
layer norm ``lnK`` holds ``scale`` and ``bias``, torch's ``lnK.weight`` and ``lnK.bias``.
An optax Adam state ``(ScaleByAdamState(count, mu, nu), EmptyState())`` corresponds to
torch's per-parameter ``step``, ``exp_avg`` (= ``mu``) and ``exp_avg_sq`` (= ``nu``).
With both converters, either implementation can start from the other's exact state.

This module knows the JAX agent's state layout (``ddpg_jax.agent.AgentState``): the
critics' parts are one ensemble (``networks.Ensemble``; with twin critics each leaf
stacks critic 1's and critic 2's), and torch's ``critics[i]`` is its member ``i``. The rest
of ``torch_ref`` knows only the config.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
import torch
from torch import nn

from ddpg_jax.agent import AgentState
from ddpg_jax.networks import Ensemble
from ddpg_jax.torch_ref.ddpg import DDPG

Params = dict[str, dict[str, Any]]  # {"fc1": {"kernel", "bias"}, ...}


def _layer_names(params: Params) -> list[str]:
    """``fc1, ln1, fc2, ...``: torch's parameter order (each layer's norm after it)."""
    return sorted(params, key=lambda name: (int(name[2:]), name != f"fc{name[2:]}"))


# flax's name of a torch parameter, per kind of layer (a dense kernel is transposed).
_FLAX_NAMES = {"fc": {"weight": "kernel", "bias": "bias"}, "ln": {"weight": "scale", "bias": "bias"}}


def _to_torch(x: Any, dtype: torch.dtype | None) -> torch.Tensor:
    t = torch.from_numpy(np.array(x))  # a copy: torch must not alias JAX's buffer
    return t if dtype is None else t.to(dtype)


def _to_jax(t: torch.Tensor) -> jax.Array:
    x = t.detach().cpu().numpy()
    if x.dtype == np.float64 and not jax.config.jax_enable_x64:
        raise ValueError(
            "torch tensors are float64 but jax_enable_x64 is off; allowed: float32 tensors, "
            "or run inside `with jax.enable_x64(True):`"
        )
    return jnp.asarray(x)


def params_to_state_dict(params: Params, dtype: torch.dtype | None = None) -> OrderedDict:
    """Flax params ``{"fcK": {"kernel", "bias"}, "lnK": {"scale", "bias"}}`` -> a torch
    state dict ``fcK.weight/bias``, ``lnK.weight/bias``."""
    state_dict = OrderedDict()
    for name in _layer_names(params):
        for kind, flax_name in _FLAX_NAMES[name[:2]].items():
            value = np.asarray(params[name][flax_name])
            state_dict[f"{name}.{kind}"] = _to_torch(value.T if flax_name == "kernel" else value, dtype)
    return state_dict


def state_dict_to_params(state_dict: dict[str, torch.Tensor]) -> Params:
    """A torch state dict ``fcK.weight/bias`` (and ``lnK.weight/bias``) -> flax params."""
    params: Params = {}
    for key, value in state_dict.items():
        name, kind = key.split(".")
        flax_name = _FLAX_NAMES[name[:2]][kind]
        params.setdefault(name, {})[flax_name] = _to_jax(value.T if flax_name == "kernel" else value)
    return {name: params[name] for name in _layer_names(params)}


def _adam_state(opt_state: Any) -> optax.ScaleByAdamState:
    for part in opt_state if isinstance(opt_state, tuple) else (opt_state,):
        if isinstance(part, optax.ScaleByAdamState):
            return part
    raise ValueError(f"no optax Adam state in {type(opt_state).__name__}; allowed: optax.adam's")


def load_adam_state(optimizer: torch.optim.Adam, module: nn.Module, opt_state: Any) -> None:
    """Writes an optax Adam state into ``optimizer`` (built over ``module.parameters()``)."""
    adam = _adam_state(opt_state)
    mu = params_to_state_dict(adam.mu)
    nu = params_to_state_dict(adam.nu)
    names = [name for name, _ in module.named_parameters()]
    state = {
        i: {
            # torch keeps the step as a float tensor of its default dtype.
            "step": torch.tensor(float(adam.count)),
            "exp_avg": mu[name],
            "exp_avg_sq": nu[name],
        }
        for i, name in enumerate(names)
    }
    # load_state_dict casts the moments to each parameter's dtype.
    optimizer.load_state_dict({"state": state, "param_groups": optimizer.state_dict()["param_groups"]})


def adam_state_from_torch(optimizer: torch.optim.Adam, module: nn.Module, like: Any = None) -> tuple:
    """``optimizer``'s state as optax.adam's ``(ScaleByAdamState, EmptyState)``, or, given
    ``like`` (an optax chain's state), as ``like`` with its Adam state replaced.

    Before the first step torch holds no state: that is count 0 and zero moments.
    """
    mu, nu, steps = OrderedDict(), OrderedDict(), set()
    for name, param in module.named_parameters():
        state = optimizer.state.get(param, {})
        mu[name] = state.get("exp_avg", torch.zeros_like(param))
        nu[name] = state.get("exp_avg_sq", torch.zeros_like(param))
        steps.add(int(state["step"]) if "step" in state else 0)
    if len(steps) != 1:
        raise ValueError(f"parameters of one optimizer are at different steps {sorted(steps)}")
    count = jnp.asarray(steps.pop(), jnp.int32)
    adam = optax.ScaleByAdamState(count, state_dict_to_params(mu), state_dict_to_params(nu))
    if like is None:
        return (adam, optax.EmptyState())
    return tuple(adam if isinstance(part, optax.ScaleByAdamState) else part for part in like)


def _modules(agent: DDPG) -> dict[str, list[nn.Module]]:
    """The agent's networks by the ``AgentState`` field that holds their parameters (one
    module per member of the field's ensemble)."""
    return {"actor_params": [agent.actor], "critic_params": agent.critics,
            "actor_target": [agent.actor_target], "critic_target": agent.critic_targets}


def _optimizers(agent: DDPG) -> dict[str, list[tuple[torch.optim.Optimizer, nn.Module]]]:
    """The agent's optimizers (and the module each steps) by ``AgentState`` field."""
    return {"actor_opt": [(agent.actor_optimizer, agent.actor)],
            "critic_opt": list(zip(agent.critic_optimizers, agent.critics, strict=True))}


def load_agent_state(agent: DDPG, state: AgentState) -> None:
    """Makes the torch ``agent`` an exact copy of the JAX ``state`` (networks, targets,
    Adam states, update count; every critic's), cast to the agent's dtype."""
    for field, modules in _modules(agent).items():
        members = Ensemble(len(modules))
        for i, module in enumerate(modules):
            module.load_state_dict(params_to_state_dict(members.member(getattr(state, field), i),
                                                        agent.dtype))
    for field, pairs in _optimizers(agent).items():
        members = Ensemble(len(pairs))
        for i, (optimizer, module) in enumerate(pairs):
            load_adam_state(optimizer, module, members.member(getattr(state, field), i))
    agent.updates = int(state.step)


def agent_state_from_torch(agent: DDPG, like: AgentState | None = None) -> AgentState:
    """The torch ``agent``'s networks, targets, Adam states and update count as a JAX
    ``AgentState`` (float64 needs ``jax_enable_x64``). ``like``, a JAX state of the same
    config, gives the optimizer states their chain's structure (weight decay, clipping);
    without it they are plain Adam's."""
    parts = {field: Ensemble(len(modules)).stack([state_dict_to_params(m.state_dict()) for m in modules])
             for field, modules in _modules(agent).items()}
    for field, pairs in _optimizers(agent).items():
        members = Ensemble(len(pairs))
        parts[field] = members.stack([
            adam_state_from_torch(optimizer, module,
                                  None if like is None else members.member(getattr(like, field), i))
            for i, (optimizer, module) in enumerate(pairs)])
    return AgentState(step=jnp.asarray(agent.updates, jnp.int32), **parts)
