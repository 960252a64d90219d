"""Each estimated parameter in its own space: log for the positive ones, identity for the signed offsets.

Facts from outside the code: the definitions (the log-normal with relative spread ``s`` has ``var(log theta) =
log(1 + s^2)``; an identity parameter's variance is its std squared; ``dtheta/dphi`` is ``theta`` / 1), central
finite differences of the model's own step and sensor, and filterpy's EKF / UKF on the augmented state with the
same spaces (the oracle of the full layout, as ``test_joint.py`` is for the classic one).
"""

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

import estimators
from estimators.core.arguments import ArgumentError
from estimators.core.known import KnownError, parse_known
from estimators.core.params import SIGNED_STD0, ParamSpace
from vehicle_env.defaults import measurement_noise, process_noise

NAMES = ("m", "Cx", "Cy", "mu", "b_r", "b_ay")


def test_spaces_prior_and_reported_covariance():
    sp = ParamSpace(NAMES)
    assert sp.log.tolist() == [True, True, True, True, False, False]
    th0 = np.array([[1500.0, 1.5e5, 5e4, 0.8, -0.004, 0.03]])
    std0 = np.array([[0.3, 0.3, 0.3, 0.3, 0.01, 0.1]])
    phi, Pphi = sp.prior(th0, std0)
    np.testing.assert_allclose(phi[0], [np.log(1500), np.log(1.5e5), np.log(5e4), np.log(0.8), -0.004, 0.03])
    np.testing.assert_allclose(np.diag(Pphi[0]), [np.log1p(0.09)] * 4 + [1e-4, 1e-2])
    np.testing.assert_allclose(sp.theta(phi), th0)
    np.testing.assert_allclose(sp.phi(sp.theta(phi)), phi)
    cov = sp.cov(th0, Pphi)
    np.testing.assert_allclose(np.diag(cov[0])[4:], [1e-4, 1e-2])                # absolute: the std as told
    np.testing.assert_allclose(np.diag(cov[0])[:4], th0[0, :4] ** 2 * np.log1p(0.09))


def test_estimator_defaults_known_values_and_errors():
    est = estimators.make("jukf", tyre="magic-formula", sensor="imu", estimate=NAMES, backend="numpy",
                          known={"b_delta": -0.002})
    e = est.reset()
    std = e.params_std
    np.testing.assert_allclose([std["b_r"][0], std["b_ay"][0]], [SIGNED_STD0["b_r"], SIGNED_STD0["b_ay"]])
    np.testing.assert_allclose(e.params["b_r"], 0.0)
    assert est._theta_known[0, est.model.param_names.index("b_delta")] == -0.002   # negative known value accepted
    # a negative prior mean is fine for a signed parameter, not for a positive one
    est.reset(theta0={"b_r": -0.01})
    with pytest.raises(ArgumentError, match="theta0 of 'mu' must be positive"):
        est.reset(theta0={"mu": -0.5})
    with pytest.raises(ArgumentError, match="absolute for b_r, b_ay"):
        est.reset(theta_std0={"b_r": 0.0})
    assert parse_known("b_r=-0.003,b_ay=0+-0.05", valid=est.model.param_names) == {"b_r": -0.003, "b_ay": (0.0, 0.05)}
    with pytest.raises(KnownError, match="'mu' must be a positive"):
        parse_known("mu=-1", valid=est.model.param_names)
    # the offsets' default walk is 0 (constants), mu's x10 the common one (relative)
    np.testing.assert_allclose(est.param_noise[0], [2e-4, 2e-4, 2e-4, 2e-3, 0.0, 0.0])


def test_uncertain_signed_known_value_has_absolute_std():
    est = estimators.make("dukf", tyre="magic-formula", sensor="imu", estimate=("m",), backend="numpy",
                          known={"b_ay": (0.0, 0.05)})
    e = est.reset()
    assert e.param_names == ("m", "b_ay")
    np.testing.assert_allclose(e.params_std["b_ay"], 0.05)


def test_implausible_rule_of_a_signed_parameter_in_prior_sigmas():
    est = estimators.make("jekf", tyre="magic-formula", sensor="imu", estimate=("m", "b_r"), backend="numpy")
    est.reset(theta_std0={"m": 0.3, "b_r": 0.01})
    hm = est.health_monitor
    np.testing.assert_allclose(hm.phi_tol[0], [min(4 * np.sqrt(np.log1p(0.09)), np.log(100.0)), 0.04])


def test_classic_backend_note_and_full_layout_reference():
    classic = estimators.make("jukf")
    assert classic.backend_note is None
    full = estimators.make("dukf", tyre="magic-formula")        # the joint filters: tests/test_compiled_full.py
    assert full.backend == "numpy" and "full layout" in full.backend_note
    pf = estimators.make("pf-ukf", tyre="magic-formula", num_particles=16)
    assert pf.backend == "numpy" and pf.backend_note


def _fd(f, p, h):
    cols = []
    for j in range(p.size):
        d = np.zeros_like(p)
        d[j] = h[j]
        cols.append((f(p + d) - f(p - d)) / (2 * h[j]))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("name", ["jekf", "dekf"])
def test_ekf_chain_rule_against_finite_differences(name):
    """The EKFs' parameter Jacobians ``d f / d phi = (df/dtheta) J`` (J = theta for log, 1 for identity) equal
    central differences of the model's step and sensor in phi: the columns of mu and of the offsets included."""
    est = estimators.make(name, tyre="magic-formula", sensor="imu", estimate=NAMES + ("b_delta",), backend="numpy")
    est.reset(theta0={"mu": 0.7, "b_r": 0.003, "b_ay": -0.04, "b_delta": 0.002})
    m, idx = est.model, est._est_idx
    x = np.array([[22.0, 0.4, 0.15, 0.01, 0.0, 0.0]])[:, :m.nx]
    u = np.array([[0.03, 0.035, 0.0, 0.0, 0.06]])
    phi = est.phi_of(est.estimate.theta)[0]
    theta = est.full_theta(phi[None])
    _, _, G = m.step_jac(x, u, theta)
    _, _, Ht = m.measure_jac(m.step(x, u, theta), u, theta)
    jac = est.space.jac(theta[:, idx])
    h = np.where(est.space.log, 1e-6, 1e-7)
    fd_f = _fd(lambda p: m.step(x, u, est.full_theta(p[None]))[0], phi, h)
    fd_h = _fd(lambda p: m.measure(m.step(x, u, theta), u, est.full_theta(p[None]))[0], phi, h)
    np.testing.assert_allclose(G[0][:, idx] * jac[0], fd_f, rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(Ht[0][:, idx] * jac[0], fd_h, rtol=1e-5, atol=1e-7)


def _drive(m, T, seed=0):
    rng = np.random.default_rng(seed)
    theta = m.theta_from({"m": 1600.0, "mu": 0.7, "b_r": 0.004, "b_ay": -0.05})
    x = np.array([20.0, 0.0, 0.0, 0.0, 0.0, 0.0])[:m.nx]
    us, zs = [], []
    for k in range(T):
        u = np.array([0.02 + 0.01 * np.sin(k / 30), 0.02 + 0.01 * np.sin(k / 30), 0, 0, 0.08 * np.sin(k / 40)])
        x = m.step(x, u, theta) + rng.normal(0, process_noise("four-wheel"))
        us.append(u)
        zs.append(m.measure(x, u, theta) + rng.normal(0, measurement_noise("four-wheel", "imu")))
    return np.array(us), np.array(zs), theta


@pytest.mark.parametrize("name", ["jukf", "jekf"])
def test_joint_filters_on_the_full_layout_reproduce_filterpy(name):
    """The joint UKF / EKF with Magic-Formula tyres, mu and two offsets (identity space) stepped beside filterpy's
    UKF / EKF on ``[x, phi]`` with ``theta = exp(phi)`` for the positive and ``phi`` for the signed parameters."""
    est = estimators.make(name, tyre="magic-formula", sensor="imu", estimate=NAMES, backend="numpy",
                          param_noise=1e-3, param_noise_decay=1.0, gate_alpha=None, alpha=0.7) if name == "jukf" else \
        estimators.make(name, tyre="magic-formula", sensor="imu", estimate=NAMES, backend="numpy",
                        param_noise=1e-3, param_noise_decay=1.0, gate_alpha=None)
    m, idx = est.model, est._est_idx
    us, zs, theta = _drive(m, 60)
    logm = est.space.log
    th0 = np.where(logm, theta[idx] * 1.1, theta[idx] + 0.01)
    std0 = np.where(logm, 0.2, 0.02)
    x0 = np.array([20.05, 0.05, 0.05, 0.05, 0.05, 0.05])[:m.nx]
    est.reset(x0=x0, x_std0=0.3, theta0=th0, theta_std0=std0)
    nx, k = m.nx, len(idx)
    n = nx + k

    def th(p):
        t = theta.copy()
        t[idx] = np.where(logm, np.exp(np.where(logm, p, 0.0)), p)
        return t

    a0 = np.concatenate([x0, np.where(logm, np.log(np.abs(th0)), th0)])
    P0 = np.diag(np.concatenate([np.full(nx, 0.09), np.where(logm, np.log1p(std0**2), std0**2)]))
    Qa = np.diag(np.concatenate([process_noise("four-wheel") ** 2, np.full(k, 1e-6)]))
    R = np.diag(measurement_noise("four-wheel", "imu") ** 2)
    if name == "jukf":
        f = UnscentedKalmanFilter(n, m.nz, m.dt, hx=lambda a, u: m.measure(a[:nx], u, th(a[nx:])),
                                  fx=lambda a, dt, u: np.concatenate([m.step(a[:nx], u, th(a[nx:])), a[nx:]]),
                                  points=MerweScaledSigmaPoints(n, 0.7, 2.0, 0.0))
    else:
        f = ExtendedKalmanFilter(n, m.nz)
    f.x, f.P, f.Q, f.R = a0.copy(), P0.copy(), Qa, R

    def J(a):
        return np.where(logm, th(a[nx:])[idx], 1.0)

    def Ha(a, u):
        _, Hx, Ht = m.measure_jac(a[:nx], u, th(a[nx:]))
        return np.concatenate([Hx, Ht[:, idx] * J(a)], axis=1)

    for kk in range(us.shape[0]):
        u = us[kk]
        e = est.step(u[None], zs[kk][None])
        if name == "jukf":
            f.predict(u=u)
            f.update(zs[kk], u=u)
        else:
            xn, F, G = m.step_jac(f.x[:nx], u, th(f.x[nx:]))
            Fa = np.eye(n)
            Fa[:nx, :nx], Fa[:nx, nx:] = F, G[:, idx] * J(f.x)
            f.F = Fa
            f.predict_x = lambda u_=0, _xn=xn: setattr(f, "x", np.concatenate([_xn, f.x[nx:]]))
            f.predict()
            f.update(zs[kk], HJacobian=lambda a, _u=u: Ha(a, _u), Hx=lambda a, _u=u: m.measure(a[:nx], _u, th(a[nx:])))
        np.testing.assert_allclose(e.x[0], f.x[:nx], rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(est.phi_of(e.theta)[0], f.x[nx:], rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(est.Pa[0], f.P, rtol=1e-7, atol=1e-13)
