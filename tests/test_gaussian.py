"""Batched Gaussian building blocks against filterpy and the analytic Kalman filter."""

import numpy as np
import pytest
from filterpy.kalman import (ExtendedKalmanFilter, JulierSigmaPoints, MerweScaledSigmaPoints,
                             UnscentedKalmanFilter)

from estimators.filters.gaussian import (ekf_condition_on, ekf_predict, kalman_condition, sigma_points, sigma_weights,
                                         ukf_condition_on, ukf_predict, unscented_transform)
from vehicle_env.defaults import measurement_noise, process_noise
from vehicle_env.models import make_model
from vehicle_env.params import DEFAULT_PARAMS

from _sim import simulate

rng = np.random.default_rng(1)


def _spd(B, n):
    A = rng.normal(size=(B, n, n))
    return A @ np.swapaxes(A, -1, -2) + 0.5 * np.eye(n)


@pytest.mark.parametrize("kind,fp", [
    ("merwe", lambda n: MerweScaledSigmaPoints(n, alpha=0.3, beta=2.0, kappa=1.0)),
    ("merwe", lambda n: MerweScaledSigmaPoints(n, alpha=1.0, beta=2.0, kappa=0.0)),
    ("julier", lambda n: JulierSigmaPoints(n, kappa=0.5)),
])
def test_sigma_points_match_filterpy(kind, fp):
    n, B = 4, 5
    ref = fp(n)
    w = sigma_weights(n, kind, alpha=getattr(ref, "alpha", 1.0), beta=getattr(ref, "beta", 2.0), kappa=ref.kappa)
    x, P = rng.normal(size=(B, n)), _spd(B, n)
    pts = sigma_points(x, P, w)
    assert pts.shape == (B, 2 * n + 1, n)
    for b in range(B):
        # rounding only: filterpy uses scipy's upper Cholesky of the same matrix
        np.testing.assert_allclose(pts[b], ref.sigma_points(x[b], P[b]), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(w.Wm, ref.Wm)
    np.testing.assert_array_equal(w.Wc, ref.Wc)
    # the unscented transform of the identity reproduces (x, P)
    mean, cov = unscented_transform(pts, w)
    np.testing.assert_allclose(mean, x, atol=1e-12)
    np.testing.assert_allclose(cov, P, atol=1e-12)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 7, 10])
@pytest.mark.parametrize("kind,alpha,beta,kappa", [("merwe", 1.0, 2.0, 0.0), ("merwe", 0.3, 2.0, 1.0),
                                                   ("merwe", 1e-3, 0.0, 3.0), ("merwe", 0.5, 2.5, -0.5),
                                                   ("julier", 1.0, 2.0, 0.5), ("julier", 1.0, 2.0, 3.0)])
def test_sigma_weights_are_filterpys_to_the_bit(n, kind, alpha, beta, kappa):
    # the weights are computed with filterpy's expressions (its classes import scipy.stats): the same numbers
    ref = (MerweScaledSigmaPoints(n, alpha=alpha, beta=beta, kappa=kappa) if kind == "merwe"
           else JulierSigmaPoints(n, kappa=kappa))
    w = sigma_weights(n, kind, alpha=alpha, beta=beta, kappa=kappa)
    assert w.Wm.tobytes() == np.asarray(ref.Wm, float).tobytes()
    assert w.Wc.tobytes() == np.asarray(ref.Wc, float).tobytes()


def test_bad_sigma_settings_raise():
    with pytest.raises(ValueError, match="kind"):
        sigma_weights(3, "cubature")
    with pytest.raises(ValueError, match="alpha"):
        sigma_weights(3, "merwe", alpha=0.0)
    with pytest.raises(ValueError, match="kappa"):
        sigma_weights(3, "julier", kappa=-3.0)


CASES = [("four-wheel", "full-state"), ("four-wheel", "imu"), ("kinematic", "full-state")]


def _case(model_name, sensor):
    """The model, its simulated data (1 s four-wheel, 5 s kinematic), the default vehicle's theta and the default
    process and measurement noise covariances."""
    model = make_model(model_name, sensor=sensor)
    d = simulate(model_name, sensor=sensor, duration=1.0 if model_name == "four-wheel" else 5.0)
    Q = np.diag(process_noise(model_name) ** 2)
    R = np.diag(measurement_noise(model_name, sensor) ** 2)
    return model, d, model.theta_from(DEFAULT_PARAMS), Q, R


@pytest.mark.parametrize("model_name,sensor", CASES)
def test_ukf_functions_reproduce_filterpy(model_name, sensor):
    """Our batched predict/condition_on == filterpy's UnscentedKalmanFilter, step by step, to 1e-9."""
    model, d, theta, Q, R = _case(model_name, sensor)
    nx, nz = model.nx, model.nz
    w = sigma_weights(nx, "merwe", alpha=0.5, beta=2.0, kappa=0.0)
    B = 2
    ref = []
    for b in range(B):
        f = UnscentedKalmanFilter(nx, nz, model.dt, hx=lambda x, u: model.measure(x, u, theta),
                                  fx=lambda x, dt, u: model.step(x, u, theta),
                                  points=MerweScaledSigmaPoints(nx, 0.5, 2.0, 0.0))
        f.x, f.P, f.Q, f.R = d.x[0, b] + 0.05, np.eye(nx) * 0.1, Q.copy(), R.copy()
        ref.append(f)
    x = np.stack([f.x for f in ref])
    P = np.stack([f.P for f in ref])
    Qb, Rb = np.broadcast_to(Q, (B, nx, nx)), np.broadcast_to(R, (B, nz, nz))
    observed = np.ones((B, nz), bool)
    for k in range(d.u.shape[0]):
        u = d.u[k, :B]
        x, P, sig = ukf_predict(x, P, lambda s: model.step(s, u[:, None], theta), Qb, w)
        x, P, nis, _ = ukf_condition_on(x, P, sig, lambda s: model.measure(s, u[:, None], theta), d.z[k, :B], Rb,
                                        observed, w)
        for b, f in enumerate(ref):
            f.predict(u=u[b])
            f.update(d.z[k, b], u=u[b])
            np.testing.assert_allclose(x[b], f.x, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(P[b], f.P, rtol=1e-9, atol=1e-14)
            np.testing.assert_allclose(nis[b], f.y @ f.SI @ f.y, rtol=1e-9)


@pytest.mark.parametrize("model_name,sensor", CASES)
def test_ekf_functions_reproduce_filterpy(model_name, sensor):
    """EKF predict (F from step_jac) / condition_on (H from measure_jac) == filterpy's ExtendedKalmanFilter."""
    model, d, theta, Q, R = _case(model_name, sensor)
    nx, nz = model.nx, model.nz
    f = ExtendedKalmanFilter(nx, nz)
    f.x, f.P, f.Q, f.R = d.x[0, 0] - 0.05, np.eye(nx) * 0.1, Q.copy(), R.copy()
    x, P = f.x[None].copy(), f.P[None].copy()
    for k in range(d.u.shape[0]):
        u = d.u[k, :1]
        xn, F, _ = model.step_jac(x, u, theta)
        x, P = ekf_predict(xn, P, F, Q[None])
        zh, H, _ = model.measure_jac(x, u, theta)
        x, P, nis, _, _ = ekf_condition_on(x, P, d.z[k, :1], zh, H, R[None], np.ones((1, nz), bool))
        # filterpy: F at the posterior, nonlinear mean propagation, H at the prior
        _, f.F, _ = model.step_jac(f.x, u[0], theta)
        f.predict_x = lambda u_=0, _u=u[0]: setattr(f, "x", model.step(f.x, _u, theta))
        f.predict()
        f.update(d.z[k, 0], HJacobian=lambda s, _u=u[0]: model.measure_jac(s, _u, theta)[1],
                 Hx=lambda s, _u=u[0]: model.measure(s, _u, theta))
        np.testing.assert_allclose(x[0], f.x, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(P[0], f.P, rtol=1e-9, atol=1e-14)
        np.testing.assert_allclose(nis[0], f.y @ f.SI @ f.y, rtol=1e-9)


def _kf_reference(x, P, z, H, R):
    """Textbook linear KF update (matrix inverse) for one filter."""
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    y = z - H @ x
    return x + K @ y, (np.eye(len(x)) - K @ H) @ P, y @ np.linalg.inv(S) @ y


def test_missing_channels_equal_reduced_update_linear():
    """A NaN channel (observed False) == the analytic KF update with that channel's row removed."""
    B, n, m = 4, 3, 3
    A = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    H = rng.normal(size=(m, n))
    x, P = rng.normal(size=(B, n)), _spd(B, n)
    Q, R = np.broadcast_to(0.01 * np.eye(n), (B, n, n)), np.broadcast_to(np.diag([0.2, 0.3, 0.4]), (B, m, m))
    z = rng.normal(size=(B, m))
    observed = np.array([[True, True, True], [True, False, True], [False, False, True], [False, True, False]])
    w = sigma_weights(n, "merwe", alpha=1.0, beta=2.0, kappa=0.0)
    xu, Pu, sig = ukf_predict(x, P, lambda s: s @ A.T, Q, w)
    xu, Pu, nisu, _ = ukf_condition_on(xu, Pu, sig, lambda s: s @ H.T, z, R, observed, w)
    xe, Pe = ekf_predict(x @ A.T, P, np.broadcast_to(A, (B, n, n)), Q)
    xe, Pe, nise, _, _ = ekf_condition_on(xe, Pe, z, xe @ H.T, np.broadcast_to(H, (B, m, n)), R, observed)
    for b in range(B):
        o = observed[b]
        xp, Pp = A @ x[b], A @ P[b] @ A.T + Q[b]
        xr, Pr, nr = _kf_reference(xp, Pp, z[b, o], H[o], R[b][np.ix_(o, o)])
        # a linear model: the UKF is exact; tolerance = rounding of a few matrix products
        np.testing.assert_allclose(xu[b], xr, atol=1e-10)
        np.testing.assert_allclose(Pu[b], Pr, atol=1e-10)
        np.testing.assert_allclose(xe[b], xr, atol=1e-10)
        np.testing.assert_allclose(Pe[b], Pr, atol=1e-10)
        np.testing.assert_allclose([nisu[b], nise[b]], nr, atol=1e-10)


def test_kalman_condition_all_missing_is_identity():
    B, n, m = 2, 3, 2
    x, P = rng.normal(size=(B, n)), _spd(B, n)
    xn, Pn, nis, K = kalman_condition(x, P, rng.normal(size=(B, m)), _spd(B, m), rng.normal(size=(B, n, m)),
                                      np.zeros((B, m), bool))
    np.testing.assert_array_equal(xn, x)
    np.testing.assert_array_equal(Pn, P)
    np.testing.assert_array_equal(nis, 0.0)
