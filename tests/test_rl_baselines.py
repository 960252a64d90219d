"""Baseline policies, the CMA-ES excitation (always runs) and the rl-bench command."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import estimators  # noqa: F401
from estimators.cli import main
from estimators.rl.baselines import ConstantPolicy, ProfilePolicy, evaluate, median_time
from estimators.rl.cma_policy import F_MIN, F_RATIO, MultisinePolicy, n_params, train_cma
from vehicle_env.profiles import make_profile


def test_multisine_policy_is_the_formula():
    # one tone per channel: steer = A sin(2 pi f t + p), accel = c + B sin(2 pi g t + q), f = 0.02 * 100**sigmoid(x)
    p = np.array([0.4, 0.0, 0.3, 0.2, np.log(3.0), -1.0, 0.1])      # A, x_f, p, B, x_g, q, c
    pol = MultisinePolicy(p, tones=1)
    t = np.linspace(0, 7, 50)
    a = pol(None, t)
    f = F_MIN * F_RATIO ** 0.5                                        # sigmoid(0) = 1/2: 0.2 Hz
    g = F_MIN * F_RATIO ** 0.75                                       # sigmoid(log 3) = 3/4
    np.testing.assert_allclose(a[:, 0], 0.4 * np.sin(2 * np.pi * f * t + 0.3), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(a[:, 1], 0.1 + 0.2 * np.sin(2 * np.pi * g * t - 1.0), rtol=1e-6, atol=1e-7)
    assert n_params(3) == 19
    with pytest.raises(ValueError, match="19 parameters"):
        MultisinePolicy(np.zeros(5), tones=3)


def test_profile_policy_replays_the_profile_through_the_action_map():
    # the sine-steer profile as a policy: the steering the task applies equals the profile's own steering
    env = gym.make("VehicleExcitation-v0", horizon=2.0, param_ranges={}, measurement_noise=0.0001, process_noise=0.0)
    core = env.unwrapped.core
    pol = ProfilePolicy("sine-steer", core)
    prof = make_profile("sine-steer", "four-wheel", duration=2.0)
    obs, info = env.reset(seed=0)
    for k in range(150):
        obs, _, _, _, info = env.step(pol(obs[None], np.array([info["t"]]))[0])
    # delta = steer * delta_max(v): the profile's steering up to the speed difference of the plan
    assert info["applied_action"][4] == pytest.approx(prof.u[149, 4], rel=1e-2)       # delta_max ~ 1/v^2
    # the map's inverse tyre model ignores the front tyres' drag F_yF sin(delta) (the profile's driver does not)
    assert info["speed"] == pytest.approx(prof.signals["v_ref"][149], abs=0.1)


def test_median_time_counts_never_as_infinite():
    assert median_time(np.array([1.0, 2.0, np.nan])) == 2.0
    assert median_time(np.array([1.0, np.nan, np.nan])) is None


def test_cma_training_is_reproducible_and_improves_the_return():
    kw = dict(popsize=6, episodes_per_candidate=2, train_horizon=1.0, train_seed=3, max_generations=4)
    a = train_cma(600.0, **kw)
    b = train_cma(600.0, **kw)
    assert a.generations == 4 and a.evaluations == 4 * 6 * 2
    np.testing.assert_array_equal(a.params, b.params)               # seeded CMA-ES on seeded episodes
    # on held-out episodes the optimised excitation gains more information in 1 s than its starting point
    x0 = np.zeros(n_params(3))
    x0[:3] = 0.5
    ev0 = evaluate(MultisinePolicy(x0), 8, 500, horizon=1.0)
    ev1 = evaluate(a.policy(), 8, 500, horizon=1.0)
    assert ev1.returns.mean() > ev0.returns.mean()
    with pytest.raises(ValueError, match="objective"):
        train_cma(1.0, objective="speed")


def test_rl_bench_json_and_bad_options(capsys):
    assert main(["rl-bench", "--json", "--episodes", "3", "--budget", "5", "--train-horizon", "0.3", "--horizon", "1",
                 "--max-generations", "1"]) == 0
    out = json.loads(capsys.readouterr().out)
    pols = [r["policy"] for r in out["records"]]
    assert pols == ["constant", "random", "sine-steer", "multisine", "cma-multisine"]
    for r in out["records"]:
        assert {"policy", "mean_return", "median_identified_at_s", "identified_fraction"} <= set(r)
        assert r["episodes"] == 3
    assert out["records"][0]["identified_fraction"] == 0.0     # constant steering, constant speed: m is hidden
    assert main(["rl-bench", "--budget", "500"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--budget" in err
