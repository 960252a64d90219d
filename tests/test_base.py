"""Base-class behaviour shared by every estimator: per-run known parameters, plausibility flag, registry."""

import numpy as np
import pytest

import estimators
from estimators.core.base import known_theta
from estimators.core.health import IMPLAUSIBLE, divergence_reasons
from estimators.analysis import runs
from vehicle_env.params import DEFAULT_PARAMS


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


FW_NAMES = ("lf", "lr", "m", "Cx", "Cy", "CA", "J")


def test_known_fills_CA_and_J_and_a_missing_J_is_derived():
    rows = known_theta({"CA": 0.6, "J": [3000.0, np.nan]}, FW_NAMES, 2)
    np.testing.assert_array_equal(rows[:, 5], [0.6, 0.6])
    np.testing.assert_array_equal(rows[:, 6], [3000.0, np.nan])             # NaN: derived in run 1
    for known in (None, {}, {"m": 1600.0}, {"J": None}):
        assert np.isnan(known_theta(known, FW_NAMES, 2)[:, 6]).all()       # J absent = derived
        assert (known_theta(known, FW_NAMES, 2)[:, 5] == 0.5).all()       # CA: the default vehicle's
    with pytest.raises(ValueError, match="'J'.*run 1.*-3"):
        known_theta({"J": [3000.0, -3.0]}, FW_NAMES, 2)
    with pytest.raises(ValueError, match="'CA'.*0"):
        known_theta({"CA": 0.0}, FW_NAMES, 2)


def test_estimated_CA_and_J_go_into_theta_and_an_estimated_J_is_independent_of_m():
    est = estimators.make("dekf", estimate=("m", "CA", "J"), known={"J": 3000.0}, batch_size=2)
    e = est.reset(theta0={"m": 1600.0, "CA": 0.6})
    np.testing.assert_allclose(e.params["J"], 3825.0)                       # default guess: the default inertia
    phi = np.log([[1600.0, 0.6, 3500.0], [2000.0, 0.6, 3500.0]])
    th = est.full_theta(phi)
    np.testing.assert_allclose(th[:, 5], 0.6)
    np.testing.assert_allclose(th[:, 6], 3500.0)                            # the same J whatever m
    np.testing.assert_allclose(th[:, 2], [1600.0, 2000.0])
    # the model sees it: r_dot = N / J with the estimated J, not ((lf + lr) / 2)^2 m
    x, u = np.array([[20.0, 0.3, 0.1]] * 2), np.array([[0.01, 0.01, 0, 0, 0.05]] * 2)
    f = est.model.ode(x, u, th)
    np.testing.assert_allclose(f[0, 2], f[1, 2], rtol=1e-14)
    assert abs(f[0, 1] - f[1, 1]) > 1e-3 * abs(f[0, 1])                     # while vy_dot does see m


def test_CA_and_J_are_no_longer_model_or_estimator_constants():
    from vehicle_env.models import make_model

    with pytest.raises(TypeError, match="known="):
        make_model("four-wheel", CA=0.5)
    with pytest.raises(TypeError, match="known="):
        estimators.make("dukf", J=3000.0)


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
    from estimators.filters.dual.ukf import DualUKF

    class MyFilter(DualUKF):
        name = "my-filter"

    estimators.register("my-filter", MyFilter, overwrite=True)
    assert "my-filter" in estimators.available()
    from estimators.apps.cli import main

    assert main(["run", "--estimator", "my-filter", "--duration", "1", "--json"]) == 0
    assert '"estimator": "my-filter"' in capsys.readouterr().out


def test_entry_point_plugins_are_discovered(monkeypatch):
    """Estimators declared in the ``vehicle_estimation.estimators`` entry-point group are found by name."""
    from importlib.metadata import EntryPoint

    from estimators.core import registry

    ep = EntryPoint(name="plugin-dukf", value="estimators.filters.dual.ukf:DualUKF", group=registry.ENTRY_POINT_GROUP)
    monkeypatch.setattr(registry, "entry_points", lambda group: [ep] if group == registry.ENTRY_POINT_GROUP else [])
    monkeypatch.setattr(registry, "_plugins_loaded", False)
    monkeypatch.setattr(registry, "_registered", {})
    assert "plugin-dukf" in registry.available()
    est = registry.make("plugin-dukf", model="kinematic", batch_size=3)
    assert est.B == 3 and est.param_names == ("lf", "lr")


def test_the_estimator_reports_the_prior_it_used():
    """``prior_used``: the means and relative stds the reset started from, per run and by name; a partial reset
    changes its runs only; a parameter known with an uncertainty has the known mean and std as its prior."""
    est = estimators.make("dukf", model="four-wheel", batch_size=3, known={"CA": (0.5, 0.05)}, backend="numpy")
    assert est.prior_used is None
    est.reset(theta0={"m": np.array([1400.0, 1500.0, 1600.0])}, theta_std0=0.2)
    p = est.prior_used
    assert p.names == ("m", "Cx", "Cy", "CA")
    np.testing.assert_array_equal(p.theta0[:, 0], [1400.0, 1500.0, 1600.0])
    np.testing.assert_array_equal(p.theta0[:, 1], DEFAULT_PARAMS.Cx)
    np.testing.assert_allclose(p.theta0[:, 3], 0.5)
    np.testing.assert_allclose(p.theta_std0[:, :3], 0.2)
    np.testing.assert_allclose(p.theta_std0[:, 3], 0.1)              # 0.05 / 0.5: relative to the mean
    est.reset(theta0={"m": 2000.0}, rows=[1])
    np.testing.assert_array_equal(est.prior_used.theta0[:, 0], [1400.0, 2000.0, 1600.0])
    assert est.prior_used.means(1)["m"] == 2000.0
    # the log-space prior the filter starts from is the one reported
    np.testing.assert_allclose(est.phi[:, 0], np.log(est.prior_used.theta0[:, 0]))
