"""Vehicle models against facts that do not come from our code.

* trajectories vs scipy.integrate.solve_ivp (DOP853, rtol 1e-10) with the same
  zero-order-hold input;
* Jacobians vs central finite differences;
* batch shapes vs element-wise calls;
* physics: steady-state cornering of the linear single-track model, analytic
  coast-down under air drag, kinematic small-angle limits and straight motion.
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from vehicle_env.models import four_wheel, kinematic, make_model
from vehicle_env.params import VehicleParams

P = VehicleParams()
TH4 = P.theta()                  # [lf, lr, m, Cx, Cy, CA, J], J NaN: derived
TH4_ASYM = VehicleParams(lf=1.2, lr=1.8, m=1500.0, Cx=120000.0, Cy=45000.0, CA=0.7).theta()
TH2 = np.array([1.2, 1.8])


# ---------------------------------------------------------------- solve_ivp
def _reference(ode, x0, inputs, dt, hold):
    """solve_ivp over blocks of ``hold`` steps in which the input is constant (ZOH)."""
    xs = [np.asarray(x0, float)]
    x = xs[0]
    for b in range(0, len(inputs), hold):
        u = inputs[b]
        t_eval = dt * np.arange(1, hold + 1)
        sol = solve_ivp(lambda t, y: ode(y, u), (0.0, hold * dt), x, method="DOP853",
                        rtol=1e-10, atol=1e-12, t_eval=t_eval)
        assert sol.success
        xs.extend(sol.y.T)
        x = sol.y[:, -1]
    return np.array(xs)


def _rollout(model, x0, inputs, theta):
    xs = [np.asarray(x0, float)]
    for u in inputs:
        xs.append(model.step(xs[-1], u, theta))
    return np.array(xs)


def _max_rel(a, ref):
    # error relative to each channel's magnitude over the trajectory
    scale = np.maximum(np.abs(ref).max(axis=0), 1e-12)
    return float((np.abs(a - ref) / scale).max())


@pytest.mark.parametrize("theta", [TH4, TH4_ASYM], ids=["sym", "asym"])
def test_four_wheel_rk4_matches_solve_ivp(theta):
    # 10 s sine steer with front-drive slips; input held over 0.5 s blocks of 50 steps
    dt, hold, n = 0.01, 50, 1000
    t = dt * np.arange(n)
    tb = t - np.mod(t, hold * dt)
    u = np.zeros((n, 5))
    u[:, 0] = u[:, 1] = 0.004 + 0.002 * np.sin(0.7 * tb)
    u[:, 4] = 0.03 * np.sin(2 * np.pi * 0.3 * tb)
    model = make_model("four-wheel", dt=dt)
    x0 = [20.0, 0.0, 0.0]
    got = _rollout(model, x0, u, theta)
    ref = _reference(lambda y, uu: four_wheel.ode(y, uu, theta), x0, u, dt, hold)
    # RK4 global error ~ (dt / tau)^4 with tau ~ 0.1 s: ~1e-8; the requirement is 1e-5
    assert _max_rel(got, ref) < 1e-5
    assert abs(ref[-1, 2]) > 1e-3 and ref[:, 2].std() > 1e-2   # the test exercised the yaw dynamics


def test_kinematic_rk4_matches_solve_ivp():
    dt, hold, n = 0.1, 5, 100
    t = dt * np.arange(n)
    tb = t - np.mod(t, hold * dt)
    u = np.stack([0.2 * np.sin(0.5 * tb), 0.5 * np.cos(0.3 * tb)], axis=-1)
    model = make_model("kinematic", dt=dt)
    x0 = [0.0, 0.0, 0.3, 10.0]
    got = _rollout(model, x0, u, TH2)
    ref = _reference(lambda y, uu: kinematic.ode(y, uu, TH2), x0, u, dt, hold)
    assert _max_rel(got, ref) < 1e-5


# ---------------------------------------------------------------- Jacobians
def _fd(fun, v, rel=1e-6):
    """Central finite differences of ``fun`` with respect to the vector ``v``: (m, n)."""
    v = np.asarray(v, float)
    cols = []
    for i in range(v.size):
        h = rel * max(abs(v[i]), 1.0)
        e = np.zeros_like(v)
        e[i] = h
        cols.append((fun(v + e) - fun(v - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def _fd_theta(fun, th, rel=1e-6):
    """:func:`_fd` over the finite entries of ``th``; a NaN entry (a derived J) gets a zero column (the
    spec: a derived J has no parameter of its own, its dependence is in the lf, lr, m columns)."""
    th = np.asarray(th, float)
    ok = np.isfinite(th)
    base = th.copy()

    def sub(v):
        full = base.copy()
        full[ok] = v
        return fun(full)

    d = _fd(sub, th[ok], rel)
    out = np.zeros(d.shape[:-1] + (th.size,))
    out[..., ok] = d
    return out


def _with_J(th, J):
    th = np.array(th, float)
    th[6] = np.nan if J is None else J
    return th


def _close(a, b, scale_rows=None):
    # central FD error ~ h^2 f''' + eps f / h ~ 1e-8 relative: compare at 1e-5 of each row's scale
    scale = np.maximum(np.abs(b).max(axis=-1, keepdims=True), 1e-9)
    np.testing.assert_allclose(a / scale, b / scale, rtol=0, atol=1e-5)


FW_POINTS = [
    (np.array([20.0, 0.4, 0.15]), np.array([0.01, 0.012, 0.0, 0.002, 0.05]), TH4),
    (np.array([8.0, -0.8, -0.3]), np.array([-0.02, -0.02, 0.01, 0.01, -0.2]), TH4_ASYM),
]


@pytest.mark.parametrize("substeps", [1, 3])
@pytest.mark.parametrize("x,u,th", FW_POINTS)
def test_four_wheel_step_jacobians(x, u, th, substeps):
    """All seven columns of G (CA, and J where given) against central differences; where J is derived its
    column is zero and the derived inertia's dependence sits in the lf, lr, m columns (the FD moves it)."""
    model = make_model("four-wheel", dt=0.01, substeps=substeps)
    for J in (None, 3000.0):
        thJ = _with_J(th, J)
        xn, F, G = model.step_jac(x, u, thJ)
        assert G.shape == (3, 7)
        np.testing.assert_array_equal(xn, model.step(x, u, thJ))
        _close(F, _fd(lambda v: model.step(v, u, thJ), x))
        _close(G, _fd_theta(lambda v: model.step(x, u, v), thJ))
        assert np.abs(G[:, 5]).max() > 0 and (np.abs(G[:, 6]).max() > 0) == (J is not None)
    # the derived J moves with m: G's m column differs between a derived J and the same J given explicitly
    Jd = ((th[0] + th[1]) / 2) ** 2 * th[2]
    _, _, Gd = model.step_jac(x, u, _with_J(th, None))
    _, _, Ge = model.step_jac(x, u, _with_J(th, Jd))
    np.testing.assert_allclose(model.step(x, u, _with_J(th, None)), model.step(x, u, _with_J(th, Jd)), rtol=1e-15)
    assert abs(Gd[2, 2] - Ge[2, 2]) > 1e-3 * abs(Gd[2, 2])
    # m's derived-inertia share equals J's column times dJ/dm: G_m(derived) = G_m(given) + G_J(given) (L/2)^2
    np.testing.assert_allclose(Gd[:, 2], Ge[:, 2] + Ge[:, 6] * ((th[0] + th[1]) / 2) ** 2, rtol=1e-10, atol=1e-16)


@pytest.mark.parametrize("sensor", ["full-state", "imu"])
@pytest.mark.parametrize("x,u,th", FW_POINTS)
def test_four_wheel_measure_jacobians(x, u, th, sensor):
    model = make_model("four-wheel", sensor=sensor)
    for J in (None, 3000.0):
        thJ = _with_J(th, J)
        z, Hx, Hp = model.measure_jac(x, u, thJ)
        assert Hp.shape == (3, 7)
        np.testing.assert_allclose(z, model.measure(x, u, thJ), rtol=1e-14)
        _close(Hx, _fd(lambda v: model.measure(v, u, thJ), x))
        fd_p = _fd_theta(lambda v: model.measure(x, u, v), thJ)
        np.testing.assert_allclose(Hp, fd_p, rtol=1e-5, atol=1e-9 * np.abs(fd_p).max() + 1e-12)


def test_imu_ay_is_lateral_acceleration():
    # ay = vy_dot + vx r (acceleration of the CG in body y), independent of our measure code
    x, u, th = FW_POINTS[0]
    f = four_wheel.ode(x, u, th)
    z = four_wheel.measure(x, u, th, "imu")
    assert z[1] == pytest.approx(f[1] + x[0] * x[2], rel=1e-12)


@pytest.mark.parametrize("substeps", [1, 2])
def test_kinematic_jacobians(substeps):
    model = make_model("kinematic", dt=0.1, substeps=substeps)
    x, u = np.array([3.0, -2.0, 0.7, 12.0]), np.array([0.25, -1.0])
    xn, F, G = model.step_jac(x, u, TH2)
    np.testing.assert_array_equal(xn, model.step(x, u, TH2))
    _close(F, _fd(lambda v: model.step(v, u, TH2), x))
    _close(G, _fd(lambda v: model.step(x, u, v), TH2))
    z, Hx, Hp = model.measure_jac(x, u, TH2)
    np.testing.assert_array_equal(z, x)
    _close(Hx, _fd(lambda v: model.measure(v, u, TH2), x))
    np.testing.assert_array_equal(Hp, np.zeros((4, 2)))


# ---------------------------------------------------------------- batch shapes
def _elementwise(fun, X, U, T):
    out = None
    for idx in np.ndindex(X.shape[:-1]):
        res = fun(X[idx], U[idx], T[idx])
        res = res if isinstance(res, tuple) else (res,)
        if out is None:
            out = [np.empty(X.shape[:-1] + r.shape) for r in res]
        for o, r in zip(out, res):
            o[idx] = r
    return out


def _assert_batch_equals_elementwise(model, X, U, T):
    """Every model function on a (2, 3) batch equals its element-by-element calls."""
    for fun in (model.ode, model.step, model.step_jac, model.measure, model.measure_jac):
        batched = fun(X, U, T)
        batched = batched if isinstance(batched, tuple) else (batched,)
        for b, e in zip(batched, _elementwise(fun, X, U, T)):
            assert b.shape == e.shape
            np.testing.assert_allclose(b, e, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("sensor", ["full-state", "imu"])
def test_four_wheel_batch_equals_elementwise(sensor):
    rng = np.random.default_rng(0)
    shape = (2, 3)
    X = np.array([20.0, 0.0, 0.0]) + rng.normal(size=shape + (3,)) * [3.0, 0.3, 0.1]
    U = rng.uniform(-0.05, 0.05, size=shape + (5,))
    T = TH4 * rng.uniform(0.8, 1.2, size=shape + (7,))
    T[..., 6] = np.where(rng.uniform(size=shape) < 0.5, np.nan, rng.uniform(3000, 4500, size=shape))  # mixed J
    assert np.isnan(T[..., 6]).any() and np.isfinite(T[..., 6]).any()
    model = make_model("four-wheel", sensor=sensor, substeps=2)
    _assert_batch_equals_elementwise(model, X, U, T)
    # broadcasting one theta over the batch
    np.testing.assert_allclose(model.step(X, U, TH4), model.step(X, U, np.broadcast_to(TH4, shape + (7,))))


@pytest.mark.parametrize("name,kw,rows", [("four-wheel", {}, 1), ("four-wheel", {"substeps": 2}, 3),
                                           ("four-wheel", {}, 6), ("four-wheel", {"tyre": "magic-formula"}, 1),
                                           ("kinematic", {}, 2)])
def test_rollout_equals_steps(name, kw, rows):
    # rollout steps a few four-wheel vehicles one by one on Python floats: the numbers of model.step (arrays)
    rng = np.random.default_rng(2)
    model = make_model(name, **kw)
    T = 80
    if name == "four-wheel":
        x0 = np.array([20.0, 0.0, 0.0]) + rng.normal(size=(rows, 3)) * [3.0, 0.3, 0.1]
        u = rng.uniform(-0.05, 0.05, size=(T, rows, 5))
        th = TH4 * rng.uniform(0.8, 1.2, size=(rows, 7))
        th[:, 6] = np.where(np.arange(rows) % 2 == 0, np.nan, 4000.0)              # derived and explicit J
        if model.layout == "full":
            th = np.concatenate([th, np.tile([0.9, 0.0, 0.0, 0.0], (rows, 1))], axis=1)
    else:
        x0 = rng.normal(size=(rows, 4)) + [0, 0, 0, 10]
        u = rng.uniform([-0.5, -3], [0.5, 3], size=(T, rows, 2))
        th = rng.uniform(1.0, 2.0, size=(rows, 2))
    out = model.rollout(x0, u, th)
    x, ref = x0, np.empty_like(out)
    for k in range(T):
        x = ref[k] = model.step(x, u[k], th)
    np.testing.assert_array_equal(out, ref)
    np.testing.assert_array_equal(model.rollout(x0[0], u[:, 0], th[0]), ref[:, 0])      # one vehicle, no batch axis


def test_float_stepper_equals_float_step_terms():
    # the one-vehicle env's per-step terms (theta's computed once) are float_step_terms' numbers, to the bit
    rng = np.random.default_rng(4)
    for J in (np.nan, 4000.0):
        th = TH4 * rng.uniform(0.8, 1.2, size=7)
        th[6] = J
        fs = four_wheel.FloatStepper(th)
        assert fs.matches(th.copy())
        for _ in range(20):
            u = rng.uniform(-0.1, 0.1, size=(1, 5))
            assert fs.terms(u) == four_wheel.float_step_terms(u, th)[0]
        other = th.copy()
        other[2] *= 1.0 + 1e-15                   # negative control: another vehicle, by one bit of m
        assert not fs.matches(other)
        assert four_wheel.FloatStepper(other).terms(u) != fs.terms(u)


def test_kinematic_batch_equals_elementwise():
    rng = np.random.default_rng(1)
    shape = (2, 3)
    X = rng.normal(size=shape + (4,)) + [0, 0, 0, 10]
    U = rng.uniform([-0.5, -3], [0.5, 3], size=shape + (2,))
    T = rng.uniform(1.0, 2.0, size=shape + (2,))
    model = make_model("kinematic")
    _assert_batch_equals_elementwise(model, X, U, T)


# ---------------------------------------------------------------- physics
def test_steady_state_cornering_yaw_gain():
    """Linear single-track (bicycle) steady-state yaw-rate gain.

    Steady cornering at constant vx with small angles, axle cornering stiffnesses
    C_F = C_R = 2 Cy (two tyres per axle, the track width neglected), slip angles
    alpha_F = delta - (vy + lf r)/vx, alpha_R = -(vy - lr r)/vx:
        lateral:  m vx r = C_F alpha_F + C_R alpha_R
        yaw:      lf C_F alpha_F = lr C_R alpha_R
      => F_yF = m vx r lr / L, F_yR = m vx r lf / L, and
         alpha_F - alpha_R = delta - L r / vx = m vx r (lr / (L C_F) - lf / (L C_R))
      => r / delta = vx / (L + K vx^2),  K = m (lr C_R - lf C_F) / (L C_F C_R)
    Sign convention: delta > 0 steers left and gives r > 0; K > 0 is understeer
    (here: CG ahead of the middle, lf < lr), K < 0 oversteer (stable below
    vx_crit = sqrt(-L / K)).
    Rear-wheel drive slips balance air drag so that they add no lateral force.
    """
    cases = [(1.5, 1.5, 10.0), (1.5, 1.5, 25.0), (1.2, 1.8, 20.0), (1.2, 1.8, 30.0),
             (1.7, 1.3, 10.0), (1.7, 1.3, 20.0)]
    lf = np.array([c[0] for c in cases])
    lr = np.array([c[1] for c in cases])
    v_ref = np.array([c[2] for c in cases])
    m, Cx, Cy, CA = 1700.0, 150000.0, 50000.0, 0.5
    theta = np.stack([lf, lr, np.full_like(lf, m), np.full_like(lf, Cx), np.full_like(lf, Cy), np.full_like(lf, CA),
                      np.full_like(lf, np.nan)], axis=-1)
    delta = 0.005
    model = make_model("four-wheel", dt=0.01)
    x = np.stack([v_ref, 0 * v_ref, 0 * v_ref], axis=-1)
    for _ in range(1500):   # 15 s: the lateral/yaw modes settle within ~1 s, the speed loop ~3 s
        vx = x[:, 0]
        # rear traction: drag feed-forward + P speed loop (longitudinal only)
        s = (CA * vx**2 + m * 2.0 * (v_ref - vx)) / (2 * Cx)
        u = np.stack([0 * s, 0 * s, s, s, np.full_like(s, delta)], axis=-1)
        x = model.step(x, u, theta)
    xdot = model.ode(x, u, theta)
    assert np.abs(xdot).max() < 1e-6                # steady state reached
    L = lf + lr
    C_F = C_R = 2 * Cy
    K = m * (lr * C_R - lf * C_F) / (L * C_F * C_R)
    vx = x[:, 0]
    gain_theory = vx / (L + K * vx**2)
    # small-angle theory vs the model's arctan / cos(delta) / vy r terms: deviations O(angle^2) with angles
    # ~ delta = 5e-3, i.e. ~3e-5 (observed); 1e-3 leaves margin yet would catch a wrong stiffness or lever arm
    np.testing.assert_allclose(x[:, 2] / delta, gain_theory, rtol=1e-3)
    # the cases are informative: understeer gain below, oversteer above the neutral gain vx / L
    assert gain_theory[3] < 0.8 * vx[3] / L[3] and gain_theory[5] > 1.3 * vx[5] / L[5]


def test_coast_down_under_drag():
    # all slips 0, delta 0, vy = r = 0: m vx_dot = -CA vx^2  =>  vx(t) = vx0 / (1 + CA vx0 t / m)
    for CA, m, vx0 in [(0.5, 1700.0, 30.0), (0.9, 1200.0, 40.0)]:
        th = VehicleParams(m=m, CA=CA).theta()
        model = make_model("four-wheel", dt=0.1)
        x = np.array([vx0, 0.0, 0.0])
        u = np.zeros(5)
        xs = [x]
        for _ in range(600):
            xs.append(model.step(xs[-1], u, th))
        xs = np.array(xs)
        t = 0.1 * np.arange(601)
        vx_exact = vx0 / (1.0 + CA * vx0 * t / m)
        # RK4 on a smooth ODE with rate CA vx0 / m ~ 0.03 /s: error ~1e-12; bound 1e-9
        np.testing.assert_allclose(xs[:, 0], vx_exact, rtol=1e-9)
        np.testing.assert_array_equal(xs[:, 1:], 0.0)
        assert vx_exact[-1] < 0.7 * vx0   # the drag did act


@pytest.mark.parametrize("lf,lr", [(1.5, 1.5), (1.1, 1.9), (2.0, 1.0)])
def test_kinematic_small_angle_limits(lf, lr):
    v, delta = 12.0, 1e-3
    th = np.array([lf, lr])
    f = kinematic.ode(np.array([0.0, 0.0, 0.0, v]), np.array([delta, 0.0]), th)
    L = lf + lr
    # psi_dot = v / L * tan(delta) * cos(beta) ~ v delta / L, relative error O(delta^2) ~ 1e-6
    assert f[2] == pytest.approx(v * delta / L, rel=1e-5)
    # direction of travel relative to the heading: beta ~ lr / L * delta
    beta = np.arctan2(f[1], f[0])
    assert beta == pytest.approx(lr / L * delta, rel=1e-5)
    assert np.hypot(f[0], f[1]) == pytest.approx(v, rel=1e-14)


def test_kinematic_straight_line_and_constant_acceleration():
    model = make_model("kinematic", dt=0.1)
    x = np.array([1.0, 2.0, 0.0, 10.0])
    for _ in range(100):
        x = model.step(x, np.array([0.0, 0.0]), TH2)
    np.testing.assert_allclose(x, [1.0 + 10.0 * 10.0, 2.0, 0.0, 10.0], rtol=1e-12)
    # heading psi0, constant a: s(t) = v0 t + a t^2 / 2 along psi0 (RK4 is exact for this polynomial)
    psi0, v0, a = 0.4, 5.0, 1.5
    x = np.array([0.0, 0.0, psi0, v0])
    for _ in range(50):
        x = model.step(x, np.array([0.0, a]), TH2)
    s = v0 * 5.0 + 0.5 * a * 25.0
    np.testing.assert_allclose(x, [s * np.cos(psi0), s * np.sin(psi0), psi0, v0 + a * 5.0], rtol=1e-12)


def _readme_four_wheel_ode(x, u, theta):
    """The four-wheel equations of the docs (Environments page), transcribed independently of the model code (scalars, math)."""
    vx, vy, r = x
    s_fl, s_fr, s_rl, s_rr, d = u
    lf, lr, m, Cx, Cy, CA, J = theta
    J = ((lf + lr) / 2) ** 2 * m if math.isnan(J) else J
    a_f = d - math.atan((vy + lf * r) / vx)
    a_r = -math.atan((vy - lr * r) / vx)
    fx_f, fx_r = Cx * (s_fl + s_fr), Cx * (s_rl + s_rr)
    fy_f, fy_r = Cy * a_f + Cy * a_f, Cy * a_r + Cy * a_r                 # two tyres per axle
    vx_dot = vy * r + (fx_f * math.cos(d) - fy_f * math.sin(d) + fx_r - CA * vx**2) / m
    vy_dot = -vx * r + (fx_f * math.sin(d) + fy_f * math.cos(d) + fy_r) / m
    r_dot = (lf * (fx_f * math.sin(d) + fy_f * math.cos(d)) - lr * fy_r) / J
    return np.array([vx_dot, vy_dot, r_dot])


def test_four_wheel_ode_is_the_readme_equations():
    """The batched ODE (one definition, shared by ``step``, ``step_jac`` and the profile driver) equals the
    the docs' equations evaluated one point at a time; and the driver's scalar RK4 equals ``step``."""
    from vehicle_env.profiles.driver import _rk4

    rng = np.random.default_rng(7)
    x = np.array([20.0, 0.3, 0.1]) + rng.normal(size=(4, 6, 3))
    u = rng.normal(size=(4, 1, 5)) * 0.02
    theta = np.array([1.3, 1.7, 1800.0, 1.4e5, 5.5e4, 0.5, 1.0]) * (1 + 0.1 * rng.normal(size=(4, 6, 7)))
    for J, CA in ((np.nan, 0.5), (4100.0, 0.8)):
        theta[..., 5], theta[..., 6] = CA * (1 + 0.1 * rng.normal(size=(4, 6))), J
        got = four_wheel.ode(x, u, theta)
        for idx in np.ndindex(4, 6):
            ref = _readme_four_wheel_ode(x[idx], u[idx[0], 0], theta[idx])
            # same formulas in another order of operations: a few ulps of the largest term (~1e3 m/s^2)
            np.testing.assert_allclose(got[idx], ref, rtol=1e-12, atol=1e-10)
        lf, lr, m, Cx, Cy, CA_, J_ = theta[1, 2]
        s = u[1, 0]
        scalar = _rk4(tuple(x[1, 2]), s[0] + s[1], s[2] + s[3], s[4], 0.01,
                      (lf, lr, m, Cx, Cy, CA_, None if math.isnan(J_) else J_))
        np.testing.assert_allclose(scalar, four_wheel.step(x[1, 2], s, theta[1, 2], 0.01, 1),
                                   rtol=1e-14, atol=1e-14)


def test_the_one_vehicle_jacobian_is_the_batched_one_to_the_bit():
    """``ode_jac`` of one vehicle in a batch of one (computed on Python floats) equals its row of a batched call (the
    array path) bit for bit: derived and given yaw inertia, with and without the input Jacobian."""
    rng = np.random.default_rng(5)
    n = 64
    x = rng.normal([20.0, 0.3, 0.1], [8.0, 1.0, 0.5], size=(n, 3))
    x[::9, 1:] = 0.0
    u = rng.normal(0.0, 0.05, size=(n, 5))
    theta = np.array([1.4, 1.6, 1700.0, 1.5e5, 5e4, 0.4, np.nan]) * rng.uniform(0.5, 1.5, size=(n, 7))
    theta[::2, 6] = rng.uniform(1500.0, 4000.0, size=theta[::2].shape[0])
    for input_jac in (False, True):
        batched = four_wheel.ode_jac(x, u, theta, input_jac=input_jac)
        for i in range(n):
            alone = four_wheel.ode_jac(x[i:i + 1], u[i:i + 1], theta[i:i + 1], input_jac=input_jac)
            for a, b in zip(alone, batched):
                assert a.shape == (1,) + b.shape[1:]
                assert a.tobytes() == b[i:i + 1].tobytes(), (i, a, b[i])
