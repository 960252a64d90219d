"""Known constants with an uncertainty (``known={"CA": (mean, std)}``): the reported std covers the error.

Monte Carlo: 40 vehicles whose true air drag ``CA`` is drawn from the uncertainty the estimator is told
(log-normal, 10 %, around 0.55; the default car has 0.5); the Dual UKF estimates ``m, Cx, Cy``. Told
``CA = 0.55`` exactly, ``m`` inherits CA's error one to one (the dynamics see only CA/m) while the filter
reports ~0.6 %: its +-2 sigma covers few runs. Told ``(0.55, 0.055)`` it must cover them as often as it
says: at least the 0.1 % binomial quantile of 40 runs at 95.45 %.
"""

import numpy as np
import pytest
from scipy.stats import binom

from estimators.core.base import split_uncertain
from estimators.analysis import runs
from estimators.apps.experiments.paper import PAPER_GUESS

B = 40


@pytest.fixture(scope="module")
def sim():
    rng = np.random.default_rng(1)
    CA = 0.55 * np.exp(rng.normal(0.0, np.sqrt(np.log1p(0.1**2)), B))
    return runs.simulate("four-wheel", "multisine", true={"CA": CA}, seeds=B, duration=30.0)


def _coverage(sim, known):
    tr = runs.estimate(sim, "dukf", init=PAPER_GUESS, known={"lf": 1.5, "lr": 1.5, **known})
    i = tr.param_names.index("m")
    err = tr.theta[-1, :, i] - 1700.0
    return float(np.mean(np.abs(err) <= 2 * tr.theta_std[-1, :, i])), tr


def test_uncertain_CA_is_covered_and_exact_CA_is_not(sim):
    low = binom.ppf(1e-3, B, 0.9545) / B
    cov_told_exact, tr0 = _coverage(sim, {"CA": 0.55})
    cov_uncertain, tr = _coverage(sim, {"CA": (0.55, 0.055)})
    assert tr0.param_names == ("m", "Cx", "Cy") and tr.param_names == ("m", "Cx", "Cy", "CA")
    assert cov_uncertain >= low, cov_uncertain
    assert cov_told_exact < low, cov_told_exact                 # the audit's finding, reproduced
    # CA is not informed by the data (J derived: only CA/m is seen): its std stays near its prior's
    sd_CA = tr.theta_std[-1, :, 3] / tr.theta[-1, :, 3]
    assert np.all((sd_CA > 0.08) & (sd_CA < 0.11))
    assert not tr.diverged.any()


def test_uncertain_known_forms():
    plain, unc = split_uncertain({"CA": (0.55, 0.055), "lf": [1.4, 1.6], "J": (np.array([3000.0, 3500.0]), 300.0)},
                                 2, ("lf", "lr", "m", "Cx", "Cy", "CA", "J"))
    np.testing.assert_array_equal(unc["CA"][1], [0.055, 0.055])
    np.testing.assert_array_equal(unc["J"][0], [3000.0, 3500.0])
    assert plain["lf"] == [1.4, 1.6] and "lf" not in unc          # a list is per-run values, never (mean, std)
    with pytest.raises(ValueError, match=r"known\['CA'\] std must be positive.*0.0"):
        split_uncertain({"CA": (0.55, 0.0)}, 1, ("CA",))
    with pytest.raises(ValueError, match=r"\(mean, std\)"):
        split_uncertain({"CA": (0.55, 0.05, 1.0)}, 1, ("CA",))
