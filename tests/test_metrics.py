"""Metrics against hand-computed values and scipy's chi-square distribution."""

import numpy as np
import pytest
from scipy.stats import chi2

from estimators.analysis import metrics


def test_error_pct_signed():
    assert metrics.error_pct(1750.0, 1700.0) == pytest.approx(100 * 50 / 1700)
    np.testing.assert_allclose(metrics.error_pct([90.0, 110.0], 100.0), [-10.0, 10.0])


def test_error_pct_of_a_zero_truth_is_a_null_without_a_warning():
    """A sensor offset whose truth is 0: NaN (no division-by-zero warning), the other entries as before; the
    JSON writer makes it a null and notes it."""
    import json
    import warnings

    from estimators.apps.cli.common import strict_json as dumps

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        e = metrics.error_pct([0.003, 110.0, 0.0], [0.0, 100.0, 0.0])
    assert np.isnan(e[0]) and np.isnan(e[2]) and e[1] == pytest.approx(10.0)
    assert np.isnan(metrics.error_pct(0.01, 0.0))
    out = json.loads(dumps({"error_pct": {"b_r": float(e[0])}}))
    assert out["error_pct"]["b_r"] is None and out["non_finite"] == {"error_pct.b_r": "nan"}


def test_convergence_time_first_time_staying_in_band():
    t = np.arange(6) * 0.5
    # truth 100; inside at step 1, leaves at step 2, inside for good from step 3
    trace = np.array([[150, 100, 97, 101, 99.5, 100.2], [150, 140, 130, 120, 110, 105]], float).T
    out = metrics.convergence_time(t, trace, 100.0, tol=0.02)
    assert out[0] == pytest.approx(1.5)
    assert np.isnan(out[1])  # never inside the band at the end
    assert metrics.convergence_time(t, np.full(6, 100.0), 100.0) == 0.0


def test_region_of_convergence_and_divergence_rate():
    final = np.array([[[1.0, 2.0], [1.0, 2.5]], [[1.01, 1.99], [1.0, 2.0]]])
    np.testing.assert_allclose(metrics.region_of_convergence([-0.5, 0.5], final, [1.0, 2.0]), [0.5, 1.0])
    assert metrics.divergence_rate([True, False, False, False]) == 0.25


def test_state_errors():
    x_true = np.zeros((4, 1, 2))
    x_est = np.array([1.0, -1.0, 1.0, -1.0])[:, None, None] * np.array([1.0, 3.0])
    np.testing.assert_allclose(metrics.state_rmse(x_est, x_true), [[1.0, 3.0]])
    np.testing.assert_allclose(metrics.state_mae(x_est, x_true), [[1.0, 3.0]])


def test_nees_is_chi_square_distributed():
    # NEES of exact Gaussian errors with the right covariance: mean = dof, 95 % interval from scipy
    rng = np.random.default_rng(0)
    n, N = 3, 4000
    A = rng.normal(size=(n, n))
    P = A @ A.T + n * np.eye(n)
    e = rng.multivariate_normal(np.zeros(n), P, size=N)
    values = metrics.nees(np.zeros((N, n)), np.broadcast_to(P, (N, n, n)), e)
    lo, hi = metrics.chi2_interval(n, N)
    assert lo < values.mean() < hi
    assert lo == pytest.approx(chi2.ppf(0.025, N * n) / N)
    # a covariance 4x too small is caught
    assert metrics.nees(np.zeros((N, n)), np.broadcast_to(P / 4, (N, n, n)), e).mean() > hi


def test_convergence_time_shape_mismatch():
    with pytest.raises(ValueError, match="time steps"):
        metrics.convergence_time(np.arange(3), np.zeros(4), 1.0)


def test_coverage_against_a_hand_count():
    errors = np.array([0.5, -1.5, 2.5, 0.1, -0.0])
    stds = np.array([1.0, 1.0, 1.0, 1.0, 0.0])       # a zero std covers only a zero error
    # z(68.27 %) = 1.0: |e| <= 1 for 0.5, 0.1, 0.0 -> 3/5; z(95 %) = 1.96: also 1.5 -> 4/5; z(99.9 %) = 3.29: all
    np.testing.assert_allclose(metrics.coverage(errors, stds, [0.682689492, 0.95, 0.999]), [0.6, 0.8, 1.0])
    # NaN samples are left out; no sample at all gives NaN
    np.testing.assert_allclose(metrics.coverage([0.5, np.nan], [1.0, 1.0], [0.5]), [1.0])
    assert np.isnan(metrics.coverage([np.nan], [1.0], [0.5])[0])
    with pytest.raises(ValueError, match="levels"):
        metrics.coverage([0.0], [1.0], [1.0])
    with pytest.raises(ValueError, match="shape"):
        metrics.coverage([0.0, 1.0], [1.0, 2.0, 3.0], [0.5])


def test_coverage_of_a_calibrated_std_is_within_binomial_bounds():
    from scipy.stats import binom

    rng = np.random.default_rng(1)
    n = 5000
    stds = rng.uniform(0.1, 3.0, n)
    errors = stds * rng.standard_normal(n)
    levels = np.array([0.5, 0.9, 0.99])
    cov = metrics.coverage(errors, stds, levels)
    lo, hi = binom.ppf(0.0005, n, levels) / n, binom.ppf(0.9995, n, levels) / n
    assert np.all((lo <= cov) & (cov <= hi))
    # an std half the size is caught at every level
    assert np.all(metrics.coverage(errors, stds / 2, levels) < lo)
