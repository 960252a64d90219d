"""Plants that differ from the estimators' model: Magic-Formula tyres, measured (noisy) inputs, other constants.

Facts from outside the code: the Magic Formula's closed form (slope B C D at zero, peak D where
C atan(B x) = pi / 2), the static axle loads of a rigid car, gymnasium's SyncVectorEnv for the vector
env's per-row streams, and the sample std of the measured-input noise against a chi-square bound.
"""

import math

import gymnasium as gym
import numpy as np
import pytest
from scipy.stats import chi2

from vehicle_env import FourWheelVehicleEnv, FourWheelVehicleVectorEnv, KinematicBicycleEnv
from vehicle_env.models import four_wheel, magic_formula as mf
from vehicle_env.models.tyre import slip_angles
from vehicle_env.params import VehicleParams

P = VehicleParams(lf=1.3, lr=1.7, m=1600.0, Cx=140000.0, Cy=52000.0)
G = 9.81


def _axle_forces(alpha, s, friction):
    """Axle forces of the Magic-Formula plant at slip angle ``alpha`` (both axles) and slip ``s`` (all wheels)."""
    s = np.asarray(s, float)
    th = np.broadcast_to(P.theta(), s.shape + (7,))
    u = np.stack([s, s, s, s, 0.0 * s], axis=-1)
    return mf.tyre_forces(u, np.asarray(alpha, float), np.asarray(alpha, float), th, friction)


@pytest.mark.parametrize("friction", [1.0, 0.4])
def test_magic_formula_slope_at_zero_equals_the_linear_stiffness(friction):
    h = 1e-6
    FxF, FyF, FxR, FyR = _axle_forces(h, h, friction)
    # two tyres per axle; slope of the pure-slip curve at 0: B C D = K (to 1 %; central-difference error ~h^2)
    assert FyF / (2 * h) == pytest.approx(P.Cy, rel=1e-2)
    assert FyR / (2 * h) == pytest.approx(P.Cy, rel=1e-2)
    assert FxF / (2 * h) == pytest.approx(P.Cx, rel=1e-2)
    assert FxR / (2 * h) == pytest.approx(P.Cx, rel=1e-2)
    # and much tighter, as the closed form says
    assert FyF / (2 * h) == pytest.approx(P.Cy, rel=1e-9)


@pytest.mark.parametrize("friction", [1.0, 0.6])
def test_magic_formula_saturates_at_friction_times_load(friction):
    L = P.lf + P.lr
    Fz_front, Fz_rear = P.m * G * P.lr / (2 * L), P.m * G * P.lf / (2 * L)       # static loads per wheel
    alpha = np.linspace(-1.2, 1.2, 240001)
    s = np.linspace(-0.2, 0.2, 240001)
    FxF, FyF, FxR, FyR = _axle_forces(alpha, s, friction)
    for F, Fz in ((FyF, Fz_front), (FyR, Fz_rear), (FxF, Fz_front), (FxR, Fz_rear)):
        peak = 2 * friction * Fz                                                 # two tyres per axle
        assert np.abs(F).max() <= peak * (1 + 1e-12)
        assert np.abs(F).max() == pytest.approx(peak, rel=1e-6)                  # the peak is reached
    # the peak sits where C atan(B x) = pi / 2 (E = 0): x = tan(pi / (2 C)) / B, B = K / (C D)
    C = mf.SHAPE["lateral"][0]
    B = P.Cy / (C * friction * Fz_front)
    assert alpha[np.argmax(FyF)] == pytest.approx(math.tan(math.pi / (2 * C)) / B, abs=2e-5)
    # odd in the slip
    np.testing.assert_allclose(FyF, -FyF[::-1], atol=1e-9 * Fz_front)


def test_body_derivatives_with_linear_forces_is_the_model():
    """The rigid-body equations the plant uses, fed the linear tyre forces, are the estimators' model."""
    rng = np.random.default_rng(3)
    x = np.array([20.0, 0.3, 0.1]) + rng.normal(size=(5, 3)) * [3, 0.3, 0.1]
    u = rng.uniform(-0.03, 0.03, size=(5, 5))
    th = np.tile(P.theta(), (5, 1))
    th[2:, 6] = 3300.0
    aF, aR = slip_angles(x[:, 0], x[:, 1], x[:, 2], u[:, 4], th[:, 0], th[:, 1])
    FxF, FxR = P.Cx * (u[:, 0] + u[:, 1]), P.Cx * (u[:, 2] + u[:, 3])
    inv_J = 1.0 / four_wheel.inertia(th[:, 0], th[:, 1], th[:, 2], th[:, 6])
    _, xdot = four_wheel.body_derivatives(x[:, 0], x[:, 1], x[:, 2], np.cos(u[:, 4]), np.sin(u[:, 4]), FxF,
                                          2 * P.Cy * aF, FxR, 2 * P.Cy * aR, th[:, 0], th[:, 1], th[:, 5],
                                          1.0 / th[:, 2], inv_J)
    np.testing.assert_allclose(np.stack(xdot, -1), four_wheel.ode(x, u, th), rtol=1e-12, atol=1e-12)


def test_magic_formula_plant_equals_linear_at_small_slip_and_falls_short_in_a_corner():
    """At 1e-4 rad the two plants agree to O(slip^2); in a 0.05 rad steady steer the MF car turns less."""
    lin = FourWheelVehicleEnv(params=P, process_noise=0.0, measurement_noise=0.0)
    mfe = FourWheelVehicleEnv(params=P, process_noise=0.0, measurement_noise=0.0, tyre="magic-formula")
    for delta, close in ((1e-4, True), (0.05, False)):
        lin.reset(seed=0)
        mfe.reset(seed=0)
        a = np.array([0.002, 0.002, 0.0, 0.0, delta])
        for _ in range(200):
            xl = lin.step(a)[4]["state"]
            xm = mfe.step(a)[4]["state"]
        if close:
            np.testing.assert_allclose(xm, xl, rtol=1e-3, atol=1e-9)
        else:
            assert xm[2] < 0.99 * xl[2]                       # less yaw rate (2.4 %): the tyres saturate


def test_vector_env_rows_equal_single_envs_with_magic_formula_and_input_noise():
    kw = dict(tyre="magic-formula", friction=0.7, input_noise=[0.003, 0.003, 0.0, 0.0, 0.001], sensor="imu",
              param_ranges={"m": (1400.0, 2000.0)}, max_episode_steps=40)
    N = 3
    venv = FourWheelVehicleVectorEnv(num_envs=N, **kw)
    sync = gym.vector.SyncVectorEnv([lambda: FourWheelVehicleEnv(**kw) for _ in range(N)])
    o1, i1 = venv.reset(seed=5)
    o2, i2 = sync.reset(seed=5)
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(0)
    for _ in range(60):                                       # through an autoreset
        a = rng.uniform(-0.02, 0.02, size=(N, 5))
        o1, _, t1, tr1, i1 = venv.step(a)
        o2, _, t2, tr2, i2 = sync.step(a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(i1["measured_action"], i2["measured_action"])
        np.testing.assert_array_equal(tr1, tr2)


def test_input_noise_measured_action_statistics_and_plant_unaffected():
    sd = np.array([0.003, 0.003, 0.002, 0.0, 0.01])
    quiet = dict(process_noise=0.0, measurement_noise=0.0)
    env = FourWheelVehicleEnv(input_noise=sd, **quiet)
    ref = FourWheelVehicleEnv(**quiet)
    env.reset(seed=1)
    ref.reset(seed=1)
    a = np.array([0.01, 0.01, 0.0, 0.0, 0.02])
    err = []
    for _ in range(400):
        _, _, _, _, info = env.step(a)
        _, _, _, _, iref = ref.step(a)
        np.testing.assert_array_equal(info["state"], iref["state"])          # the plant gets the command
        np.testing.assert_array_equal(info["applied_action"], a)
        err.append(info["measured_action"] - a)
    err = np.array(err)
    assert (err[:, 3] == 0).all()
    n = err.shape[0]
    for j in (0, 1, 2, 4):                     # sample variance within its 99.9 % chi-square interval
        v = np.sum(err[:, j] ** 2) / sd[j] ** 2
        assert chi2.ppf(5e-4, n) < v < chi2.ppf(1 - 5e-4, n)
    # without input noise the measured action is the applied one
    _, _, _, _, iref = ref.step(a)
    np.testing.assert_array_equal(iref["measured_action"], iref["applied_action"])


def test_the_subscription_wrapper_feeds_the_measured_action():
    import estimators
    from estimators.analysis.wrapper import EstimatorSubscription

    got = []
    est = estimators.make("dekf")
    orig = est.step
    est.step = lambda u, z: (got.append(np.array(u)), orig(u, z))[1]
    env = EstimatorSubscription(FourWheelVehicleEnv(input_noise=0.003), {"e": est})
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.01, 0.01, 0.0, 0.0, 0.0]))
    np.testing.assert_array_equal(got[-1][0], info["measured_action"])
    assert not np.array_equal(got[-1][0], info["applied_action"])


@pytest.mark.parametrize("kwargs, match", [
    (dict(tyre="pacejka"), "unknown tyre 'pacejka'"),
    (dict(friction=0.5), "needs tyre='magic-formula'"),
    (dict(tyre="magic-formula", friction=-1.0), "friction must be a finite number > 0, got -1.0"),
    (dict(tyre="magic-formula", friction=[1.0, 0.5]), "friction must be a number"),
    (dict(input_noise=[0.1, 0.2]), "input_noise"),
    (dict(input_noise=-0.1), "input_noise for channel 's_FL'"),
])
def test_bad_plant_options_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FourWheelVehicleEnv(**kwargs)


def test_per_row_friction_and_kinematic_has_no_tyres():
    with pytest.raises(ValueError, match="friction of row 1"):
        FourWheelVehicleVectorEnv(num_envs=2, tyre="magic-formula", friction=np.array([1.0, 0.0]))
    with pytest.raises(ValueError, match="four-wheel model only"):
        KinematicBicycleEnv(tyre="magic-formula")
    # a different friction per row: the low-friction car turns less in the same steer
    v = FourWheelVehicleVectorEnv(num_envs=2, tyre="magic-formula", friction=np.array([1.0, 0.3]),
                                  process_noise=0.0, measurement_noise=0.0)
    v.reset(seed=0)
    for _ in range(150):
        _, _, _, _, info = v.step(np.tile([0.002, 0.002, 0.0, 0.0, 0.08], (2, 1)))
    assert info["state"][1, 2] < 0.9 * info["state"][0, 2]
