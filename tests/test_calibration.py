"""Calibration of every built-in estimator on held-out vehicles: the reported std is a promise.

A small Monte Carlo (vehicles drawn from passenger-car ranges, two profiles per model, default noise, the
prior a draw from the prior the filter is told): for every estimated parameter the +-2 std interval must
cover the truth as often as a calibrated estimator's would (95.4 %), tested against binomial bounds
(two-sided alpha = 1e-3, at the ends of the 90-99 % band the issue asks for, never a tuned threshold), and
runs that are wrong by more than 3 std while health is clear must be as rare as a 1 % rate allows.

The paper's variants (dekf-paper, dukf-paper) reproduce the paper and are exempt (``vehicle-estimation
calibrate`` reports them as measured). The last test shows that the check can fail: the kinematic filters
with the former parameter random walk are over-confident.
"""

from __future__ import annotations

import numpy as np
import pytest

from estimators.experiments.calibration import binomial_bounds, calibrate

#: CI-sized set-ups: model -> (profiles, runs per profile, duration); the pf-ukf (1000 particles) gets fewer
SETUP = {"four-wheel": (("multisine", "double-lane-change"), 20, 15.0),
         "kinematic": (("sine-steer", "multisine"), 24, 60.0)}
PF_SETUP = {"four-wheel": (("multisine",), 16, 15.0), "kinematic": (("sine-steer",), 24, 60.0)}
ALPHA = 1e-3


def _check(cal):
    n = cal.n
    lo, _ = binomial_bounds(n, 0.90, ALPHA)        # fewer covered than a 90 %-calibrated estimator would give
    _, hi = binomial_bounds(n, 0.99, ALPHA)        # more covered than a 99 %-calibrated one would give
    cov = cal.covered2
    for name, c in zip(cal.param_names, cov):
        assert lo <= c <= hi, (f"{cal.estimator} {cal.model} {name}: +-2 std covers {c}/{n}, outside [{lo}, {hi}]",
                               cal.summary())
    _, wrong_hi = binomial_bounds(n, 0.01, ALPHA)
    assert cal.confidently_wrong.sum() <= wrong_hi, cal.summary()


@pytest.mark.parametrize("model", ["four-wheel", "kinematic"])
@pytest.mark.parametrize("name", ["dekf", "dukf", "jekf", "jukf", "pf-ukf"])
def test_estimator_is_calibrated_on_held_out_vehicles(name, model):
    profiles, n, duration = (PF_SETUP if name == "pf-ukf" else SETUP)[model]
    cal = calibrate(name, model, n, profiles, duration=duration, seed=2)
    _check(cal)


def test_the_calibration_check_can_fail():
    """The kinematic dual UKF with the parameter random walk it had before (0.2 %/sqrt(s), fading in 20 s) is
    over-confident on the lf/lr split; the same check rejects it."""
    profiles, n, duration = SETUP["kinematic"]
    cal = calibrate("dukf", "kinematic", n, profiles, duration=duration, seed=2,
                    param_noise=2e-3 * np.sqrt(0.1), param_noise_decay=float(np.exp(-0.1 / 20.0)))
    with pytest.raises(AssertionError, match="covers"):
        _check(cal)


def test_binomial_bounds_are_the_binomial_quantiles():
    from scipy.stats import binom

    lo, hi = binomial_bounds(100, 0.9, 1e-3)
    assert binom.cdf(lo - 1, 100, 0.9) <= 5e-4 < binom.cdf(lo, 100, 0.9)
    assert binom.sf(hi, 100, 0.9) <= 5e-4 < binom.sf(hi - 1, 100, 0.9)


def _synthetic(z):
    from estimators.experiments.calibration import Calibration

    n, k = z.shape
    f = np.zeros(n, dtype=bool)
    return Calibration("x", "four-wheel", tuple("abc"[:k]), np.array(["p"] * n), z, 0.01 * z, np.full((n, k), 0.01),
                       f, f, np.zeros(n, int), 100)


@pytest.mark.parametrize("scale, verdict", [(1.0, "calibrated"), (0.2, "under-confident"),
                                            (1.6, "NOT calibrated")])
def test_the_verdict_reads_the_one_and_two_sigma_coverage(scale, verdict):
    """Errors drawn from N(0, scale^2) in units of the reported std (numpy's generator, not the filters): a std
    5x too large passes the +-2 std test (128 of 128 covered is binomially compatible with a 99 % coverage) but
    fails at +-1 std; a std 1.6x too small fails the +-2 std test; the right std passes both."""
    from estimators.experiments.calibration import _verdict

    z = scale * np.random.default_rng(7).standard_normal((128, 3))
    assert _verdict(_synthetic(z)).startswith(verdict), _verdict(_synthetic(z))
