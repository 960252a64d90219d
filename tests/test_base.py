"""Base-class behaviour shared by every estimator: per-run known parameters, plausibility flag, registry."""

import numpy as np
import pytest

import estimators
from estimators.base import known_theta
from estimators.health import IMPLAUSIBLE, divergence_reasons
from estimators.experiments import runs


def test_per_run_known_parameters_equal_separate_runs():
    sim = runs.simulate("four-wheel", "sine-steer", None, seeds=2, duration=1.0)
    lf = np.array([1.4, 1.6])
    together = runs.estimate(sim, "dukf", known={"lf": lf, "lr": 1.5})
    for b in range(2):
        one = runs.Simulation(**{**sim.__dict__, "u": sim.u[:, b:b + 1], "z": sim.z[:, b:b + 1],
                                 "x": sim.x[:, b:b + 1], "x0": sim.x0[b:b + 1], "z0": sim.z0[b:b + 1],
                                 "terminated": sim.terminated[b:b + 1]})
        alone = runs.estimate(one, "dukf", known={"lf": float(lf[b]), "lr": 1.5})
        np.testing.assert_allclose(together.theta[:, b], alone.theta[:, 0], rtol=1e-12)


def test_known_theta_validates_each_run():
    rows = known_theta({"lf": [1.2, 1.4], "m": 1800.0}, ("lf", "lr", "m"), 2)
    np.testing.assert_allclose(rows, [[1.2, 1.5, 1800.0], [1.4, 1.5, 1800.0]])
    with pytest.raises(ValueError, match="'lf'.*run 1.*-1"):
        known_theta({"lf": [1.2, -1.0]}, ("lf", "lr"), 2)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        known_theta({"lf": [1.2, 1.3, 1.4]}, ("lf", "lr"), 2)
    with pytest.raises(ValueError, match="unknown parameter"):
        known_theta({"mass": 1.0}, ("lf", "lr"), 2)


def test_implausible_parameter_is_flagged_diverged():
    """A parameter that moved more than 4 prior standard deviations (log space) from its guess is flagged:
    with a 30 % prior (log std 0.29) a factor 4 away is 4.8 sigma, implausible under the user's own prior
    (the 100x-only rule let a 386 % error pass as healthy)."""
    est = estimators.make("jukf", model="four-wheel", batch_size=3)
    est.reset(x0=[20.0, 0.0, 0.0], theta0=[1700.0, 1.5e5, 5e4], theta_std0=[[0.3] * 3, [0.3] * 3, [3.0, 3.0, 3.0]])
    # push Cx of runs 1 and 2 a factor 4 away by hand and take one step
    est.phi = est.phi + np.array([[0.0, 0.0, 0.0], [0.0, np.log(4.0), 0.0], [0.0, np.log(4.0), 0.0]])
    e = est.step(np.zeros((3, 5)), np.tile([20.0, 0.0, 0.0], (3, 1)))
    assert e.health.diverged.tolist() == [False, True, False]       # run 2's prior is wide: 4x is 1.1 sigma
    assert e.health.divergence[1] & IMPLAUSIBLE
    assert "a parameter implausibly far from its prior" in divergence_reasons(e.health.divergence[1])


def test_unknown_estimator_lists_the_valid_ones():
    with pytest.raises(ValueError, match="kalman9000.*dukf"):
        estimators.make("kalman9000")


def test_plugin_registration_works_everywhere(capsys):
    """A registered third-party estimator runs through the same pipeline as a built-in."""
    from estimators.dual_ukf import DualUKF

    class MyFilter(DualUKF):
        name = "my-filter"

    estimators.register("my-filter", MyFilter, overwrite=True)
    assert "my-filter" in estimators.available()
    from estimators.cli import main

    assert main(["run", "--estimator", "my-filter", "--duration", "1", "--json"]) == 0
    assert '"estimator": "my-filter"' in capsys.readouterr().out


def test_entry_point_plugins_are_discovered(monkeypatch):
    """Estimators declared in the ``vehicle_estimation.estimators`` entry-point group are found by name."""
    from importlib.metadata import EntryPoint

    from estimators import registry

    ep = EntryPoint(name="plugin-dukf", value="estimators.dual_ukf:DualUKF", group=registry.ENTRY_POINT_GROUP)
    monkeypatch.setattr(registry, "entry_points", lambda group: [ep] if group == registry.ENTRY_POINT_GROUP else [])
    monkeypatch.setattr(registry, "_plugins_loaded", False)
    monkeypatch.setattr(registry, "_registered", {})
    assert "plugin-dukf" in registry.available()
    est = registry.make("plugin-dukf", model="kinematic", batch_size=3)
    assert est.B == 3 and est.param_names == ("lf", "lr")
