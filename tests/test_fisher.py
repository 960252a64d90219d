"""Fisher information / Cramér-Rao bounds against facts that do not come from estimators.analysis.fisher.model.

* no process noise: the numerical Hessian (central differences) of the exact negative log-likelihood
  ``0.5 sum_k |z_k - h(x_k(theta))|^2_{R^-1}`` of a direct forward simulation with ``model.step`` at
  noise-free data (where the Hessian is the expected one), four-wheel (both sensors) and kinematic;
* with process noise: the closed-form Fisher information of the stacked Gaussian measurement vector
  ``dmu^T Sigma^-1 dmu + 0.5 tr(Sigma^-1 dSigma Sigma^-1 dSigma)`` of small linear Gaussian models,
  with ``mu, Sigma`` built directly (no Kalman filter) and differentiated numerically;
* analytic cases: a constant, a line, a noise variance, a drifting random walk;
* identifiability: lf, lr (and Cy) on a straight drive; collinear parameters;
* batching, missing observations, the simulation convenience.
"""

import dataclasses
import warnings

import numpy as np
import pytest

from estimators.analysis.fisher.model import (FisherResult, crlb_for_simulation, crlb_from_info, fisher_information,
                                              fisher_linear_gaussian)
from vehicle_env.defaults import measurement_noise, process_noise
from vehicle_env.models import make_model
from vehicle_env.params import VehicleParams

FW = make_model("four-wheel")
KIN = make_model("kinematic")
TH4 = VehicleParams(lf=1.3, lr=1.6, m=1600.0, Cx=140000.0, Cy=52000.0).theta(FW.param_names)
TH4B = VehicleParams(lf=1.5, lr=1.5, m=1700.0, Cx=150000.0, Cy=50000.0).theta(FW.param_names)
TH2 = np.array([1.2, 1.7])
ALL4 = ("lf", "lr", "m", "Cx", "Cy")


def four_wheel_drive(T=300, dt=0.01, phase=0.0, steer=True):
    """(T, nu): front-drive slips for a +-1.4 m/s^2 accelerate/brake cycle, two-tone steering."""
    t = np.arange(T) * dt
    u = np.zeros((T, 5))
    u[:, 0] = u[:, 1] = 0.004 + 0.004 * np.sin(2 * np.pi * t / 1.5 + phase)
    if steer:
        u[:, 4] = 0.04 * np.sin(2 * np.pi * 0.7 * t + phase) + 0.02 * np.sin(2 * np.pi * 1.9 * t)
    return u


def kinematic_drive(T=50, dt=0.1, phase=0.0, steer=True):
    t = np.arange(T) * dt
    u = np.zeros((T, 2))
    if steer:
        u[:, 0] = 0.2 * np.sin(2 * np.pi * t / 4 + phase) + 0.1 * np.sin(2 * np.pi * t / 1.7)
    u[:, 1] = 0.8 * np.sin(2 * np.pi * t / 3 + phase)
    return u


def forward(model, u, x0, theta):
    """Noise-free measurements ``(T, N, nz)`` of N parameter / initial-state points, plain model.step."""
    x = np.array(x0, float)
    zs = []
    for k in range(u.shape[0]):
        x = model.step(x, u[k], theta)
        zs.append(model.measure(x, u[k], theta))
    return np.array(zs)


def nll_hessian(model, u, x0, theta, names, sig, rel=1e-4, with_x0=False):
    """Central-difference Hessian of 0.5 sum |z - h(x(theta))|^2_{R^-1} at noise-free z (theta, [x0])."""
    idx = [model.param_names.index(n) for n in names]
    base = np.concatenate([theta, x0])
    cols = idx + ([len(theta) + j for j in range(len(x0))] if with_x0 else [])
    h = rel * np.maximum(np.abs(base[cols]), 1.0 if with_x0 else 0.0)
    h = np.where(h > 0, h, rel)
    n = len(cols)
    pts, keys = [], []
    for i in range(n):
        for j in range(n):
            for si in (1, -1):
                for sj in (1, -1):
                    p = base.copy()
                    p[cols[i]] += si * h[i]
                    p[cols[j]] += sj * h[j]
                    pts.append(p)
                    keys.append((i, j, si * sj))
    pts = np.array(pts)
    z0 = forward(model, u, x0[None], theta[None])
    z = forward(model, u, pts[:, len(theta):], pts[:, :len(theta)])
    f = 0.5 * np.sum(((z - z0) / sig) ** 2, axis=(0, 2))
    H = np.zeros((n, n))
    for (i, j, s), fv in zip(keys, f):
        H[i, j] += s * fv / (4 * h[i] * h[j])
    return H


def assert_info_close(I, ref, rtol):
    d = np.sqrt(np.abs(np.diag(ref)))
    err = np.abs(I - ref) / np.outer(d, d)
    assert err.max() < rtol, (err.max(), I, ref)


# ------------------------------------------------------------------ no process noise: NLL Hessian
@pytest.mark.parametrize("sensor", ["full-state", "imu"])
def test_four_wheel_information_equals_nll_hessian(sensor):
    model = make_model("four-wheel", sensor=sensor)
    sig = measurement_noise("four-wheel", sensor)
    u = np.stack([four_wheel_drive(), four_wheel_drive(phase=1.0)], axis=1)     # (T, 2, nu)
    x0 = np.array([[20.0, 0.0, 0.0], [24.0, 0.1, 0.02]])
    theta = np.stack([TH4, TH4B])
    res = fisher_information(model, u, x0, theta, ALL4, sig)
    assert isinstance(res, FisherResult) and res.param_names == ALL4
    assert res.info.shape == (2, 5, 5) and res.crlb_std.shape == (2, 5) and not res.process_noise
    for b in range(2):
        ref = nll_hessian(model, u[:, b], x0[b], theta[b], ALL4, sig)
        assert_info_close(res.info[b], ref, 1e-4)
    # the bound is the inverse
    np.testing.assert_allclose(res.crlb_cov[0] @ res.info[0], np.eye(5), atol=1e-6)
    np.testing.assert_allclose(res.crlb_std, np.sqrt(np.diagonal(res.crlb_cov, axis1=1, axis2=2)))


def test_four_wheel_information_with_CA_and_an_explicit_J_equals_nll_hessian():
    """The new parameters: CA estimated, J given independently of m (and estimated): against the NLL Hessian;
    a derived J cannot be estimated (it has no parameter of its own)."""
    sig = measurement_noise("four-wheel", "imu")
    model = make_model("four-wheel", sensor="imu")
    th = TH4.copy()
    th[6] = 3400.0
    names = ("m", "Cx", "CA", "J")
    u = four_wheel_drive()[:, None]
    res = fisher_information(model, u, [20.0, 0, 0], th, names, sig)
    assert_info_close(res.info[0], nll_hessian(model, u[:, 0], np.array([20.0, 0, 0]), th, names, sig), 1e-4)
    assert res.identifiable.all()
    with pytest.raises(ValueError, match="derived"):
        fisher_information(model, u, [20.0, 0, 0], TH4, names, sig)


def test_four_wheel_subset_information_is_the_submatrix():
    sig = measurement_noise("four-wheel", "full-state")
    u = four_wheel_drive()[:, None]
    full = fisher_information(FW, u, [20.0, 0, 0], TH4, ALL4, sig).info[0]
    sub = fisher_information(FW, u, [20.0, 0, 0], TH4, ("m", "Cx", "Cy"), sig)
    np.testing.assert_allclose(sub.info[0], full[2:, 2:], rtol=1e-13)
    np.testing.assert_allclose(sub.theta[0], TH4[2:5])


def test_kinematic_information_equals_nll_hessian():
    sig = measurement_noise("kinematic")
    u = kinematic_drive()[:, None]
    x0 = np.array([0.0, 0.0, 0.1, 10.0])
    res = fisher_information(KIN, u, x0, TH2, ("lf", "lr"), sig)
    ref = nll_hessian(KIN, u[:, 0], x0, TH2, ("lf", "lr"), sig)
    assert_info_close(res.info[0], ref, 1e-4)


# ------------------------------------------------------------------ linear Gaussian: stacked closed form
def _lin_parts(th, T):
    """A_k, b_k, C_k, d_k, Q_k, R_k of a 2-state, 2-output time-varying model in theta (3,)."""
    k = np.arange(T)
    A = np.zeros((T, 2, 2))
    A[:, 0, 0] = 1.0 - 0.05 * th[0]
    A[:, 0, 1] = 0.1
    A[:, 1, 0] = -0.1 * th[1] * (1.0 + 0.3 * np.sin(k))
    A[:, 1, 1] = 0.9
    b = np.stack([0.2 * th[2] * np.sin(0.3 * k), 0.1 * th[0] + 0 * k], axis=-1)
    C = np.zeros((T, 2, 2))
    C[:, 0, 0] = 1.0
    C[:, 0, 1] = 0.2 * th[1]
    C[:, 1, 1] = 1.0 + 0.1 * np.cos(k)
    d = np.stack([0.05 * th[2] + 0 * k, 0 * k], axis=-1)
    Q = np.zeros((T, 2, 2))
    Q[:, 0, 0] = 0.02 * th[0]
    Q[:, 1, 1] = 0.01 * (1.0 + th[2] ** 2)
    Q[:, 0, 1] = Q[:, 1, 0] = 0.003
    R = np.zeros((T, 2, 2))
    R[:, 0, 0] = 0.1 * th[1]
    R[:, 1, 1] = 0.2
    R[:, 0, 1] = R[:, 1, 0] = 0.02
    return A, b, C, d, Q, R


M0 = np.array([1.0, -0.5])
P0_LIN = np.array([[0.3, 0.05], [0.05, 0.2]])


def _stacked(th, T, observed=None):
    """Mean (T nz,) and covariance of the stacked measurements, built directly (no filter)."""
    A, b, C, d, Q, R = _lin_parts(th, T)
    nx = 2
    L0 = np.zeros((T, nx, nx))                 # x_{k+1} = L0_k x0 + sum_j Lw[k, j] (b_j + w_j)
    Lw = np.zeros((T, T, nx, nx))
    Phi = np.eye(nx)
    mean_x = []
    m = M0
    for k in range(T):
        Phi = A[k] @ Phi
        L0[k] = Phi
        for j in range(k + 1):
            Lw[k, j] = A[k] @ Lw[k - 1, j] if j < k else np.eye(nx)
        m = A[k] @ m + b[k]
        mean_x.append(m)
    mu = np.concatenate([C[k] @ mean_x[k] + d[k] for k in range(T)])
    Cov_x = np.zeros((T * nx, T * nx))
    for k in range(T):
        for l in range(T):
            c = L0[k] @ P0_LIN @ L0[l].T
            for j in range(min(k, l) + 1):
                c = c + Lw[k, j] @ Q[j] @ Lw[l, j].T
            Cov_x[k * nx:(k + 1) * nx, l * nx:(l + 1) * nx] = c
    Cb = np.zeros((T * 2, T * nx))
    Rb = np.zeros((T * 2, T * 2))
    for k in range(T):
        Cb[2 * k:2 * k + 2, nx * k:nx * (k + 1)] = C[k]
        Rb[2 * k:2 * k + 2, 2 * k:2 * k + 2] = R[k]
    Sig = Cb @ Cov_x @ Cb.T + Rb
    if observed is not None:
        keep = np.asarray(observed).reshape(-1)
        mu, Sig = mu[keep], Sig[np.ix_(keep, keep)]
    return mu, Sig


def _gaussian_fisher(th, T, observed=None, h=1e-6):
    p = len(th)
    dmu, dS = [], []
    for i in range(p):
        e = np.zeros(p)
        e[i] = h
        mp, Sp = _stacked(th + e, T, observed)
        mm, Sm = _stacked(th - e, T, observed)
        dmu.append((mp - mm) / (2 * h))
        dS.append((Sp - Sm) / (2 * h))
    _, Sig = _stacked(th, T, observed)
    Si = np.linalg.inv(Sig)
    I = np.zeros((p, p))
    for i in range(p):
        for j in range(p):
            I[i, j] = dmu[i] @ Si @ dmu[j] + 0.5 * np.trace(Si @ dS[i] @ Si @ dS[j])
    return I


def _core_inputs(th, T, h=1e-6):
    """The core's inputs, derivatives by central differences of the parametrisation (and of the mean)."""
    p = len(th)
    A, b, C, d, Q, R = _lin_parts(th, T)
    dA, dC, dQ, dR, dy = [], [], [], [], []
    for i in range(p):
        e = np.zeros(p)
        e[i] = h
        plus, minus = _lin_parts(th + e, T), _lin_parts(th - e, T)
        dA.append((plus[0] - minus[0]) / (2 * h))
        dC.append((plus[2] - minus[2]) / (2 * h))
        dQ.append((plus[4] - minus[4]) / (2 * h))
        dR.append((plus[5] - minus[5]) / (2 * h))
        dy.append((_stacked(th + e, T)[0] - _stacked(th - e, T)[0]).reshape(T, 2) / (2 * h))
    ax = lambda lst: np.stack(lst, axis=1)[:, None]                             # (T, 1, p, ...)
    return dict(A=A[:, None], C=C[:, None], dA=ax(dA), dC=ax(dC), dy=np.stack(dy, axis=-1)[:, None],
                Q=Q[:, None], R=R[:, None], dQ=ax(dQ), dR=ax(dR), P0=P0_LIN[None])


def test_linear_gaussian_core_is_exact():
    th, T = np.array([0.8, 1.2, 0.5]), 20
    ref = _gaussian_fisher(th, T)
    I = fisher_linear_gaussian(**_core_inputs(th, T))
    assert I.shape == (1, 3, 3)
    assert_info_close(I[0], ref, 1e-7)
    # the covariance of the random filter sensitivities matters here: dropping dA, dC (the mean part
    # and the dQ/dR trace terms only) is measurably wrong, so the test can fail
    kw = _core_inputs(th, T)
    kw["dA"] = np.zeros_like(kw["dA"])
    kw["dC"] = np.zeros_like(kw["dC"])
    d = np.sqrt(np.diag(ref))
    assert (np.abs(fisher_linear_gaussian(**kw)[0] - ref) / np.outer(d, d)).max() > 1e-3


def test_linear_gaussian_core_missing_channels():
    th, T = np.array([0.8, 1.2, 0.5]), 16
    obs = np.ones((T, 2), bool)
    obs[3, 0] = obs[7] = obs[12, 1] = False
    ref = _gaussian_fisher(th, T, observed=obs)
    I = fisher_linear_gaussian(**_core_inputs(th, T), observed=obs[:, None])
    assert_info_close(I[0], ref, 1e-7)


# ------------------------------------------------------------------ analytic cases
def test_constant_observed_with_noise():
    T, sigma = 40, 0.3
    one = np.ones((T, 1, 1, 1))
    I = fisher_linear_gaussian(A=one, C=one, dA=np.zeros((T, 1, 1, 1, 1)), dC=np.zeros((T, 1, 1, 1, 1)),
                               dy=one, Q=np.zeros((1, 1)), R=[[sigma**2]])
    np.testing.assert_allclose(I[0], [[T / sigma**2]], rtol=1e-14)
    cov, ident = crlb_from_info(I)
    np.testing.assert_allclose(cov[0], [[sigma**2 / T]], rtol=1e-14)
    assert ident.all()


def test_line_and_noise_variance():
    T, sigma = 30, 0.5
    t = np.arange(T) * 0.1
    dy = np.stack([np.ones(T), t], axis=-1)[:, None, None, :]                   # z = a + b t + v
    z2 = np.zeros((T, 1, 2, 1, 1))
    I = fisher_linear_gaussian(A=np.ones((1, 1, 1, 1)), C=np.zeros((1, 1, 1, 1)), dA=z2, dC=z2, dy=dy,
                               Q=[[0.0]], R=[[sigma**2]])
    np.testing.assert_allclose(I[0], np.array([[T, t.sum()], [t.sum(), (t**2).sum()]]) / sigma**2, rtol=1e-13)
    # z = v, v ~ N(0, s2): I(s2) = T / (2 s2^2): the trace term alone
    s2 = 0.7
    z1 = np.zeros((1, 1, 1, 1, 1))
    I = fisher_linear_gaussian(A=np.ones((1, 1, 1, 1)), C=np.zeros((1, 1, 1, 1)), dA=z1, dC=z1,
                               dy=np.zeros((T, 1, 1, 1)), Q=[[0.0]], R=[[s2]], dR=np.ones((1, 1, 1, 1)))
    np.testing.assert_allclose(I[0], [[T / (2 * s2**2)]], rtol=1e-13)


def test_drifting_random_walk():
    # x_{k+1} = x_k + b + w, z_k = x_{k+1} + v: z ~ N(b (1..T), q min(j, k) + r delta_jk), I(b) closed form
    T, q, r = 50, 0.04, 0.25
    k = np.arange(1, T + 1)
    Sig = q * np.minimum.outer(k, k) + r * np.eye(T)
    ref = k @ np.linalg.solve(Sig, k)
    z = np.zeros((1, 1, 1, 1, 1))
    I = fisher_linear_gaussian(A=np.ones((1, 1, 1, 1)), C=np.ones((1, 1, 1, 1)), dA=z, dC=z,
                               dy=k[:, None, None, None].astype(float), Q=[[q]], R=[[r]])
    np.testing.assert_allclose(I[0, 0, 0], ref, rtol=1e-11)


# ------------------------------------------------------------------ identifiability
def test_lf_lr_unidentifiable_on_a_straight_drive():
    u = kinematic_drive(steer=False)[:, None]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for q in (None, process_noise("kinematic")):
            res = fisher_information(KIN, u, [0, 0, 0, 10.0], TH2, ("lf", "lr"), measurement_noise("kinematic"), q)
            assert np.isinf(res.crlb_std).all() and np.isinf(res.crlb_rel_std).all()
            assert not res.identifiable.any() and res.singular.all()
            assert not np.isnan(res.crlb_cov).any()


def test_four_wheel_straight_drive_identifies_m_cx_only():
    u = four_wheel_drive(T=150, steer=False)[:, None]
    names = ("lf", "m", "Cx", "Cy")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for q, cov_terms in ((None, True), (process_noise("four-wheel"), False)):
            res = fisher_information(FW, u, [20.0, 0, 0], TH4, names, measurement_noise("four-wheel"), q,
                                     covariance_terms=cov_terms)
            np.testing.assert_array_equal(res.identifiable[0], [False, True, True, False])
            assert res.singular[0]
            assert np.isinf(res.crlb_std[0, [0, 3]]).all() and np.isfinite(res.crlb_std[0, 1:3]).all()
            assert not np.isnan(res.crlb_cov).any()
            assert res.crlb_cov[0, 0, 1] == 0.0
            # the identifiable pair gets its own bound (the inverse of its block)
            sub = np.linalg.inv(res.info[0, 1:3, 1:3])
            np.testing.assert_allclose(res.crlb_cov[0, 1:3, 1:3], sub, rtol=1e-9)
        # with process noise the lateral dynamics are excited by the noise, whose response depends on
        # lf and Cy: formally identifiable, practically not (bounds far beyond 100 %)
        res = fisher_information(FW, u, [20.0, 0, 0], TH4, names, measurement_noise("four-wheel"),
                                 process_noise("four-wheel"))
        assert res.identifiable.all()
        assert (res.crlb_rel_std[0, [0, 3]] > 5.0).all() and (res.crlb_rel_std[0, 1:3] < 0.5).all()


def test_crlb_from_info_collinear_and_regular():
    a = 4.0                                                                     # z = t1 + t2 + v
    cov, ident = crlb_from_info(np.array([[[a, a], [a, a]], [[2.0, 0.5], [0.5, 1.0]]]))
    assert not ident[0].any() and np.isinf(np.diagonal(cov[0])).all()
    assert ident[1].all()
    np.testing.assert_allclose(cov[1], np.linalg.inv([[2.0, 0.5], [0.5, 1.0]]), rtol=1e-13)
    with pytest.raises(ValueError, match="info"):
        crlb_from_info(np.array([[[1.0, np.nan], [np.nan, 1.0]]]))


# ------------------------------------------------------------------ with process noise on the vehicle
def test_process_noise_lowers_the_information_and_vanishing_noise_recovers_it():
    sig = measurement_noise("four-wheel")
    u = four_wheel_drive(T=200)[:, None]
    names = ("m", "Cx", "Cy")
    I0 = fisher_information(FW, u, [20.0, 0, 0], TH4, names, sig)
    IQ = fisher_information(FW, u, [20.0, 0, 0], TH4, names, sig, process_noise("four-wheel") * 3)
    assert IQ.process_noise
    n = I0.info[0] / np.sqrt(np.outer(np.diag(I0.info[0]), np.diag(I0.info[0])))
    diff = (I0.info[0] - IQ.info[0]) / np.sqrt(np.outer(np.diag(I0.info[0]), np.diag(I0.info[0])))
    assert np.linalg.eigvalsh(diff).min() > -1e-9 * np.abs(n).max()
    assert (IQ.crlb_std > I0.crlb_std).all()
    tiny = fisher_information(FW, u, [20.0, 0, 0], TH4, names, sig, [1e-9, 1e-9, 1e-10])
    assert_info_close(tiny.info[0], I0.info[0], 1e-6)
    # the covariance terms (dF/dtheta, dH/dtheta) change the bound very little on such drives
    nocov = fisher_information(FW, u, [20.0, 0, 0], TH4, names, sig, process_noise("four-wheel") * 3,
                               covariance_terms=False)
    np.testing.assert_allclose(nocov.crlb_std, IQ.crlb_std, rtol=1e-3)


@pytest.mark.parametrize("stochastic", [False, True])
def test_unknown_initial_state_is_the_schur_complement(stochastic):
    sig = measurement_noise("kinematic")
    u = kinematic_drive()[:, None]
    x0 = np.array([0.0, 0.0, 0.1, 10.0])
    q = [1e-7] * 4 if stochastic else None                 # the innovation path, vanishing process noise
    known = fisher_information(KIN, u, x0, TH2, ("lf", "lr"), sig, q)
    unknown = fisher_information(KIN, u, x0, TH2, ("lf", "lr"), sig, q, x0_unknown=True)
    H = nll_hessian(KIN, u[:, 0], x0, TH2, ("lf", "lr"), sig, with_x0=True)
    assert_info_close(known.info[0], H[:2, :2], 1e-4)
    schur = H[:2, :2] - H[:2, 2:] @ np.linalg.solve(H[2:, 2:], H[2:, :2])
    assert_info_close(unknown.info[0], schur, 1e-4)
    assert (unknown.crlb_std > known.crlb_std).all()


# ------------------------------------------------------------------ batching, masks
@pytest.mark.parametrize("stochastic", [False, True])
def test_batch_equals_runs_alone(stochastic):
    B = 3
    u = np.stack([four_wheel_drive(T=150, phase=p) for p in (0.0, 0.7, 2.0)], axis=1)
    x0 = np.array([[20.0, 0, 0], [22.0, 0.05, 0.01], [18.0, 0, 0]])
    theta = np.stack([TH4, TH4B, TH4 * 1.1])
    sig = np.array([[0.1, 0.1, 0.01], [0.2, 0.1, 0.02], [0.1, 0.3, 0.01]])
    q = np.array([[5e-4, 5e-4, 1e-4], [1e-3, 5e-4, 1e-4], [5e-4, 2e-3, 3e-4]]) if stochastic else None
    model = make_model("four-wheel", sensor="imu")
    res = fisher_information(model, u, x0, theta, ("lf", "m", "Cy"), sig, q)
    for b in range(B):
        one = fisher_information(model, u[:, b:b + 1], x0[b], theta[b], ("lf", "m", "Cy"), sig[b],
                                 None if q is None else q[b])
        np.testing.assert_allclose(res.info[b], one.info[0], rtol=1e-12, atol=0)
        np.testing.assert_allclose(res.crlb_std[b], one.crlb_std[0], rtol=1e-12, atol=0)


@pytest.mark.parametrize("stochastic", [False, True])
def test_unobserved_tail_equals_shorter_drive(stochastic):
    u = np.stack([kinematic_drive(), kinematic_drive(phase=1.0)], axis=1)
    sig = measurement_noise("kinematic")
    q = process_noise("kinematic") if stochastic else None
    obs = np.ones((50, 2), bool)
    obs[30:, 1] = False
    x0 = [0.0, 0.0, 0.1, 10.0]
    res = fisher_information(KIN, u, x0, TH2, ("lf", "lr"), sig, q, observed=obs)
    short = fisher_information(KIN, u[:30, 1:], x0, TH2, ("lf", "lr"), sig, q)
    full = fisher_information(KIN, u[:, :1], x0, TH2, ("lf", "lr"), sig, q)
    np.testing.assert_allclose(res.info[1], short.info[0], rtol=1e-12)
    np.testing.assert_allclose(res.info[0], full.info[0], rtol=1e-12)


def _per_step(monkeypatch):
    """fisher_information with the per-step linearisation (the reference of the batched one)."""
    from estimators.analysis.fisher import linearise
    from estimators.analysis.fisher import model as fisher

    monkeypatch.setattr(fisher, "_Linearisation", linearise._StepLinearisation)


@pytest.mark.parametrize("case", ["imu", "kinematic", "x0-unknown", "recorded", "terminated", "blocks"])
@pytest.mark.parametrize("terms", ["deterministic", "mean", "covariance"])
def test_batched_linearisation_equals_the_per_step_one(monkeypatch, case, terms):
    from estimators.analysis.fisher import linearise as fisher

    B, T = 2, 120
    model, names = make_model("four-wheel", sensor="imu"), ("lf", "m", "Cy")
    u = np.stack([four_wheel_drive(T=T, phase=p) for p in (0.0, 0.9)], axis=1)
    x0 = np.array([[20.0, 0.0, 0.0], [22.0, 0.05, 0.01]])
    theta = np.stack([TH4, TH4B])
    sig, q = measurement_noise("four-wheel", "imu"), 3 * process_noise("four-wheel")
    kw = {}
    if case == "kinematic":
        model, names, theta, sig, q = KIN, ("lf", "lr"), np.stack([TH2, TH2 * 1.1]), measurement_noise("kinematic"), \
            10 * process_noise("kinematic")
        u = np.stack([kinematic_drive(T=T, phase=p) for p in (0.0, 0.9)], axis=1)
        x0 = np.array([[0.0, 0.0, 0.1, 10.0], [1.0, 0.0, 0.0, 12.0]])
    elif case == "x0-unknown":
        kw["x0_unknown"] = True
    elif case == "recorded":
        xs = model.rollout(x0, u, theta)
        kw["x"] = xs + 1e-3 * np.random.default_rng(0).normal(size=xs.shape)
    elif case == "terminated":                    # run 1 stops observing at step 70: held afterwards
        obs = np.ones((T, B), bool)
        obs[70:, 1] = False
        kw["observed"] = obs
    elif case == "blocks":                        # blocks of 7 steps and a last short one
        monkeypatch.setattr(fisher, "_BLOCK_POINTS", 7 * B * (1 + 2 * len(names)))
    if terms == "deterministic":
        q = None
    kw["covariance_terms"] = terms == "covariance"
    res = fisher_information(model, u, x0, theta, names, sig, q, **kw)
    _per_step(monkeypatch)
    ref = fisher_information(model, u, x0, theta, names, sig, q, **kw)
    # the same operations on the same numbers, with the steps as a batch axis: equal to the bit here
    np.testing.assert_array_equal(res.info, ref.info)
    assert np.all(res.info[:, range(len(names)), range(len(names))] > 0)


@pytest.mark.parametrize("case", ["recorded", "missing", "blocks", "kinematic"])
def test_scanned_kalman_recursion_equals_the_step_loop(monkeypatch, case):
    """The mean-only information of few runs, scanned along the steps (kf_mean_block), against the step-by-step
    loop of kf_step_mean (the reference, which more runs take) on a recorded 20 s drive."""
    from estimators.analysis import runs
    from estimators.analysis.fisher import linearise

    model, names = ("kinematic", ("lf", "lr")) if case == "kinematic" else ("four-wheel", ("m", "Cx", "Cy"))
    sim = runs.simulate(model, "sine-steer", seeds=2, duration=20.0, seed=3)
    z = sim.z.copy()
    if case == "missing":                          # a dropped channel, a dropped step, a terminated run
        z[300:700, 0, 1] = np.nan
        z[900, 0] = np.nan
        z[1500:, 1] = np.nan
        sim = dataclasses.replace(sim, z=z, terminated=np.array([False, True]))
    if case == "blocks":                           # blocks of 37 steps, the last one short
        monkeypatch.setattr(linearise, "_BLOCK_POINTS", 37 * 2)
    trajectory = "nominal" if case == "kinematic" else "recorded"
    kw = dict(process_noise=True, trajectory=trajectory, covariance_terms=False)
    assert sim.u.shape[1] <= linearise.SCAN_MAX_RUNS
    res = crlb_for_simulation(sim, names, **kw)
    monkeypatch.setattr(linearise, "SCAN_MAX_RUNS", 0)
    ref = crlb_for_simulation(sim, names, **kw)
    np.testing.assert_allclose(res.info, ref.info, rtol=1e-12, atol=1e-12 * np.abs(ref.info).max())
    assert not np.array_equal(res.info, ref.info)                           # two computations, not one
    np.testing.assert_allclose(res.crlb_std, ref.crlb_std, rtol=1e-11)


def test_prefix_scan_and_riccati_scan_against_sequential_folds():
    from estimators.analysis.fisher.linearise import _affine_combine, prefix_scan, riccati_scan, swap

    rng = np.random.default_rng(5)
    for n in range(1, 12):                         # every parity of every level; a non-commutative operation
        Phi, g = rng.normal(size=(n, 2, 3, 3)), rng.normal(size=(n, 2, 3, 4))
        P, G = prefix_scan(_affine_combine, (Phi, g))
        x = rng.normal(size=(2, 3, 4))
        y = x
        for k in range(n):
            y = Phi[k] @ y + g[k]
            np.testing.assert_allclose(P[k] @ x + G[k], y, rtol=1e-10, atol=1e-10)
    n, nx, nz = 500, 3, 2
    A = np.eye(nx) + 0.05 * rng.normal(size=(n, 1, nx, nx))
    C = rng.normal(size=(n, 1, nz, nx))
    Q = np.diag([1e-3, 2e-3, 5e-4])[None]
    R = np.diag([1e-2, 3e-2])[None]
    Pf0 = np.diag([0.1, 0.2, 0.3])[None]
    Pfs = riccati_scan(Pf0, A, Q, C, R)
    Pf = Pf0
    for k in range(n):                             # the textbook Joseph-free form
        P = A[k] @ Pf @ swap(A[k]) + Q
        K = P @ swap(C[k]) @ np.linalg.inv(C[k] @ P @ swap(C[k]) + R)
        Pf = (np.eye(nx) - K @ C[k]) @ P
        np.testing.assert_allclose(Pfs[k], Pf, rtol=1e-9, atol=1e-13)
    bad = riccati_scan(Pf0, A, 10 * Q, C, R)       # negative control: another process noise is not the same
    assert not np.allclose(bad[-1], Pf, rtol=1e-3)


def test_batched_linearisation_raises_at_the_same_step(monkeypatch):
    u = np.zeros((50, 1, 5))
    u[20:, 0, 0] = u[20:, 0, 1] = 1e200
    for q in (None, [5e-4, 5e-4, 1e-4]):
        msgs = []
        for per_step in (False, True):
            if per_step:
                _per_step(monkeypatch)
            with pytest.raises(ValueError, match="not finite") as err:
                fisher_information(FW, u, [20.0, 0, 0], TH4, ("m",), [0.1, 0.1, 0.01], q)
            msgs.append(str(err.value))
        assert msgs[0] == msgs[1] and "state of run 0 is not finite at step 20" in msgs[0]
        monkeypatch.undo()


# ------------------------------------------------------------------ units, log space
def test_relative_and_log_space_bounds():
    u = four_wheel_drive()[:, None]
    res = fisher_information(FW, u, [20.0, 0, 0], TH4, ("m", "Cx", "Cy"), measurement_noise("four-wheel"))
    np.testing.assert_allclose(res.crlb_rel_std, res.crlb_std / TH4[2:5], rtol=1e-15)
    np.testing.assert_allclose(res.crlb_log_std, np.sqrt(np.diag(np.linalg.inv(res.log_info[0])))[None],
                               rtol=1e-8)
    np.testing.assert_allclose(res.std("Cx"), res.crlb_std[:, 1])
    with pytest.raises(ValueError, match="lf"):
        res.std("lf")
    with pytest.raises(ValueError):
        res.info[0, 0, 0] = 1.0                                                 # read-only arrays
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.info = None


# ------------------------------------------------------------------ simulations
def test_crlb_for_simulation_matches_direct_call():
    from estimators.analysis import runs

    sim = runs.simulate("four-wheel", "multisine", seeds=2, duration=1.0)
    for pn in (False, True):
        res = crlb_for_simulation(sim, ("m", "Cx", "Cy"), process_noise=pn)
        theta = np.stack([np.broadcast_to(sim.params[n], (2,)) for n in FW.param_names], axis=-1)
        theta[:, 6] = np.nan                     # the simulated J is the derived one: it moves with m
        ref = fisher_information(FW, sim.u, sim.x0, theta, ("m", "Cx", "Cy"), measurement_noise("four-wheel"),
                                 process_noise("four-wheel") if pn else None)
        np.testing.assert_array_equal(res.info, ref.info)
    assert res.param_names == ("m", "Cx", "Cy")
    noise_only = crlb_for_simulation(sim, process_noise=False)                  # default names
    assert noise_only.param_names == ("m", "Cx", "Cy")
    assert (res.crlb_std > noise_only.crlb_std).all()
    rec = crlb_for_simulation(sim, process_noise=True, trajectory="recorded")
    np.testing.assert_allclose(rec.crlb_std, res.crlb_std, rtol=0.05)
    # a terminated run: its termination step and everything after are left out
    z = sim.z.copy()
    z[60:, 1] = np.nan
    term = dataclasses.replace(sim, z=z, terminated=np.array([False, True]))
    cut = crlb_for_simulation(term, process_noise=False)
    short = fisher_information(FW, sim.u[:59, 1:], sim.x0[1], theta[1], ("m", "Cx", "Cy"),
                               measurement_noise("four-wheel"))
    np.testing.assert_allclose(cut.info[1], short.info[0], rtol=1e-12)
    np.testing.assert_allclose(cut.info[0], noise_only.info[0], rtol=1e-12)


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize("kwargs,match", [
    (dict(estimate_names=("m", "Cz")), "estimate_names"),
    (dict(estimate_names=()), "estimate_names"),
    (dict(estimate_names=("m", "m")), "estimate_names"),
    (dict(u=np.zeros((10, 1, 4))), "u must have shape"),
    (dict(u=np.full((10, 1, 5), np.nan)), "u is not finite"),
    (dict(x0=np.zeros(2)), "x0"),
    (dict(theta=-TH4), "theta"),
    (dict(theta=TH4[:3]), "theta"),
    (dict(measurement_noise=[0.1, 0.0, 0.01]), "measurement_noise"),
    (dict(measurement_noise=[0.1, 0.1]), "measurement_noise"),
    (dict(process_noise=[1e-3, -1e-3, 0.0]), "process_noise"),
    (dict(x0_unknown="yes"), "x0_unknown"),
    (dict(observed=np.ones((10, 2), bool)), "observed"),
    (dict(x=np.zeros((9, 1, 3))), "x must have shape"),
    (dict(model="four-wheel"), "model"),
])
def test_bad_input_raises_value_error(kwargs, match):
    args = dict(model=FW, u=four_wheel_drive(T=10)[:, None], x0=[20.0, 0, 0], theta=TH4,
                estimate_names=("m", "Cx"), measurement_noise=[0.1, 0.1, 0.01])
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        fisher_information(**args)


def test_leaving_the_domain_raises_value_error():
    u = np.zeros((50, 1, 5))
    u[:, 0, 0] = u[:, 0, 1] = 1e200                                             # the state overflows
    for q in (None, [5e-4, 5e-4, 1e-4]):
        with pytest.raises(ValueError, match="not finite"):
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                fisher_information(FW, u, [20.0, 0, 0], TH4, ("m",), [0.1, 0.1, 0.01], q)


def test_vehicle_linearisation_matches_resimulated_finite_differences():
    # the linear Gaussian core fed with a linearisation built here: F_k, Hx_k along the noise-free
    # trajectory and their total theta-derivatives from trajectories re-simulated at theta +- h
    sig = measurement_noise("kinematic")
    q = 20 * process_noise("kinematic")                   # large, so the covariance terms matter
    u = kinematic_drive()
    x0 = np.array([0.0, 0.0, 0.1, 10.0])
    names = ("lf", "lr")

    def linearise(th):
        x, S = x0, np.zeros((4, 2))
        F_, H_, dy_ = [], [], []
        for k in range(u.shape[0]):
            x, F, G = KIN.step_jac(x, u[k], th)
            S = F @ S + G
            _, Hx, Hp = KIN.measure_jac(x, u[k], th)
            F_.append(F)
            H_.append(Hx)
            dy_.append(Hx @ S + Hp)
        return np.array(F_), np.array(H_), np.array(dy_)

    F, H, dy = linearise(TH2)
    dF, dH = [], []
    for i in range(2):
        e = np.zeros(2)
        e[i] = 1e-5 * TH2[i]
        Fp, Hp_, _ = linearise(TH2 + e)
        Fm, Hm, _ = linearise(TH2 - e)
        dF.append((Fp - Fm) / (2 * e[i]))
        dH.append((Hp_ - Hm) / (2 * e[i]))
    ref = fisher_linear_gaussian(A=F[:, None], C=H[:, None], dA=np.stack(dF, 1)[:, None],
                                 dC=np.stack(dH, 1)[:, None], dy=dy[:, None], Q=np.diag(q**2), R=np.diag(sig**2))
    res = fisher_information(KIN, u[:, None], x0, TH2, names, sig, q)
    assert_info_close(res.info[0], ref[0], 1e-7)
    mean_only = fisher_information(KIN, u[:, None], x0, TH2, names, sig, q, covariance_terms=False)
    d = np.sqrt(np.diag(ref[0]))
    assert (np.abs(mean_only.info[0] - ref[0]) / np.outer(d, d)).max() > 1e-2   # so the test can fail
