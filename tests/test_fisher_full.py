"""Fisher information and Cramér-Rao bounds of the full layout (Magic-Formula tyres, ``mu``, the sensor offsets)
against facts that do not come from estimators.analysis.fisher:

* an offset that only adds to a measurement channel carries exactly ``T / sigma^2`` (no process noise), and a
  constant offset on a random walk has the closed-form information ``1^T Sigma^-1 1`` of the stacked measurements;
* without process noise: the information equals ``J^T R^-1 J`` of the score, with the measurement sensitivities
  ``J = dz/dtheta`` from central differences of plain forward simulations (``model.step``, ``model.measure``);
* with process noise: the closed-form information ``dmu^T Sigma^-1 dmu + 0.5 tr(Sigma^-1 dSigma Sigma^-1 dSigma)``
  of the stacked measurement vector of the model linearised along its trajectory, with ``mu``, ``Sigma`` built
  directly (no Kalman filter) and differentiated by re-simulation at ``theta +- h``;
* ``mu``: its bound stays at its prior on a drive far from the tyres' limit and shrinks near it;
* Monte Carlo: the Magic-Formula estimator's errors on a Magic-Formula plant are not below the bound beyond
  sampling (a chi-square bound), with a negative control.
"""

import numpy as np
import pytest
from scipy import stats

from estimators.analysis.fisher.model import crlb_for_simulation, crlb_from_info, fisher_information
from estimators.analysis.fisher.kalman import fisher_linear_gaussian
from estimators.core.params import ParamSpace
from vehicle_env.defaults import measurement_noise, process_noise
from vehicle_env.models import make_model

MF = make_model("four-wheel", tyre="magic-formula", sensor="imu")
MF_FS = make_model("four-wheel", tyre="magic-formula", sensor="full-state")
LIN_FULL = make_model("four-wheel", layout="full", sensor="imu")
TH = MF.theta_from({"m": 1600.0, "mu": 0.6, "b_r": 0.003, "b_ay": -0.04, "b_delta": 0.002})
ALL = ("m", "Cx", "Cy", "mu", "b_r", "b_ay", "b_delta")
X0 = np.array([20.0, 0.0, 0.0])
SIG = measurement_noise("four-wheel", "imu")


def drive(T, amp, dt=0.01, slip=0.004):
    """(T, 5): front-drive slips ``slip (1 + sin)`` for an accelerate/brake cycle, two-tone steering of amplitude
    ``amp`` (rad); at 20 m/s, 0.05 rad reaches ~5 m/s^2 of lateral acceleration (near the limit at mu = 0.6)."""
    t = np.arange(T) * dt
    u = np.zeros((T, 5))
    u[:, 0] = u[:, 1] = slip + slip * np.sin(2 * np.pi * t / 1.5)
    u[:, 4] = amp * (np.sin(2 * np.pi * 0.5 * t) + 0.5 * np.sin(2 * np.pi * 1.3 * t))
    return u


def forward(model, u, x0, theta):
    """Noise-free measurements ``(T, N, nz)`` of ``N`` parameter points ``theta (N, ntheta)``, plain model.step."""
    x = np.broadcast_to(np.asarray(x0, float), theta.shape[:-1] + (model.nx,))
    zs = []
    for k in range(u.shape[0]):
        x = model.step(x, u[k], theta)
        zs.append(model.measure(x, u[k], theta))
    return np.array(zs)


def steps(model, theta, names):
    """Central-difference steps: relative 1e-5 for a positive parameter, absolute 1e-6 for an offset."""
    sp = ParamSpace(names)
    return np.where(sp.log, 1e-5 * theta[[model.param_names.index(n) for n in names]], 1e-6)


def sensitivities(model, u, x0, theta, names):
    """``dz_k/dtheta (T, nz, k)`` by central differences of forward simulations (``theta (ntheta,)``)."""
    idx = [model.param_names.index(n) for n in names]
    h = steps(model, theta, names)
    pts = np.repeat(np.asarray(theta, float)[None], 2 * len(names), axis=0)
    for i, j in enumerate(idx):
        pts[2 * i, j] += h[i]
        pts[2 * i + 1, j] -= h[i]
    z = forward(model, u, x0, pts)
    return np.stack([(z[:, 2 * i] - z[:, 2 * i + 1]) / (2 * h[i]) for i in range(len(names))], axis=-1)


def assert_info_close(I, ref, rtol):
    d = np.sqrt(np.abs(np.diag(ref)))
    err = np.abs(I - ref) / np.outer(d, d)
    assert err.max() < rtol, (err.max(), I, ref)


# ------------------------------------------------------------------ analytic values
def test_an_additive_offset_carries_T_over_sigma_squared():
    """b_r and b_ay add to the gyro and the accelerometer and to nothing else: alone, each carries exactly
    T / sigma^2 (any drive, any tyre; a zero offset is fine), absolute units."""
    T = 200
    u = drive(T, 0.03)[:, None]
    th = TH.copy()
    th[MF.param_names.index("b_r")] = 0.0
    for model in (MF, LIN_FULL):
        res = fisher_information(model, u, X0, th, ("b_r", "b_ay"), SIG)
        j_r, j_ay = model.measurement_names.index("r"), model.measurement_names.index("ay")
        np.testing.assert_allclose(np.diag(res.info[0]), [T / SIG[j_r] ** 2, T / SIG[j_ay] ** 2], rtol=1e-12)
        np.testing.assert_allclose(res.crlb_std[0], SIG[[j_r, j_ay]] / np.sqrt(T), rtol=1e-12)
        assert res.space == ("identity", "identity")
        np.testing.assert_array_equal(res.crlb_space_std, res.crlb_std)      # absolute, the estimators' std
        assert np.isinf(res.crlb_rel_std[0, 0])                              # no relative bound at 0


def test_constant_offset_on_a_random_walk_has_the_closed_form_information():
    """x_{k+1} = x_k + w, z_k = x_{k+1} + b + v (the offset b of a drifting sensor): I_bb = 1^T Sigma^-1 1 with
    Sigma_ij = q^2 min(i, j) + r^2 delta_ij, built directly; the information falls as the walk grows."""
    T, r = 40, 0.3
    for q in (0.05, 0.5):
        i = np.arange(1, T + 1)
        Sigma = q**2 * np.minimum(i[:, None], i[None]) + r**2 * np.eye(T)
        one = np.ones(T)
        ref = one @ np.linalg.solve(Sigma, one)
        I = fisher_linear_gaussian(A=np.ones((T, 1, 1, 1)), C=np.ones((1, 1, 1)), dA=np.zeros((1, 1, 1, 1)),
                                   dC=np.zeros((1, 1, 1, 1)), dy=np.ones((1, 1, 1)), Q=[[q**2]], R=[[r**2]])
        np.testing.assert_allclose(I[0, 0, 0], ref, rtol=1e-10)
        assert ref < T / r**2


# ------------------------------------------------------------------ score checks, no process noise
@pytest.mark.parametrize("model", [MF, MF_FS, LIN_FULL], ids=["mf-imu", "mf-full-state", "linear-full"])
def test_full_layout_information_equals_the_score_outer_product(model):
    """I = J^T R^-1 J with J from re-simulations: every estimable parameter of the full layout, Magic-Formula
    near the limit (mu informative) and linear tyres (mu has no column: unidentifiable, never a NaN)."""
    names = ALL if model.tyre == "magic-formula" else ("m", "Cx", "Cy", "b_r", "b_delta")
    if model.sensor == "full-state":       # no accelerometer: b_ay has nothing to act on (checked below)
        names = tuple(n for n in names if n != "b_ay")
    sig = measurement_noise("four-wheel", model.sensor)
    u = drive(150, 0.05)
    res = fisher_information(model, u[:, None], X0, TH, names, sig)
    J = sensitivities(model, u, X0, TH, names)                                # (T, nz, k)
    ref = np.einsum("tzi,z,tzj->ij", J, 1 / sig**2, J)
    assert_info_close(res.info[0], ref, 1e-5)
    assert res.identifiable.all()
    if model.sensor == "full-state":
        no_ay = fisher_information(model, u[:, None], X0, TH, ("m", "b_ay"), sig)
        assert no_ay.identifiable[0].tolist() == [True, False] and not np.isnan(no_ay.crlb_std).any()
    if model.tyre == "linear":
        with_mu = fisher_information(model, u[:, None], X0, TH, ("m", "mu"), sig)
        assert with_mu.identifiable[0].tolist() == [True, False] and np.isinf(with_mu.crlb_std[0, 1])
        assert np.isfinite(with_mu.crlb_std[0, 0])


def test_full_layout_batch_equals_runs_alone_and_the_spaces():
    u = np.stack([drive(100, 0.05), drive(100, 0.02)], axis=1)
    th = np.stack([TH, MF.theta_from({"m": 1300.0, "mu": 0.9, "b_ay": 0.1})])
    both = fisher_information(MF, u, X0, th, ALL, SIG)
    for b in range(2):
        one = fisher_information(MF, u[:, b:b + 1], X0, th[b], ALL, SIG)
        np.testing.assert_allclose(both.info[b], one.info[0], rtol=1e-12)
    assert both.space == ("log",) * 4 + ("identity",) * 3
    phi_cov, _ = crlb_from_info(both.phi_info)                                # the bound of the info about phi
    np.testing.assert_allclose(both.crlb_space_std, np.sqrt(np.diagonal(phi_cov, axis1=1, axis2=2)), rtol=1e-6)
    np.testing.assert_allclose(both.crlb_space_std[:, :4], both.crlb_rel_std[:, :4], rtol=1e-14)
    np.testing.assert_allclose(both.crlb_space_std[:, 4:], both.crlb_std[:, 4:], rtol=1e-14)


def test_a_signed_offset_may_be_negative_a_positive_parameter_may_not():
    u = drive(20, 0.02)[:, None]
    th = TH.copy()
    th[MF.param_names.index("b_delta")] = -0.01
    assert fisher_information(MF, u, X0, th, ("b_delta",), SIG).identifiable.all()
    th[MF.param_names.index("mu")] = -0.5
    with pytest.raises(ValueError, match="positive and finite: run 0, parameter 'mu'"):
        fisher_information(MF, u, X0, th, ("b_delta",), SIG)
    th = TH.copy()
    th[MF.param_names.index("b_ay")] = np.inf
    with pytest.raises(ValueError, match="must be finite: run 0, parameter 'b_ay'"):
        fisher_information(MF, u, X0, th, ("m",), SIG)


# ------------------------------------------------------------------ with process noise: the stacked closed form
def _linearisation(model, u, x0, theta):
    """F_k (T, nx, nx), Hx_k (T, nz, nx) and the noise-free measurements (T, nz) along theta's trajectory."""
    x, F_, H_, z_ = np.asarray(x0, float), [], [], []
    for k in range(u.shape[0]):
        xn, F, _ = model.step_jac(x, u[k], theta)
        z, Hx, _ = model.measure_jac(xn, u[k], theta)
        F_.append(F)
        H_.append(Hx)
        z_.append(z)
        x = xn
    return np.array(F_), np.array(H_), np.array(z_)


def _stacked(F, H, q, sig):
    """Mean-free covariance (T nz, T nz) of the stacked measurements of the linear model x_{k+1} = F_k x_k + w_k,
    z_k = H_k x_{k+1} + v_k from a known x_0, built from the state propagators (no Kalman filter)."""
    T, nx = F.shape[0], F.shape[1]
    nz = H.shape[1]
    L = np.zeros((T * nx, T * nx))                  # state after step k <- w_j
    for j in range(T):
        P = np.eye(nx)
        for k in range(j, T):
            if k > j:
                P = F[k] @ P
            L[k * nx:(k + 1) * nx, j * nx:(j + 1) * nx] = P
    Hb = np.zeros((T * nz, T * nx))
    for k in range(T):
        Hb[k * nz:(k + 1) * nz, k * nx:(k + 1) * nx] = H[k]
    A = Hb @ L
    return A @ np.kron(np.eye(T), np.diag(q**2)) @ A.T + np.kron(np.eye(T), np.diag(sig**2))


def test_full_layout_with_process_noise_equals_the_stacked_closed_form():
    """The linearised model's exact information, F_k and H_k re-linearised along trajectories re-simulated at
    theta +- h (total derivatives), the mean from forward simulations: mu near the limit and the offsets; the mean
    part alone differs (so the check can fail)."""
    T = 30
    u = drive(T, 0.05)
    q = 30 * process_noise("four-wheel")           # large, so the covariance part matters
    names = ("Cy", "mu", "b_delta", "b_r")
    h = steps(MF, TH, names)
    Sig = _stacked(*_linearisation(MF, u, X0, TH)[:2], q, SIG)
    dmu, dSig = [], []
    for i, n in enumerate(names):
        e = np.zeros_like(TH)
        e[MF.param_names.index(n)] = h[i]
        Fp, Hp, zp = _linearisation(MF, u, X0, TH + e)
        Fm, Hm, zm = _linearisation(MF, u, X0, TH - e)
        dmu.append(((zp - zm) / (2 * h[i])).reshape(-1))
        dSig.append((_stacked(Fp, Hp, q, SIG) - _stacked(Fm, Hm, q, SIG)) / (2 * h[i]))
    Si = np.linalg.inv(Sig)
    ref = np.array([[dmu[i] @ Si @ dmu[j] + 0.5 * np.trace(Si @ dSig[i] @ Si @ dSig[j]) for j in range(4)]
                    for i in range(4)])
    res = fisher_information(MF, u[:, None], X0, TH, names, SIG, q)
    assert_info_close(res.info[0], ref, 1e-4)
    mean_only = fisher_information(MF, u[:, None], X0, TH, names, SIG, q, covariance_terms=False)
    d = np.sqrt(np.diag(ref))
    assert (np.abs(mean_only.info[0] - ref) / np.outer(d, d)).max() > 1e-3


# ------------------------------------------------------------------ mu near and far from the limit
def test_mu_bound_stays_at_its_prior_far_from_the_limit_and_shrinks_near_it():
    """With the estimators' prior (30 % on mu, in its log space) added to the information, mu's bound on a gentle
    drive (steering 0.002 rad and slips 0-0.002: ~0.5 m/s^2 lateral, tyre forces a tenth of mu Fz) is within 5 % of
    the prior; near the limit (0.05 rad, slips 0-0.008, mu = 0.6: ~5 m/s^2) it is below a tenth of it. Without the
    prior the gentle drive's bound alone is above 100 % (the information the tyres' slight curvature carries)."""
    names = ("m", "Cx", "Cy", "mu")
    q = process_noise("four-wheel")
    prior_var = np.log1p(0.3**2)
    out = {}
    for amp, slip in ((0.002, 0.001), (0.05, 0.004)):
        res = fisher_information(MF, drive(1000, amp, slip=slip)[:, None], X0, TH, names, SIG, q,
                                 covariance_terms=False)
        info = np.array(res.phi_info)
        info[0] += np.eye(4) / prior_var
        cov, _ = crlb_from_info(info)
        out[amp] = (np.sqrt(cov[0, 3, 3] / prior_var), res.crlb_space_std[0, 3])
    assert out[0.002][0] > 0.95 and out[0.002][1] > 1.0
    assert out[0.05][0] < 0.1 and out[0.05][1] < 0.03


# ------------------------------------------------------------------ simulations
def test_crlb_for_simulation_full_layout_matches_the_direct_call():
    """The sim's extras (mu, offsets) are the truth, the model is driven with the steering its sensor reads; a
    classic sim gives the default vehicle's mu = 1 and zero offsets."""
    from estimators.analysis import runs

    sim = runs.simulate("four-wheel", "multisine", seeds=2, duration=1.0, sensor="imu", tyre="magic-formula",
                        true={"mu": 0.7, "b_r": 0.004, "b_ay": 0.05, "b_delta": -0.003})
    res = crlb_for_simulation(sim, ("m", "Cx", "Cy", "mu", "b_r", "b_delta"), process_noise=False,
                              tyre="magic-formula")
    every = sim.all_params
    theta = np.stack([np.broadcast_to(every[n], (2,)) for n in MF.param_names], axis=-1)
    theta[:, MF.param_names.index("J")] = np.nan
    u = sim.u.copy()
    u[..., 4] += -0.003
    np.testing.assert_allclose(u, sim.u_measured, atol=1e-15)     # what the estimator is given, noise-free
    ref = fisher_information(MF, u, sim.x0, theta, res.param_names, SIG)
    np.testing.assert_array_equal(res.info, ref.info)
    assert res.space[-2:] == ("identity", "identity")
    lin = runs.simulate("four-wheel", "multisine", seeds=1, duration=0.5, sensor="imu")
    r2 = crlb_for_simulation(lin, ("m", "b_r"), process_noise=False, layout="full", model=None)
    np.testing.assert_allclose(r2.theta[0], [lin.params["m"], 0.0])


def test_run_and_estimate_report_the_full_layout_bound(tmp_path):
    """runs.crlb_std with the estimator's model is crlb_for_simulation's bound (mean part, process noise); the
    log's bound along the estimated trajectory at the final estimate (estimate_log) is close to it: within 20 % for
    m, Cy, b_r; mu's within a factor 3 (its information depends on how near the limit the estimated friction puts
    the drive, and the estimate of mu on a 4 s drive is some 10 % off)."""
    from estimators.analysis import runs
    from estimators.analysis.logs import estimate_log, write_log

    names = ("m", "Cy", "mu", "b_r")
    sim = runs.simulate("four-wheel", "multisine", {"mu": 0.7, "b_r": 0.004}, seeds=1, sensor="imu", duration=4.0,
                        tyre="magic-formula")
    got = runs.crlb_std(sim, names, model=MF)
    ref = crlb_for_simulation(sim, names, process_noise=True, tyre="magic-formula", covariance_terms=False)
    assert list(got) == list(names)
    np.testing.assert_allclose([got[n] for n in names], ref.crlb_std[0], rtol=1e-12)
    t = np.concatenate([[0.0], sim.t])
    um = sim.u if sim.u_measured is None else sim.u_measured
    u = np.concatenate([um[:, 0], um[-1:, 0]])
    z = np.concatenate([sim.z0[:1], sim.z[:, 0]])
    path = write_log(tmp_path / "mf.csv", t, u, z, sensor="imu")
    res = estimate_log(path, sensor="imu", estimator="dekf", estimate=names, tyre="magic-formula")
    bound = res.summary()["crlb_std"]
    assert all(bound[n] is not None for n in names), bound
    np.testing.assert_allclose([bound[n] for n in ("m", "Cy", "b_r")], ref.crlb_std[0, [0, 1, 3]], rtol=0.2)
    assert 1 / 3 < bound["mu"] / ref.crlb_std[0, 2] < 3


@pytest.fixture(scope="module")
def mf_monte_carlo():
    """16 noise seeds of one Magic-Formula vehicle (friction 0.7, 8 s multisine, imu), the Dual UKF with
    Magic-Formula tyres from the default vehicle's prior (12-20 % off, mu 1.0): final errors and the bound."""
    from estimators.analysis import runs

    truth = {"m": 1450.0, "Cx": 1.25e5, "Cy": 6.0e4, "mu": 0.7}
    names = tuple(truth)
    sim = runs.simulate("four-wheel", "multisine", truth, seeds=16, seed=0, sensor="imu", duration=8.0,
                        tyre="magic-formula")
    tr = runs.estimate(sim, "dukf", estimate_names=names, tyre="magic-formula")
    res = crlb_for_simulation(sim, names, process_noise=True, tyre="magic-formula", covariance_terms=False)
    return tr.theta[-1] - np.array([truth[n] for n in names]), res.crlb_std


def _not_below_the_bound(err, bound, alpha=1e-3):
    """Per parameter: sum_b (err_b / bound_b)^2 is not below the alpha-quantile of chi2(B), the distribution it
    would have for an unbiased Gaussian estimator exactly at the bound (below it: better than the bound allows)."""
    s = np.sum((err / bound) ** 2, axis=0)
    return s >= stats.chi2.ppf(alpha, err.shape[0])


def test_estimator_errors_on_a_magic_formula_plant_are_not_below_the_bound(mf_monte_carlo):
    err, bound = mf_monte_carlo
    assert np.isfinite(bound).all()
    assert _not_below_the_bound(err, bound).all(), np.sqrt(np.mean((err / bound) ** 2, axis=0))
    # negative control: an output whose errors are 0.3 of the estimator's beats the bound beyond sampling
    assert not _not_below_the_bound(0.3 * err, bound).any()
