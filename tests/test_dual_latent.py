"""A latent input in the dual filters (:mod:`estimators.filters.latent`, the state filter's state ``[x, u, du]``).

Oracles that do not come from this code: filterpy's UKF on the augmented state ``[x, u, du]`` (the measured input a
linear measurement of ``u``, conditioned on first; the model step with the latent input; the readings; the
integrated random walk as a linear prediction), filterpy's EKF on ``[x, u, du, log theta]`` for the dual EKF with
its cross covariance (the exact two-filter factorisation of that joint EKF), and the truth of a noisy-input plant
(the uncertainty promise, with today's filter as the negative control).
"""

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

import estimators
from estimators.filters.latent import latent_setup
from vehicle_env.defaults import measurement_noise, process_noise
from vehicle_env.simulation import simulate

from _helpers import INPUT_NOISE as NOISE, noisy_input_check

TINY = 1e-10


@pytest.mark.parametrize("name", ["dukf", "dekf", "dukf-paper", "dekf-paper"])
def test_input_noise_zero_is_todays_filter(name):
    """``input_noise=0`` (every channel exact) is today's filter, to 1e-12; for the EKFs a vanishing noise (1e-7,
    with a walk that lets the latent input follow the noisy measured one) gives today's estimates to 1e-6 relative
    (measured 4e-9): the latent input then equals the measured one. (Not for the UKFs: their sigma points spread
    over the augmented dimension, ``sqrt((nx + 2 nl) P)``, another approximation of the same model; their oracle
    is filterpy's UKF on the augmented state below.)"""
    sim = simulate("four-wheel", "multisine", seeds=2, seed=3, sensor="imu", duration=1.0, input_noise=NOISE)

    def final(**kw):
        est = estimators.make(name, sensor="imu", batch_size=2, backend="numpy", **kw)
        est.reset(theta0={"m": 1500.0, "Cx": 1.4e5, "Cy": 5.5e4})
        for k in range(sim.u.shape[0]):
            e = est.step(sim.u_measured[k], sim.z[k])
        return e

    today, zero, tiny = final(), final(input_noise=0.0), final(input_noise=1e-7, input_walk=0.05)
    for a in ("x", "P", "theta", "theta_cov"):
        np.testing.assert_allclose(getattr(zero, a), getattr(today, a), rtol=1e-12, atol=0)
    assert zero.u is None and tiny.u is not None
    np.testing.assert_allclose(tiny.u, sim.u_measured[-1], atol=1e-6)
    if "ekf" in name:
        np.testing.assert_allclose(tiny.theta, today.theta, rtol=1e-6)
        np.testing.assert_allclose(tiny.x, today.x, rtol=1e-6, atol=1e-9)


def test_dukf_latent_state_step_reproduces_filterpy_ukf_on_the_augmented_state():
    """Known parameters: the latent-input dual UKF's state filter == filterpy's UnscentedKalmanFilter on
    ``[x, u, du]`` (update on the measured input with ``hx = u``, predict with the model at the latent input,
    update on the readings, predict with the integrated random walk), every step, to 1e-9."""
    sim = simulate("four-wheel", "multisine", seeds=1, seed=4, sensor="imu", duration=1.0, input_noise=NOISE)
    est = estimators.make("dukf", sensor="imu", param_noise=0.0, input_noise=NOISE, input_walk=2e-4, alpha=0.6)
    m, nx = est.model, est.model.nx
    theta = m.theta_from(sim.params)
    lat = latent_setup(m, 1, NOISE, 2e-4)
    nl, n = lat.nl, nx + 2 * lat.nl
    x0 = sim.x0[0] + 0.05
    est.reset(x0=x0, x_std0=0.3, theta0=theta[est._est_idx], theta_std0=TINY)

    def ut(a, u):
        v = np.array(u, float)
        v[lat.ch] = a[nx:nx + nl]
        return v

    def fx(a, dt, u):
        return np.concatenate([m.step(a[:nx], ut(a, u), theta), a[nx:]])

    f = UnscentedKalmanFilter(n, m.nz, m.dt, hx=lambda a, u: m.measure(a[:nx], ut(a, u), theta), fx=fx,
                              points=MerweScaledSigmaPoints(n, 0.6, 2.0, 0.0))
    f.x = np.concatenate([x0, np.zeros(2 * nl)])
    f.P = np.diag(np.concatenate([np.full(nx, 0.09), lat.P0[0]]))
    Q = np.zeros((n, n))
    Q[:nx, :nx] = np.diag(process_noise("four-wheel") ** 2)
    Qlat = np.zeros((n, n))
    Qlat[nx:, nx:] = lat.Q[0]
    Flat = np.eye(n)
    Flat[nx:, nx:] = lat.F
    f.R = np.diag(measurement_noise("four-wheel", "imu") ** 2)
    f.Q = np.zeros((n, n))
    f.predict(fx=lambda a, dt: a)            # draws the first sigma points from the prior (exact)
    Hu = lambda a: a[nx:nx + nl]             # noqa: E731
    for k in range(sim.u.shape[0]):
        um = sim.u_measured[k, 0]
        e = est.step(sim.u_measured[k], sim.z[k])
        f.update(um[lat.ch], R=np.diag(lat.var[0]), hx=Hu)
        f.Q = Q
        f.predict(u=um)
        f.update(sim.z[k, 0], u=um)
        np.testing.assert_allclose(e.u[0, lat.ch], f.x[nx:nx + nl], rtol=1e-9, atol=1e-12)
        f.Q = Qlat
        f.predict(fx=lambda a, dt: Flat @ a)
        np.testing.assert_allclose(est.x[0], f.x, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(est.P[0], f.P, rtol=1e-9, atol=1e-14)
        np.testing.assert_allclose(e.x[0], f.x[:nx], rtol=1e-9, atol=1e-12)
    assert np.abs(f.x[nx:nx + nl] - sim.u_measured[-1, 0]).max() > 1e-5      # the latent input is not the measured


def test_dekf_latent_input_equals_filterpy_ekf_on_the_augmented_state():
    """With the cross covariance the latent-input dual EKF is the exact two-filter factorisation of the joint
    EKF on ``[x, u, du, log theta]`` (filterpy's ExtendedKalmanFilter: random walk, the measured input a linear
    measurement, the model with the exact input Jacobian, the readings, the latent transition), parameters
    estimated from 30 % off; every step to round-off, and the input log-likelihood is that EKF's."""
    from scipy.stats import multivariate_normal

    sim = simulate("four-wheel", "multisine", seeds=1, seed=5, sensor="imu", duration=1.0, input_noise=NOISE)
    est = estimators.make("dekf", sensor="imu", input_noise=NOISE, input_walk=2e-4)
    m, idx, nx, k = est.model, est._est_idx, est.model.nx, est.k
    theta = est._theta_known[0].copy()                 # the known ones (J: NaN, derived from m by the model)
    theta[idx] = m.theta_from(sim.params)[idx]
    lat = latent_setup(m, 1, NOISE, 2e-4)
    nl = lat.nl
    na = nx + 2 * nl
    n = na + k
    sl, pk = slice(nx, nx + nl), slice(na, n)
    th0 = theta[idx] * np.where(np.arange(k) % 2 == 0, 1.3, 0.7)
    e = est.reset(x0=sim.x0[0], x_std0=0.3, theta0=th0)

    def full(phi):
        th = theta.copy()
        th[idx] = np.exp(phi)
        return th

    def ut(a, u):
        v = np.array(u, float)
        v[lat.ch] = a[sl]
        return v

    f = ExtendedKalmanFilter(n, m.nz)
    f.x = np.concatenate([sim.x0[0], np.zeros(2 * nl), np.log(th0)])
    f.P = np.zeros((n, n))
    f.P[:nx, :nx] = e.P[0]
    f.P[nx:na, nx:na] = np.diag(lat.P0[0])
    f.P[pk, pk] = est.Pphi[0]
    f.R = np.diag(measurement_noise("four-wheel", "imu") ** 2)
    Q = np.diag(process_noise("four-wheel") ** 2)
    Hin = np.zeros((nl, n))
    Hin[:, sl] = np.eye(nl)
    Flat = np.eye(n)
    Flat[nx:na, nx:na] = lat.F
    for t in range(sim.u.shape[0]):
        um = sim.u_measured[t, 0]
        # 1. the parameters' random walk
        f.F, f.Q = np.eye(n), np.zeros((n, n))
        f.Q[pk, pk] = np.diag(est._qp[0])
        f.predict_x = lambda u_=0: None
        f.predict()
        # 2. the measured input
        P_in = f.P.copy()
        y_in = um[lat.ch] - f.x[sl]
        ll_in = multivariate_normal(np.zeros(nl), P_in[sl, sl] + np.diag(lat.var[0])).logpdf(y_in)
        f.update(um[lat.ch], HJacobian=lambda a: Hin, Hx=lambda a: a[sl], R=np.diag(lat.var[0]))
        # 3. the model at the latent input
        th = full(f.x[pk])
        _, F, G, Gu = m.step_jac(f.x[:nx], ut(f.x, um), th, input_jac=True)
        f.F = np.eye(n)
        f.F[:nx, :nx], f.F[:nx, sl], f.F[:nx, pk] = F, Gu[:, lat.ch], G[:, idx] * th[idx]
        f.Q = np.zeros((n, n))
        f.Q[:nx, :nx] = Q
        f.predict_x = lambda u_=0, _u=um: setattr(f, "x", np.concatenate(
            [m.step(f.x[:nx], ut(f.x, _u), full(f.x[pk])), f.x[nx:]]))
        f.predict()

        def HJ(a, _u=um):
            _, Hx, Ht, Hu = m.measure_jac(a[:nx], ut(a, _u), full(a[pk]), input_jac=True)
            H = np.zeros((m.nz, n))
            H[:, :nx], H[:, sl], H[:, pk] = Hx, Hu[:, lat.ch], Ht[:, idx] * np.exp(a[pk])
            return H

        f.update(sim.z[t, 0], HJacobian=HJ, Hx=lambda a, _u=um: m.measure(a[:nx], ut(a, _u), full(a[pk])))
        # 4. the latent transition
        f.F, f.Q = Flat, np.zeros((n, n))
        f.Q[nx:na, nx:na] = lat.Q[0]
        f.predict_x = lambda u_=0: setattr(f, "x", Flat @ f.x)
        ll_before = e.health.log_likelihood[0]
        e = est.step(sim.u_measured[t], sim.z[t])
        f.predict()
        ll_z = multivariate_normal(np.zeros(m.nz), f.S).logpdf(f.y)
        Pm = est.P[0] + est.D[0] @ est.Pphi[0] @ est.D[0].T         # the marginal of [x, u, du]
        np.testing.assert_allclose(est.x[0], f.x[:na], rtol=1e-9, atol=1e-9, err_msg=str(t))
        np.testing.assert_allclose(np.log(e.theta[0]), f.x[pk], rtol=0, atol=1e-10)
        np.testing.assert_allclose(Pm, f.P[:na, :na], rtol=1e-7, atol=1e-9 * np.abs(f.P[:na, :na]).max())
        np.testing.assert_allclose(est.Pphi[0], f.P[pk, pk], rtol=1e-7, atol=1e-9 * np.abs(f.P[pk, pk]).max())
        np.testing.assert_allclose(est.D[0] @ est.Pphi[0], f.P[:na, pk], rtol=1e-6,
                                   atol=1e-9 * np.abs(f.P[:na, pk]).max())
        np.testing.assert_allclose(e.health.log_likelihood[0] - (0.0 if t == 0 else ll_before), ll_in + ll_z,
                                   rtol=1e-9, atol=1e-8, err_msg=str(t))
    assert np.abs(e.theta[0] / th0 - 1).max() > 0.01          # and the parameters did move


@pytest.mark.parametrize("estimator", ["dukf", "dekf"])
def test_dual_latent_input_keeps_the_promise_where_noisy_inputs_break_it(estimator):
    """The joint filters' recovered-truth check for the dual filters: a noisy-input plant (slips 0.002, steering
    0.1 deg; the estimator gets the measured inputs). Told the noise, the latent input keeps ``m, Cx, Cy`` within
    2 std in at least 16 of 18 intervals (a calibrated filter fails that with probability 4 %); not told (today's
    filter, the negative control) the same logs end beyond 3 std in most runs."""
    z, (told, tr) = noisy_input_check(estimator)
    assert (np.abs(told) <= 2).sum() >= 16, np.round(told, 1)
    assert tr.final.u.shape == (6, 5) and (tr.final.u_std > 0).all() and tr.backend == "numpy"
    assert np.isfinite(tr.final.health.log_likelihood).all()
    not_told, _ = z()
    assert (np.abs(not_told) > 3).any(axis=1).sum() >= 3, np.round(not_told, 1)
