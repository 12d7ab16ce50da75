"""The stabilising switches against the PyTorch reference, in float64.

Both sides start from the JAX initialisation (the second critic's and the layer norms'
parameters, and AdamW's states, converted too) and update on the same slots; the target
policy smoothing's normal draws are JAX's, handed to torch. Tolerances are the default
update checks' in float64 (1e-12 after one update, 1e-10 after many). Critic dropout is
not in the torch reference.
"""

import os

import pytest

if os.environ.get("DDPG_JAX_REQUIRE_TORCH"):
    import torch
else:
    torch = pytest.importorskip("torch", reason="the parity tests need PyTorch: pip install torch==2.13.0")

from ddpg_jax import parity  # noqa: E402
from ddpg_jax.config import Config  # noqa: E402

TD3 = Config(hidden_sizes=(64, 64), bootstrap_on_truncation=False, twin_critics=True,
             target_policy_noise=0.2, target_noise_clip=0.5, policy_delay=2)
REGULARISED = Config(hidden_sizes=(64, 64), bootstrap_on_truncation=False, critic_layer_norm=True,
                     weight_decay=1e-2, grad_clip_norm=1.0)


@pytest.mark.slow
def test_one_td3_update_float64():
    report = parity.compare_updates(TD3.replace(policy_delay=1), steps=1, dtype="float64")
    assert report.worst(0) <= 1e-12 and report.worst(1) <= 1e-12, parity.format_updates(report)
    names = {r.name for r in report.rows}
    assert {"critic.fc1.kernel", "critic_target.fc3.bias", "critic_adam.nu.fc2.kernel"} <= names
    assert not any(name.startswith("critic2") for name in names)  # both critics in one array


@pytest.mark.parametrize("config", [TD3, TD3.replace(buffer="prioritized", n_step=3), REGULARISED],
                         ids=["td3", "td3-prioritized-3-step", "layer-norm-adamw-clip"])
@pytest.mark.slow
def test_100_updates_float64(config):
    report = parity.compare_updates(config, steps=100, dtype="float64")
    assert report.ok and report.worst(100) <= 1e-10, parity.format_updates(report)
    if config.critic_layer_norm:
        assert "critic.ln1.scale" in {r.name for r in report.rows}


PREACT = Config(hidden_sizes=(64, 64), bootstrap_on_truncation=False, actor_preact_penalty=1.0)


@pytest.mark.parametrize("config", [PREACT, PREACT.replace(policy_delay=2)], ids=["every-update", "delayed"])
@pytest.mark.slow
def test_actor_preact_penalty_updates_float64(config):
    """The actor's pre-tanh penalty in both implementations: its loss (stepped and, under a
    delay, held) and the actor it trains agree over 10 updates."""
    report = parity.compare_updates(config, steps=10, dtype="float64")
    assert report.ok and report.worst(1) <= 1e-12 and report.worst(10) <= 1e-10, parity.format_updates(report)


@pytest.mark.slow
def test_training_run_float64_td3():
    """1 000 Pendulum steps with TD3's three changes: the smoothing draws of every update
    are recorded from the JAX step and replayed into torch."""
    config = TD3.replace(hidden_sizes=(16, 16), total_steps=1000, grad_clip_norm=5.0)
    report = parity.compare_training(config, dtype="float64")
    assert len(report.jax_returns) == len(report.torch_returns) == 5
    assert report.ok and max(report.episode_rel) <= 1e-6, parity.format_training(report)


def test_conversion_round_trip_with_twin_critics_layer_norm_and_adamw():
    """JAX -> torch -> JAX is lossless for the extra parts, in the optimizer chain's
    structure when the JAX state is given as ``like``."""
    import jax
    import numpy as np

    from ddpg_jax import torch_ref
    from ddpg_jax.agent import make_agent
    from ddpg_jax.torch_ref import convert

    config = REGULARISED.replace(hidden_sizes=(8, 8), twin_critics=True)
    state = jax.jit(make_agent(config, 3, 1).init)(jax.random.PRNGKey(0))
    ref = torch_ref.DDPG(config, 3, 1)
    assert len(ref.critics) == 2 and isinstance(ref.critic_optimizers[1], torch.optim.AdamW)
    convert.load_agent_state(ref, state)
    # torch's critics[i] is member i of the stacked critics.
    for i, critic in enumerate(ref.critics):
        np.testing.assert_array_equal(critic.fc1.weight.detach().numpy(),
                                      np.asarray(state.critic_params["fc1"]["kernel"][i]).T)
    back = convert.agent_state_from_torch(ref, like=state)
    assert jax.tree.structure(back) == jax.tree.structure(state)
    for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(state), strict=True):
        np.testing.assert_array_equal(a, b)


# Behaviour cloning on demonstrations: the first 200 transitions (one whole Pendulum
# episode, so no n-step window of the torch buffer crosses where the JAX demo part ends)
# are demos; the cloning term decays over 10 of the 12 updates, so both its decay and
# its end are compared.
BC = Config(hidden_sizes=(64, 64), demos="demos.npz", bc_weight=2.0, bc_steps=10)


@pytest.mark.parametrize("config", [BC, BC.replace(buffer="prioritized", n_step=3, bc_steps=0)],
                         ids=["uniform-decaying", "prioritized-3-step-constant"])
@pytest.mark.slow
def test_behaviour_cloning_updates_float64(config):
    report = parity.compare_updates(config, steps=12, dtype="float64", demo_size=200)
    assert report.ok and report.worst(1) <= 1e-12 and report.worst(12) <= 1e-10, \
        parity.format_updates(report)
