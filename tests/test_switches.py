"""The stabilising switches: each off by default, each checked where it acts.

With every switch off the update traces the plain DDPG ops (the golden runs pin that);
here each switch is checked on its own: the config's errors, TD3's target (smaller of two
target critics, smoothed target action), the policy delay's skipped steps, dropout only
where a key is given, layer norms in the critic, and the optimizer's chain.

Covers: ddpg_jax/optim.py
"""

import re

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from ddpg_jax.agent import make_agent, smoothed, target_noise_normal, update_keys
from ddpg_jax.config import Config
from ddpg_jax.optim import adam, optimizer
from ddpg_jax.replay.base import Batch

KEY = jax.random.PRNGKey(3)
SMALL = dict(hidden_sizes=(16, 16), batch_size=8, buffer_size=64, learning_starts=8)


def _batch(n=8, obs_dim=3, act_dim=2, seed=0) -> Batch:
    rng = np.random.default_rng(seed)
    f = lambda *shape: jnp.asarray(rng.normal(size=shape), jnp.float32)  # noqa: E731
    return Batch(obs=f(n, obs_dim), action=jnp.tanh(f(n, act_dim)), reward=f(n),
                 next_obs=f(n, obs_dim), discount=jnp.full((n,), 0.99, jnp.float32))


def _agent(**changes):
    config = Config(**SMALL, **changes)
    agent = make_agent(config, 3, 2)
    return config, agent, jax.jit(agent.init)(KEY)


def _same(a, b) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))


@pytest.mark.parametrize("field, value, allowed", [
    ("critic_dropout", 1.0, "[0, 1)"),
    ("critic_dropout", -0.1, "[0, 1)"),
    ("weight_decay", -1e-3, ">= 0"),
    ("grad_clip_norm", -1.0, ">= 0"),
    ("target_policy_noise", -0.2, ">= 0"),
    ("target_noise_clip", 0.0, "> 0"),
    ("policy_delay", 0, "> 0"),
    ("actor_preact_penalty", -0.1, ">= 0"),
    ("twin_critics", 1, "true or false"),
    ("critic_layer_norm", "yes", "true or false"),
    ("batch_norm", 0, "true or false"),
])
def test_bad_switch_names_field_value_and_allowed(field, value, allowed):
    with pytest.raises(ValueError, match=f"{field}=.* is invalid; allowed: .*{re.escape(allowed)}"):
        Config(**{field: value})


def test_switches_default_off():
    config = Config()
    assert (config.critic_dropout, config.weight_decay, config.grad_clip_norm,
            config.target_policy_noise, config.policy_delay) == (0.0, 0.0, 0.0, 0.0, 1)
    assert not (config.critic_layer_norm or config.twin_critics or config.batch_norm)
    changed = config.replace(twin_critics=True, policy_delay=2, critic_dropout=0.1)
    assert Config.from_dict(changed.to_dict()) == changed


def _critic(tree, i):
    return jax.tree.map(lambda x: x[i], tree)


def test_twin_critics_target_is_the_smaller_target_q():
    _, agent, state = _agent(twin_critics=True)
    assert agent.critics.size == 2
    for part in ("critic_params", "critic_target", "critic_opt"):  # one stacked ensemble
        assert {x.shape[0] for x in jax.tree.leaves(getattr(state, part))} == {2}, part
    assert not _same(_critic(state.critic_params, 0), _critic(state.critic_params, 1))  # apart
    batch = _batch()
    new_state, info = jax.jit(agent.update)(KEY, state, batch)
    nets = agent.networks
    next_action = nets.actor(state.actor_target, batch.next_obs)
    q1 = nets.critic(_critic(state.critic_target, 0), batch.next_obs, next_action)
    q2 = nets.critic(_critic(state.critic_target, 1), batch.next_obs, next_action)
    want = batch.reward + batch.discount * jnp.minimum(q1, q2)
    np.testing.assert_allclose(info.td_target, want, rtol=1e-6, atol=1e-6)
    assert not np.allclose(q1, q2)  # the minimum picks between two different values
    for i in (0, 1):
        assert not _same(_critic(new_state.critic_params, i), _critic(state.critic_params, i))
        assert not _same(_critic(new_state.critic_target, i), _critic(state.critic_target, i))


def test_twin_critics_start_as_two_critics_from_their_own_keys():
    """Critic 1 from the init key's split, critic 2 from ``fold_in(key, 2)``: each as one
    critic alone would start, stacked; their Adam states at count 0."""
    _, agent, state = _agent(twin_critics=True)
    nets = agent.networks
    first = jax.jit(nets.critic_init)(jax.random.split(KEY)[1])
    second = jax.jit(nets.critic_init)(jax.random.fold_in(KEY, 2))
    assert _same(_critic(state.critic_params, 0), first) and _same(_critic(state.critic_target, 0), first)
    assert _same(_critic(state.critic_params, 1), second) and _same(_critic(state.critic_target, 1), second)
    np.testing.assert_array_equal(state.critic_opt[0].count, [0, 0])
    _, plain_agent, plain = _agent()  # one critic: its own layout, critic 1's parameters
    assert plain_agent.critics.size == 1 and _same(plain.critic_params, first)
    assert jax.tree.structure(plain) == jax.tree.structure(state)


def test_twin_critics_update_is_each_critic_updated_alone():
    """The stacked update does for each critic what a one-critic update with the same
    target, optimizer state and key does."""
    config, agent, state = _agent(twin_critics=True, critic_dropout=0.1, grad_clip_norm=0.5)
    batch = _batch()
    new, info = jax.jit(agent.update)(KEY, state, batch)
    single = make_agent(config.replace(twin_critics=False), 3, 2)
    losses = []
    for i, key in enumerate(update_keys(KEY).critics):
        (loss, (_, td_error, _)), grads = jax.value_and_grad(_critic_loss, argnums=1, has_aux=True)(
            single, _critic(state.critic_params, i), batch, info.td_target, key)
        assert float(optax.tree.norm(grads)) > 0.5  # the clipping acts, on this critic's norm
        updates, opt = optimizer(1e-3, clip_norm=0.5).update(grads, _critic(state.critic_opt, i))
        want = optax.apply_updates(_critic(state.critic_params, i), updates)
        for got, expected in [(_critic(new.critic_params, i), want), (_critic(new.critic_opt, i), opt)]:
            assert jax.tree.structure(got) == jax.tree.structure(expected)
            for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(expected), strict=True):
                np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
        losses.append(loss)
        if i == 0:
            np.testing.assert_allclose(info.td_error, td_error, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(info.critic_loss, np.mean(losses), rtol=1e-5)


def _critic_loss(agent, params, batch, target, key):
    q = agent.networks.critic(params, batch.obs, batch.action, key)
    return jnp.mean(jnp.square(target - q)), (q, target - q, None)


def test_plain_state_has_one_critic_in_its_own_layout():
    _, agent, state = _agent()
    assert agent.critics.size == 1
    assert sorted(state.critic_params) == ["fc1", "fc2", "fc3"]
    assert state.critic_params["fc1"]["kernel"].shape == (5, 16)
    assert state.critic_opt[0].count.shape == ()


def test_target_policy_smoothing_uses_the_update_key():
    config, agent, state = _agent(target_policy_noise=0.3, target_noise_clip=0.2)
    batch = _batch()
    _, info = jax.jit(agent.update)(KEY, state, batch)
    nets = agent.networks
    raw = nets.actor(state.actor_target, batch.next_obs)
    normal = target_noise_normal(KEY, raw.shape, raw.dtype)
    action = smoothed(raw, normal, 0.3, 0.2)
    assert float(jnp.max(jnp.abs(action - raw))) <= 0.2 + 1e-6
    assert float(jnp.max(jnp.abs(action))) <= 1.0
    want = batch.reward + batch.discount * nets.critic(state.critic_target, batch.next_obs, action)
    np.testing.assert_allclose(info.td_target, want, rtol=1e-6, atol=1e-6)
    _, other = jax.jit(agent.update)(jax.random.PRNGKey(4), state, batch)
    assert not np.allclose(other.td_target, info.td_target)


def test_smoothed_clips_noise_then_action():
    a = jnp.array([0.95, -0.2, 0.0])
    eps = jnp.array([1.0, -10.0, 0.1])
    np.testing.assert_allclose(smoothed(a, eps, 0.2, 0.5), [1.0, -0.7, 0.02], rtol=1e-6)


def test_policy_delay_steps_actor_and_targets_every_dth_update():
    _, agent, state = _agent(policy_delay=2)
    update = jax.jit(agent.update)
    batch = _batch()
    one, info1 = update(KEY, state, batch)
    assert not _same(one.critic_params, state.critic_params)
    for part in ("actor_params", "actor_target", "critic_target", "actor_opt"):
        assert _same(getattr(one, part), getattr(state, part)), part
    assert np.isfinite(float(info1.actor_loss)) and float(info1.actor_loss) != 0.0
    two, _ = update(KEY, one, batch)
    for part in ("actor_params", "actor_target", "critic_target"):
        assert not _same(getattr(two, part), getattr(one, part)), part
    assert int(two.step) == 2


def test_actor_preact_penalty_adds_w_mean_square_of_the_pre_tanh_output():
    """The actor's loss is ``-mean Q(s, tanh z) + w · mean(z²)`` through the updated critic;
    the critic's step is the plain one."""
    w = 0.5
    _, agent, state = _agent(actor_preact_penalty=w)
    _, plain_agent, _ = _agent()
    batch, nets = _batch(), agent.networks
    new, info = jax.jit(agent.update)(KEY, state, batch)
    plain, plain_info = jax.jit(plain_agent.update)(KEY, state, batch)
    assert _same(new.critic_params, plain.critic_params)
    assert not _same(new.actor_params, plain.actor_params)
    z, _ = nets.actor_preact_batch(state.actor_params, batch.obs, None)
    np.testing.assert_allclose(jnp.tanh(z), nets.actor(state.actor_params, batch.obs), rtol=1e-6)
    q = nets.critic(new.critic_params, batch.obs, jnp.tanh(z))
    penalty = w * float(jnp.mean(jnp.square(z)))
    assert penalty > 1e-3
    np.testing.assert_allclose(info.actor_loss, -jnp.mean(q) + penalty, rtol=1e-5)
    np.testing.assert_allclose(info.actor_loss - plain_info.actor_loss, penalty, rtol=1e-4)


def test_actor_preact_penalty_pulls_a_saturated_actor_back():
    """An actor whose tanh is saturated (|z| > 3 on every input): ten updates with the
    penalty shrink its pre-activations, ten without do not, at the same learning rate."""
    batch = _batch()

    def mean_square_after(penalty):
        _, agent, state = _agent(actor_preact_penalty=penalty, actor_lr=1e-2)
        fc3 = state.actor_params["fc3"]
        state = state._replace(actor_params={**state.actor_params, "fc3": {
            "kernel": 0.0 * fc3["kernel"], "bias": jnp.full_like(fc3["bias"], 4.0)}})
        update = jax.jit(agent.update)
        for _ in range(10):
            state, _ = update(KEY, state, batch)
        z, _ = agent.networks.actor_preact_batch(state.actor_params, batch.obs, None)
        return float(jnp.mean(jnp.square(z)))

    with_penalty, without = mean_square_after(1.0), mean_square_after(0.0)
    assert with_penalty < 0.9 * 16.0 and with_penalty < 0.9 * without, (with_penalty, without)


def test_critic_dropout_only_with_a_key():
    _, agent, state = _agent(critic_dropout=0.5)
    nets, batch = agent.networks, _batch()
    plain = nets.critic(state.critic_params, batch.obs, batch.action)
    dropped = nets.critic(state.critic_params, batch.obs, batch.action, KEY)
    again = nets.critic(state.critic_params, batch.obs, batch.action, KEY)
    assert not np.allclose(plain, dropped)
    np.testing.assert_array_equal(dropped, again)
    # Without dropout, the same network with and without a key.
    _, plain_agent, plain_state = _agent()
    np.testing.assert_array_equal(
        plain_agent.networks.critic(plain_state.critic_params, batch.obs, batch.action),
        plain_agent.networks.critic(plain_state.critic_params, batch.obs, batch.action, KEY))
    # The target and the initial weights are the plain network's: dropout adds no parameter.
    assert jax.tree.structure(state.critic_params) == jax.tree.structure(plain_state.critic_params)
    new_state, info = jax.jit(agent.update)(KEY, state, batch)
    want = batch.reward + batch.discount * nets.critic(
        state.critic_target, batch.next_obs, nets.actor(state.actor_target, batch.next_obs))
    np.testing.assert_allclose(info.td_target, want, rtol=1e-6, atol=1e-6)


def test_critic_layer_norm_parameters():
    _, agent, state = _agent(critic_layer_norm=True)
    assert sorted(state.critic_params) == ["fc1", "fc2", "fc3", "ln1", "ln2"]
    assert sorted(state.actor_params) == ["fc1", "fc2", "fc3"]
    np.testing.assert_array_equal(state.critic_params["ln1"]["scale"], np.ones(16))
    _, plain_agent, plain_state = _agent()
    for name in ("fc1", "fc2", "fc3"):  # the dense layers start from the same draws
        assert _same(state.critic_params[name], plain_state.critic_params[name])
    _, info = jax.jit(agent.update)(KEY, state, _batch())
    assert np.isfinite(float(info.critic_loss))


def test_optimizer_off_is_adam_itself():
    params = {"w": jnp.ones(3)}
    plain, ours = adam(1e-3), optimizer(1e-3)
    grads = {"w": jnp.array([0.1, -2.0, 3.0])}
    assert jax.tree.structure(plain.init(params)) == jax.tree.structure(ours.init(params))
    assert _same(plain.update(grads, plain.init(params))[0], ours.update(grads, ours.init(params), params)[0])


def test_gradient_clipping_scales_the_gradient_before_adam():
    params = {"w": jnp.ones(3)}
    grads = {"w": jnp.array([3.0, 0.0, 4.0])}  # norm 5
    opt = optimizer(1e-3, clip_norm=1.0)
    _, state = opt.update(grads, opt.init(params), params)
    adam_state = next(s for s in state if isinstance(s, optax.ScaleByAdamState))
    np.testing.assert_allclose(adam_state.mu["w"], 0.1 * np.array([0.6, 0.0, 0.8]), rtol=1e-6)


def test_weight_decay_is_adamw():
    params = {"w": jnp.array([1.0, -2.0, 0.5])}
    grads = {"w": jnp.array([0.3, 0.1, -0.2])}
    ours, theirs = optimizer(1e-2, weight_decay=0.1), optax.adamw(1e-2, weight_decay=0.1)
    state, ref = ours.init(params), theirs.init(params)
    for _ in range(3):
        up, state = ours.update(grads, state, params)
        ref_up, ref = theirs.update(grads, ref, params)
        # optax's own bias correction differs from ours by float32 rounding only.
        np.testing.assert_allclose(up["w"], ref_up["w"], rtol=1e-4)
        params = optax.apply_updates(params, up)


@pytest.mark.parametrize("changes", [
    dict(twin_critics=True, target_policy_noise=0.2, policy_delay=2),
    dict(critic_dropout=0.1, critic_layer_norm=True, weight_decay=1e-2, grad_clip_norm=1.0),
    dict(actor_preact_penalty=0.1, batch_norm=True),
])
@pytest.mark.slow
def test_update_is_the_same_jit_and_vmap(changes):
    _, agent, state = _agent(**changes)
    batch = _batch()
    jitted, jinfo = jax.jit(agent.update)(KEY, state, batch)
    states = jax.tree.map(lambda x: jnp.stack([x, x]), state)
    vmapped, vinfo = jax.jit(jax.vmap(agent.update, in_axes=(None, 0, None)))(KEY, states, batch)
    np.testing.assert_allclose(vinfo.critic_loss[1], jinfo.critic_loss, rtol=1e-5)
    for got, want in zip(jax.tree.leaves(vmapped), jax.tree.leaves(jitted), strict=True):
        np.testing.assert_allclose(np.asarray(got)[1], want, rtol=1e-4, atol=1e-6)


def test_batch_norm_statistics_in_updates_running_ones_when_acting():
    config, agent, state = _agent(batch_norm=True)
    stats = state.batch_stats
    assert sorted(stats.actor) == ["bn0", "bn1", "bn2"] and sorted(stats.critic) == ["bn0"]
    assert sorted(state.critic_params) == ["bn0", "fc1", "fc2", "fc3"]
    np.testing.assert_array_equal(stats.actor["bn0"]["var"], np.ones(3))
    batch = _batch()
    new, info = jax.jit(agent.update)(KEY, state, batch)
    assert np.isfinite(float(info.critic_loss)) and np.isfinite(float(info.actor_loss))
    # The running statistics move toward the batch's (momentum 0.99) ...
    mean = np.asarray(batch.obs).mean(0)
    np.testing.assert_allclose(new.batch_stats.actor["bn0"]["mean"], 0.01 * mean, rtol=1e-5)
    np.testing.assert_allclose(new.batch_stats.critic["bn0"]["mean"], 0.01 * mean, rtol=1e-5)
    # ... and the targets' follow them by Polyak averaging.
    np.testing.assert_allclose(new.batch_stats.actor_target["bn0"]["mean"],
                               config.tau * 0.01 * mean, rtol=1e-4)
    # Acting uses the running statistics: one observation, no batch needed.
    policy = agent.policy_of(new)
    one = agent.act(policy, batch.obs[0])
    np.testing.assert_array_equal(one, agent.networks.actor(new.actor_params, batch.obs[0],
                                                            new.batch_stats.actor))
    batch_mode, _ = agent.networks.actor_batch(new.actor_params, batch.obs, new.batch_stats.actor)
    assert not np.allclose(agent.act(policy, batch.obs), batch_mode)


def test_batch_norm_with_twin_critics_and_delay():
    _, agent, state = _agent(batch_norm=True, twin_critics=True, policy_delay=2)
    assert state.batch_stats.critic["bn0"]["mean"].shape == (2, 3)  # stacked as the critics
    new, _ = jax.jit(agent.update)(KEY, state, _batch())
    assert not _same(_critic(new.batch_stats.critic, 1), _critic(state.batch_stats.critic, 1))
    # The delayed update did not step the actor: its statistics stay too.
    assert _same(new.batch_stats.actor, state.batch_stats.actor)
    assert _same(new.batch_stats.critic_target, state.batch_stats.critic_target)
