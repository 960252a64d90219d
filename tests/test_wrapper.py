"""Subscription wrapper: estimators get the applied action and the observation, never the truth."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import estimators
import vehicle_env  # noqa: F401  (registers the env ids)
from estimators.core.base import Estimate, Estimator
from estimators.analysis.wrapper import EstimatorSubscription, EstimatorSubscriptionVector, subscribe


class Spy(Estimator):
    """Records every (u, z) handed to it and every reset call; belief = the prior, unchanged."""

    name = "spy"

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.inputs: list[tuple[np.ndarray, np.ndarray]] = []
        self.resets: list[dict] = []

    def reset(self, **kw):
        self.resets.append(kw)
        return super().reset(**kw)

    def step(self, u, z):
        self.inputs.append((np.array(u, copy=True), np.array(z, copy=True)))
        return super().step(u, z)

    def _init_belief(self, x, P, phi, Pphi, rows):
        self.b = (x, P, phi, Pphi)

    def _step(self, u, z, observed, param_on):
        return np.zeros(self.B), observed.sum(1), np.full(self.B, np.nan)

    def _belief(self):
        return self.b

    def _set_belief(self, x, P, phi, Pphi, *, where):
        self.b = (x, P, phi, Pphi)


def test_single_env_spy_sees_clipped_action_and_observation_only():
    spy = Spy("four-wheel")
    env = EstimatorSubscription(gym.make("FourWheelVehicle-v0"), {"spy": spy})
    obs, info = env.reset(seed=3)
    assert isinstance(info["estimates"]["spy"], Estimate)
    # x0 from the first (full-state) observation, P0 = measurement noise std, seed passed on
    np.testing.assert_array_equal(spy.resets[-1]["x0"], obs[None])
    np.testing.assert_allclose(spy.resets[-1]["x_std0"], [[0.1, 0.1, 0.01]])
    assert spy.resets[-1]["seed"] == 3
    rng = np.random.default_rng(0)
    for i in range(20):
        action = np.array([0.5, 0.5, -0.5, 0.0, 2.0]) if i % 2 else rng.uniform(-0.05, 0.05, 5)
        obs, _, term, trunc, info = env.step(action)
        u_seen, z_seen = spy.inputs[-1]
        np.testing.assert_array_equal(u_seen[0], info["applied_action"])
        np.testing.assert_array_equal(z_seen[0], obs)
        # the truth differs from the observation by the sensor noise: the spy never got info["state"]
        assert not np.array_equal(z_seen[0], info["state"])
        assert info["estimates"]["spy"].t == pytest.approx(0.01 * (i + 1))
    # clipping really happened: the odd actions were outside the env's action box
    box = env.action_space
    expected = np.clip([0.5, 0.5, -0.5, 0.0, 2.0], box.low, box.high)
    assert not np.array_equal(expected, [0.5, 0.5, -0.5, 0.0, 2.0])
    np.testing.assert_array_equal(spy.inputs[-1][0][0], expected)
    assert len(spy.inputs) == 20
    # everything the estimator ever received is one of the arrays above: u (1, 5), z (1, 3)
    assert all(u.shape == (1, 5) and z.shape == (1, 3) for u, z in spy.inputs)


def test_native_vector_env_with_pf_ukf_and_reset_hook():
    N = 4
    venv = gym.make_vec("FourWheelVehicle-v0", num_envs=N, vectorization_mode="vector_entry_point")
    spy = Spy("four-wheel", batch_size=N)
    seen = []

    def hook(name, obs):
        seen.append((name, obs.shape))
        return {"theta0": {"m": 1600.0, "Cx": 1.6e5, "Cy": 4.5e4}}

    env = EstimatorSubscriptionVector(venv, {"spy": spy}, {"spy": hook})
    env = subscribe(env, "pf", estimators.make("pf-ukf", model="four-wheel", batch_size=N, num_particles=32))
    assert set(env.estimators) == {"spy", "pf"}
    obs, info = env.reset(seed=1)
    assert seen == [("spy", (N, 3))]
    np.testing.assert_allclose(info["estimates"]["spy"].params["m"], 1600.0)
    action = np.tile([0.01, 0.01, 0.0, 0.0, 0.02], (N, 1))
    for _ in range(30):
        obs, _, term, trunc, info = env.step(action)
        np.testing.assert_array_equal(spy.inputs[-1][0], info["applied_action"])
        np.testing.assert_array_equal(spy.inputs[-1][1], obs)
    est = info["estimates"]["pf"]
    assert est.theta.shape == (N, 3) and np.all(np.isfinite(est.theta))
    assert info["estimates_valid"].all()
    # subscribing after reset resets the newcomer at once (it can step right away)
    late = Spy("four-wheel", batch_size=N)
    env.subscribe("late", late)
    assert len(late.resets) == 1
    env.step(action)
    assert len(late.inputs) == 1


def test_vector_env_terminated_rows_get_missing_observations():
    N = 2
    venv = gym.make_vec("FourWheelVehicle-v0", num_envs=N, vectorization_mode="vector_entry_point")
    spy = Spy("four-wheel", batch_size=N)
    env = subscribe(venv, "spy", spy)
    env.reset(seed=0, options={"initial_state": np.array([[1.3, 0.0, 0.0], [20.0, 0.0, 0.0]])})
    brake = np.array([[-0.1, -0.1, -0.1, -0.1, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0]])
    for _ in range(30):
        _, _, term, _, info = env.step(brake)
        if term[0]:
            break
    assert term[0] and not info["estimates_valid"][0] and info["estimates_valid"][1]
    assert np.isnan(spy.inputs[-1][1][0]).all() and np.isfinite(spy.inputs[-1][1][1]).all()


def test_bad_subscriptions_are_rejected():
    env = gym.make("KinematicBicycle-v0")
    with pytest.raises(ValueError, match="batch_size"):
        EstimatorSubscription(env, {"x": Spy("kinematic", batch_size=2)})
    wrapped = subscribe(env, "a", Spy("kinematic"))
    with pytest.raises(ValueError, match="already subscribed"):
        wrapped.subscribe("a", Spy("kinematic"))
    with pytest.raises(ValueError, match="not subscribed"):
        EstimatorSubscription(gym.make("KinematicBicycle-v0"), {"a": Spy("kinematic")}, {"b": {}})
    with pytest.raises(ValueError, match="vector env"):
        EstimatorSubscription(gym.make_vec("KinematicBicycle-v0", num_envs=2,
                                           vectorization_mode="vector_entry_point"))
    assert isinstance(wrapped.unsubscribe("a"), Spy) and not wrapped.estimators


def test_vector_env_restarted_row_gets_its_own_estimator_reset():
    # row 0 brakes to below min_speed (terminates), autoresets (NEXT_STEP) and must then be estimated afresh:
    # its estimate equals that of an independent dukf started from the new episode's first observation and fed
    # the same (u, z) since; row 1 is never disturbed
    N = 2
    venv = gym.make_vec("FourWheelVehicle-v0", num_envs=N, vectorization_mode="vector_entry_point")
    prior = {"theta0": {"m": 1600.0, "Cx": 1.6e5, "Cy": 4.5e4}}
    env = subscribe(venv, "dukf", estimators.make("dukf", batch_size=N), prior)
    obs, info = env.reset(seed=0, options={"initial_state": np.array([[1.3, 0.0, 0.0], [20.0, 0.0, 0.0]])})
    brake = np.array([[-0.1, -0.1, -0.1, -0.1, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0]])
    for _ in range(30):
        obs, _, term, _, info = env.step(brake)
        assert not info["estimates_restarted"].any()
        if term[0]:
            break
    assert term[0] and not info["estimates_valid"][0]
    drive = np.array([[0.01, 0.01, 0.0, 0.0, 0.02]] * N)
    obs, _, term, trunc, info = env.step(drive)            # the autoreset step: row 0 starts again
    assert info["estimates_restarted"].tolist() == [True, False] and info["estimates_valid"].all()
    ref = estimators.make("dukf")
    e_ref = ref.reset(x0=obs[0], x_std0=[0.1, 0.1, 0.01], **prior)
    np.testing.assert_allclose(info["estimates"]["dukf"].theta[0], e_ref.theta[0], rtol=1e-12)
    np.testing.assert_allclose(info["estimates"]["dukf"].x[0], e_ref.x[0], rtol=1e-12)
    for _ in range(20):
        obs, _, term, trunc, info = env.step(drive)
        e_ref = ref.step(info["applied_action"][0], obs[0])
    np.testing.assert_allclose(info["estimates"]["dukf"].theta[0], e_ref.theta[0], rtol=1e-9)
    np.testing.assert_allclose(info["estimates"]["dukf"].theta_cov[0], e_ref.theta_cov[0], rtol=1e-9)
    assert not info["estimates_restarted"].any() and info["estimates_valid"].all()
