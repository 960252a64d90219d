"""The four-wheel model with Magic-Formula tyres, the friction coefficient and sensor offsets as parameters, and
the input Jacobians.

Facts from outside the code: central finite differences of the model's own step and sensors (the Jacobians
must be their derivatives), an independent scalar implementation of the Magic-Formula car written here from
the equations (Pacejka's formula, static loads, the rigid body, classic RK4), and the chain rule (an offset
subtracted from the steering has the negative of the steering's column).
"""

import math

import numpy as np
import pytest

from vehicle_env.models import kinematic, make_model
from vehicle_env.models import magic_formula as mf
from vehicle_env.params import FULL_PARAM_NAMES, PARAM_SPACE, SIGNED_PARAM_NAMES, VehicleParams

RNG = np.random.default_rng(21)
B = 6
X = np.array([20.0, 0.3, 0.1]) + RNG.normal(size=(B, 3)) * [3.0, 0.3, 0.1]
U = RNG.uniform(-0.04, 0.04, size=(B, 5))
U[:, 4] = RNG.uniform(-0.12, 0.12, size=B)          # up to 0.12 rad: well into the Magic Formula's curve
P = VehicleParams(lf=1.25, lr=1.65, m=1550.0, Cx=120000.0, Cy=45000.0, CA=0.45, mu=0.6, b_r=0.004, b_ay=-0.06,
                  b_delta=0.01)


def _theta(model, params=P):
    th = np.tile(params.theta(model.param_names), (B, 1))
    th[B // 2:, 6] = 3300.0                            # half the rows with a given J, half derived (NaN)
    return th


def _fd(fun, v, h=1e-6):
    """Central differences of ``fun (B, n) -> (B, m)`` with a step relative to each entry: ``(B, m, n)``."""
    cols = []
    for j in range(v.shape[-1]):
        hj = h * np.maximum(1.0, np.abs(v[:, j]))
        vp, vm = v.copy(), v.copy()
        vp[:, j] += hj
        vm[:, j] -= hj
        cols.append((fun(vp) - fun(vm)) / (2.0 * hj[:, None]))
    return np.stack(cols, axis=-1)


def _close(J, Jn, rtol):
    """Per output row, relative to the row's largest entry (a column may be exactly zero)."""
    scale = np.maximum(np.abs(J).max(axis=-1, keepdims=True), 1e-12)
    err = np.abs(J - Jn) / scale
    assert err.max() < rtol, f"max relative error {err.max():.3g}"


CASES = [("linear", "full", "full-state"), ("linear", "full", "imu"), ("magic-formula", "full", "full-state"),
         ("magic-formula", "full", "imu"), ("linear", "classic", "imu")]


@pytest.mark.parametrize("tyre,layout,sensor", CASES)
def test_step_and_sensor_jacobians_match_finite_differences(tyre, layout, sensor):
    model = make_model("four-wheel", tyre=tyre, layout=layout, sensor=sensor)
    th = _theta(model, P if layout == "full" else VehicleParams(lf=1.25, lr=1.65, m=1550.0))
    xn, F, G, Gu = model.step_jac(X, U, th, input_jac=True)
    z, Hx, Hp, Hu = model.measure_jac(X, U, th, input_jac=True)
    np.testing.assert_allclose(xn, model.step(X, U, th), rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(z, model.measure(X, U, th), rtol=1e-13, atol=1e-13)
    assert F.shape == (B, 3, 3) and G.shape == (B, 3, model.ntheta) and Gu.shape == (B, 3, 5)
    assert Hx.shape == (B, 3, 3) and Hp.shape == (B, 3, model.ntheta) and Hu.shape == (B, 3, 5)
    # without input_jac: the same three arrays
    for a, b in zip(model.step_jac(X, U, th), (xn, F, G)):
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-16)
    for a, b in zip(model.measure_jac(X, U, th), (z, Hx, Hp)):
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-16)
    _close(F, _fd(lambda v: model.step(v, U, th), X), 1e-7)
    _close(Gu, _fd(lambda v: model.step(X, v, th), U), 1e-7)
    _close(Hx, _fd(lambda v: model.measure(v, U, th), X), 1e-7)
    _close(Hu, _fd(lambda v: model.measure(X, v, th), U), 1e-7)
    # parameters: the derived-J rows through lf, lr, m (a NaN J has no column), the given-J rows in every column
    dG, dH = _fd(lambda t: model.step(X, U, t), th), _fd(lambda t: model.measure(X, U, t), th)
    jj = model.param_names.index("J")
    for J_, Jn in ((G, dG), (Hp, dH)):
        _close(J_[B // 2:], Jn[B // 2:], 1e-6)
        keep = [j for j in range(model.ntheta) if j != jj]
        _close(J_[:B // 2][..., keep], Jn[:B // 2][..., keep], 1e-6)
        assert np.all(J_[:B // 2, :, jj] == 0.0)


def test_jacobians_catch_a_wrong_column():
    """Negative control: the finite-difference check fails on a Jacobian with one entry perturbed by 1 %."""
    model = make_model("four-wheel", tyre="magic-formula")
    th = _theta(model)
    _, F, G = model.step_jac(X, U, th)
    G = G.copy()
    G[:, 1, model.param_names.index("mu")] *= 1.01
    with pytest.raises(AssertionError):
        _close(G[B // 2:], _fd(lambda t: model.step(X, U, t), th)[B // 2:], 1e-6)


def test_layouts_tyres_and_signed_parameters():
    assert make_model("four-wheel").param_names == ("lf", "lr", "m", "Cx", "Cy", "CA", "J")
    assert make_model("four-wheel", tyre="magic-formula").param_names == FULL_PARAM_NAMES
    assert make_model("four-wheel", layout="full").param_names == FULL_PARAM_NAMES
    assert FULL_PARAM_NAMES[7:] == ("mu", "b_r", "b_ay", "b_delta")
    assert SIGNED_PARAM_NAMES == ("b_r", "b_ay", "b_delta")
    assert {n for n, s in PARAM_SPACE.items() if s == "identity"} == set(SIGNED_PARAM_NAMES)
    assert PARAM_SPACE["mu"] == "log" and PARAM_SPACE["m"] == "log"
    with pytest.raises(ValueError, match="needs layout='full'"):
        make_model("four-wheel", tyre="magic-formula", layout="classic")
    with pytest.raises(ValueError, match="unknown tyre 'pacejka'"):
        make_model("four-wheel", tyre="pacejka")
    with pytest.raises(ValueError, match="unknown layout 'big'"):
        make_model("four-wheel", layout="big")
    with pytest.raises(ValueError, match="kinematic model has no tyres"):
        make_model("kinematic", tyre="magic-formula")
    m = make_model("four-wheel", tyre="magic-formula")
    with pytest.raises(ValueError, match=r"theta must have 11 columns .* got 7"):
        m.step(X, U, np.tile(VehicleParams().theta(), (B, 1)))
    with pytest.raises(ValueError, match=r"theta must have 7 columns .* got 11"):
        make_model("four-wheel").measure(X, U, _theta(m))
    assert m != make_model("four-wheel") and m == make_model("four-wheel", tyre="magic-formula", layout="full")


@pytest.mark.parametrize("sensor", ["full-state", "imu"])
def test_full_linear_at_defaults_is_the_classic_model_and_mu_has_no_column(sensor):
    classic = make_model("four-wheel", sensor=sensor)
    full = make_model("four-wheel", sensor=sensor, layout="full")
    p = VehicleParams(lf=1.25, lr=1.65, m=1550.0)
    th7, th11 = _theta(classic, p), _theta(full, p)
    np.testing.assert_array_equal(full.step(X, U, th11), classic.step(X, U, th7))
    np.testing.assert_array_equal(full.measure(X, U, th11), classic.measure(X, U, th7))
    a = classic.step_jac(X, U, th7, input_jac=True)
    b = full.step_jac(X, U, th11, input_jac=True)
    for i in (0, 1, 3):
        np.testing.assert_array_equal(b[i], a[i])
    np.testing.assert_array_equal(b[2][..., :7], a[2])
    # linear tyres: mu does not act (exactly zero), nor in the sensor; any mu gives the same step
    assert np.all(b[2][..., 7] == 0.0)
    assert np.all(full.measure_jac(X, U, th11)[2][..., 7] == 0.0)
    th_mu = th11.copy()
    th_mu[:, 7] = 0.3
    np.testing.assert_array_equal(full.step(X, U, th_mu), full.step(X, U, th11))


@pytest.mark.parametrize("tyre", ["linear", "magic-formula"])
def test_offset_conventions_measured_is_true_plus_offset(tyre):
    """The model is fed the measured steering: u[4] = delta + b_delta steers like delta without offset; the
    sensors read r + b_r and ay + b_ay; the b_delta column is minus the steering's (chain rule)."""
    model = make_model("four-wheel", tyre=tyre, layout="full", sensor="imu")
    th = _theta(model)
    th0 = th.copy()
    th0[:, 8:] = 0.0
    Um = U.copy()
    Um[:, 4] += th[:, 10]
    np.testing.assert_allclose(model.step(X, Um, th), model.step(X, U, th0), rtol=1e-13, atol=1e-13)
    z, z0 = model.measure(X, Um, th), model.measure(X, U, th0)
    np.testing.assert_allclose(z - z0, np.stack([0 * th[:, 8], th[:, 9], th[:, 8]], -1), rtol=1e-9, atol=1e-12)
    _, _, G, Gu = model.step_jac(X, U, th, input_jac=True)
    _, _, Hp, Hu = model.measure_jac(X, U, th, input_jac=True)
    np.testing.assert_allclose(G[..., 10], -Gu[..., 4], rtol=1e-14, atol=1e-18)
    np.testing.assert_allclose(Hp[..., 10], -Hu[..., 4], rtol=1e-14, atol=1e-18)
    np.testing.assert_array_equal(Hp[..., 8], np.broadcast_to([0.0, 0.0, 1.0], (B, 3)))
    np.testing.assert_array_equal(Hp[..., 9], np.broadcast_to([0.0, 1.0, 0.0], (B, 3)))
    assert np.all(G[..., 8:10] == 0.0)                  # the biases do not move the vehicle


def _reference_mf_step(x, u, p, dt):
    """The Magic-Formula car, scalar, from the equations (not from the package): one RK4 step."""
    lf, lr, m, Cx, Cy, CA, J, mu, b_r, b_ay, b_delta = p
    J = ((lf + lr) / 2) ** 2 * m if math.isnan(J) else J
    g, L = 9.81, lf + lr
    Dz = (mu * m * g * lr / (2 * L), mu * m * g * lf / (2 * L))

    def F(x_, K, D, C):                           # E = 0
        return D * math.sin(C * math.atan(K / (C * D) * x_))

    delta = u[4] - b_delta
    Fx = [F(u[i], Cx, Dz[i // 2], 1.65) for i in range(4)]

    def f(vx, vy, r):
        aF = delta - math.atan((vy + lf * r) / vx)
        aR = -math.atan((vy - lr * r) / vx)
        FyF, FyR = 2 * F(aF, Cy, Dz[0], 1.3), 2 * F(aR, Cy, Dz[1], 1.3)
        FxF, FxR = Fx[0] + Fx[1], Fx[2] + Fx[3]
        X_ = FxF * math.cos(delta) - FyF * math.sin(delta) + FxR - CA * vx * vx
        Y_ = FxF * math.sin(delta) + FyF * math.cos(delta) + FyR
        N_ = lf * (FxF * math.sin(delta) + FyF * math.cos(delta)) - lr * FyR
        return np.array([vy * r + X_ / m, -vx * r + Y_ / m, N_ / J])

    x = np.asarray(x, float)
    k1 = f(*x)
    k2 = f(*(x + dt / 2 * k1))
    k3 = f(*(x + dt / 2 * k2))
    k4 = f(*(x + dt * k3))
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def test_magic_formula_model_equals_an_independent_implementation():
    model = make_model("four-wheel", tyre="magic-formula")
    th = _theta(model)
    xn = model.step(X, U, th)
    for i in range(B):
        np.testing.assert_allclose(xn[i], _reference_mf_step(X[i], U[i], th[i], 0.01), rtol=1e-12, atol=1e-12)
    # and the plant's functions of before (classic theta, friction given) are the same car
    th7 = th[:, :7]
    g = mf.frozen_ode(U, th7, 0.6)
    th_no = th.copy()
    th_no[:, 8:] = 0.0                                   # a classic theta has no offsets
    np.testing.assert_allclose(g(X)[0], model.ode(X, U, th_no), rtol=1e-14, atol=1e-14)


def test_kinematic_input_jacobian_matches_finite_differences():
    model = make_model("kinematic")
    x = np.array([1.0, -2.0, 0.3, 12.0]) + RNG.normal(size=(B, 4)) * [1, 1, 0.3, 3]
    u = np.stack([RNG.uniform(-0.4, 0.4, B), RNG.uniform(-2, 2, B)], -1)
    th = np.tile([1.2, 1.6], (B, 1))
    xn, F, G, Gu = model.step_jac(x, u, th, input_jac=True)
    np.testing.assert_allclose(xn, model.step(x, u, th), rtol=1e-14)
    _close(Gu, _fd(lambda v: model.step(x, v, th), u), 1e-7)
    _close(G, _fd(lambda t: model.step(x, u, t), th), 1e-7)
    _, _, _, Hu = model.measure_jac(x, u, th, input_jac=True)
    assert Hu.shape == (B, 4, 2) and np.all(Hu == 0.0)
    _, _, Bu = kinematic.ode_jac(x, u, th, input_jac=True)[1:]
    assert Bu.shape == (B, 4, 2)


def test_batch_first_arbitrary_leading_dimensions():
    model = make_model("four-wheel", tyre="magic-formula", sensor="imu")
    th = _theta(model)[0]
    x = np.broadcast_to(X[:4], (5, 4, 3))                  # (5, 4) batch, theta shared
    xn, F, G, Gu = model.step_jac(x, U[:4], th, input_jac=True)
    z, Hx, Hp, Hu = model.measure_jac(x, U[:4], th, input_jac=True)
    assert xn.shape == (5, 4, 3) and G.shape == (5, 4, 3, 11) and Gu.shape == (5, 4, 3, 5)
    assert z.shape == (5, 4, 3) and Hp.shape == (5, 4, 3, 11) and Hu.shape == (5, 4, 3, 5)
    one = model.step_jac(X[1], U[1], th, input_jac=True)
    for a, b in zip(one, (xn[2, 1], F[2, 1], G[2, 1], Gu[2, 1])):
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-16)


def test_magic_formula_partials_match_finite_differences():
    x = np.linspace(-0.4, 0.4, 41)
    K, D, C, E = 5e4, 4000.0, 1.3, 0.4
    F, Fx, FK, FD = mf.magic_formula_partials(x, K, D, C, E)
    np.testing.assert_allclose(F, mf.magic_formula(x, K, D, C, E), rtol=1e-15)
    h = 1e-7
    np.testing.assert_allclose(Fx, (mf.magic_formula(x + h, K, D, C, E) - mf.magic_formula(x - h, K, D, C, E)) / (2 * h),
                               rtol=1e-6, atol=1e-3)
    np.testing.assert_allclose(FK, (mf.magic_formula(x, K * (1 + h), D, C, E) - mf.magic_formula(x, K * (1 - h), D, C, E))
                               / (2 * h * K), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(FD, (mf.magic_formula(x, K, D * (1 + h), C, E) - mf.magic_formula(x, K, D * (1 - h), C, E))
                               / (2 * h * D), rtol=1e-6, atol=1e-9)
