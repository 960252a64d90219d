"""The learning curve of the PPO example (optional extra ``rl``): a checkpoint's evaluation is the policy
trained on exactly that many steps, evaluated on the held-out episodes; the callback does not change
training; the example's artefacts have the structure the docs include."""

from __future__ import annotations

import csv
import json
import runpy
from pathlib import Path

import numpy as np
import pytest

import estimators  # noqa: F401

pytest.importorskip("stable_baselines3", reason="stable-baselines3 is not installed (pip install '.[rl]'): "
                                                "the learning-curve tests are skipped")
import torch  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402

from estimators.apps.rl.baselines import HELD_OUT_SEED_BASE, evaluate  # noqa: E402
from estimators.apps.rl.sb3 import LearningCurve, deterministic_policy, make_sb3_vec_env  # noqa: E402

KW = {"horizon": 0.3}
EPISODES, SEED = 3, HELD_OUT_SEED_BASE + 7


def _model():
    venv = make_sb3_vec_env("VehicleExcitation-v0", num_envs=2, **KW)
    venv.seed(0)
    return PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=2, use_sde=True, sde_sample_freq=8,
               seed=0, verbose=0)


def _params(model):
    return torch.cat([p.detach().flatten() for p in model.policy.parameters()]).numpy().copy()


def test_a_checkpoint_is_the_policy_trained_on_its_steps_and_the_curve_does_not_change_training():
    # rollouts of 2 x 32 = 64 steps; checkpoints every 64: 0, 64, 128, 192
    long = _model()
    curve = LearningCurve(64, EPISODES, SEED, **KW)
    long.learn(192, callback=curve)
    assert [r["timesteps"] for r in curve.rows] == [0, 64, 128, 192]
    # the same training for 64 steps, no callback: evaluated directly, it equals the 64-step checkpoint
    short = _model()
    short.learn(64)
    direct = evaluate(deterministic_policy(short), EPISODES, SEED, **KW)
    ck = curve.evaluations[1]
    np.testing.assert_array_equal(ck.returns, direct.returns)
    np.testing.assert_array_equal(ck.final_rel_error, direct.final_rel_error)
    np.testing.assert_array_equal(ck.outside_limits, direct.outside_limits)
    assert curve.rows[1]["mean_return"] == direct.summary("ppo")["mean_return"]
    # negative controls: the other checkpoints' policies evaluate differently, so the equality above is not vacuous
    for i in (0, 2, 3):
        assert not np.array_equal(curve.evaluations[i].returns, direct.returns), i
    # the end of training: the final checkpoint is the model learn returned, and training with the callback
    # gave the same network as training without it
    plain = _model()
    plain.learn(192)
    np.testing.assert_array_equal(_params(plain), _params(long))
    final = evaluate(deterministic_policy(long), EPISODES, SEED, **KW)
    np.testing.assert_array_equal(curve.evaluations[-1].returns, final.returns)
    # an evaluation on other episodes differs (the seed reaches the checkpoints' env)
    other = evaluate(deterministic_policy(long), EPISODES, SEED + EPISODES, **KW)
    assert not np.array_equal(other.returns, final.returns)


def test_learning_curve_rejects_bad_arguments():
    with pytest.raises(ValueError, match="every must be >= 0"):
        LearningCurve(-1, 2, SEED)
    with pytest.raises(ValueError, match="episodes must be >= 1, got 0"):
        LearningCurve(10, 0, SEED)


def test_example_writes_the_learning_curve_artefacts(tmp_path, capsys):
    path = Path(__file__).resolve().parent.parent / "examples" / "train_ppo_excitation.py"
    main = runpy.run_path(str(path), run_name="example")["main"]
    out = tmp_path / "rl"
    argv = ["--timesteps", "200", "--num-envs", "2", "--episodes", "2", "--horizon", "0.3", "--n-steps", "32",
            "--eval-every", "100", "--cma-generations", "1", "--out", str(out)]
    res = main(argv)
    names = ["constant", "random", "sine-steer", "multisine", "cma-speed-band"]
    assert [r["policy"] for r in res["records"]] == names + ["ppo"]
    # rollouts of 64 steps: the first boundaries at or after 0, 100, 200 and the end (256 steps collected)
    steps = [r["timesteps"] for r in res["curve"]]
    assert steps == [0, 128, 256] and res["training"]["timesteps"] == 256
    # the final record is a direct evaluation of the returned model on the same held-out episodes
    direct = evaluate(deterministic_policy(res["model"]), 2, HELD_OUT_SEED_BASE, horizon=0.3).summary("ppo")
    for k in ("mean_return", "identified_fraction", "outside_limits_fraction", "median_final_abs_rel_error"):
        assert res["ppo"][k] == direct[k], k
    # and the baselines' records are direct evaluations too (the random one with its own fresh seed)
    from estimators.apps.rl.baselines import ConstantPolicy
    const = evaluate(ConstantPolicy(), 2, HELD_OUT_SEED_BASE, horizon=0.3).summary("constant")
    assert res["baselines"][0]["mean_return"] == const["mean_return"]

    rows = list(csv.DictReader(open(out / "learning_curve.csv")))
    assert [int(r["timesteps"]) for r in rows] == steps
    assert float(rows[-1]["mean_return"]) == pytest.approx(res["ppo"]["mean_return"], rel=1e-12)
    assert {"identified_fraction", "median_identified_at_s", "outside_limits_fraction", "train_wall_s",
            "train_cpu_s"} <= set(rows[0])
    doc = json.loads((out / "learning_curve.json").read_text())
    assert [r["policy"] for r in doc["baselines"]] == names
    assert doc["curve"] == json.loads(json.dumps(res["curve"]))
    st = doc["stamp"]
    assert st["cores"] >= 1 and st["cpu"] and st["date"][:2] == "20"
    assert st["command"].startswith("python examples/train_ppo_excitation.py --timesteps 200")
    assert {"torch", "stable-baselines3", "gymnasium", "numpy", "vehicle-estimation"} <= set(st["versions"])
    assert doc["training"]["cpu_s"] > 0 and doc["training"]["wall_s"] > 0
    md = (out / "learning_curve.md").read_text()
    assert md == capsys.readouterr().out
    assert st["date"] in md and st["cpu"] in md and "`" + st["command"] + "`" in md
    for r in rows:
        assert f"\n| {r['timesteps']} | {float(r['mean_return']):.2f} |" in md
    for n in names:
        assert f"\n| {n} |" in md
    assert (out / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # --replot redraws the same tables from the JSON, without training
    again = tmp_path / "again"
    main(["--replot", str(out / "learning_curve.json"), "--out", str(again)])
    assert (again / "learning_curve.md").read_text() == md
    assert (again / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("bad, match", [(["--timesteps", "0"], "--timesteps must be >= 1, got 0"),
                                        (["--horizon", "nan"], "--horizon must be a positive"),
                                        (["--eval-every", "-5"], "--eval-every must be >= 0, got -5"),
                                        (["--torch-threads", "0"], "--torch-threads must be >= 1, got 0")])
def test_example_rejects_bad_options(bad, match, capsys):
    path = Path(__file__).resolve().parent.parent / "examples" / "train_ppo_excitation.py"
    main = runpy.run_path(str(path), run_name="example")["main"]
    with pytest.raises(SystemExit) as e:
        main(bad)
    assert e.value.code == 2
    assert match in capsys.readouterr().err
