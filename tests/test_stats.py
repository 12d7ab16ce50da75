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


def test_iqm_matches_scipy_trim_mean_as_rliable_computes_it():
    # rliable's aggregate_iqm is scipy.stats.trim_mean(x, 0.25).
    from scipy.stats import trim_mean

    rng = np.random.default_rng(3)
    for n in (4, 5, 8, 10, 13, 32):
        x = rng.normal(size=n)
        assert iqm(x) == pytest.approx(trim_mean(x, 0.25))


def test_bootstrap_ci_brackets_the_sample_mean_and_is_seeded():
    from ddpg_jax.stats import bootstrap_ci

    x = np.arange(10.0)
    lo, hi = bootstrap_ci(x)
    assert lo < x.mean() < hi
    assert (lo, hi) == bootstrap_ci(x)  # same seed, same interval
    assert bootstrap_ci([2.5]) == (2.5, 2.5)


def test_bootstrap_ci_covers_the_true_mean_at_about_the_nominal_rate():
    # 400 samples of 30 draws from N(1, 2^2): a 95% interval should miss about 5% of the time.
    # A percentile bootstrap under-covers a little at n=30 (about 93-94%).
    from ddpg_jax.stats import bootstrap_ci

    rng = np.random.default_rng(0)
    hits = 0
    trials = 400
    for i in range(trials):
        lo, hi = bootstrap_ci(rng.normal(1.0, 2.0, size=30), reps=1000, seed=i)
        hits += lo <= 1.0 <= hi
    assert 0.90 <= hits / trials <= 0.98, hits / trials


def test_iqm_curve_band_resamples_whole_runs():
    from ddpg_jax.stats import iqm_curve_band

    rng = np.random.default_rng(1)
    curves = rng.normal(size=(10, 5)) + np.arange(5.0)
    mid, lo, hi = iqm_curve_band(curves, reps=500)
    assert np.allclose(mid, [iqm(curves[:, j]) for j in range(5)])
    assert np.all(lo <= mid) and np.all(mid <= hi) and np.all(hi - lo > 0)
    same = iqm_curve_band(np.repeat(curves[:1], 10, axis=0), reps=100)
    assert np.allclose(same[1], same[2])  # identical runs: no spread to resample
