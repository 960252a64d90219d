"""The compiled full-layout kernels against the numpy reference: the four-wheel model of the full parameter layout
(linear and Magic-Formula tyres, the friction coefficient, the sensor offsets) and the joint filters' latent input,
every estimate to 1e-9 (state, covariance, parameters, every health field with the log-likelihood and the whiteness
statistic), every step done by the kernel itself (pattern of ``tests/test_compiled.py``)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest

import estimators
from estimators.kernels import AVAILABLE
from vehicle_env.models import make_model

from test_compiled import RTOL, _count_fallbacks
from test_compiled import _compare as _compare_classic

pytestmark = pytest.mark.skipif(not AVAILABLE, reason="numba not installed")

NOISE = [0.002, 0.002, 0.002, 0.002, np.deg2rad(0.1)]      # the realistic world's slip and steering noise


def _points(model, n, rng):
    """States, inputs (slips and steering near and beyond the tyres' peaks) and full thetas (``J`` given or derived,
    ``mu`` 0.4-1.1, offsets of either sign)."""
    x = np.column_stack([rng.uniform(5, 30, n), rng.normal(0, 0.8, n), rng.normal(0, 0.3, n)])
    u = np.column_stack([rng.normal(0, 0.05, (n, 4)), rng.normal(0, 0.1, n)])
    J = np.where(np.arange(n) % 2 == 0, np.nan, rng.uniform(2000, 5000, n))
    th = np.column_stack([rng.uniform(1, 2, n), rng.uniform(1, 2, n), rng.uniform(1000, 2500, n),
                          rng.uniform(1e5, 2e5, n), rng.uniform(3e4, 8e4, n), rng.uniform(0.3, 0.7, n), J,
                          rng.uniform(0.4, 1.1, n), rng.normal(0, 0.01, n), rng.normal(0, 0.1, n),
                          rng.normal(0, 0.01, n)])
    return x, u, th[:, :model.ntheta]


@lru_cache(maxsize=None)
def _callable(name):
    """A Python-callable twin of a point function of :mod:`estimators.kernels.model_full` (compiled once per session)."""
    from estimators.kernels import model_full
    from estimators.kernels._nb import python_callable

    return python_callable(getattr(model_full, name))


@pytest.mark.parametrize("tyre, layout, sensor, substeps", [
    ("magic-formula", "full", "imu", 1), ("magic-formula", "full", "full-state", 2), ("linear", "full", "imu", 1),
    ("linear", "full", "full-state", 1), ("linear", "classic", "imu", 1), ("linear", "classic", "full-state", 1)])
def test_full_layout_point_functions_equal_the_numpy_models(tyre, layout, sensor, substeps):
    """The points' RK4 step and sensors (each point with its own input and parameters) against the numpy model, to
    1e-13 (the kernels' ``atan2``, ``sin``, ``cos`` are within 2 ulp of numpy's)."""
    from estimators.kernels import model_full as K
    from estimators.kernels.model import model_config

    model = make_model("four-wheel", tyre=tyre, layout=layout, sensor=sensor, substeps=substeps)
    x, u, th = _points(model, 17, np.random.default_rng(0))
    mc = model_config(model)
    out = np.empty_like(x)
    _callable("step_points")(x, u, th, K.tyre_id(model), mc, out, np.empty((K.POINT_ROWS, len(x))))
    np.testing.assert_allclose(out, model.step(x, u, th), rtol=1e-13)
    z = np.empty((len(x), 3))
    _callable("measure_points")(x, u, th, K.tyre_id(model), mc, z)
    ref = model.measure(x, u, th)
    np.testing.assert_allclose(z, ref, rtol=1e-13, atol=1e-15 * np.abs(ref).max())
    # the check can fail: the Magic-Formula points stepped as linear ones (or the other way round) differ
    other = K.LINEAR if K.tyre_id(model) == K.MAGIC_FORMULA else K.MAGIC_FORMULA
    if layout == "full":
        _callable("step_points")(x, u, th, other, mc, out, np.empty((K.POINT_ROWS, len(x))))
        assert not np.allclose(out, model.step(x, u, th), rtol=1e-6)


@pytest.mark.parametrize("tyre, layout, sensor, substeps", [
    ("magic-formula", "full", "imu", 1), ("magic-formula", "full", "full-state", 2), ("linear", "full", "imu", 2),
    ("linear", "classic", "imu", 1)])
def test_full_layout_jacobians_equal_the_numpy_models(tyre, layout, sensor, substeps):
    """The exact Jacobians of the joint EKF's kernel (the RK4 step's with respect to the state, theta and the input,
    the sensor's) against the numpy model's (:func:`vehicle_env.models.magic_formula.ode_jac` for the Magic-Formula
    tyres), to 1e-12; the check can fail: the Magic-Formula Jacobians told linear tyres differ."""
    from estimators.kernels import model_full as K
    from estimators.kernels.model import model_config

    model = make_model("four-wheel", tyre=tyre, layout=layout, sensor=sensor, substeps=substeps)
    x, u, th = _points(model, 15, np.random.default_rng(2))
    mc = model_config(model)
    tid = K.tyre_id(model)
    xn, F, G, Gu = model.step_jac(x, u, th, input_jac=True)
    z, Hx, Ht, Hu = model.measure_jac(x, u, th, input_jac=True)
    step_jac, measure_jac, jac_work = _callable("step_jac"), _callable("measure_jac"), _callable("jac_work")
    nth = model.ntheta
    tol = dict(rtol=1e-12)
    for i in range(len(x)):
        o, Fi, Gi, Gui = np.empty(3), np.empty((3, 3)), np.empty((3, nth)), np.empty((3, 5))
        step_jac(x[i], u[i], th[i], tid, mc, o, Fi, Gi, Gui, jac_work(nth))
        np.testing.assert_allclose(o, xn[i], rtol=1e-13)
        np.testing.assert_allclose(Fi, F[i], atol=1e-12 * np.abs(F[i]).max(), **tol)
        np.testing.assert_allclose(Gi, G[i], atol=1e-12 * np.abs(G[i]).max(), **tol)
        np.testing.assert_allclose(Gui, Gu[i], atol=1e-12 * np.abs(Gu[i]).max(), **tol)
        zi, Hxi, Hti, Hui = np.empty(3), np.empty((3, 3)), np.empty((3, nth)), np.empty((3, 5))
        measure_jac(x[i], u[i], th[i], tid, mc, zi, Hxi, Hti, Hui, np.empty(3), np.empty((3, 3)), np.empty((3, nth)),
                    np.empty((3, 5)))
        np.testing.assert_allclose(zi, z[i], rtol=1e-13, atol=1e-15 * np.abs(z[i]).max())
        np.testing.assert_allclose(Hxi, Hx[i], atol=1e-12 * np.abs(Hx[i]).max(), **tol)
        np.testing.assert_allclose(Hti, Ht[i], atol=1e-12 * max(np.abs(Ht[i]).max(), 1.0), **tol)
        np.testing.assert_allclose(Hui, Hu[i], atol=1e-12 * max(np.abs(Hu[i]).max(), 1.0), **tol)
    if tyre == "magic-formula":
        other = K.LINEAR
        step_jac(x[0], u[0], th[0], other, mc, o, Fi, Gi, Gui, jac_work(nth))
        assert not np.allclose(Gi, G[0], rtol=1e-6)


@lru_cache(maxsize=4)
def _plant(sensor: str, B: int = 3, duration: float = 1.5):
    """A Magic-Formula plant near its limit (friction 0.6, a double lane change) with sensor offsets and noisy inputs;
    a missing channel, a whole missing measurement and an outlier (gated) in the readings."""
    from vehicle_env.simulation import simulate

    sim = simulate("four-wheel", "double-lane-change", {"b_r": 0.004, "b_ay": -0.05, "b_delta": 0.002}, seeds=B,
                   seed=7, sensor=sensor, duration=duration, tyre="magic-formula", friction=0.6, input_noise=NOISE)
    u = np.ascontiguousarray(sim.u_measured if sim.u_measured is not None else sim.u)
    z = np.array(sim.z)
    z[5, 0, 1] = np.nan
    z[7, -1] = np.nan
    z[9, 0] = 1e6
    return u, z, sim.x0 if hasattr(sim, "x0") else None


CASES = [   # (tyre, layout, sensor, estimated, options)
    ("magic-formula", "full", "imu", ("m", "Cx", "Cy", "mu", "b_r", "b_ay"), {}),
    ("magic-formula", "full", "full-state", ("m", "Cx", "Cy", "mu", "b_delta"), {}),
    ("linear", "full", "imu", ("m", "Cx", "Cy", "b_r", "b_ay"), {}),
    ("magic-formula", "full", "imu", ("m", "Cx", "Cy", "mu", "b_r", "b_ay"), {"input_noise": NOISE}),
    ("magic-formula", "full", "full-state", ("m", "Cx", "Cy"), {"input_noise": [0.0, 0.0, 0.0, 0.0, 0.002]}),
    ("linear", "full", "full-state", ("m", "Cx", "Cy", "b_r"), {"input_noise": NOISE, "input_walk": 1e-4}),
    ("linear", "classic", "imu", ("m", "Cx", "Cy"), {"input_noise": NOISE}),
]


def _pair(name, tyre, layout, sensor, names, B, **kw):
    model = make_model("four-wheel", tyre=tyre, layout=layout, sensor=sensor)
    noise = np.array([0.1, 0.1, 0.01])
    return [estimators.make(name, model=model, batch_size=B, estimate=names, backend=be,
                            measurement_noise=np.linspace(1.0, 1.4, B)[:, None] * noise, **kw)
            for be in ("numpy", "numba")]


def _reset(est, names, B):
    theta0 = {"m": np.array([1500.0, 1800.0, 1300.0])[:B], "Cx": 1.8e5, "Cy": 4e4, "mu": 0.8}
    std = np.linspace(0.2, 0.4, B)[:, None] * np.ones(len(est.requested))
    for j, n in enumerate(est.requested):
        if n.startswith("b_"):
            std[:, j] = 0.02 if n != "b_ay" else 0.2
    return est.reset(x0=[20.0, 0.0, 0.0], theta0={n: v for n, v in theta0.items() if n in names},
                     theta_std0=std, seed=3)


def _compare(a, b, what=""):
    """``tests/test_compiled.py``'s comparison, the parameters to 1e-9 of their value or of their std: a signed offset
    near zero (1e-7 rad/s) is equal to rounding of its std, not of its value."""
    sd = np.sqrt(np.maximum(np.diagonal(a.theta_cov, axis1=-2, axis2=-1), 0.0))
    assert (np.abs(b.theta - a.theta) <= RTOL * (np.abs(a.theta) + sd)).all(), (what, b.theta - a.theta)
    _compare_classic(a, b._replace(theta=a.theta), what)


def _compare_monitors(ref, fast, what=""):
    """The health monitors' whole state (the NIS window, the log-likelihood, the whiteness test's lag sums and ring
    of whitened innovations: the whiteness statistic itself is reported only once its 10 s window is full, longer
    than these drives) equal to 1e-9, the integer state exactly."""
    (fa, ia), (fb, ib) = ref.health_monitor.state_arrays(), fast.health_monitor.state_arrays()
    np.testing.assert_array_equal(ib, ia, err_msg=what)
    fin = np.isfinite(fa)
    np.testing.assert_array_equal(np.isfinite(fb), fin, err_msg=what)
    np.testing.assert_allclose(fb[fin], fa[fin], rtol=RTOL, atol=RTOL * np.abs(fa[fin]).max(), err_msg=what)
    assert np.abs(ref.health_monitor._white_c).max() > 0          # the lag sums were filled


def _compare_latent(a, b, what):
    _compare(a, b, what)
    if a.u is None:
        assert b.u is None
        return
    np.testing.assert_allclose(b.u, a.u, rtol=RTOL, atol=1e-15, err_msg=what)
    np.testing.assert_allclose(b.u_std, a.u_std, rtol=RTOL, atol=1e-15, err_msg=what)


@pytest.mark.parametrize("name", ["jukf", "jekf"])
@pytest.mark.parametrize("tyre, layout, sensor, names, kw", CASES)
def test_compiled_full_layout_joint_filter_equals_the_numpy_reference(name, tyre, layout, sensor, names, kw):
    """Stepping: the joint UKF and EKF of the full layout (Magic-Formula or linear tyres, mu and the offsets estimated)
    and of the latent input, every estimate equal to the reference's (the latent input's estimate too), every step done by the
    kernel itself, the missing channel, the missing measurement and the gated outlier included."""
    B = 3
    u, z, _ = _plant(sensor, B)
    ref, fast = _pair(name, tyre, layout, sensor, names, B, **kw)
    assert ref.backend == "numpy" and fast.backend == "numba" and fast._fast and fast.backend_note is None
    assert fast._rows_kernel().__name__ == f"{name}_full_rows"
    fallbacks = _count_fallbacks(fast)
    _compare_latent(_reset(ref, names, B), _reset(fast, names, B), "reset")
    for k in range(u.shape[0]):
        a, b = ref.step(u[k], z[k]), fast.step(u[k], z[k])
        _compare_latent(a, b, f"step {k}")
    assert fallbacks == [], f"{len(fallbacks)} of {u.shape[0]} steps fell back to the numpy reference"
    assert b.health.rejected[0] == 1 and b.health.missing[0] >= 1
    assert np.isfinite(b.health.log_likelihood).all() and (b.health.log_likelihood != 0).all()
    np.testing.assert_allclose(fast.Pa, ref.Pa, rtol=RTOL, atol=RTOL * np.abs(ref.Pa).max())
    np.testing.assert_allclose(fast.lat, ref.lat, rtol=RTOL, atol=1e-15)
    _compare_monitors(ref, fast, "after stepping")
    # offline: filter over the same data (one kernel call) equals the reference's loop of steps
    for est in (ref, fast):
        _reset(est, names, B)
    _compare(ref.filter(u, z), fast.filter(u, z), "filter")
    _compare_latent(ref.estimate, fast.estimate, "filter's last estimate")


def test_the_full_layout_check_fails_on_a_kernel_with_the_wrong_tyre(monkeypatch):
    """Negative control: the full-layout kernel told linear tyres for a Magic-Formula model differs from the
    reference (the comparison above can fail)."""
    from estimators.kernels import layout

    names = ("m", "Cx", "Cy", "mu")
    u, z, _ = _plant("imu", 3)
    ref, fast = _pair("jukf", "magic-formula", "full", "imu", names, 3)
    monkeypatch.setattr(layout, "tyre_id", lambda model: layout.LINEAR)
    _reset(ref, names, 3)
    _reset(fast, names, 3)
    with pytest.raises(AssertionError):
        for k in range(20):
            _compare(ref.step(u[k], z[k]), fast.step(u[k], z[k]), f"step {k}")


@pytest.mark.parametrize("B", [1, 9])
def test_full_layout_latent_batches_run_the_per_run_kernel(B):
    """A batch with a latent input runs the per-run kernel at every batch size (B = 9: rows on threads; the kernel
    across runs has no latent input), equal to the reference."""
    names = ("m", "Cx", "Cy", "mu", "b_r", "b_ay")
    u, z, _ = _plant("imu", 3)
    u, z = np.ascontiguousarray(np.tile(u, (1, 3, 1))[:, :B]), np.ascontiguousarray(np.tile(z, (1, 3, 1))[:, :B])
    model = make_model("four-wheel", tyre="magic-formula", sensor="imu")
    ref, fast = (estimators.make("jukf", model=model, batch_size=B, estimate=names, backend=be, input_noise=NOISE)
                 for be in ("numpy", "numba"))
    assert fast._fast and not fast._use_soa()
    assert fast._rows_kernel().__name__ == "jukf_full_rows"
    for est in (ref, fast):
        est.reset(x0=[20.0, 0.0, 0.0], theta0={"mu": 0.8}, seed=1)
    _compare(ref.filter(u, z), fast.filter(u, z), "filter")


@pytest.mark.parametrize("tyre, sensor, names", [
    ("magic-formula", "imu", ("m", "Cx", "Cy", "mu", "b_r", "b_ay")),
    ("magic-formula", "full-state", ("m", "Cx", "Cy", "b_delta")),
    ("linear", "imu", ("m", "Cx", "Cy", "b_r", "b_ay", "b_delta")),
    ("linear", "full-state", ("m", "Cx", "Cy"))])
def test_full_layout_batches_run_the_kernel_across_runs(tyre, sensor, names):
    """From B = 4 a full-layout joint UKF without a latent input runs the kernel across runs
    (``kernel_soa_full.py``): every step (stepping and the offline filter) equal to the reference to 1e-9, with
    per-run noise, a missing channel, a missing measurement and a gated outlier, no step handed to the reference."""
    B = 6
    u, z, _ = _plant(sensor, 3)
    u, z = np.ascontiguousarray(np.tile(u, (1, 2, 1))), np.ascontiguousarray(np.tile(z, (1, 2, 1)))
    ref, fast = _pair("jukf", tyre, "full", sensor, names, B)
    assert fast._fast and fast._use_soa() and fast._rows_kernel().__name__ == "jukf_full_soa_rows"
    fallbacks = _count_fallbacks(fast)
    for est in (ref, fast):
        est.reset(x0=[20.0, 0.0, 0.0], theta0={"mu": 0.8} if "mu" in names else None, seed=1,
                  theta_std0=np.linspace(0.2, 0.4, B)[:, None] * np.ones(len(names)) *
                  np.where([n.startswith("b_") for n in names], 0.05, 1.0))
    for k in range(60):
        _compare(ref.step(u[k], z[k]), fast.step(u[k], z[k]), f"step {k}")
    assert fallbacks == []
    _compare(ref.filter(u[60:], z[60:]), fast.filter(u[60:], z[60:]), "filter")
    _compare_monitors(ref, fast, "after filter")


def test_the_classic_layout_keeps_the_classic_kernels():
    """A classic-layout joint UKF without a latent input runs the classic kernels (per run, across runs from B = 4),
    never the full-layout one."""
    for B, kernel in ((1, "jukf_rows"), (8, "jukf_soa_rows")):
        est = estimators.make("jukf", batch_size=B)
        assert est._fast and est._rows_kernel().__name__ == kernel


def test_what_is_not_compiled_says_so():
    """The backend note names what runs the reference: the kinematic model's latent input, the dual filters' and the
    particle filter's full layout; the joint filters of the full layout and the latent input are compiled."""
    mf = make_model("four-wheel", tyre="magic-formula")
    for name in ("jukf", "jekf"):
        e = estimators.make(name, model="kinematic", backend="numba", input_noise=0.01)
        assert e.backend == "numpy" and "latent input" in e.backend_note
        for kw in ({"model": mf}, {"input_noise": 0.002}, {"model": mf, "input_noise": 0.002}):
            e = estimators.make(name, backend="numba", **kw)
            assert e.backend == "numba" and e._fast and e.backend_note is None, (name, kw)
    for name in ("dukf", "dekf", "pf-ukf"):
        e = estimators.make(name, model=mf, backend="numba")
        assert e.backend == "numpy" and "full layout" in e.backend_note
