"""The linear decay of the learning rates and the exploration noise."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax.schedules import linear_decay


def _by_hand(count, steps, final, dtype):
    # The formula as the update and the train step wrote it before they shared the helper.
    left = jnp.clip(1.0 - count.astype(dtype) / steps, 0.0, 1.0)
    return final + (1.0 - final) * left


def test_linear_decay_from_one_to_its_final_fraction():
    counts = jnp.arange(0, 14, dtype=jnp.int32)
    got = np.asarray(linear_decay(counts, 8, 0.25, jnp.float32))
    assert got.dtype == np.float32
    np.testing.assert_allclose(got[:9], 1.0 - 0.75 * np.arange(9) / 8, rtol=1e-6)
    np.testing.assert_array_equal(got[8:], 0.25)  # constant from the end of the decay on


@pytest.mark.parametrize("steps, final", [(300, 0.2), (500, 0.1), (7, 0.0), (3, 1.0)])
def test_linear_decay_is_the_formula_the_update_and_the_step_used(steps, final):
    """Bit for bit the earlier formula, eager and compiled (XLA rounds the compiled one
    differently from the eager: each is compared with its own kind), and the torch
    reference's Python-float factor to rounding."""
    with jax.enable_x64(True):
        counts = jnp.arange(steps + 3, dtype=jnp.int32)
        for dtype in (jnp.float32, jnp.float64):
            np.testing.assert_array_equal(linear_decay(counts, steps, final, dtype),
                                          _by_hand(counts, steps, final, dtype))
            compiled = jax.jit(linear_decay, static_argnums=(1, 2, 3))(counts, steps, final, dtype)
            np.testing.assert_array_equal(
                compiled, jax.jit(_by_hand, static_argnums=(1, 2, 3))(counts, steps, final, dtype))
        got = np.asarray(linear_decay(counts, steps, final, jnp.float64))
    want = [final + (1.0 - final) * min(max(1.0 - k / steps, 0.0), 1.0) for k in range(steps + 3)]
    np.testing.assert_allclose(got, want, rtol=1e-15, atol=1e-16)
