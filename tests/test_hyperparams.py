"""Float hyperparameters as arrays in the train state: a value given as an array trains
exactly as that value in the config, and vmap over them equals separate runs."""

import jax
import numpy as np
import pytest
from stepping import host_call

from ddpg_jax.config import Config
from ddpg_jax.hyperparams import (
    FLOAT_FIELDS,
    check_same_structure,
    hyperparams_of,
    stack_hyperparams,
    structure_of,
)
from ddpg_jax.train_step import train_step_for

SMALL = Config(hidden_sizes=(16, 16), batch_size=8, buffer_size=64, learning_starts=8,
               buffer="prioritized", n_step=2)
CHANGED = dict(actor_lr=3e-4, critic_lr=2e-3, tau=0.02, gamma=0.95, noise_scale=0.3,
               ou_theta=0.1, per_alpha=0.5, per_beta0=0.6)


def _inputs(count=40, seed=0):
    rng = np.random.default_rng(seed)
    host = host_call(train_step_for(SMALL, 3, 1))
    return [host.pack(rng.normal(size=3), rng.uniform(-1, 1, 1), rng.normal(), rng.normal(size=3),
                      0.0, float(t % 13 == 12), rng.normal(size=3)) for t in range(count)]


def _run(config, hyper=None, inputs=None):
    ts = train_step_for(config, 3, 1)
    step = jax.jit(host_call(ts).step)
    state = jax.jit(ts.init)(jax.random.PRNGKey(0), hyper)
    for packed in inputs:
        state, _, _ = step(state, packed)
    return state


def test_derived_leaves_are_computed_in_double():
    hp = hyperparams_of(Config(tau=0.005, per_beta0=0.4, gamma=0.99, n_step=3))
    assert hp.tau_complement == np.float32(0.995) and hp.beta0_complement == np.float32(0.6)
    np.testing.assert_array_equal(hp.gamma_powers, np.float32([1.0, 0.99, 0.99**2, 0.99**3]))
    assert set(FLOAT_FIELDS) <= set(hp._fields)


@pytest.mark.slow
def test_an_array_value_trains_as_that_value_in_the_config():
    """The run of the base config with CHANGED's values as arrays is the run of the config
    with CHANGED, bit for bit: no float hyperparameter is read from the config at trace."""
    inputs = _inputs()
    changed = SMALL.replace(**CHANGED)
    direct = _run(changed, inputs=inputs)
    injected = _run(SMALL, hyperparams_of(changed), inputs=inputs)
    jax.tree.map(np.testing.assert_array_equal, direct, injected)
    base = _run(SMALL, inputs=inputs)
    assert not np.array_equal(base.agent.actor_params["fc1"]["kernel"],
                              direct.agent.actor_params["fc1"]["kernel"])


@pytest.mark.slow
def test_vmap_over_hyperparams_equals_separate_runs():
    inputs = _inputs(30)
    configs = [SMALL, SMALL.replace(actor_lr=1e-3, tau=0.05, noise_scale=0.05)]
    ts = train_step_for(SMALL, 3, 1)
    step = jax.jit(jax.vmap(host_call(ts).step, in_axes=(0, None)))
    keys = jax.numpy.stack([jax.random.PRNGKey(0)] * 2)
    state = jax.jit(jax.vmap(ts.init))(keys, stack_hyperparams(configs))
    for packed in inputs:
        state, _, _ = step(state, packed)
    for i, config in enumerate(configs):
        alone = _run(config, inputs=inputs)
        mine = jax.tree.map(lambda x, i=i: x[i], state)
        # XLA batches the matmuls of the vmapped step: equal to rounding, not always bitwise.
        jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6), mine, alone)


def test_stack_refuses_structural_differences():
    with pytest.raises(ValueError, match="batch_size=16 differs"):
        stack_hyperparams([SMALL, SMALL.replace(batch_size=16)])
    with pytest.raises(ValueError, match="configs is empty"):
        stack_hyperparams([])
    stacked = stack_hyperparams([SMALL.replace(seed=1), SMALL.replace(seed=2, tau=0.1)])
    np.testing.assert_array_equal(stacked.tau, np.float32([0.005, 0.1]))
    assert stacked.gamma_powers.shape == (2, 3)


def test_one_structure_check_for_every_batch():
    """stack_hyperparams, the on-device driver and the sweep's grouping share one rule."""
    varied = SMALL.replace(seed=3, actor_lr=1e-3, per_beta0=0.5, gamma=0.9)
    assert check_same_structure([SMALL, varied]) is SMALL
    assert structure_of(varied) == structure_of(SMALL)
    assert "seed" not in structure_of(SMALL) and not set(FLOAT_FIELDS) & set(structure_of(SMALL))
    with pytest.raises(ValueError, match=r"n_step=3 differs from 2 across the runs; allowed to "
                                         r"differ in one compiled call: seed, actor_lr"):
        check_same_structure([SMALL, varied.replace(n_step=3)])
    with pytest.raises(ValueError, match="configs is empty"):
        check_same_structure([])
