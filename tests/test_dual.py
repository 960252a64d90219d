"""Dual EKF / dual UKF: filterpy equivalence, consistency, convergence, batching and robustness."""

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter
from scipy.stats import chi2

import estimators
from estimators.core.base import SwitchOff
from vehicle_env.defaults import measurement_noise, process_noise
from vehicle_env.params import VehicleParams

from _sim import run, simulate

from estimators.apps.experiments.paper import PAPER_GUESS  # the paper's initial guess (section III.C)
TRUE_FW = np.array([1700.0, 1.5e5, 5e4])
CASES = [("four-wheel", "full-state"), ("four-wheel", "imu"), ("kinematic", "full-state")]
TINY = 1e-10     # relative prior std that makes the parameters effectively known


def _known_state_filter(name, model_name, sensor, B=1, **kw):
    """A dual filter whose parameter filter cannot move: no random walk, prior std 1e-10 (relative)."""
    est = estimators.make(name, model=model_name, sensor=sensor, batch_size=B, param_noise=0.0, **kw)
    return est


@pytest.mark.parametrize("model_name,sensor", CASES)
def test_dukf_state_filter_reproduces_filterpy_ukf(model_name, sensor):
    """With known parameters the state UKF == filterpy's UnscentedKalmanFilter (same points, Q, R, fx, hx)."""
    d = simulate(model_name, sensor=sensor, duration=1.0 if model_name == "four-wheel" else 5.0)
    est = _known_state_filter("dukf", model_name, sensor, alpha=0.5, beta=2.0, kappa=0.0)
    m = est.model
    theta = d.theta
    x0, P0 = d.x[0, 0] + 0.05, 0.3 * np.ones(m.nx)
    est.reset(x0=x0, x_std0=P0, theta0=theta[est._est_idx], theta_std0=TINY)
    f = UnscentedKalmanFilter(m.nx, m.nz, m.dt, hx=lambda x, u: m.measure(x, u, theta),
                              fx=lambda x, dt, u: m.step(x, u, theta), points=MerweScaledSigmaPoints(m.nx, 0.5, 2.0, 0.0))
    f.x, f.P = x0.copy(), np.diag(P0**2)
    f.Q = np.diag(process_noise(model_name) ** 2)
    f.R = np.diag(measurement_noise(model_name, sensor) ** 2)
    for k in range(d.u.shape[0]):
        e = est.step(d.u[k, :1], d.z[k, :1])
        f.predict(u=d.u[k, 0])
        f.update(d.z[k, 0], u=d.u[k, 0])
        # parameters move by ~1e-20 relative (prior variance 1e-20): far below the 1e-9 tolerance
        np.testing.assert_allclose(e.x[0], f.x, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(e.P[0], f.P, rtol=1e-9, atol=1e-14)
        np.testing.assert_allclose(e.health.nis[0], f.y @ f.SI @ f.y, rtol=1e-8)


@pytest.mark.parametrize("model_name,sensor", CASES)
def test_dekf_state_filter_reproduces_filterpy_ekf(model_name, sensor):
    """With known parameters the state EKF == filterpy's ExtendedKalmanFilter (F = step_jac, H = measure_jac)."""
    d = simulate(model_name, sensor=sensor, duration=1.0 if model_name == "four-wheel" else 5.0)
    est = _known_state_filter("dekf", model_name, sensor)
    m, theta = est.model, d.theta
    x0, P0 = d.x[0, 0] - 0.05, 0.3 * np.ones(m.nx)
    est.reset(x0=x0, x_std0=P0, theta0=theta[est._est_idx], theta_std0=TINY)
    f = ExtendedKalmanFilter(m.nx, m.nz)
    f.x, f.P = x0.copy(), np.diag(P0**2)
    f.Q = np.diag(process_noise(model_name) ** 2)
    f.R = np.diag(measurement_noise(model_name, sensor) ** 2)
    for k in range(d.u.shape[0]):
        u = d.u[k, 0]
        e = est.step(d.u[k, :1], d.z[k, :1])
        _, f.F, _ = m.step_jac(f.x, u, theta)
        f.predict_x = lambda u_=0, _u=u: setattr(f, "x", m.step(f.x, _u, theta))
        f.predict()
        f.update(d.z[k, 0], HJacobian=lambda s, _u=u: m.measure_jac(s, _u, theta)[1],
                 Hx=lambda s, _u=u: m.measure(s, _u, theta))
        np.testing.assert_allclose(e.x[0], f.x, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(e.P[0], f.P, rtol=1e-9, atol=1e-14)


@pytest.mark.parametrize("name", ["dukf", "dekf"])
@pytest.mark.parametrize("model_name", ["four-wheel", "kinematic"])
def test_state_filter_nees_nis_inside_chi2_bounds(name, model_name):
    """True parameters: the state filter is consistent (Bar-Shalom's ANEES / ANIS test).

    At every step the NEES averaged over N = 10 independent runs is chi2(N nx) / N distributed
    for a consistent filter; its two-sided 95 % interval should hold at ~95 % of the steps.
    Successive steps are correlated, so the fraction is itself noisy: we require >= 85 %, and
    the time average of the ANEES must lie in the interval of N*T/tau independent samples with
    a generous correlation time tau of 50 steps.
    """
    N = 10
    d = simulate(model_name, duration=10.0 if model_name == "four-wheel" else 50.0)
    est = estimators.make(name, model=model_name, batch_size=N, param_noise=0.0)
    m = est.model
    P0 = np.sqrt(np.diag(est.Q[0])) * 10.0
    x0 = d.x[0] + np.random.default_rng(7).standard_normal((N, m.nx)) * P0      # x0 ~ N(truth, P0)
    est.reset(x0=x0, x_std0=P0, theta0=d.theta[est._est_idx], theta_std0=TINY)
    T = d.u.shape[0]
    nees, nis = np.empty((T, N)), np.empty((T, N))
    for k in range(T):
        e = est.step(d.u[k], d.z[k])
        err = d.x[k + 1] - e.x
        nees[k] = np.einsum("bi,bi->b", err, np.linalg.solve(e.P, err[..., None])[..., 0])
        nis[k] = e.health.nis
    for val, dof in ((nees, m.nx), (nis, m.nz)):
        lo, hi = chi2.ppf([0.025, 0.975], N * dof) / N
        avg = val.mean(axis=1)
        inside = np.mean((avg >= lo) & (avg <= hi))
        assert inside >= 0.85, (dof, inside, avg.mean())
        n_eff = N * T / 50
        lo_t, hi_t = chi2.ppf([0.025, 0.975], n_eff * dof) / n_eff
        assert lo_t <= avg.mean() <= hi_t, (dof, avg.mean(), lo_t, hi_t)


@pytest.mark.parametrize("model_name,sensor,duration", [("kinematic", "full-state", 20.0), ("four-wheel", "imu", 1.0)])
def test_dekf_equals_filterpy_ekf_on_augmented_state(model_name, sensor, duration):
    """With the cross covariance the dual EKF is the exact two-filter factorisation of the joint EKF.

    Oracle: filterpy's ExtendedKalmanFilter on ``a = [x, log theta]``, ``F_a = [[F, G diag(theta)], [0, I]]``,
    ``H_a = [H_x, H_theta diag(theta)]``; the parameter random walk comes first (Algorithms 1 and 2:
    ``phi^- = phi + w``, then ``x^- = f(x, phi^-)``), i.e. ``Q_a = F_a blockdiag(0, q_p) F_a^T + blockdiag(Q, 0)``.
    From 30 % off, with the default random walk and its decay; the imu sensor has ``H_theta != 0``.
    """
    d = simulate(model_name, sensor=sensor, duration=duration)
    est = estimators.make("dekf", model=model_name, sensor=sensor)
    m, idx, nx, k = est.model, est._est_idx, est.model.nx, est.k
    th0 = d.theta[idx] * np.where(np.arange(k) % 2 == 0, 1.3, 0.7)
    e = est.reset(x0=d.x[0, 0], x_std0=0.3, theta0=th0)

    def full(phi):
        th = d.theta.copy()
        th[idx] = np.exp(phi)
        return th

    f = ExtendedKalmanFilter(nx + k, m.nz)
    f.x = np.concatenate([d.x[0, 0], np.log(th0)])
    f.P = np.zeros((nx + k, nx + k))
    f.P[:nx, :nx], f.P[nx:, nx:] = e.P[0], est.Pphi[0]
    f.R = np.diag(measurement_noise(model_name, sensor) ** 2)
    Q = np.diag(process_noise(model_name) ** 2)
    for t in range(d.u.shape[0]):
        u = d.u[t, 0]
        th = full(f.x[nx:])
        _, F, G = m.step_jac(f.x[:nx], u, th)
        f.F = np.eye(nx + k)
        f.F[:nx, :nx], f.F[:nx, nx:] = F, G[:, idx] * th[idx]
        Qrw = np.zeros((nx + k, nx + k))
        Qrw[nx:, nx:] = np.diag(est._qp[0])
        f.Q = f.F @ Qrw @ f.F.T
        f.Q[:nx, :nx] += Q
        f.predict_x = lambda u_=0, _u=u: setattr(f, "x", np.concatenate([m.step(f.x[:nx], _u, full(f.x[nx:])),
                                                                         f.x[nx:]]))
        f.predict()

        def HJ(s, _u=u):
            _, Hx, Ht = m.measure_jac(s[:nx], _u, full(s[nx:]))
            return np.concatenate([Hx, Ht[:, idx] * np.exp(s[nx:])], axis=1)

        f.update(d.z[t, 0], HJacobian=HJ, Hx=lambda s, _u=u: m.measure(s[:nx], _u, full(s[nx:])))
        e = est.step(d.u[t, :1], d.z[t, :1])
        # the same algebra in another order (two gains + re-anchoring vs one augmented gain): round-off only
        # (measured max relative deviations ~1e-13)
        np.testing.assert_allclose(e.x[0], f.x[:nx], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(np.log(e.theta[0]), f.x[nx:], rtol=0, atol=1e-10)
        np.testing.assert_allclose(e.P[0], f.P[:nx, :nx], rtol=1e-7, atol=1e-9 * np.abs(f.P[:nx, :nx]).max())
        np.testing.assert_allclose(est.Pphi[0], f.P[nx:, nx:], rtol=1e-7, atol=1e-9 * np.abs(f.P[nx:, nx:]).max())
        np.testing.assert_allclose(e.health.nis[0], f.y @ f.SI @ f.y, rtol=1e-7)
    assert np.abs(e.theta[0] / th0 - 1).max() > 0.01          # and the parameters did move


# --------------------------------------------------------------------------- batching
@pytest.mark.parametrize("name", ["dukf", "dekf"])
@pytest.mark.parametrize("model_name,sensor", CASES)
def test_batch_equals_one_by_one(name, model_name, sensor):
    d = simulate(model_name, sensor=sensor, duration=0.5 if model_name == "four-wheel" else 5.0)
    B = 3
    th0 = d.theta[None, :] * np.array([[1.0], [1.2], [0.8]])
    est = estimators.make(name, model=model_name, sensor=sensor, batch_size=B)
    idx = est._est_idx
    std0 = np.array([0.3, 0.2, 0.4])[:, None] * np.ones(len(idx))
    est.reset(x0=d.x[0, :B] + 0.1, theta0=th0[:, idx], theta_std0=std0)
    eb = run(est, type(d)(d.u[:, :B], d.z[:, :B], d.x[:, :B], d.theta), keep=True)
    for b in range(B):
        one = estimators.make(name, model=model_name, sensor=sensor, batch_size=1)
        one.reset(x0=d.x[0, b] + 0.1, theta0=th0[b, idx], theta_std0=std0[b])
        for k in range(d.u.shape[0]):
            e1 = one.step(d.u[k, b], d.z[k, b])
            for a, c in ((eb[k].x[b], e1.x[0]), (eb[k].P[b], e1.P[0]), (eb[k].theta[b], e1.theta[0]),
                         (eb[k].theta_cov[b], e1.theta_cov[0])):
                np.testing.assert_allclose(a, c, rtol=1e-12, atol=1e-12 * np.abs(c).max())


# --------------------------------------------------------------------------- robustness
@pytest.mark.parametrize("name", ["dukf", "dekf"])
def test_missing_channel_counted_and_used(name):
    d = simulate("four-wheel", duration=1.0)
    full = estimators.make(name, batch_size=2)
    full.reset(x0=d.x[0, :2], theta0=PAPER_GUESS)
    miss = estimators.make(name, batch_size=2)
    miss.reset(x0=d.x[0, :2], theta0=PAPER_GUESS)
    for k in range(d.u.shape[0]):
        z = d.z[k, :2].copy()
        z[0, 1] = np.nan                      # run 0 never sees vy
        e = miss.step(d.u[k, :2], z)
        f = full.step(d.u[k, :2], d.z[k, :2])
    assert e.health.missing.tolist() == [d.u.shape[0], 0]
    assert e.health.dof.tolist() == [2, 3]
    assert np.all(np.isfinite(e.x)) and np.all(np.isfinite(e.theta))
    np.testing.assert_allclose(e.x[1], f.x[1], rtol=1e-12)          # run 1 unaffected
    # without vy measurements run 0's vy is less certain than with them
    assert e.P[0, 1, 1] > 1.05 * f.P[0, 1, 1]


@pytest.mark.parametrize("name", ["dukf", "dekf"])
def test_dual_missing_channel_equals_reduced_sensor_linear(name):
    """All-NaN channel: equals the filter on a model without that channel (kinematic: state-only via TINY)."""
    d = simulate("kinematic", duration=3.0)
    est = estimators.make(name, model="kinematic", param_noise=0.0)
    est.reset(x0=d.x[0, 0], x_std0=0.5, theta0=d.theta, theta_std0=TINY)
    # analytic reference: the EKF/UKF with the psi row removed, by filterpy
    m, theta = est.model, d.theta
    keep = [0, 1, 3]
    R = np.diag(measurement_noise("kinematic")[keep] ** 2)
    if name == "dukf":
        f = UnscentedKalmanFilter(4, 3, m.dt, hx=lambda x: x[keep], fx=lambda x, dt, u: m.step(x, u, theta),
                                  points=MerweScaledSigmaPoints(4, 1.0, 2.0, 0.0))
    else:
        f = ExtendedKalmanFilter(4, 3)
    f.x, f.P, f.Q, f.R = d.x[0, 0].copy(), 0.25 * np.eye(4), np.diag(process_noise("kinematic") ** 2), R
    for k in range(d.u.shape[0]):
        z = d.z[k, 0].copy()
        z[2] = np.nan
        e = est.step(d.u[k, 0], z)
        u = d.u[k, 0]
        if name == "dukf":
            f.predict(u=u)
            f.update(d.z[k, 0, keep])
        else:
            _, f.F, _ = m.step_jac(f.x, u, theta)
            f.predict_x = lambda u_=0, _u=u: setattr(f, "x", m.step(f.x, _u, theta))
            f.predict()
            f.update(d.z[k, 0, keep], HJacobian=lambda s: np.eye(4)[keep], Hx=lambda s: s[keep])
        np.testing.assert_allclose(e.x[0], f.x, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(e.P[0], f.P, rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("name", ["dukf", "dekf"])
def test_covariance_repair_counted(name):
    est = estimators.make(name, batch_size=2)
    bad = np.diag([1.0, 1.0, 1.0])
    bad[0, 1] = bad[1, 0] = 2.0           # symmetric, indefinite (eigenvalue -1)
    est.reset(theta0=PAPER_GUESS)
    with pytest.raises(ValueError, match="P0 must be positive definite"):   # bad input is refused ...
        est.reset(P0=np.stack([np.eye(3), bad]), theta0=PAPER_GUESS)
    est.P = np.stack([np.eye(3), bad])                                     # ... a bad belief is repaired
    e = est.step(np.tile([0.01, 0.01, 0, 0, 0.01], (2, 1)), np.tile([20.0, 0.0, 0.0], (2, 1)))
    assert e.health.repairs.tolist()[0] == 0 and e.health.repairs.tolist()[1] >= 1
    assert np.all(np.linalg.eigvalsh(e.P) > 0)
    assert not e.health.diverged.any()


@pytest.mark.parametrize("name", ["dukf", "dekf"])
def test_absurd_data_flags_divergence_without_nan(name):
    d = simulate("four-wheel", duration=3.0)
    est = estimators.make(name, batch_size=2)
    est.reset(x0=d.x[0, :2], theta0=PAPER_GUESS)
    for k in range(d.u.shape[0]):
        z = d.z[k, :2].copy()
        if k >= 50:
            z[0] = [1e150, -1e150, 1e150]      # absurd observations for run 0
        e = est.step(d.u[k, :2], z)
        assert np.all(np.isfinite(e.x)) and np.all(np.isfinite(e.P))
        assert np.all(np.isfinite(e.theta))
    assert e.health.diverged.tolist() == [True, False]


@pytest.mark.parametrize("name", ["dukf", "dekf"])
def test_large_bad_data_in_one_run_is_flagged_and_leaves_the_other_alone(name):
    """Run 1 gets nonsense (its measurements x -30): its parameters stay finite and positive (log space), its
    health says it is not fine, and run 0 is exactly what it is filtered alone (nothing leaks across runs)."""
    d = simulate("kinematic", duration=20.0)
    est = estimators.make(name, model="kinematic", batch_size=2)
    est.reset(x0=d.x[0, :2])
    z = d.z[:, :2] * np.array([1.0, -30.0])[None, :, None]        # run 1: nonsense, large
    e = run(est, type(d)(d.u[:, :2], z, d.x[:, :2], d.theta))
    assert np.all(np.isfinite(e.theta)) and np.all(e.theta > 0)
    h = e.health
    assert h.diverged[1] or h.inconsistent[1] or h.rejected[1] > 0, h
    assert not (h.diverged[0] or h.inconsistent[0]), h
    alone = estimators.make(name, model="kinematic", batch_size=1)
    alone.reset(x0=d.x[0, :1])
    a = run(alone, type(d)(d.u[:, :1], z[:, :1], d.x[:, :1], d.theta))
    np.testing.assert_allclose(e.theta[0], a.theta[0], rtol=1e-9)
    np.testing.assert_allclose(e.theta_cov[0], a.theta_cov[0], rtol=1e-9)


@pytest.mark.parametrize("name", ["dukf", "dekf"])
def test_switch_off_freezes_parameters(name):
    d = simulate("four-wheel", duration=30.0)
    est = estimators.make(name, batch_size=4, switch_off=SwitchOff(rel_std=0.02, hold=2.0))
    est.reset(x0=d.x[0, :4], theta0=PAPER_GUESS)
    hist = run(est, type(d)(d.u[:, :4], d.z[:, :4], d.x[:, :4], d.theta), keep=True)
    last = hist[-1]
    assert np.all(~last.health.param_filter_on)
    t_off = last.health.switch_off_time
    assert np.all(np.isfinite(t_off)) and np.all(t_off < 30.0)
    for b in range(4):
        k_off = int(round(t_off[b] / est.model.dt)) - 1
        frozen = np.array([h.theta[b] for h in hist[k_off:]])
        assert np.all(frozen == frozen[0])
        covs = np.array([h.theta_cov[b] for h in hist[k_off:]])
        assert np.all(covs == covs[0])
    assert np.all(np.isfinite(last.x))


@pytest.mark.parametrize("name", ["dukf", "dekf"])
def test_bad_inputs_raise(name):
    with pytest.raises(ValueError, match="cannot estimate"):
        estimators.make(name, estimate=("m", "mass"))
    with pytest.raises(ValueError, match="cannot estimate"):
        estimators.make(name, model="kinematic", estimate=("m",))
    est = estimators.make(name, batch_size=2)
    with pytest.raises(ValueError, match="'m'"):
        est.reset(theta0={"m": -1.0, "Cx": 1e5, "Cy": 4e4})
    with pytest.raises(ValueError, match="theta0"):
        est.reset(theta0=[1.0, 2.0])
    est.reset()
    with pytest.raises(ValueError, match="u must have shape"):
        est.step(np.zeros((2, 4)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="z must have shape"):
        est.step(np.zeros((2, 5)), np.zeros((3, 3)))
    with pytest.raises(ValueError):
        estimators.make(name, param_innovation="nope")
    if name == "dukf":
        with pytest.raises(ValueError, match="kind"):
            estimators.make(name, sigma_kind="spherical")


@pytest.mark.parametrize("name", ["dukf", "dekf"])
@pytest.mark.parametrize("estimate", [("m",), ("Cy",), ("lf", "lr"), ("lf", "lr", "m", "Cx", "Cy")])
def test_any_parameter_subset_runs(name, estimate):
    d = simulate("four-wheel", duration=2.0)
    est = estimators.make(name, estimate=estimate, batch_size=2)
    e = est.reset(x0=d.x[0, :2])
    assert e.param_names == estimate and e.theta.shape == (2, len(estimate))
    e = run(est, type(d)(d.u[:, :2], d.z[:, :2], d.x[:, :2], d.theta))
    assert np.all(np.isfinite(e.theta)) and not e.health.diverged.any()
    assert set(e.params) == set(estimate)


def test_julier_points_selectable():
    d = simulate("kinematic", duration=5.0)
    est = estimators.make("dukf", model="kinematic", sigma_kind="julier", kappa=0.0, param_sigma_kind="julier",
                          param_kappa=1.0)
    assert est.wx.scale == 4.0 and est.wp.scale == 3.0
    est.reset(x0=d.x[0, 0])
    e = run(est, type(d)(d.u[:, :1], d.z[:, :1], d.x[:, :1], d.theta))
    assert np.all(np.isfinite(e.theta))


def test_cross_covariance_needs_recurrent():
    for name in ("dukf", "dekf"):
        with pytest.raises(ValueError, match="cross_covariance"):
            estimators.make(name, recurrent=False, cross_covariance=True)
        assert not estimators.make(name, recurrent=False).cross
        assert estimators.make(name).cross
