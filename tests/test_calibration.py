"""Calibration of every built-in estimator on held-out vehicles: the reported std is a promise.

A small Monte Carlo (vehicles drawn from passenger-car ranges, two profiles per model, default noise, the
prior a draw from the prior the filter is told): for every estimated parameter the +-2 std interval must
cover the truth as often as a calibrated estimator's would (95.4 %), tested against binomial bounds
(alpha = 1e-3, at the 90 % end of the 90-99 % band the issue asks for, never a tuned threshold); the final
parameter NEES (``e' P^-1 e``, chi-square with k dof for a calibrated estimate, the joint check that also
sees correlated errors) must lie in the same band on both sides: its mean per dof within
``[s_lo^2 q_lo, s_hi^2 q_hi]``, ``q`` the chi-square(N k) / (N k) quantiles at alpha = 1e-3 and
``s_lo = 2 / 2.576``, ``s_hi = 2 / 1.645`` the error-to-std ratios at which +-2 std covers 99 % and 90 %;
and runs that are wrong by more than 3 std while health is clear must be as rare as a 1 % rate allows.
(The +-2 std coverage alone cannot test under-confidence at these sizes: ``binomial_bounds(n, 0.99)``
returns ``n``; the NEES can.)

Every check has its negative control in the same test, on the same runs: the reported std divided by 2
(for a filter that is under-confident, after rescaling its errors to a calibrated NEES: the control measures
the power to see a factor-2 over-confidence, not how far on the safe side the filter happened to start),
multiplied by 3, and a bias of 3 std must each fail it.

The paper's variants (dekf-paper, dukf-paper) reproduce the paper and are exempt (``vehicle-estimation
calibrate`` reports them as measured). The last test shows that the check can fail: the kinematic filters
with the former parameter random walk are over-confident.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2, norm

from estimators.apps.experiments.calibration import binomial_bounds, calibrate

#: CI-sized set-ups: model -> (profiles, runs per profile, duration); the pf-ukf (1000 particles) gets fewer
SETUP = {"four-wheel": (("multisine", "double-lane-change"), 20, 15.0),
         "kinematic": (("sine-steer", "multisine"), 24, 60.0)}
PF_SETUP = {"four-wheel": (("multisine",), 16, 15.0), "kinematic": (("sine-steer",), 24, 60.0)}
ALPHA = 1e-3


#: error / std ratios at which the +-2 std interval covers 99 % and 90 % (the band's ends)
S_LO, S_HI = 2.0 / norm.isf(0.005), 2.0 / norm.isf(0.05)


def nees_band(n: int, k: int) -> tuple[float, float]:
    """Bounds of the mean NEES per dof of ``n`` runs of ``k`` parameters for an estimator inside the band."""
    N = n * k
    return S_LO**2 * chi2.ppf(ALPHA / 2, N) / N, S_HI**2 * chi2.isf(ALPHA / 2, N) / N


def _check(cal):
    n, k = cal.n, len(cal.param_names)
    lo, _ = binomial_bounds(n, 0.90, ALPHA)        # fewer covered than a 90 %-calibrated estimator would give
    _, hi = binomial_bounds(n, 0.99, ALPHA)        # more covered than a 99 %-calibrated one would give
    cov = cal.covered2
    for name, c in zip(cal.param_names, cov):
        assert lo <= c <= hi, (f"{cal.estimator} {cal.model} {name}: +-2 std covers {c}/{n}, outside [{lo}, {hi}]",
                               cal.summary())
    nlo, nhi = nees_band(n, k)
    m = float(cal.nees.mean() / k)
    assert nlo <= m <= nhi, f"{cal.estimator} {cal.model}: mean NEES per dof {m:.3g} outside [{nlo:.3g}, {nhi:.3g}]"
    _, wrong_hi = binomial_bounds(n, 0.01, ALPHA)
    assert cal.confidently_wrong.sum() <= wrong_hi, cal.summary()


def _broken(cal, std_scale: float = 1.0, bias_std: float = 0.0, calibrate_first: bool = False):
    """The same runs with the reported std multiplied by ``std_scale`` and every error moved by ``bias_std`` of
    its std (``calibrate_first``: the errors first scaled so that the mean NEES per dof is 1)."""
    from dataclasses import replace

    k = len(cal.param_names)
    sd = np.sqrt(np.diagonal(cal.cov, axis1=1, axis2=2))
    err = cal.error * (np.sqrt(k / cal.nees.mean()) if calibrate_first else 1.0) + bias_std * sd
    return replace(cal, z=err / (std_scale * sd), error=err, cov=cal.cov * std_scale**2)


def _check_with_controls(cal):
    _check(cal)
    under = cal.nees.mean() / len(cal.param_names) < 1.0     # an under-confident filter: calibrate it first
    for what, broken in (("std / 2", _broken(cal, 0.5, calibrate_first=under)), ("std x 3", _broken(cal, 3.0)),
                         ("bias of 3 std", _broken(cal, bias_std=3.0))):
        with pytest.raises(AssertionError):
            _check(broken)
            pytest.fail(f"negative control {what}: the check passed")


@pytest.mark.parametrize("model", ["four-wheel", "kinematic"])
@pytest.mark.parametrize("name", ["dekf", "dukf", "jekf", "jukf", "pf-ukf"])
def test_estimator_is_calibrated_on_held_out_vehicles(name, model):
    profiles, n, duration = (PF_SETUP if name == "pf-ukf" else SETUP)[model]
    cal = calibrate(name, model, n, profiles, duration=duration, seed=2)
    _check_with_controls(cal)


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

    for n, p in ((100, 0.9), (40, 0.5), (500, 0.954)):
        lo, hi = binomial_bounds(n, p, 1e-3)
        assert 0 < lo < n * p < hi < n                     # both sides are bounds here
        assert binom.cdf(lo - 1, n, p) <= 5e-4 < binom.cdf(lo, n, p)
        assert binom.sf(hi, n, p) <= 5e-4 < binom.sf(hi - 1, n, p)
    # where the upper bound is n (a 99 % rate and 40 runs), a count cannot show under-confidence: the NEES band
    # is what tests that side, and it is two-sided at every size used here
    assert binomial_bounds(40, 0.99, 1e-3)[1] == 40
    for n, k in ((16, 3), (24, 2), (40, 3), (48, 2)):
        lo, hi = nees_band(n, k)
        assert 0 < lo < S_LO**2 < 1 < S_HI**2 < hi


def test_the_nees_band_rejects_over_and_under_confidence_of_draws_from_numpy():
    """Errors drawn from N(0, s^2 P) (numpy's generator, not the filters), 40 runs of 3 parameters: inside the
    band for s = 1, outside for s = 2 (std / 2) and s = 1/3 (std x 3)."""
    rng = np.random.default_rng(3)
    n, k = 40, 3
    lo, hi = nees_band(n, k)
    for s, inside in ((1.0, True), (2.0, False), (1 / 3, False)):
        nees = s**2 * (rng.standard_normal((n, k)) ** 2).sum(axis=1)
        assert (lo <= nees.mean() / k <= hi) == inside, (s, nees.mean() / k, lo, hi)


def _synthetic(z):
    from estimators.apps.experiments.calibration import Calibration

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
    from estimators.apps.experiments.calibration_report import _verdict

    z = scale * np.random.default_rng(7).standard_normal((128, 3))
    assert _verdict(_synthetic(z)).startswith(verdict), _verdict(_synthetic(z))


def test_beyond_3_std_per_parameter_and_the_calibrated_share():
    """The any-parameter reading of '>3 std with health clear' against the per-parameter one: a calibrated Gaussian
    estimate of k independent parameters ends beyond 3 std in ``1 - (1 - 2 Phi(-3))^k`` of the runs (scipy's
    normal tail, 1.6 % for k = 6); the per-parameter column counts each parameter alone, flagged runs excluded."""
    from estimators.apps.experiments.calibration import BEYOND3, Calibration

    assert BEYOND3 == pytest.approx(2 * norm.sf(3.0), rel=1e-12)
    N, k = 200, 6
    z = np.random.default_rng(0).standard_normal((N, k))
    z[:, 0] = np.clip(z[:, 0], -2.9, 2.9)
    z[:10, 0] = 3.5                       # 10 runs beyond 3 std on the first parameter
    flagged = np.zeros(N, bool)
    flagged[:4] = True                    # 4 of those flagged
    c = Calibration("dukf", "four-wheel", tuple("abcdef"), np.array(["p"] * N), z, z * 0.01, np.full((N, k), 0.01),
                    flagged, np.zeros(N, bool), np.zeros(N, int), 100, error=z, cov=np.broadcast_to(np.eye(k), (N, k, k)),
                    correlated=np.zeros(N, bool))
    each = c.confidently_wrong_each
    assert each[0] == pytest.approx(6 / N)
    np.testing.assert_allclose(each[1:], ((np.abs(z[:, 1:]) > 3) & ~flagged[:, None]).mean(axis=0))
    assert c.calibrated_beyond3_any == pytest.approx(1 - (1 - 2 * norm.sf(3.0)) ** k, rel=1e-9)
    assert c.calibrated_beyond3_any == pytest.approx(0.016, abs=0.0005)
    s = c.summary()
    assert s["confidently_wrong_rate_each"]["a"] == pytest.approx(6 / N)
    assert s["confidently_wrong_rate"] >= s["confidently_wrong_rate_each"]["a"]
