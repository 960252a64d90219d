"""Stable-Baselines3 (optional extra ``rl``): SB3's own env checker without a warning, the VecEnv adapter
against Gymnasium's SyncVectorEnv, and a few hundred PPO steps on the native vector task."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import estimators  # noqa: F401
from estimators.apps.rl import TASK_IDS

sb3 = pytest.importorskip("stable_baselines3", reason="stable-baselines3 is not installed (pip install '.[rl]'): "
                                                      "the SB3 tests are skipped")
from stable_baselines3.common.env_checker import check_env  # noqa: E402

from estimators.apps.rl.sb3 import SB3VecEnv, make_sb3_vec_env  # noqa: E402


@pytest.mark.parametrize("env_id", TASK_IDS)
def test_sb3_check_env_without_a_warning(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gym.make(env_id, horizon=1.0).unwrapped, warn=True)


def test_sb3_check_env_still_warns_on_the_estimation_env():
    # the contrast the tasks fix: physical float64 action boxes
    with pytest.warns(UserWarning, match="float32|symmetric"):
        check_env(gym.make("FourWheelVehicle-v0").unwrapped, warn=True)


def test_vec_env_adapter_equals_sync_vector_env_same_step():
    N, kw = 3, {"horizon": 0.2}
    venv = make_sb3_vec_env("VehicleExcitation-v0", num_envs=N, **kw)
    sync = gym.make_vec("VehicleExcitation-v0", num_envs=N, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP}, **kw)
    venv.seed(5)
    obs = venv.reset()
    o2, _ = sync.reset(seed=5)
    np.testing.assert_allclose(obs, o2, rtol=1e-6, atol=1e-6)
    rng = np.random.default_rng(1)
    n_done = 0
    for _ in range(45):
        a = rng.uniform(-1, 1, (N, 2)).astype(np.float32)
        venv.step_async(a)
        obs, rew, dones, infos = venv.step_wait()
        o2, r2, te, tr, i2 = sync.step(a)
        np.testing.assert_allclose(obs, o2, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(rew, r2, rtol=1e-5, atol=1e-7)
        np.testing.assert_array_equal(dones, te | tr)
        for i in np.flatnonzero(dones):
            np.testing.assert_allclose(infos[i]["terminal_observation"], i2["final_obs"][i], rtol=1e-6, atol=1e-6)
            assert infos[i]["TimeLimit.truncated"] == bool(tr[i] and not te[i])
            n_done += 1
    assert n_done == 2 * N                                  # every row ended twice (20-step episodes)
    venv.close()
    with pytest.raises(ValueError, match="SAME_STEP"):
        SB3VecEnv(gym.make_vec("VehicleExcitation-v0", num_envs=2, vectorization_mode="vector_entry_point"))


@pytest.mark.parametrize("env_id, belief", [("VehicleExcitation-v0", None), ("VehicleTracking-v0", "dukf")])
def test_a_few_hundred_ppo_steps(env_id, belief):
    from stable_baselines3 import PPO

    venv = make_sb3_vec_env(env_id, num_envs=4, belief=belief, horizon=0.5)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, verbose=0)
    model.learn(256)
    assert model.num_timesteps == 256
    obs = venv.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (4, 2) and np.all(np.abs(action) <= 1)
    assert obs.shape == (4, venv.observation_space.shape[0])
    venv.close()


def test_ppo_example_runs_and_compares_with_the_baselines(capsys):
    import runpy
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "examples" / "train_ppo_excitation.py"
    res = runpy.run_path(str(path), run_name="example")["main"](
        ["--timesteps", "128", "--num-envs", "2", "--episodes", "2", "--horizon", "0.3", "--n-steps", "64",
         "--cma-generations", "0"])
    # no cma-speed-band: 0 generations
    assert [r["policy"] for r in res["records"]] == ["constant", "random", "sine-steer", "multisine", "ppo"]
    assert "\n| ppo (128 steps) |" in capsys.readouterr().out
