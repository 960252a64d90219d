"""Baseline policies, the CMA-ES excitation (always runs) and the rl-bench command."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import estimators  # noqa: F401
from estimators.apps.cli import main
from estimators.apps.rl.baselines import ConstantPolicy, ProfilePolicy, evaluate, median_time
from estimators.apps.rl.cma_policy import (F_MIN, F_RATIO, MultisinePolicy, SpeedBandPolicy, _fitness, episode_scores,
                                           n_params, train_cma)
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


class _Core:
    speed_band = (15.0, 29.0)
    speed_obs_index = 2


def test_speed_band_policy_is_the_formula():
    # one steering tone; v_ref = clip(22 + 7 tanh(c) + 7 B sin(2 pi g t + q), 15.3, 28.7), accel = clip(k (v_ref - v))
    p = np.array([0.8, 0.0, 0.2, 0.3, 0.5, np.log(3.0), 0.4, np.log(2.0)])   # A, x_f, p, c, B, x_g, q, kappa
    pol = SpeedBandPolicy(p, tones=1, core=_Core())
    t = np.linspace(0, 9, 40)
    v = np.linspace(14.0, 30.0, 40)
    obs = np.zeros((40, 4))
    obs[:, 2] = v
    a = pol(obs, t)
    f, g = F_MIN * F_RATIO ** 0.5, F_MIN * F_RATIO ** 0.75
    v_ref = np.clip(22.0 + 7.0 * np.tanh(0.3) + 3.5 * np.sin(2 * np.pi * g * t + 0.4), 15.3, 28.7)
    np.testing.assert_allclose(a[:, 0], np.clip(0.8 * np.sin(2 * np.pi * f * t + 0.2), -1, 1), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(a[:, 1], np.clip(2.0 * (v_ref - v), -1, 1), rtol=1e-6, atol=1e-7)
    assert SpeedBandPolicy.size(2) == 11
    with pytest.raises(ValueError, match="11 parameters"):
        SpeedBandPolicy(np.zeros(19), core=_Core())
    with pytest.raises(ValueError, match="core"):
        SpeedBandPolicy(np.zeros(11))


def test_speed_band_policy_keeps_the_true_speed_in_the_band():
    # a 0.2-Hz reference far beyond a narrow band (clipped to it: a square wave), tracked with a high gain: the
    # true speed of the randomised car never leaves the band, however the full steering loads the tyres
    env = gym.make_vec("VehicleExcitation-v0", num_envs=4, vectorization_mode="vector_entry_point",
                       speed_band=(20.0, 24.0), horizon=8.0)
    #                    A1   A2   x_f1 x_f2 p1   p2   c    B     x_g  q    kappa
    pol = SpeedBandPolicy([1.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 10.0, 0.0, 0.0, np.log(5.0)], core=env.unwrapped.core)
    obs, info = env.reset(seed=4)
    lo = hi = 22.0
    for _ in range(800):
        obs, _, te, tr, info = env.step(pol(obs, info["t"]))
        lo, hi = min(lo, info["speed"].min()), max(hi, info["speed"].max())
    assert tr.all() and 20.0 < lo < 20.5 and 23.5 < hi < 24.0, (lo, hi)   # it does go from edge to edge


def test_episode_scores_common_vehicles_and_the_never_extrapolation():
    # candidates share the generation's vehicles: rows with the same seed and parameters score identically;
    # a 1-s episode identifies nothing, so the time score is t_end (max rel std / threshold)^2
    env = gym.make_vec("VehicleExcitation-v0", num_envs=4, vectorization_mode="vector_entry_point", horizon=1.0)
    core = env.unwrapped.core
    pol = SpeedBandPolicy(np.repeat(SpeedBandPolicy.x0()[None], 4, axis=0), core=core)
    sc = episode_scores(env, pol, [5, 6, 5, 6])
    for k in sc:
        np.testing.assert_array_equal(sc[k][:2], sc[k][2:])
    assert sc["time"][0] != sc["time"][1]                          # different vehicles
    obs, info = env.reset(seed=[5, 6, 5, 6])
    t = np.zeros(4)
    for _ in range(100):
        obs, _, _, tr, info = env.step(pol(obs, t))
        t = info["t"]
    worst = np.max(np.stack(list(info["rel_std"].values()), axis=1), axis=1)
    np.testing.assert_allclose(sc["time"], 1.0 * (worst / 0.02) ** 2, rtol=1e-9)
    assert (sc["time"] > 1.0).all() and np.isnan(info["identified_at"]).all()
    fit = _fitness(sc, 2, "identification-time")
    np.testing.assert_allclose(fit, -(np.median(sc["time"][:2]) + (sc["penalty"] + sc["outside_s"])[:2].mean()))


def test_cma_training_is_reproducible_and_improves_the_return():
    kw = dict(policy="multisine", objective="return", popsize=6, episodes_per_candidate=2, train_horizon=1.0,
              train_seed=3, generations=4)
    a = train_cma(600.0, **kw)
    b = train_cma(600.0, **kw)
    assert a.generations == 4 and a.evaluations == 4 * 6 * 2 and a.popsize == 6
    np.testing.assert_array_equal(a.params, b.params)               # seeded CMA-ES on seeded episodes
    # on held-out episodes the optimised excitation gains more information in 1 s than its starting point
    ev0 = evaluate(MultisinePolicy(MultisinePolicy.x0()), 8, 1_000_500, horizon=1.0)
    ev1 = evaluate(a.policy(), 8, 1_000_500, horizon=1.0)
    assert ev1.returns.mean() > ev0.returns.mean()
    with pytest.raises(ValueError, match="objective"):
        train_cma(1.0, objective="speed")
    with pytest.raises(ValueError, match="policy"):
        train_cma(1.0, policy="linear")


def test_rl_bench_json_and_bad_options(capsys, tmp_path):
    assert main(["rl-bench", "--json", "--episodes", "3", "--generations", "1", "--popsize", "2", "--train-episodes",
                 "1", "--horizon", "1", "--markdown", str(tmp_path / "rl.md")]) == 0
    out = json.loads(capsys.readouterr().out)
    page = (tmp_path / "rl.md").read_text()
    assert page.startswith("Written 20") and "`vehicle-estimation rl-bench --json --episodes 3" in page.splitlines()[0]
    assert "| constant |" in page and "| cma-speed-band |" in page
    pols = [r["policy"] for r in out["records"]]
    assert pols == ["constant", "random", "sine-steer", "multisine", "cma-speed-band"]
    for r in out["records"]:
        assert {"policy", "mean_return", "median_identified_at_s", "identified_fraction"} <= set(r)
        assert r["episodes"] == 3
    assert out["records"][0]["identified_fraction"] == 0.0     # constant steering, constant speed: m is hidden
    assert out["cma"]["generations"] == 1 and out["cma"]["train_horizon_s"] == 1.0 and out["horizon_s"] == 1.0
    for bad, opt in ((["--budget", "500"], "--budget"), (["--policy", "linear"], "--policy"),
                     (["--generations", "0"], "--generations"), (["--markdown", "rl.txt"], "--markdown"),
                     (["--markdown", str(tmp_path / "no_folder" / "rl.md")], "--markdown")):
        assert main(["rl-bench", *bad]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and opt in err
