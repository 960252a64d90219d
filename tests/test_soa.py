"""The structure-of-arrays kernels (the runs of a chunk side by side in the innermost loops: the batched path of the
joint UKF and the dual UKF) against the numpy reference: their elementary functions and model steps against numpy's,
every estimate and health field of every step to 1e-9 for both families and both models, chunks that are not a
multiple of the SIMD width, missing channels, the gate, the switch-off, the options, the offline filter and the
rare paths handed to the reference; negative controls (a kernel computing a slightly different filter fails)."""

from __future__ import annotations

import platform
import re

import numpy as np
import pytest
from _sim import simulate
from test_compiled import (
    DUKF_OPTIONS,
    PRIOR,
    RTOL,
    _bad_steps_change_nothing,
    _compare,
    _count_fallbacks,
    _data,
    _offline_filter_equals_stepping,
    _pair,
    _reset,
    _states,
)

import estimators
from estimators.core.health import SwitchOff
from estimators.kernels import AVAILABLE
from vehicle_env.models import make_model

pytestmark = pytest.mark.skipif(not AVAILABLE, reason="numba not installed")

SOA = ["jukf", "dukf", "dukf-paper"]


@pytest.fixture
def soa(monkeypatch):
    """Every batch size takes the kernels across runs (their own switch points are measured for speed, not
    correctness)."""
    from estimators.filters.dual.ukf import DualUKF
    from estimators.filters.joint.filters import JointUKF

    monkeypatch.setattr(JointUKF, "_soa_min_batch", 1)
    monkeypatch.setattr(DualUKF, "_soa_min_batch", 1)


def _ulps(a, ref):
    return np.abs(a - ref) / np.spacing(np.abs(ref))


def test_exp_and_sin_cos_are_within_two_ulp_of_numpy():
    """The branch-free ``exp`` and ``sin_cos`` of the kernels across runs against numpy's (each within about an ulp
    of the exact value): 2 ulp (``exp`` over ``|x| < 708``, ``sin, cos`` over ``|x| < 1e5`` away from their zeros,
    where the bound is one of the argument's scale; up to ``1e8`` 1e-8 absolute), the ends and
    special values as documented (``exp``: inf above 709.78, 0 below -708.4, NaN; ``sin, cos``: NaN of inf)."""
    from estimators.kernels._nb import njit
    from estimators.kernels.soa_math import exp, sin_cos

    @njit(entry=True)
    def many(x, e, s, c):
        for i in range(x.shape[0]):
            e[i] = exp(x[i])
        for i in range(x.shape[0]):
            s[i], c[i] = sin_cos(x[i])

    def run(x):
        e, s, c = np.empty_like(x), np.empty_like(x), np.empty_like(x)
        many(x, e, s, c)
        return e, s, c

    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-708, 708, 100_000), rng.normal(0, 1, 100_000), rng.uniform(-20, 20, 100_000)])
    e, _, _ = run(x)
    assert _ulps(e, np.exp(x)).max() <= 2.0
    x = np.concatenate([rng.uniform(-1e5, 1e5, 100_000), rng.normal(0, 3, 100_000), [0.0, -0.0, np.pi, -np.pi / 2]])
    _, s, c = run(x)
    # away from the zeros of sin and cos (where an ulp of the argument is many ulps of the result): 1 ulp
    away = (np.abs(np.sin(x)) > 1e-3) & (np.abs(np.cos(x)) > 1e-3)
    assert _ulps(s[away], np.sin(x[away])).max() <= 2.0 and _ulps(c[away], np.cos(x[away])).max() <= 2.0
    scale = 2.0 * np.spacing(np.maximum(np.abs(x), 1.0))
    assert (np.abs(s - np.sin(x)) <= scale).all() and (np.abs(c - np.cos(x)) <= scale).all()
    assert np.signbit(s[-3]) and s[-4] == 0.0 and not np.signbit(s[-4])
    x = rng.uniform(-1e8, 1e8, 10_000)
    _, s, c = run(x)
    np.testing.assert_allclose(s, np.sin(x), rtol=0, atol=1e-8)
    np.testing.assert_allclose(c, np.cos(x), rtol=0, atol=1e-8)
    sp = np.array([709.0, 709.79, 1e300, np.inf, -708.0, -708.4, -1e300, -np.inf, np.nan])
    e, s, c = run(sp)
    assert _ulps(e[[0, 4]], np.exp(sp[[0, 4]])).max() <= 2.0
    assert (e[1:4] == np.inf).all() and (e[5:8] == 0.0).all() and np.isnan(e[8])
    assert np.isnan(s[[3, 7, 8]]).all() and np.isnan(c[[3, 7, 8]]).all()


def _points_kernel():
    from estimators.kernels import soa_model as SM
    from estimators.kernels._nb import njit

    @njit(entry=True)
    def points(X, TH, U, mc, OUT, Z, S, nc):
        C = X.shape[2]
        US = np.empty((4, C))
        wk = np.empty((SM.POINT_ROWS, C))
        SM.input_terms(mc, U, US, nc)
        SM.step_points(X, 0, TH, U, US, mc, OUT, 0, S, nc, wk)
        SM.measure_points(OUT, 0, 0, TH, U, US, mc, Z, S, nc)

    return points


@pytest.mark.parametrize("name, kw", [("four-wheel", {}), ("four-wheel", {"sensor": "imu"}),
                                      ("four-wheel", {"substeps": 3}), ("kinematic", {}),
                                      ("kinematic", {"substeps": 2})])
def test_model_step_across_runs_equals_the_numpy_model(name, kw):
    """RK4 step and sensor of 5 points of 13 runs (a chunk of 16: not a multiple of the SIMD width, the last three
    columns untouched), each point with its own parameters (CA and J among them, J derived where NaN), against
    :mod:`vehicle_env.models`, to 1e-13."""
    from estimators.kernels.model import model_config

    model = make_model(name, **kw)
    S, C, nc = 5, 16, 13
    rng = np.random.default_rng(2)
    x, u, th = _states(model, S * nc, rng)
    x, th = x.reshape(S, nc, -1), th.reshape(S, nc, -1)
    u = u[:nc]                                               # one input per run, shared by its points
    X = np.full((S, model.nx, C), np.nan)
    TH = np.full((S, th.shape[2], C), np.nan)
    U = np.full((model.nu, C), np.nan)
    X[:, :, :nc], TH[:, :, :nc], U[:, :nc] = np.moveaxis(x, 2, 1), np.moveaxis(th, 2, 1), u.T
    OUT, Z = np.full_like(X, np.nan), np.full((S, model.nz, C), np.nan)
    _points_kernel()(X, TH, U, model_config(model), OUT, Z, S, nc)
    ub = np.broadcast_to(u, (S, nc, model.nu))
    xn = model.step(x, ub, th)
    np.testing.assert_allclose(np.moveaxis(OUT[:, :, :nc], 1, 2), xn, rtol=1e-13, atol=1e-13 * np.abs(xn).max())
    z = model.measure(xn, ub, th)
    np.testing.assert_allclose(np.moveaxis(Z[:, :, :nc], 1, 2), z, rtol=1e-13, atol=1e-13 * np.abs(z).max())
    assert np.isnan(OUT[:, :, nc:]).all() and np.isnan(Z[:, :, nc:]).all()


@pytest.mark.skipif(platform.machine().lower() not in ("x86_64", "amd64"), reason="x86-64 instruction names")
def test_the_model_step_across_runs_is_vectorised():
    """LLVM vectorises the point loops across runs: the four-wheel step's divisions (the slip angles' atan2) are
    packed ones (``divpd`` / ``vdivpd``)."""
    from estimators.kernels import soa_model as SM
    from estimators.kernels._nb import python_callable

    fn = python_callable(SM.step_points)
    model = make_model("four-wheel")
    from estimators.kernels.model import model_config

    X, TH, U = np.ones((3, 3, 8)), np.ones((3, 5, 8)), np.zeros((5, 8))
    fn(X, 0, TH, U, np.ones((4, 8)), model_config(model), np.empty_like(X), 0, 3, 8, np.empty((SM.POINT_ROWS, 8)))
    asm = "\n".join(fn.inspect_asm().values())
    assert len(re.findall(r"\bv?divpd\b", asm)) >= 2, "no packed division in the model step across runs"


def _soa_equality(name, model, B, duration, broken=None, sensor="full-state", **kw):
    if sensor == "full-state":
        d, z = _data(model, B, duration)
    else:
        d = simulate(model, seeds=tuple(range(B)), duration=duration, sensor=sensor)
        z = np.array(d.z)
        z[5, 0, 1], z[7, -1], z[9, 0] = np.nan, np.nan, 1e6
        kw["sensor"] = sensor
    noise = (np.array([0.1, 0.1, 0.01]) if model == "four-wheel" else np.array([0.5, 0.5, 0.01, 0.1]))
    ref, fast = _pair(name, model, B, measurement_noise=np.linspace(1.0, 1.4, B)[:, None] * noise, **kw)
    assert fast._fast and fast._use_soa()
    if broken is not None:
        fast._rows = broken(fast._rows_kernel())
    fallbacks = _count_fallbacks(fast)
    _compare(_reset(ref, d, model, B), _reset(fast, d, model, B), "reset")
    for k in range(d.u.shape[0]):
        a, b = ref.step(d.u[k], z[k]), fast.step(d.u[k], z[k])
        _compare(a, b, f"step {k}")
    assert fast._rows.__name__.endswith("_soa_rows") or broken is not None
    assert fallbacks == [], f"{len(fallbacks)} of {d.u.shape[0]} steps fell back to the numpy reference"
    assert b.health.rejected[0] == 1 and b.health.missing[0] >= 1 and b.health.missing[-1] >= 1
    np.testing.assert_allclose(fast.x, ref.x, rtol=RTOL)
    np.testing.assert_allclose(fast._qp, ref._qp, rtol=1e-14)
    return ref, fast


@pytest.mark.parametrize("name", SOA)
@pytest.mark.parametrize("model, B, duration, kw", [("four-wheel", 13, 1.0, {}), ("kinematic", 3, 10.0, {}),
                                                    ("four-wheel", 5, 0.5, {"sensor": "imu"})])
def test_soa_step_equals_the_numpy_reference(soa, name, model, B, duration, kw):
    """Stepping: every estimate and health field of the kernel across runs equals the reference's, with per-run
    priors and noise, a missing channel, a missing measurement and a gated outlier, every step done by the kernel."""
    _soa_equality(name, model, B, duration, **kw)


@pytest.mark.parametrize("name", ["jukf", "dukf"])
def test_soa_chunks_and_threads(name):
    """Two threads, each with a full chunk and a partial one (B = 2 CHUNK + 5), at the estimators' own switch point
    (no patching): the kernel across runs, equal to the reference."""
    from estimators.kernels.soa_common import CHUNK

    _soa_equality(name, "four-wheel", 2 * CHUNK + 5, 0.15)


def _broken_scale(kernel):
    from estimators.kernels import layout as L

    def rows(b0, b1, T, us, zs, sf, sf2, si, si2, cst, g, *rest):
        g = g.copy()
        g[L.G_SCALE] *= 1.0 + 1e-6          # sigma points spread 5e-7 too wide
        kernel(b0, b1, T, us, zs, sf, sf2, si, si2, cst, g, *rest)
    return rows


def _broken_gate(kernel):
    from estimators.kernels import layout as L

    def rows(b0, b1, T, us, zs, sf, sf2, si, si2, cst, g, *rest):
        g = g.copy()
        o = int(g[L.G_OFF_GATE])
        g[o:o + 5] = np.inf                 # no outlier is rejected
        kernel(b0, b1, T, us, zs, sf, sf2, si, si2, cst, g, *rest)
    return rows


@pytest.mark.parametrize("name", ["jukf", "dukf"])
@pytest.mark.parametrize("broken", [_broken_scale, _broken_gate])
def test_the_soa_equality_check_fails_on_a_broken_kernel(soa, name, broken):
    """Negative controls: the kernel across runs given sigma points 5e-7 too wide, or no outlier gate, differs from
    the reference and the check above says so."""
    with pytest.raises(AssertionError):
        _soa_equality(name, "four-wheel", 3, 0.5, broken=broken)


@pytest.fixture
def short_whiteness(monkeypatch):
    """A whiteness window of 40 steps (its default is 10 s: 1000 four-wheel steps), so that a short drive fills
    it and samples leave it: the Ljung-Box statistic and its lag sums are then compared, not only NaN."""
    from estimators.core.base import Estimator

    monkeypatch.setattr(Estimator, "_whiteness_window", lambda self, nis_window: 40)


@pytest.mark.parametrize("name, kw", [("jukf", {}), ("dukf", {}), ("dukf", {"cross_covariance": False}),
                                      ("dukf", {"switch_off": SwitchOff(rel_std=0.3, hold=0.05)})])
def test_soa_log_likelihood_and_whiteness_equal_the_reference(soa, short_whiteness, name, kw):
    """The kernels across runs carry the cumulative log-likelihood and the whiteness window (its slot, fill, lag
    sums and ring) as the reference does: every step's ``log_likelihood``, ``whiteness``, ``whiteness_high`` and
    ``correlated`` to 1e-9 (in :func:`_soa_equality`'s comparison of every health field), the monitor's packed
    state after the drive too; the dual UKF whitens against the joint predictive covariance where its NIS does
    (the default), against ``S_x`` without the cross covariance and once a run's parameter filter is off."""
    ref, fast = _soa_equality(name, "four-wheel", 6, 1.0, **kw)
    h = fast.estimate.health
    assert fast.health_monitor.white_window == 40
    assert np.isfinite(h.whiteness).all() and np.isfinite(h.log_likelihood).all()     # not a comparison of NaNs
    assert np.ptp(h.log_likelihood) > 0 and np.ptp(h.whiteness) > 0
    if "switch_off" in kw:
        assert not h.param_filter_on.all()
    (rf, ri), (ff, fi) = ref.health_monitor.state_arrays(), fast.health_monitor.state_arrays()
    np.testing.assert_allclose(ff, rf, rtol=RTOL, atol=1e-12)
    np.testing.assert_array_equal(fi, ri)


def _broken_output(field):
    """A kernel whose health output row ``field`` is off by a relative 1e-7 (its state untouched)."""
    from estimators.kernels import layout as L

    j = L.HF_FIELDS.index(field)

    def wrap(kernel):
        def rows(b0, b1, T, us, zs, sf, sf2, si, si2, cst, g, pos0, xo, Po, tho, thco, hfo, *rest):
            kernel(b0, b1, T, us, zs, sf, sf2, si, si2, cst, g, pos0, xo, Po, tho, thco, hfo, *rest)
            hfo[:, j, b0:b1] *= 1.0 + 1e-7
        return rows
    return wrap


@pytest.mark.parametrize("field", ["log_likelihood", "whiteness"])
def test_the_soa_check_fails_on_a_wrong_log_likelihood_or_whiteness(soa, short_whiteness, field):
    """Negative control: the comparison above fails when the kernel's log-likelihood or whiteness statistic is off
    by a relative 1e-7."""
    with pytest.raises(AssertionError, match=field):
        _soa_equality("dukf", "four-wheel", 3, 1.0, broken=_broken_output(field))


def _options_equal(name, kw):
    """Every step of ``name`` with options ``kw`` in the kernel across runs (none handed to the reference), equal to
    the reference to 1e-9 (the dual filters' ``D`` included)."""
    B = 3
    d, z = _data("four-wheel", B, 1.0)
    ref, fast = _pair(name, "four-wheel", B, **kw)
    for est in (ref, fast):
        est.reset(x0=d.x[0], theta0=PRIOR, theta_std0=np.linspace(0.2, 0.4, B)[:, None] * np.ones(3), seed=3)
    calls = _count_fallbacks(fast)
    for k in range(d.u.shape[0]):
        _compare(ref.step(d.u[k], z[k]), fast.step(d.u[k], z[k]), f"step {k}")
    assert calls == [] and fast._rows.__name__.endswith("_soa_rows")
    if "switch_off" in kw:
        on = fast.estimate.health.param_filter_on
        assert not on.all(), on
    if name != "jukf":
        np.testing.assert_allclose(fast.D, ref.D, rtol=RTOL, atol=RTOL * (np.abs(ref.D).max() + 1e-300))


@pytest.mark.parametrize("kw", DUKF_OPTIONS)
def test_soa_dual_ukf_options(soa, kw):
    """The dual UKF's options (the tests of the per-run kernel's) in the kernel across runs."""
    _options_equal("dukf", kw)


@pytest.mark.parametrize("kw", [{"sigma_kind": "julier", "kappa": 1.0},
                                {"switch_off": SwitchOff(rel_std=0.2, hold=0.05), "known": {"CA": (0.55, 0.4)}},
                                {"alpha": 0.5, "beta": 2.0, "kappa": 1.0, "param_noise_decay": 1.0}])
def test_soa_joint_ukf_options(soa, kw):
    """The joint UKF's options in the kernel across runs: Julier points, the switch-off (frozen parameter blocks)
    with a considered parameter, scaled points with a constant random walk."""
    _options_equal("jukf", kw)


@pytest.mark.parametrize("name", ["jukf", "dukf"])
def test_soa_switch_off_ignores_the_considered_parameters(soa, name):
    """The switch-off freezes every run's estimated parameters (a considered one does not hold it back) in the
    kernel across runs as in the reference; the frozen runs' later steps equal the reference's."""
    B = 3
    d, z = _data("four-wheel", B, 0.5)
    ref, fast = _pair(name, "four-wheel", B, known={"CA": (0.55, 0.4)}, switch_off=SwitchOff(rel_std=0.3, hold=0.05))
    for est in (ref, fast):
        est.reset(x0=d.x[0], theta0=PRIOR)
    calls = _count_fallbacks(fast)
    for k in range(d.u.shape[0]):
        a, b = ref.step(d.u[k], z[k]), fast.step(d.u[k], z[k])
        _compare(a, b, f"step {k}")
    assert not b.health.param_filter_on.any() and calls == []


@pytest.mark.parametrize("name", ["jukf", "dukf"])
def test_soa_offline_filter_equals_stepping(soa, name):
    """``filter`` over a recorded sequence (one kernel call across runs) equals the reference's steps; a reset of one
    row in between, and the estimator continuing afterwards."""
    fast, _, _, _ = _offline_filter_equals_stepping(name, 5)
    assert fast._rows.__name__.endswith("_soa_rows")


@pytest.mark.parametrize("name", ["jukf", "dukf"])
@pytest.mark.parametrize("B, bad_run", [(2, 0), (133, 70)])
def test_soa_rare_paths_go_to_the_reference(soa, name, B, bad_run):
    """A singular initial covariance of one run (the reference repairs it and counts it) stops its chunk; the step is
    the reference's, the other chunks' steps are redone to that step; the whole sequence equals the reference's.
    Bad inputs are the reference's errors, nothing changed."""
    d, z = _data("four-wheel", B, 0.3)
    ref, fast = _pair(name, "four-wheel", B)
    for est in (ref, fast):
        _reset(est, d, "four-wheel", B)
        x, P, phi, Pphi = est._belief()[:4]
        P = np.array(P)
        P[bad_run] = np.diag([1.0, 0.0, 1.0])
        est._set_belief(x, P, phi, Pphi, where=np.ones(B, bool))
    calls = _count_fallbacks(fast)
    seq = fast.filter(d.u, z)
    _compare(ref.filter(d.u, z), seq, "filter")
    assert calls and fast._rows.__name__.endswith("_soa_rows")
    assert seq.health.repairs[-1, bad_run] >= 1 and seq.health.repairs[-1].sum() == seq.health.repairs[-1, bad_run]
    _bad_steps_change_nothing(ref, fast, d.u[0], z[0])


def test_the_kernel_is_chosen_by_batch_size(monkeypatch):
    """The per-run kernel below the measured switch point, the kernel across runs from it; on one thread (a sweep's
    worker) the kernel across runs also for large batches (it beats numpy's batched arrays at every size)."""
    from estimators.kernels import backend

    for name, n in (("jukf", 4), ("dukf", 8)):
        small, large = estimators.make(name, batch_size=n - 1), estimators.make(name, batch_size=n)
        assert small._fast and not small._use_soa() and large._fast and large._use_soa()
        assert small._rows_kernel().__name__ == f"{name}_rows"
        assert large._rows_kernel().__name__ == f"{name}_soa_rows"
        monkeypatch.setattr(backend, "num_threads", lambda: 1)
        est = estimators.make(name, batch_size=1024)
        assert est._fast and est._use_soa()
        monkeypatch.undo()


@pytest.mark.parametrize("sensor, substeps", [("full-state", 1), ("imu", 1), ("imu", 2)])
def test_magic_formula_step_across_runs_equals_the_numpy_model(sensor, substeps):
    """The Magic-Formula four-wheel step and sensors across runs (full theta: friction ``mu`` per point, including
    ``mu`` low enough to saturate the tyres, the steering and sensor offsets, J derived or given) against
    :mod:`vehicle_env.models` (``tyre="magic-formula"``), to 1e-12; its constants are the plant's."""
    from estimators.kernels import soa_model as SM
    from estimators.kernels._nb import njit
    from estimators.kernels.model import model_config
    from vehicle_env.models import magic_formula as mf

    assert SM.GRAVITY == mf.GRAVITY
    assert (SM.MF_C_LON, SM.MF_E_LON) == mf.SHAPE["longitudinal"] and (SM.MF_C_LAT, SM.MF_E_LAT) == mf.SHAPE["lateral"]
    model = make_model("four-wheel", tyre="magic-formula", sensor=sensor, substeps=substeps)
    assert model.ntheta == 11

    @njit(entry=True)
    def points(X, TH, U, mc, OUT, Z, S, nc):
        wk = np.empty((SM.POINT_ROWS, X.shape[2]))
        SM.mf_step_points(X, 0, TH, U, mc, OUT, 0, S, nc, wk)
        SM.mf_measure_points(OUT, 0, 0, TH, U, mc, Z, S, nc)

    S, C, nc = 5, 16, 13
    rng = np.random.default_rng(4)
    x, u, th = _states(make_model("four-wheel"), S * nc, rng)
    u[:, :4] *= 5.0                                            # slips up to about 0.1: past the longitudinal peak
    th = np.column_stack([th, rng.uniform(0.2, 1.1, S * nc), rng.normal(0, 0.01, S * nc),
                          rng.normal(0, 0.2, S * nc), rng.normal(0, 0.01, S * nc)])
    x, th, u = x.reshape(S, nc, 3), th.reshape(S, nc, 11), u[:nc]
    X, TH, U = (np.full((S, 3, C), np.nan), np.full((S, 11, C), np.nan), np.full((5, C), np.nan))
    X[:, :, :nc], TH[:, :, :nc], U[:, :nc] = np.moveaxis(x, 2, 1), np.moveaxis(th, 2, 1), u.T
    OUT, Z = np.full_like(X, np.nan), np.full_like(X, np.nan)
    points(X, TH, U, model_config(model), OUT, Z, S, nc)
    ub = np.broadcast_to(u, (S, nc, 5))
    xn = model.step(x, ub, th)
    np.testing.assert_allclose(np.moveaxis(OUT[:, :, :nc], 1, 2), xn, rtol=1e-12, atol=1e-12 * np.abs(xn).max())
    z = model.measure(xn, ub, th)
    np.testing.assert_allclose(np.moveaxis(Z[:, :, :nc], 1, 2), z, rtol=1e-12, atol=1e-12 * np.abs(z).max())
    assert np.isnan(OUT[:, :, nc:]).all() and np.isnan(Z[:, :, nc:]).all()
    lin = make_model("four-wheel", sensor=sensor, substeps=substeps)
    assert np.abs(lin.step(x, ub, th[..., :7]) - xn).max() > 1e-3      # the tyres saturate: not the linear model
