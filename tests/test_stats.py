import numpy as np
import pytest

from ddpg_jax.stats import iqm, quantile_band


def test_quantile_band_per_column():
    curves = np.array([[0.0, 10.0], [1.0, 20.0], [2.0, 30.0], [3.0, 40.0], [4.0, 50.0]])
    median, lo, hi = quantile_band(curves)
    assert np.allclose(median, [2.0, 30.0]) and np.allclose(lo, [1.0, 20.0]) and np.allclose(hi, [3.0, 40.0])


def test_iqm_is_the_mean_of_the_middle_half():
    assert iqm([1, 2, 3, 4, 100, -100, 2.5, 3.5]) == pytest.approx(np.mean([2, 2.5, 3, 3.5]))
    assert iqm([7.0]) == 7.0
