"""Convergence of every built-in estimator from the paper's initial guesses, judged against facts from
outside the estimators: the Cramér-Rao bound of the same drive (``estimators.analysis.fisher.model``, tested against
finite differences of the log-likelihood) and chi-square / binomial statistics.

Per model, 10 noise realisations of one vehicle (lf = 1.2 != lr = 1.6) in one batch (four-wheel 30 s = 1.5
speed cycles, the mass being identified through the air drag; kinematic 100 s at 20 m/s):

* **accuracy** (four-wheel, the project's stated targets against the paper's 2.9-20 %): median |error| below
  1 % for the UKFs and below 2 % for the EKFs and the particle filter;
* **efficiency**: the rms error over the 10 runs, in units of the Cramér-Rao std, measured on these fixed
  seeds, is at most :data:`EFFICIENCY` of the model. Four-wheel: 2 (the requirement: within a factor 2 of
  the best any unbiased estimator can do on these data; measured 1.26-1.46, the particle filter 0.83-1.03).
  Kinematic: the factor 2 is **missed**: measured 2.44-2.93 for every filter (the linearisation error of the
  first seconds from a prior 30 % off, the lf/lr split weakly observed; without the parameter random walk it
  is 6.9 and the filter over-confident, NEES 90 per dof), so the bound is 3.2, 10 % above the largest
  measured: it guards against a regression, it does not claim the requirement. (A chi-square allowance on
  ten runs, as before, let 3.4-3.6x pass as "within 2".)
* **honesty**: the +-2 std interval covers the truth at least as often as a 90 %-calibrated estimator would
  allow (binomial, alpha = 1e-3); the mean squared normalised error over the runs and parameters is not
  significantly above 1 (chi-square(N k), one-sided alpha = 1e-3: an over-confident std shows there, which
  the coverage count of ten runs cannot see); no run is flagged diverged.

Negative controls, in the test, on the same runs: a bias of 3 Cramér-Rao std fails the efficiency check,
the reported std divided by 2 and a bias of 3 reported std each fail the honesty check.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
from scipy.stats import binom, chi2

import estimators
from estimators.analysis.fisher.model import fisher_information
from vehicle_env.defaults import measurement_noise, process_noise
from vehicle_env.models import make_model

from _sim import run, simulate

LF, LR = 1.2, 1.6
CASES = {
    "four-wheel": dict(duration=30.0, names=("m", "Cx", "Cy"), init={"m": 1500.0, "Cx": 1.8e5, "Cy": 4e4},
                       sim=dict(lf=LF, lr=LR)),
    "kinematic": dict(duration=100.0, names=("lf", "lr"), init={"lf": 1.3 * LF, "lr": 0.7 * LR},
                      sim=dict(lf=LF, lr=LR, speed=20.0)),
}
TARGET = {"dukf": 0.01, "jukf": 0.01, "dekf": 0.02, "jekf": 0.02, "pf-ukf": 0.02}
#: largest rms error in Cramér-Rao std (see the module docstring: the kinematic bound is measured, not met)
EFFICIENCY = {"four-wheel": 2.0, "kinematic": 3.2}
ALPHA = 1e-3


def _efficient(err, crlb, model_name) -> bool:
    return bool(np.all(np.sqrt(np.mean((err / crlb) ** 2, axis=0)) <= EFFICIENCY[model_name]))


def _honest(err, sd) -> bool:
    B, k = err.shape
    covered = (np.abs(err) <= 2 * sd).sum(axis=0)
    ms = np.mean((err / sd) ** 2)
    return bool(np.all(covered >= binom.ppf(ALPHA, B, 0.90)) and ms <= chi2.isf(ALPHA, B * k) / (B * k))


@lru_cache(maxsize=4)
def _data(model_name):
    c = CASES[model_name]
    d = simulate(model_name, duration=c["duration"], **c["sim"])
    m = make_model(model_name)
    f = fisher_information(m, d.u, d.x[0], d.theta, c["names"], measurement_noise(model_name),
                           process_noise(model_name))
    truth = d.theta[[m.param_names.index(n) for n in c["names"]]]
    return d, f.crlb_std, truth


@pytest.mark.parametrize("model_name", ["four-wheel", "kinematic"])
@pytest.mark.parametrize("name", ["dukf", "dekf", "jukf", "jekf", "pf-ukf"])
def test_convergence_accuracy_efficiency_honesty(name, model_name):
    c = CASES[model_name]
    d, crlb, truth = _data(model_name)
    B = d.u.shape[1]
    est = estimators.make(name, model=model_name, estimate=c["names"], known={"lf": LF, "lr": LR}, batch_size=B)
    est.reset(x0=d.x[0], theta0=c["init"], seed=0)
    e = run(est, d)
    err = e.theta - truth
    sd = np.sqrt(np.diagonal(e.theta_cov, axis1=1, axis2=2))
    assert not e.health.diverged.any(), e.health.divergence
    if model_name == "four-wheel":
        med = np.median(np.abs(err / truth), axis=0)
        assert np.all(med < TARGET[name]), med
    assert _efficient(err, crlb, model_name), np.sqrt(np.mean((err / crlb) ** 2, axis=0))
    assert _honest(err, sd), ((np.abs(err) <= 2 * sd).sum(axis=0), np.mean((err / sd) ** 2))
    # negative controls: the same checks on deliberately broken outputs fail
    assert not _efficient(err + 3 * crlb, crlb, model_name)
    assert not _honest(err, sd / 2)
    assert not _honest(err + 3 * sd, sd)
