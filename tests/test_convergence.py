"""Convergence of every built-in estimator from the paper's initial guesses, judged against facts from
outside the estimators: the Cramér-Rao bound of the same drive (``estimators.fisher``, tested against
finite differences of the log-likelihood) and chi-square / binomial statistics.

Per model, 10 noise realisations of one vehicle (lf = 1.2 != lr = 1.6) in one batch (four-wheel 30 s = 1.5
speed cycles, the mass being identified through the air drag; kinematic 100 s at 20 m/s):

* **accuracy** (four-wheel, the project's stated targets against the paper's 2.9-20 %): median |error| below
  1 % for the UKFs and below 2 % for the EKFs and the particle filter;
* **efficiency**: the rms error over the runs, in units of the Cramér-Rao std, is not significantly above 2
  (requirement: within a factor 2 of the best any unbiased estimator can do on these data; tested with the
  chi-square(N) sampling distribution of a mean of N squared normalised errors, one-sided alpha = 1e-3);
* **honesty**: the +-2 std interval covers the truth at least as often as a 90 %-calibrated estimator would
  allow (binomial, alpha = 1e-3), and no run is flagged diverged.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
from scipy.stats import binom, chi2

import estimators
from estimators.fisher import fisher_information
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
EFFICIENCY = 2.0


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
    # efficiency: mean of (err / crlb)^2 over B runs ~ r^2 chi2(B) / B for an estimator r times the bound
    ms = np.mean((err / crlb) ** 2, axis=0)
    limit = EFFICIENCY**2 * chi2.ppf(1 - 1e-3, B) / B
    assert np.all(ms <= limit), (np.sqrt(ms), np.sqrt(limit))
    # honesty: covered at least as often as a 90 %-calibrated estimator allows
    covered = (np.abs(err) <= 2 * sd).sum(axis=0)
    assert np.all(covered >= binom.ppf(1e-3, B, 0.90)), (covered, err / sd)
