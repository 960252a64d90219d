"""The compiled (numba) backend against the numpy reference: the model kernels, every built-in estimator's
fused step (per-run settings, missing channels, an outlier, switch-off, the parallel path, the reference
fallback) and the offline ``filter`` path, to 1e-9."""

from __future__ import annotations

import numpy as np
import pytest

import estimators
from estimators.core.base import Estimator
from estimators.kernels import AVAILABLE, default_backend
from estimators.apps.bench.speed import BASELINE_EQUIVALENT
from estimators.core.health import SwitchOff
from vehicle_env.models import make_model

from _sim import simulate

pytestmark = pytest.mark.skipif(not AVAILABLE, reason="numba not installed")

COMPILED = ["jukf", "jekf", "dukf", "dukf-paper", "dekf", "dekf-paper"]
RTOL = 1e-9
PRIOR = {"m": 1500.0, "Cx": 1.8e5, "Cy": 4e4}


def _states(model, n, rng):
    if model.name == "four-wheel":
        x = np.column_stack([rng.uniform(5, 30, n), rng.normal(0, 0.5, n), rng.normal(0, 0.2, n)])
        u = np.column_stack([rng.normal(0, 0.02, (n, 4)), rng.normal(0, 0.1, n)])
        th = np.column_stack([rng.uniform(1, 2, n), rng.uniform(1, 2, n), rng.uniform(1000, 2500, n),
                              rng.uniform(1e5, 2e5, n), rng.uniform(3e4, 8e4, n)])
        if model.ntheta == 7:      # CA, J (NaN: derived) are parameters
            J = np.where(np.arange(n) % 2 == 0, np.nan, rng.uniform(2000, 5000, n))
            th = np.column_stack([th, rng.uniform(0.3, 0.7, n), J])
    else:
        x = np.column_stack([rng.normal(0, 10, n), rng.normal(0, 10, n), rng.normal(0, 1, n), rng.uniform(1, 20, n)])
        u = np.column_stack([rng.normal(0, 0.3, n), rng.normal(0, 1, n)])
        th = rng.uniform(1, 2, (n, 2))
    return x, u, th


@pytest.mark.parametrize("name, kw", [("four-wheel", {}), ("four-wheel", {"sensor": "imu"}),
                                      ("four-wheel", {"substeps": 3}), ("kinematic", {}),
                                      ("kinematic", {"substeps": 2})])
def test_model_kernels_equal_the_numpy_models(name, kw):
    from estimators.kernels import model as K
    from estimators.kernels._nb import python_callable

    step, step_jac, measure, measure_jac = map(python_callable, (K.step, K.step_jac, K.measure, K.measure_jac))
    model = make_model(name, **kw)
    mc = K.model_config(model)
    x, u, th = _states(model, 20, np.random.default_rng(0))
    xn, F, G = model.step_jac(x, u, th)
    z, Hx, Ht = model.measure_jac(x, u, th)
    np.testing.assert_allclose(xn, model.step(x, u, th), rtol=1e-14)
    for i in range(len(x)):
        args = (x[i], u[i], th[i], mc)
        _kernel_and_jacobians(step, step_jac, args, xn[i], (F[i], G[i]), (1e-14, 1e-14 * np.abs(G[i]).max()))
        _kernel_and_jacobians(measure, measure_jac, args, z[i], (Hx[i], Ht[i]),
                              (1e-14, 1e-14 * max(np.abs(Ht[i]).max(), 1.0)))


def _kernel_and_jacobians(f, f_jac, args, ref, jac_refs, jac_atols):
    """``f(*args, out)`` and ``f_jac(*args, out, J1, J2)`` of one row against the numpy model's ``ref`` and
    Jacobians ``jac_refs`` (value to 1e-13, Jacobians to 1e-11 relative and ``jac_atols`` absolute)."""
    o = np.empty(ref.shape)
    f(*args, o)
    np.testing.assert_allclose(o, ref, rtol=1e-13)
    jacs = [np.empty(J.shape) for J in jac_refs]
    f_jac(*args, o, *jacs)
    np.testing.assert_allclose(o, ref, rtol=1e-13)
    for J, J_ref, atol in zip(jacs, jac_refs, jac_atols):
        np.testing.assert_allclose(J, J_ref, rtol=1e-11, atol=atol)


def test_atan2_is_within_two_ulp_of_numpy():
    """The kernels' branch-free ``atan2`` (Cephes' ``atan``) against ``np.arctan2``: 2 ulp over twelve decades and
    every sign, the special values (signed zeros, infinities, NaN) exactly; ``(inf, inf)`` is NaN (documented)."""
    from estimators.kernels._nb import njit
    from estimators.kernels.elementary import atan2

    @njit(entry=True)
    def many(y, x, out):
        for i in range(y.shape[0]):
            out[i] = atan2(y[i], x[i])

    rng = np.random.default_rng(0)
    n = 200_000
    y = rng.normal(0, 1, n) * 10.0 ** rng.uniform(-6, 6, n)
    x = rng.normal(0, 1, n) * 10.0 ** rng.uniform(-6, 6, n)
    out = np.empty(n)
    many(y, x, out)
    ref = np.arctan2(y, x)
    assert (np.abs(out - ref) <= 2 * np.spacing(np.abs(ref))).all()
    sp = np.array([0.0, -0.0, 1.0, -1.0, 1e-300, -1e300, np.inf, -np.inf, np.nan])
    Y, X = (a.ravel() for a in np.meshgrid(sp, sp))
    out = np.empty(Y.size)
    many(Y, X, out)
    ref = np.arctan2(Y, X)
    both_inf = np.isinf(Y) & np.isinf(X)
    assert np.isnan(out[both_inf]).all()
    np.testing.assert_array_equal(out[~both_inf], ref[~both_inf])
    num = ~np.isnan(ref)
    np.testing.assert_array_equal(np.signbit(out[num]), np.signbit(ref[num]))


@pytest.mark.parametrize("name", ["four-wheel", "kinematic"])
def test_step_points_equals_the_numpy_model(name):
    """The model step laid out across points (sigma points, particles) with their own parameters."""
    from estimators.kernels import model as K
    from estimators.kernels._nb import python_callable

    model = make_model(name)
    x, u, th = _states(model, 13, np.random.default_rng(1))
    out = np.empty_like(x)
    python_callable(K.step_points)(x, u[0], th, K.model_config(model), out, np.empty((K.FW_POINT_ROWS, len(x))))
    np.testing.assert_allclose(out, model.step(x, np.broadcast_to(u[0], u.shape), th), rtol=1e-13)


def _bad_steps_change_nothing(ref, fast, u, z):
    """A step with a NaN input or an infinite measurement raises a message naming the offender and leaves the
    compiled estimator's belief as it was: its next good step still equals the reference's."""
    bad = np.array(u)
    bad[1, 4] = np.nan
    before = fast.estimate
    with pytest.raises(ValueError, match="input u must be finite.*run 1.*'delta'"):
        fast.step(bad, z)
    with pytest.raises(ValueError, match="use NaN"):
        fast.step(u, np.full((len(u), 3), np.inf))
    assert fast.estimate is before
    _compare(ref.step(u, z), fast.step(u, z), "after the errors")


def _compare(a, b, what=""):
    """Estimates (or sequences) ``a`` (numpy) and ``b`` (numba) agree to RTOL; health flags exactly."""
    scale = lambda v: np.abs(v).max() + 1e-300  # noqa: E731
    np.testing.assert_allclose(b.x, a.x, rtol=RTOL, atol=RTOL * scale(a.x), err_msg=what)
    np.testing.assert_allclose(b.P, a.P, rtol=RTOL, atol=RTOL * scale(a.P), err_msg=what)
    np.testing.assert_allclose(b.theta, a.theta, rtol=RTOL, err_msg=what)
    np.testing.assert_allclose(b.theta_cov, a.theta_cov, rtol=RTOL, atol=RTOL * scale(a.theta_cov), err_msg=what)
    for f in a.health._fields[:-1]:
        va, vb = np.asarray(getattr(a.health, f)), np.asarray(getattr(b.health, f))
        assert va.dtype == vb.dtype, (f, va.dtype, vb.dtype)
        if va.dtype.kind == "f":
            np.testing.assert_allclose(vb, va, rtol=RTOL, atol=1e-12, err_msg=f"{what} {f}")
        else:
            np.testing.assert_array_equal(vb, va, err_msg=f"{what} {f}")


def _data(model, B, duration):
    d = simulate(model, seeds=tuple(range(B)), duration=duration)
    z = np.array(d.z)
    z[5, 0, 1] = np.nan                           # a missing channel
    z[7, -1] = np.nan                             # a whole missing measurement
    z[9, 0] = 1e6                                 # an outlier (gated)
    return d, z


def _pair(name, model, B, **kw):
    names = ("m", "Cx", "Cy") if model == "four-wheel" else ("lf", "lr")
    common = dict(model=model, batch_size=B, estimate=names, **kw)
    if name == "pf-ukf":
        common.setdefault("num_particles", 50)
    return [estimators.make(name, backend=be, **common) for be in ("numpy", "numba")]


def _reset(est, d, model, B):
    theta0 = PRIOR if model == "four-wheel" else {"lf": np.linspace(1.2, 1.9, B), "lr": 1.8}
    k = len(est.requested)       # the considered parameters have their prior std from `known`
    return est.reset(x0=d.x[0], theta0=theta0, theta_std0=np.linspace(0.2, 0.4, B)[:, None] * np.ones(k), seed=3)


def _count_fallbacks(est) -> list:
    """Record every step the compiled estimator hands to the numpy reference: on such a step the comparison
    would be numpy against numpy. Returns the list the calls are appended to."""
    calls = []
    reference = est._reference_step

    def counted(u, z):
        calls.append(est.t)
        return reference(u, z)

    est._reference_step = counted
    return calls


def _check_step_equality(name, model, B, duration, break_kernel=False):
    d, z = _data(model, B, duration)
    noise = (np.array([0.1, 0.1, 0.01]) if model == "four-wheel" else np.array([0.5, 0.5, 0.01, 0.1]))
    ref, fast = _pair(name, model, B, measurement_noise=np.linspace(1.0, 1.4, B)[:, None] * noise)
    assert ref.backend == "numpy" and fast.backend == "numba" and fast._fast
    if break_kernel:        # the negative control: a "compiled" step that returns the numpy result
        fast._run_kernel = lambda us, zs: (0, None, None)
    fallbacks = _count_fallbacks(fast)
    _compare(_reset(ref, d, model, B), _reset(fast, d, model, B), "reset")
    for k in range(d.u.shape[0]):
        a, b = ref.step(d.u[k], z[k]), fast.step(d.u[k], z[k])
        _compare(a, b, f"step {k}")
    # the kernel did every step itself (missing channels, the gated outlier and the parallel path included):
    # the comparison above was the kernel against the reference, never the reference against itself
    assert fallbacks == [], f"{len(fallbacks)} of {d.u.shape[0]} steps fell back to the numpy reference"
    assert b.health.rejected[0] == 1 and b.health.missing[0] >= 1
    # the reference attributes stay readable and equal
    np.testing.assert_allclose(fast.x, ref.x, rtol=RTOL)
    np.testing.assert_allclose(fast._qp, ref._qp, rtol=1e-14)


@pytest.mark.parametrize("name", COMPILED)
@pytest.mark.parametrize("model, B, duration", [("four-wheel", 3, 1.5), ("kinematic", 2, 10.0),
                                                ("four-wheel", 9, 0.5)])
def test_compiled_step_equals_the_numpy_reference(name, model, B, duration):
    """Stepping: every estimate of the compiled backend equals the reference's (B = 9: the parallel path),
    with per-run priors and noise, a missing channel, a missing measurement and a gated outlier, every step
    done by the kernel itself."""
    _check_step_equality(name, model, B, duration)


@pytest.mark.parametrize("name", ["jukf", "dukf"])
def test_the_equality_check_fails_on_a_kernel_that_returns_the_numpy_result(name):
    """Negative control: a compiled backend whose every step falls back to the reference agrees with it exactly,
    and the check above says it is not the kernel that was compared."""
    with pytest.raises(AssertionError, match="fell back to the numpy reference"):
        _check_step_equality(name, "four-wheel", 3, 0.5, break_kernel=True)


@pytest.mark.parametrize("name", ["dukf", "jekf", "dekf", "jukf"])
def test_the_step_an_absurd_input_drives_is_flagged_on_the_compiled_backend(name):
    """The ABSURD flag (see test_bad_inputs.py for the numpy backend) is set on the step an input of 1e12 drives
    whichever backend does the step, stepping and in ``filter``."""
    from estimators.core.health import ABSURD

    d, z = _data("four-wheel", 2, 0.2)
    for backend in ("numba", "numpy"):
        est = estimators.make(name, batch_size=2, backend=backend)
        est.reset(x0=d.x[0], seed=0)
        u = d.u[:6].copy()
        u[3, 1] = [1e12, 0.0, 0.0, 0.0, 0.0]              # run 1, step 3
        flags = [est.step(u[k], d.z[k]).health.divergence & ABSURD for k in range(6)]
        assert [bool(f[1]) for f in flags] == [False] * 3 + [True] * 3, (backend, flags)
        assert not any(f[0] for f in flags)
        est.reset(x0=d.x[0], seed=0)
        seq = est.filter(u, d.z[:6])
        assert (seq.health.divergence[:, 1] & ABSURD).astype(bool).tolist() == [False] * 3 + [True] * 3
        assert not (seq.health.divergence[:, 0] & ABSURD).any()


def _offline_filter_equals_stepping(name, B, ks=None):
    """``filter`` over the first half of a recorded four-wheel sequence (one kernel call) equals the reference's
    steps (at the steps ``ks(T)``, every one by default); after a reset of row 1 the second half and one more step as
    well. Returns ``(fast, steps, seq, T)`` for more checks of the first half."""
    d, z = _data("four-wheel", B, 1.0)
    T = d.u.shape[0]
    ref, fast = _pair(name, "four-wheel", B)
    _reset(ref, d, "four-wheel", B)
    _reset(fast, d, "four-wheel", B)
    steps = [ref.step(d.u[k], z[k]) for k in range(T // 2)]
    seq = fast.filter(d.u[:T // 2], z[:T // 2])
    for k in (range(T // 2) if ks is None else ks(T)):
        _compare(steps[k], seq.at(k), f"step {k}")
    ref.reset(rows=[1], x0=d.x[T // 2], theta0=PRIOR, seed=5)
    fast.reset(rows=[1], x0=d.x[T // 2], theta0=PRIOR, seed=5)
    seq2 = ref.filter(d.u[T // 2:], z[T // 2:])         # the numpy backend's filter: a loop of steps
    seq3 = fast.filter(d.u[T // 2:], z[T // 2:])
    _compare(seq2, seq3, "second half")
    _compare(ref.step(d.u[-1], z[-1]), fast.step(d.u[-1], z[-1]), "a step after filter")
    return fast, steps, seq, T


@pytest.mark.parametrize("name", COMPILED)
def test_offline_filter_equals_stepping(name):
    """``filter`` over a recorded sequence (one kernel call) equals stepping, in both backends; a reset of one
    row in between and the estimator continuing afterwards as well."""
    B = 3
    _, steps, seq, T = _offline_filter_equals_stepping(name, B, ks=lambda T: (0, 7, 9, T // 2 - 1))
    assert seq.x.shape == (T // 2, B, 3) and seq.health.nis.shape == (T // 2, B)
    np.testing.assert_allclose(seq.t, [e.t for e in steps], rtol=0, atol=0)


def test_threaded_filter_with_a_rare_path():
    """dukf's parallel path (chunks of runs in threads) in the offline ``filter``: one run needs the reference
    (a singular covariance, repaired) at the first step, the whole sequence equals the reference's."""
    from estimators.kernels.backend import PARALLEL_MIN_BATCH

    B = PARALLEL_MIN_BATCH + 1
    d, z = _data("four-wheel", B, 0.5)
    ref, fast = _pair("dukf", "four-wheel", B)
    for est in (ref, fast):
        _reset(est, d, "four-wheel", B)
        x, P, phi, Pphi = est._belief()[:4]
        P = np.array(P)
        P[4] = np.diag([1.0, 0.0, 1.0])
        est._set_belief(x, P, phi, Pphi, where=np.ones(B, bool))
    seq = fast.filter(d.u, z)
    _compare(ref.filter(d.u, z), seq, "filter")
    assert seq.health.repairs[-1, 4] >= 1 and seq.health.rejected[-1, 0] == 1


@pytest.mark.parametrize("name", COMPILED)
def test_rare_paths_go_to_the_reference(name):
    """A singular or indefinite initial covariance (the reference repairs it: counted in health.repairs) and bad inputs
    (the reference's errors, nothing changed) are handled by the numpy reference inside the compiled backend."""
    B = 2
    d, z = _data("four-wheel", B, 0.3)
    ref, fast = _pair(name, "four-wheel", B)
    # the UKFs' sigma points need a Cholesky of the singular P; the EKFs' P^- = F P F^T + Q is not PD for an
    # indefinite P: the reference repairs them (and counts it)
    bad = np.diag([1.0, 0.0, 1.0]) if name.endswith("ukf") else np.diag([1.0, -1.0, 1.0])
    for est in (ref, fast):
        est.reset(x0=d.x[0], theta0=PRIOR)
        x, P, phi, Pphi = est._belief()[:4]
        est._set_belief(x, np.broadcast_to(bad, P.shape), phi, Pphi, where=np.ones(B, bool))
    seq_ref = ref.filter(d.u, z)
    seq_fast = fast.filter(d.u, z)
    _compare(seq_ref, seq_fast, "repair")
    assert seq_fast.health.repairs[-1].min() >= 1
    _bad_steps_change_nothing(ref, fast, d.u[0], z[0])


DUKF_OPTIONS = [
    BASELINE_EQUIVALENT,                                             # bench part (a)
    {"recurrent": True, "cross_covariance": False},                  # the classic dual filter
    {"param_innovation": "measurement"},
    {"redraw": False, "sigma_kind": "julier", "kappa": 1.0, "param_alpha": 0.5, "param_kappa": 1.0},
    {"switch_off": SwitchOff(rel_std=0.2, hold=0.05), "known": {"CA": (0.55, 0.4)}},   # a considered parameter
    {"recurrent": False, "switch_off": SwitchOff(rel_std=0.2, hold=0.05)},
]


DEKF_OPTIONS = [
    {},                                                              # recurrent, cross covariance, S_x
    {"recurrent": True, "cross_covariance": False},                  # the classic dual filter
    {"param_innovation": "measurement"},
    {"switch_off": SwitchOff(rel_std=0.2, hold=0.05), "known": {"CA": (0.55, 0.4)}},   # a considered parameter
    {"recurrent": False, "switch_off": SwitchOff(rel_std=0.2, hold=0.05)},
    {"sensor": "imu"},                                               # H_x, dh/dtheta of the imu sensor
]


def _compare_without_fallback(name, kw):
    """Every step of ``name`` with options ``kw`` in the compiled kernel (none handed to the reference), equal to
    the reference to 1e-9, ``D`` included."""
    B = 3
    d, z = _data("four-wheel", B, 1.0)
    ref, fast = _pair(name, "four-wheel", B, **kw)

    def no_fallback(u, z):
        raise AssertionError("a step went to the numpy reference")

    fast._reference_step = no_fallback
    for est in (ref, fast):
        est.reset(x0=d.x[0], theta0=PRIOR, theta_std0=np.linspace(0.2, 0.4, B)[:, None] * np.ones(3), seed=3)
    for k in range(d.u.shape[0]):
        _compare(ref.step(d.u[k], z[k]), fast.step(d.u[k], z[k]), f"step {k}")
    if "switch_off" in kw:
        assert not fast.estimate.health.param_filter_on.all()
    np.testing.assert_allclose(fast.D, ref.D, rtol=RTOL, atol=RTOL * (np.abs(ref.D).max() + 1e-300))


@pytest.mark.parametrize("kw", DUKF_OPTIONS)
def test_compiled_dual_ukf_options(kw):
    """The options of the dual UKF in the compiled kernel (no step handed to the reference), equal to the
    reference to 1e-9; the switch-off absorbs ``D Pphi D^T`` where the parameter filter stops."""
    _compare_without_fallback("dukf", kw)


@pytest.mark.parametrize("kw", DEKF_OPTIONS)
def test_compiled_dual_ekf_options(kw):
    """The options of the dual EKF in the compiled kernel (no step handed to the reference), equal to the
    reference to 1e-9; the switch-off absorbs ``D Pphi D^T`` where the parameter filter stops."""
    _compare_without_fallback("dekf", kw)


@pytest.mark.parametrize("name", COMPILED)
def test_switch_off_ignores_the_considered_parameters(name):
    """A parameter known with an uncertainty (its std stays near its prior) does not keep the switch-off from
    freezing the estimated ones, in the kernel as in the reference."""
    B = 2
    d, z = _data("four-wheel", B, 0.5)
    ref, fast = _pair(name, "four-wheel", B, known={"CA": (0.55, 0.4)},
                      switch_off=SwitchOff(rel_std=0.3, hold=0.05))   # above the prior std 0.29, below CA's 0.65
    for est in (ref, fast):
        est.reset(x0=d.x[0], theta0=PRIOR)
    for k in range(d.u.shape[0]):
        a, b = ref.step(d.u[k], z[k]), fast.step(d.u[k], z[k])
        _compare(a, b, f"step {k}")
    assert not b.health.param_filter_on.any()


PF_CASES = [
    ("four-wheel", 3, {}),
    ("kinematic", 2, {"resampler": "stratified"}),
    ("four-wheel", 9, {"num_particles": 100, "resampler": "residual",     # 900 particles: the threaded path
                       "switch_off": SwitchOff(rel_std=0.3, hold=0.05), "known": {"CA": (0.55, 0.1)}}),
]


@pytest.mark.parametrize("model, B, kw", PF_CASES)
def test_compiled_pf_ukf_equals_the_numpy_reference(model, B, kw):
    """pf-ukf's compiled state UKF and particle loops (prediction, update, Liu-West move) against its numpy code:
    every estimate to 1e-9 (resampling included: the same streams draw the same numbers), with per-run noise,
    a missing channel, a missing measurement, a gated outlier, the other resamplers and the switch-off."""
    d, z = _data(model, B, 2.0)
    noise = (np.array([0.1, 0.1, 0.01]) if model == "four-wheel" else np.array([0.5, 0.5, 0.01, 0.1]))
    ref, fast = _pair("pf-ukf", model, B, measurement_noise=np.linspace(1.0, 1.4, B)[:, None] * noise, **kw)
    assert ref.backend == "numpy" and fast.backend == "numba" and fast._kernels and not ref._kernels
    _compare(_reset(ref, d, model, B), _reset(fast, d, model, B), "reset")
    for k in range(d.u.shape[0]):
        a, b = ref.step(d.u[k], z[k]), fast.step(d.u[k], z[k])
        _compare(a, b, f"step {k}")
    np.testing.assert_allclose(b.health.ess, a.health.ess, rtol=RTOL)
    assert b.health.rejected[0] == 1 and b.health.missing[0] >= 1
    assert (fast.streams.uniform(1) == ref.streams.uniform(1)).all()    # the resampling drew the same numbers
    if "switch_off" in kw:
        assert not b.health.param_filter_on.all()


def test_backend_switch(monkeypatch):
    monkeypatch.setenv("VEHICLE_ESTIMATION_NUMBA", "0")
    assert default_backend() == "numpy"
    assert estimators.make("jukf").backend == "numpy"
    monkeypatch.setenv("VEHICLE_ESTIMATION_NUMBA", "1")
    assert default_backend() == "numba"
    with pytest.raises(ValueError, match="backend must be one of"):
        estimators.make("jukf", backend="jax")

    class Plugin(Estimator):   # a third-party estimator (no compiled kernel)
        name = "plugin"

    with pytest.raises(ValueError, match="no compiled kernel"):
        Plugin(backend="numba")
    assert Plugin().backend == "numpy"


@pytest.mark.parametrize("name", ["dukf", "dekf"])
def test_a_full_layout_model_runs_the_reference_not_a_classic_kernel(name):
    """These filters' kernels know the classic layout only: a Magic-Formula model must not run them as if its tyres
    were linear (the compiled result would differ from the reference's, silently). The joint filters' full-layout
    kernels: tests/test_compiled_full.py."""
    from estimators.analysis import runs

    model = make_model("four-wheel", tyre="magic-formula")
    sim = runs.simulate("four-wheel", "multisine", seeds=1, duration=1.0, tyre="magic-formula")
    out = []
    for backend in ("numba", "numpy"):
        est = estimators.make(name, model=model, backend=backend)
        assert not est._fast
        est.reset(theta0=PRIOR, seed=0)
        for i in range(sim.u.shape[0]):
            e = est.step(sim.u[i], sim.z[i])
        out.append(e.theta)
    np.testing.assert_array_equal(out[0], out[1])


_FORK_SCRIPT = """
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor
import numpy as np
import estimators
from estimators.kernels.backend import PARALLEL_MIN_BATCH

U, Z = [0.01, 0.01, 0.0, 0.0, 0.02], [20.0, 0.0, 0.0]

def child(B, name="jukf"):
    est = estimators.make(name, model="four-wheel", batch_size=B)
    est.reset()
    return float(est.step(np.tile(U, (B, 1)), np.tile(Z, (B, 1))).params["m"][0])

if __name__ == "__main__":
    B = 4 * PARALLEL_MIN_BATCH
    m = child(B)                  # a parallel region ran
    m2 = child(B, "dukf")         # the threaded parallel path ran (its thread pool is not the child's)
    with ProcessPoolExecutor(2, mp_context=mp.get_context("fork")) as pool:
        print(m, *pool.map(child, (1, B)), m2, *pool.map(child, (1, B), ("dukf", "dukf")))
"""


def test_a_process_forked_after_a_parallel_kernel_works(tmp_path):
    """GNU OpenMP aborts a child forked after a parallel region (reproduce's and the sweeps' pools fork, so
    does Gymnasium's AsyncVectorEnv): the backend must pick a fork-safe threading layer by default."""
    import os
    import subprocess
    import sys

    script = tmp_path / "fork_after_parallel.py"
    script.write_text(_FORK_SCRIPT)
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_THREADING_LAYER"}
    env["PYTHONPATH"] = os.pathsep.join([str(__import__("pathlib").Path(estimators.__file__).parents[1]),
                                         env.get("PYTHONPATH", "")])
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, timeout=1200)
    assert res.returncode == 0, res.stderr[-2000:]
    out = list(map(float, res.stdout.split()))
    for m_parent, m_one, m_batch in (out[:3], out[3:]):
        assert m_one == pytest.approx(m_parent, rel=1e-12) and m_batch == pytest.approx(m_parent, rel=1e-12)


@pytest.mark.parametrize("name, limit", [("dekf", 256), ("dekf-paper", 256)])   # jukf, dukf: test_soa.py
def test_one_thread_keeps_numpy_for_large_batches(name, limit, monkeypatch):
    """On one thread (a sweep's pool worker) the per-run kernel is slower than numpy's batched arrays above
    B = 64 (dekf: 256; measured, see the class attribute): the estimator then uses the reference; with more
    threads, or for small batches, the kernel."""
    import estimators.kernels.backend as backend

    monkeypatch.setattr(backend, "num_threads", lambda: 1)
    assert not estimators.make(name, batch_size=2 * limit)._fast
    assert estimators.make(name, batch_size=limit)._fast
    monkeypatch.setattr(backend, "num_threads", lambda: 2)
    assert estimators.make(name, batch_size=2 * limit)._fast


def test_llvm_loop_unrolling_is_off_for_the_kernels_only():
    """The kernels compile without LLVM's loop unrolling (a quarter of the dual UKF's cold compile, no speed); numba
    code outside the package (a user's) keeps numba's pipeline: the same loop compiles to fewer instructions in the
    package than outside it."""
    import numba

    from estimators.kernels import linalg
    from estimators.kernels._nb import LLVM_TUNED, python_callable

    assert LLVM_TUNED

    def user_copy(dst, src):        # linalg.copy1's body, compiled as a user's function
        for i in range(src.shape[0]):
            dst[i] = src[i]

    def size(disp):
        lib = next(iter(disp.overloads.values())).library
        return sum(len(list(b.instructions)) for f in lib._final_module.functions if "copy" in f.name
                   and not f.name.startswith(("_ZN7cpython", "cfunc")) for b in f.blocks)

    a, b = np.zeros(5), np.ones(5)
    ours, theirs = python_callable(linalg.copy1), numba.njit(user_copy)
    ours(a, b)
    theirs(a, b)
    assert (a == 1).all()
    assert size(ours) < 0.8 * size(theirs), (size(ours), size(theirs))
