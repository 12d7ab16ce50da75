import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax.agent import make_agent
from ddpg_jax.config import Config
from ddpg_jax.replay import Batch

KEY = jax.random.PRNGKey(7)  # DDPG's update draws nothing from its key

B1, B2, EPS = 0.9, 0.999, 1e-8


def _np(tree):
    return jax.tree.map(lambda x: np.asarray(x, np.float64), tree)


def _adam_first_step(p, g, lr):
    m = (1 - B1) * g
    v = (1 - B2) * g * g
    return p - lr * (m / (1 - B1)) / (np.sqrt(v / (1 - B2)) + EPS), m, v


def test_one_update_matches_hand_computed_numpy():
    """Forward and backward written out by hand for a 1-hidden-layer actor and critic."""
    cfg = Config(hidden_sizes=(3,), tau=0.1, actor_lr=1e-2, critic_lr=2e-2)
    obs_dim, act_dim, batch = 2, 1, 4
    agent = make_agent(cfg, obs_dim, act_dim)
    state = agent.init(jax.random.PRNGKey(0))
    rng = np.random.default_rng(0)
    b = Batch(
        obs=rng.normal(size=(batch, obs_dim)).astype(np.float32),
        action=rng.uniform(-1, 1, size=(batch, act_dim)).astype(np.float32),
        reward=rng.normal(size=batch).astype(np.float32),
        next_obs=rng.normal(size=(batch, obs_dim)).astype(np.float32),
        discount=np.array([0.99, 0.0, 0.99, 0.99], np.float32),
    )
    weights = np.array([1.0, 0.5, 0.25, 2.0], np.float32)
    new_state, info = jax.jit(agent.update)(KEY, state, b, weights)

    A, C = _np(state.actor_params), _np(state.critic_params)
    At, Ct = _np(state.actor_target), _np(state.critic_target)
    s, a, r, s2, d = (np.asarray(x, np.float64) for x in b)
    w = weights.astype(np.float64)
    relu = lambda x: np.maximum(x, 0.0)  # noqa: E731

    def actor(P, s):
        h = relu(s @ P["fc1"]["kernel"] + P["fc1"]["bias"])
        return np.tanh(h @ P["fc2"]["kernel"] + P["fc2"]["bias"]), h

    def critic(P, s, a):
        x = np.concatenate([s, a], axis=1)
        g = relu(x @ P["fc1"]["kernel"] + P["fc1"]["bias"])
        return (g @ P["fc2"]["kernel"] + P["fc2"]["bias"])[:, 0], g, x

    # Critic: MSE to y = r + d Q'(s', μ'(s')).
    y = r + d * critic(Ct, s2, actor(At, s2)[0])[0]
    q, g, x = critic(C, s, a)
    td = y - q
    loss = np.mean(w * td**2)
    dq = (-2.0 * w * td / batch)[:, None]
    dV2 = g.T @ dq
    dc2 = dq.sum(0)
    dg = (dq @ C["fc2"]["kernel"].T) * (g > 0)
    dV1 = x.T @ dg
    dc1 = dg.sum(0)
    lr_c = cfg.critic_lr
    C_new = {
        "fc1": {"kernel": _adam_first_step(C["fc1"]["kernel"], dV1, lr_c)[0],
                "bias": _adam_first_step(C["fc1"]["bias"], dc1, lr_c)[0]},
        "fc2": {"kernel": _adam_first_step(C["fc2"]["kernel"], dV2, lr_c)[0],
                "bias": _adam_first_step(C["fc2"]["bias"], dc2, lr_c)[0]},
    }
    # Actor: -mean Q_new(s, μ(s)), through the updated critic.
    mu, h = actor(A, s)
    q_pi, g_pi, _ = critic(C_new, s, mu)
    actor_loss = -np.mean(q_pi)
    dqa = np.full((batch, 1), -1.0 / batch)
    dg_pi = (dqa @ C_new["fc2"]["kernel"].T) * (g_pi > 0)
    da = dg_pi @ C_new["fc1"]["kernel"][obs_dim:].T
    dz = da * (1 - mu**2)
    dW2 = h.T @ dz
    db2 = dz.sum(0)
    dh = (dz @ A["fc2"]["kernel"].T) * (h > 0)
    dW1 = s.T @ dh
    db1 = dh.sum(0)
    lr_a = cfg.actor_lr
    A_new = {
        "fc1": {"kernel": _adam_first_step(A["fc1"]["kernel"], dW1, lr_a)[0],
                "bias": _adam_first_step(A["fc1"]["bias"], db1, lr_a)[0]},
        "fc2": {"kernel": _adam_first_step(A["fc2"]["kernel"], dW2, lr_a)[0],
                "bias": _adam_first_step(A["fc2"]["bias"], db2, lr_a)[0]},
    }
    tau = cfg.tau
    At_new = jax.tree.map(lambda p, t: tau * p + (1 - tau) * t, A_new, At)
    Ct_new = jax.tree.map(lambda p, t: tau * p + (1 - tau) * t, C_new, Ct)

    tol = dict(rtol=2e-5, atol=2e-6)
    np.testing.assert_allclose(info.critic_loss, loss, **tol)
    np.testing.assert_allclose(info.actor_loss, actor_loss, **tol)
    np.testing.assert_allclose(info.td_error, td, **tol)
    np.testing.assert_allclose(info.q_mean, q.mean(), **tol)
    for got, want in [(new_state.critic_params, C_new), (new_state.actor_params, A_new),
                      (new_state.actor_target, At_new), (new_state.critic_target, Ct_new)]:
        jax.tree.map(lambda g_, w_: np.testing.assert_allclose(g_, w_, **tol), _np(got), want)
    mu_c = new_state.critic_opt[0].mu
    np.testing.assert_allclose(mu_c["fc2"]["kernel"], (1 - B1) * dV2, **tol)
    assert int(new_state.step) == 1 and int(new_state.critic_opt[0].count) == 1


@pytest.mark.slow
def test_update_eager_equals_jit_and_vmap():
    cfg = Config(hidden_sizes=(16, 16))
    agent = make_agent(cfg, 3, 1)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    rng = np.random.default_rng(1)
    batch = Batch(
        obs=jnp.asarray(rng.normal(size=(8, 3)), jnp.float32),
        action=jnp.asarray(rng.uniform(-1, 1, size=(8, 1)), jnp.float32),
        reward=jnp.asarray(rng.normal(size=8), jnp.float32),
        next_obs=jnp.asarray(rng.normal(size=(8, 3)), jnp.float32),
        discount=jnp.full((8,), 0.99, jnp.float32),
    )
    states = jax.jit(jax.vmap(agent.init))(keys)
    vmapped, vinfo = jax.jit(jax.vmap(agent.update, in_axes=(None, 0, None)))(KEY, states, batch)
    close = lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)  # noqa: E731
    eager, einfo = agent.update(KEY, agent.init(keys[0]), batch)  # op by op: slow, so once
    for i in range(2):
        jitted, jinfo = jax.jit(agent.update)(KEY, agent.init(keys[i]), batch)
        jax.tree.map(close, jitted, jax.tree.map(lambda x, i=i: x[i], vmapped))
        close(jinfo.critic_loss, vinfo.critic_loss[i])
    jax.tree.map(close, eager, jax.tree.map(lambda x: x[0], vmapped))


def _probe_run(reward_fn, n_updates=1500, seed=0):
    """One-step episodes from a constant observation: the target is the reward itself."""
    cfg = Config(hidden_sizes=(32, 32), actor_lr=1e-3)
    agent = make_agent(cfg, 1, 1)

    def body(state, key):
        a = jax.random.uniform(key, (64, 1), minval=-1, maxval=1)
        obs = jnp.ones((64, 1))
        batch = Batch(obs, a, reward_fn(a[:, 0]), obs, jnp.zeros(64))  # terminated: no bootstrap
        state, info = agent.update(key, state, batch)
        return state, info.critic_loss

    keys = jax.random.split(jax.random.PRNGKey(seed), n_updates)
    state, losses = jax.jit(lambda s: jax.lax.scan(body, s, keys))(agent.init(jax.random.PRNGKey(seed)))
    return agent, state, losses


def test_probe_constant_reward_q_converges_to_one():
    agent, state, losses = _probe_run(lambda a: jnp.ones_like(a))
    acts = jnp.linspace(-1, 1, 21)[:, None]
    q = agent.networks.critic(state.critic_params, jnp.ones((21, 1)), acts)
    np.testing.assert_allclose(q, 1.0, atol=0.02)
    assert float(losses[-100:].mean()) < 1e-3


def test_probe_actor_finds_the_better_action():
    best = -0.6
    agent, state, _ = _probe_run(lambda a: 1.0 - (a - best) ** 2, n_updates=3000)
    mu0 = float(agent.networks.actor(agent.init(jax.random.PRNGKey(0)).actor_params, jnp.ones((1,)))[0])
    mu = float(agent.networks.actor(state.actor_params, jnp.ones((1,)))[0])
    assert abs(mu - best) < 0.1, (mu0, mu)
    assert abs(mu - best) < abs(mu0 - best)
    q_best = agent.networks.critic(state.critic_params, jnp.ones(1), jnp.array([best]))
    assert float(q_best) == pytest.approx(1.0, abs=0.05)


def test_learning_rates_decay_linearly_over_the_updates():
    """``lr_decay_steps = 8``, ``lr_final_fraction = 0.25``: the update at step k is the
    plain update with both learning rates scaled by 0.25 + 0.75 max(1 - k/8, 0)."""
    from ddpg_jax.hyperparams import hyperparams_of

    plain_cfg = Config(hidden_sizes=(8, 8))
    decayed = make_agent(plain_cfg.replace(lr_decay_steps=8, lr_final_fraction=0.25), 3, 1)
    plain = make_agent(plain_cfg, 3, 1)
    rng = np.random.default_rng(1)
    b = Batch(*(rng.normal(size=s).astype(np.float32) for s in ((16, 3), (16, 1), (16,), (16, 3))),
              discount=np.full(16, 0.99, np.float32))
    base = hyperparams_of(plain_cfg)
    state = plain.init(jax.random.PRNGKey(0))
    for k in (0, 1, 4, 8, 12):
        at_k = state._replace(step=jnp.asarray(k, jnp.int32))
        factor = 0.25 + 0.75 * max(1 - k / 8, 0.0)
        scaled = base._replace(actor_lr=np.float32(base.actor_lr * factor),
                               critic_lr=np.float32(base.critic_lr * factor))
        got, _ = jax.jit(decayed.update)(KEY, at_k, b)
        want, _ = jax.jit(plain.update)(KEY, at_k, b, None, scaled)
        jax.tree.map(lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-8), got, want)
        moved, _ = jax.jit(plain.update)(KEY, at_k, b)
        if factor < 1:  # and it is not the plain update
            assert not np.allclose(jax.tree.leaves(moved.actor_params)[0], jax.tree.leaves(got.actor_params)[0])
    with pytest.raises(ValueError, match="lr_final_fraction=2.0 is invalid"):
        Config(lr_final_fraction=2.0)
    with pytest.raises(ValueError, match="lr_decay_steps=-1 is invalid"):
        Config(lr_decay_steps=-1)
