"""Joint EKF / UKF on [x, log theta]: filterpy on the augmented state is the oracle."""

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

import estimators
from estimators.core.base import SwitchOff
from vehicle_env.defaults import measurement_noise, process_noise

from _sim import run, simulate

from estimators.apps.experiments.paper import PAPER_GUESS  # the paper's initial guess (section III.C)
TRUE_FW = np.array([1700.0, 1.5e5, 5e4])
CASES = [("four-wheel", "full-state"), ("four-wheel", "imu"), ("kinematic", "full-state")]


def _setup(name, model_name, sensor, **kw):
    d = simulate(model_name, sensor=sensor, duration=1.0 if model_name == "four-wheel" else 5.0)
    est = estimators.make(name, model=model_name, sensor=sensor, param_noise=1e-3, param_noise_decay=1.0, **kw)
    m, idx = est.model, est._est_idx
    th0 = d.theta[idx] * 1.1
    x0 = d.x[0, 0] + 0.05
    est.reset(x0=x0, x_std0=0.3, theta0=th0, theta_std0=0.2)
    nx, k = m.nx, len(idx)
    theta_full = d.theta.copy()

    def th(phi):
        t = theta_full.copy()
        t[idx] = np.exp(phi)
        return t

    a0 = np.concatenate([x0, np.log(th0)])
    P0 = np.diag(np.concatenate([np.full(nx, 0.09), np.full(k, np.log1p(0.04))]))
    Qa = np.diag(np.concatenate([process_noise(model_name) ** 2, np.full(k, 1e-6)]))
    R = np.diag(measurement_noise(model_name, sensor) ** 2)
    return d, est, m, idx, nx, th, a0, P0, Qa, R


def filterpy_steps(name, model_name, sensor, **kw):
    """The joint filter ``name`` (``"jukf"`` or ``"jekf"``) and filterpy's UKF / EKF on the augmented state
    ``[x, log theta]`` stepped side by side on the same data: yields ``(est, estimate, filterpy_filter)`` after
    every step (the oracle of this file's tests and of the log-likelihood's in test_likelihood.py)."""
    d, est, m, idx, nx, th, a0, P0, Qa, R = _setup(name, model_name, sensor, **kw)
    n = len(a0)
    if name == "jukf":
        f = UnscentedKalmanFilter(n, m.nz, m.dt, hx=lambda a, u: m.measure(a[:nx], u, th(a[nx:])),
                                  fx=lambda a, dt, u: np.concatenate([m.step(a[:nx], u, th(a[nx:])), a[nx:]]),
                                  points=MerweScaledSigmaPoints(n, kw["alpha"], 2.0, 0.0))
    else:
        f = ExtendedKalmanFilter(n, m.nz)
    f.x, f.P, f.Q, f.R = a0.copy(), P0.copy(), Qa, R

    def Ha(a, u):
        t = th(a[nx:])
        _, Hx, Ht = m.measure_jac(a[:nx], u, t)
        return np.concatenate([Hx, Ht[:, idx] * t[idx]], axis=1)

    for k in range(d.u.shape[0]):
        u = d.u[k, 0]
        e = est.step(d.u[k, :1], d.z[k, :1])
        if name == "jukf":
            f.predict(u=u)
            f.update(d.z[k, 0], u=u)
        else:
            t = th(f.x[nx:])
            xn, F, G = m.step_jac(f.x[:nx], u, t)
            Fa = np.eye(n)
            Fa[:nx, :nx], Fa[:nx, nx:] = F, G[:, idx] * t[idx]
            f.F = Fa
            f.predict_x = lambda u_=0, _xn=xn: setattr(f, "x", np.concatenate([_xn, f.x[nx:]]))
            f.predict()
            f.update(d.z[k, 0], HJacobian=lambda a, _u=u: Ha(a, _u),
                     Hx=lambda a, _u=u: m.measure(a[:nx], _u, th(a[nx:])))
        yield est, e, f


def _assert_same(est, e, f):
    nx = est.model.nx
    np.testing.assert_allclose(e.x[0], f.x[:nx], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.log(e.theta[0]), f.x[nx:], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(est.Pa[0], f.P, rtol=1e-9, atol=1e-14)


@pytest.mark.parametrize("model_name,sensor", CASES)
def test_jukf_reproduces_filterpy_ukf_on_augmented_state(model_name, sensor):
    for est, e, f in filterpy_steps("jukf", model_name, sensor, alpha=0.7):
        _assert_same(est, e, f)


@pytest.mark.parametrize("model_name,sensor", CASES)
def test_jekf_reproduces_filterpy_ekf_on_augmented_state(model_name, sensor):
    for est, e, f in filterpy_steps("jekf", model_name, sensor):
        _assert_same(est, e, f)


@pytest.mark.parametrize("name", ["jukf", "jekf"])
def test_batch_equals_one_by_one(name):
    d = simulate("four-wheel", sensor="imu", duration=0.5)
    B = 3
    est = estimators.make(name, sensor="imu", batch_size=B)
    th0 = np.array([[1500, 1.8e5, 4e4], [1700, 1.5e5, 5e4], [1900, 1.3e5, 6e4]], float)
    est.reset(x0=d.x[0, :B], theta0=th0)
    eb = run(est, type(d)(d.u[:, :B], d.z[:, :B], d.x[:, :B], d.theta), keep=True)
    for b in range(B):
        one = estimators.make(name, sensor="imu")
        one.reset(x0=d.x[0, b], theta0=th0[b])
        for k in range(d.u.shape[0]):
            e1 = one.step(d.u[k, b], d.z[k, b])
            np.testing.assert_allclose(eb[k].x[b], e1.x[0], rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(eb[k].theta[b], e1.theta[0], rtol=1e-12)
            np.testing.assert_allclose(eb[k].P[b], e1.P[0], rtol=1e-12, atol=1e-16)


@pytest.mark.parametrize("name", ["jukf", "jekf"])
def test_switch_off_freezes_and_absurd_data_flagged(name):
    d = simulate("four-wheel", duration=30.0)
    est = estimators.make(name, batch_size=3, switch_off=SwitchOff(rel_std=0.02, hold=2.0))
    est.reset(x0=d.x[0, :3], theta0=PAPER_GUESS)
    z = d.z[:, :3].copy()
    z[100:, 2] = 1e150                                   # run 2: absurd observations
    hist = run(est, type(d)(d.u[:, :3], z, d.x[:, :3], d.theta), keep=True)
    last = hist[-1]
    assert last.health.diverged.tolist() == [False, False, True]
    assert all(np.all(np.isfinite(h.x)) and np.all(np.isfinite(h.theta)) for h in hist)
    for b in range(2):
        assert not last.health.param_filter_on[b]
        k_off = int(round(last.health.switch_off_time[b] / est.model.dt)) - 1
        frozen = np.array([h.theta[b] for h in hist[k_off:]])
        assert np.all(frozen == frozen[0])


@pytest.mark.parametrize("name", ["jukf", "jekf"])
def test_missing_channel_and_bad_inputs(name):
    d = simulate("four-wheel", duration=1.0)
    est = estimators.make(name, estimate=("Cy",))
    est.reset(x0=d.x[0, 0])
    z = d.z[:, 0].copy()
    z[:, 0] = np.nan
    e = run(est, type(d)(d.u[:, :1], z[:, None], d.x[:, :1], d.theta))
    assert e.health.missing[0] == d.u.shape[0] and np.all(np.isfinite(e.x))
    with pytest.raises(ValueError, match="cannot estimate"):
        estimators.make(name, estimate=("Jz",))
    with pytest.raises(ValueError, match="positive"):
        est.reset(theta0={"Cy": 0.0})
