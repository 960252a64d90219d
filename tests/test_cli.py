"""The command line: `run` against the Python API and the environment, every error path, dispatcher, --help."""

import json
import warnings

import gymnasium as gym
import numpy as np
import pytest

import vehicle_env  # noqa: F401  (registers the envs)
from estimators.apps.cli import main
from estimators.analysis import runs
from estimators.apps.experiments.paper import PAPER_GUESS

RUN_KEYS = {"model", "estimator", "profile", "seed", "steps", "duration_s", "true", "initial", "final", "final_std",
            "error_pct", "convergence_time_s", "state_rmse", "diverged", "terminated_early", "termination_reason",
            "clipped_steps", "clipped_channels", "crlb_std", "wall_time_s",
            "log_likelihood", "whiteness", "whiteness_high", "correlated", "backend", "backend_note"}


def _run_json(capsys, *argv):
    assert main(["run", "--json", *argv]) == 0
    out = capsys.readouterr().out
    return json.loads(out)  # exactly one JSON object on stdout


def _write_four_wheel_csv(path, slips, delta=0.01, dt=0.01):
    """A plain four-wheel profile file: ``slips (T, 4)`` and a constant steering angle."""
    slips = np.asarray(slips, float)
    t = np.arange(slips.shape[0]) * dt
    data = np.column_stack([t, slips, np.full(t.shape, delta)])
    np.savetxt(path, data, delimiter=",", header="t,s_FL,s_FR,s_RL,s_RR,delta", comments="", fmt="%.10g")
    return path


def test_run_json_equals_the_python_api(capsys):
    """The CLI is a thin layer: the same run through runs.simulate/estimate gives the same numbers."""
    out = _run_json(capsys, "--model", "four-wheel", "--estimator", "dukf", "--profile", "sine-steer",
                    "--true", "m=1800,lf=1.4", "--init", "m=1500,Cx=180000,Cy=40000", "--duration", "2", "--seed", "3")
    assert RUN_KEYS == set(out)
    sim = runs.simulate("four-wheel", "sine-steer", {"m": 1800.0, "lf": 1.4}, seeds=1, seed=3, duration=2.0)
    trace = runs.estimate(sim, "dukf", init=PAPER_GUESS, seed=3, backend=out["backend"])    # the backend the run used
    assert out["steps"] == 200                      # 2 s at the four-wheel model's dt of 0.01 s
    assert out["true"] == {"m": 1800.0, "Cx": 150000.0, "Cy": 50000.0}   # names not given: default vehicle
    assert out["initial"] == {"m": 1500.0, "Cx": 180000.0, "Cy": 40000.0}
    for i, n in enumerate(("m", "Cx", "Cy")):
        assert out["final"][n] == pytest.approx(trace.theta[-1, 0, i], rel=1e-12)
        assert out["final_std"][n] == pytest.approx(trace.theta_std[-1, 0, i], rel=1e-12)
    rmse = np.sqrt(np.mean((trace.x[:, 0] - sim.x[:, 0]) ** 2, axis=0))
    np.testing.assert_allclose([out["state_rmse"][s] for s in ("vx", "vy", "r")], rmse, rtol=1e-12)
    assert out["terminated_early"] is False and out["termination_reason"] is None
    assert out["clipped_steps"] == 0 and out["clipped_channels"] == {}


def test_run_kinematic_equals_the_python_api(capsys):
    out = _run_json(capsys, "--model", "kinematic", "--estimator", "dekf", "--profile", "sine-steer",
                    "--duration", "5", "--seed", "1", "--init", "lf=1.05,lr=1.95")
    sim = runs.simulate("kinematic", "sine-steer", None, seeds=1, seed=1, duration=5.0)
    trace = runs.estimate(sim, "dekf", init={"lf": 1.05, "lr": 1.95}, seed=1, backend=out["backend"])
    np.testing.assert_allclose([out["final"]["lf"], out["final"]["lr"]], trace.theta[-1, 0], rtol=1e-12)
    assert out["steps"] == 50


def test_run_that_ends_early_says_when_and_why(tmp_path, capsys):
    """Full braking: the env ends the episode below min_speed; the summary covers the steps the run lasted."""
    path = _write_four_wheel_csv(tmp_path / "brake.csv", np.tile([-0.2, -0.2, 0.0, 0.0], (200, 1)))
    out = _run_json(capsys, "--profile", str(path), "--seed", "0")
    env = gym.make("FourWheelVehicle-v0", max_episode_steps=None)   # the reference: the env itself
    env.reset(seed=0)
    for k in range(200):
        _, _, terminated, _, info = env.step([-0.2, -0.2, 0.0, 0.0, 0.01])
        if terminated:
            break
    assert terminated and "min_speed" in info["termination_reason"]
    # about 19 m/s lost at 2 Cx 0.2 / m = 35 m/s^2: ~54 steps of 0.01 s
    assert out["steps"] == k and 50 <= k <= 56
    assert out["terminated_early"] is True and out["termination_reason"] == info["termination_reason"]
    assert out["state_rmse"]["vx"] < 0.2            # scored on the steps it lasted, not on the coasting ghost
    assert main(["run", "--profile", str(path)]) == 0
    text = capsys.readouterr().out
    assert f"ENDED EARLY after {k} of 200 steps" in text and "min_speed" in text


def test_run_reports_clipped_inputs(tmp_path, capsys):
    """Half the steps ask for a front-left slip beyond the action space: those steps are reported as clipped."""
    high = gym.make("FourWheelVehicle-v0").action_space.high
    slips = np.tile([0.02, 0.02, 0.0, 0.0], (100, 1))
    slips[::2, 0] = high[0] + 0.05
    path = _write_four_wheel_csv(tmp_path / "clip.csv", slips)
    out = _run_json(capsys, "--profile", str(path))
    assert out["clipped_steps"] == 50 and out["clipped_channels"] == {"s_FL": 50}
    assert main(["run", "--profile", str(path)]) == 0
    assert "clipped to the action bounds on 50 of 100 steps" in capsys.readouterr().out


def _bad_files(tmp_path):
    (tmp_path / "ragged.csv").write_text("t,delta,a\n0,0.1\n0.1,0.1,0\n")
    (tmp_path / "text.csv").write_text("t,delta,a\n0,abc,1\n0.1,0.1,0\n")
    (tmp_path / "malformed.csv").write_text("hello world\n")
    (tmp_path / "empty.csv").write_text("")
    (tmp_path / "garbage.npz").write_bytes(b"this is not a zip file\n")
    (tmp_path / "a_file").write_text("")


ERRORS = [
    (["--estimator", "kalman9000"], "kalman9000"),
    (["--profile", "zigzag"], "zigzag"),
    (["--true", "mass=1700"], "mass"),
    (["--true", "m=-5"], "m"),
    (["--true", "m=0"], "m"),
    (["--true", "m=nan"], "m"),
    (["--true", "m1700"], "m1700"),
    (["--true", "m=abc"], "abc"),
    (["--true", "m=1e-300"], "--true"),          # the profile builds for the default vehicle: the vehicle is at fault
    (["--init", "lf=1.2"], "lf"),           # lf is not estimated by default on the four-wheel model
    (["--estimate", "m,Jz"], "Jz"),
    (["--estimate", "m,m"], "--estimate"),
    (["--estimate", ""], "--estimate"),
    (["--model", "boat"], "boat"),
    (["--sensor", "lidar"], "lidar"),
    (["--sensor", "imu", "--model", "kinematic"], "--sensor"),
    (["--duration", "-1"], "-1"),
    (["--duration", "0.001"], "--duration"),
    (["--duration", "1e7"], "--duration"),       # refused before anything is allocated
    (["--seed", "-1"], "--seed"),
    (["--model", "cascade", "--estimate", "m"], "--estimate"),
    (["--plot", "{tmp}/missing/fig.png"], "--plot"),
    (["--plot", "{tmp}/a_file/fig.png"], "--plot"),
    (["--plot", "{tmp}/fig.jpg"], "--plot"),
    (["--model", "kinematic", "--profile", "{tmp}/ragged.csv"], "ragged.csv"),
    (["--model", "kinematic", "--profile", "{tmp}/text.csv"], "text.csv"),
    (["--model", "kinematic", "--profile", "{tmp}/malformed.csv"], "malformed.csv"),
    (["--model", "kinematic", "--profile", "{tmp}/empty.csv"], "empty.csv"),
    (["--model", "kinematic", "--profile", "{tmp}/garbage.npz"], "garbage.npz"),
    (["--model", "kinematic", "--profile", "{tmp}/missing.csv"], "missing.csv"),
]


@pytest.mark.parametrize("argv, offender", ERRORS)
def test_run_invalid_arguments_exit_2_with_one_line_before_running(capsys, tmp_path, monkeypatch, argv, offender):
    _bad_files(tmp_path)
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    monkeypatch.setattr(runs, "simulate", lambda *a, **k: pytest.fail("the run started before the arguments "
                                                                       "were checked"))
    plot = tmp_path / "fig.png"
    plot_args = [] if "--plot" in argv else ["--plot", str(plot)]
    before = sorted(p.name for p in tmp_path.iterdir())
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert main(["run", "--duration", "1", *plot_args, *argv]) == 2
    assert [str(w.message) for w in caught] == []            # no warning leaks
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and offender in lines[0] and "Traceback" not in captured.err
    assert sorted(p.name for p in tmp_path.iterdir()) == before      # nothing is written


def test_run_plot_writes_png(tmp_path, capsys):
    plot = tmp_path / "run.png"
    assert main(["run", "--model", "kinematic", "--duration", "3", "--plot", str(plot)]) == 0
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "lf" in capsys.readouterr().out


def test_help_lists_every_subcommand(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for cmd in ("run", "reproduce", "bench", "profiles"):
        assert cmd in text


def test_run_cascade_equals_the_python_api(capsys):
    from estimators.analysis.cascade import run_cascade

    out = _run_json(capsys, "--model", "cascade", "--estimator", "jukf", "--duration", "4", "--seed", "2",
                    "--true", "lf=1.3,lr=1.7", "--init", "lf=1.2,lr=1.8,m=1500")
    assert RUN_KEYS == set(out)
    res = run_cascade({"lf": 1.3, "lr": 1.7}, "jukf", kinematic_profile="sine-steer", four_wheel_profile="sine-steer",
                      kinematic_duration=4.0, four_wheel_duration=4.0, seed=2,
                      batch_size=1, init={"lf": 1.2, "lr": 1.8, "m": 1500.0},
                      estimator_kwargs={"backend": out["backend"]})
    for n in ("lf", "lr", "m", "Cx", "Cy"):
        assert out["final"][n] == pytest.approx(res.params[n][0], rel=1e-12)
        assert out["final_std"][n] == pytest.approx(res.params_std[n][0], rel=1e-12)
    assert out["true"]["lf"] == 1.3 and out["initial"]["m"] == 1500.0 and out["initial"]["Cx"] == 150000.0
    assert out["steps"] == 40 + 400            # 4 s of each phase: kinematic dt 0.1 s, four-wheel 0.01 s
    assert out["terminated_early"] is False and out["termination_reason"] is None
    phases = (res.kinematic.estimate.health, res.four_wheel.estimate.health)
    assert out["log_likelihood"] == pytest.approx(sum(float(h.log_likelihood[0]) for h in phases), rel=1e-12)
    assert out["correlated"] is any(bool(h.correlated[0]) for h in phases)
    # the whiteness statistic and its bound: the four-wheel phase's (4 s: its 10 s window is not full yet)
    assert out["whiteness"] is None and np.isnan(phases[1].whiteness[0])
    assert out["whiteness_high"] == pytest.approx(float(phases[1].whiteness_high[0]), rel=1e-12)


def test_particle_filter_runs_are_reproducible(capsys):
    first = _run_json(capsys, "--estimator", "pf-ukf", "--duration", "1", "--seed", "5")
    second = _run_json(capsys, "--estimator", "pf-ukf", "--duration", "1", "--seed", "5")
    assert first["final"] == second["final"]


@pytest.mark.skipif(not __import__("os").path.isdir("/proc/self"), reason="needs Linux /proc (uncreatable paths)")
@pytest.mark.parametrize("argv", [
    ["run", "--duration", "1", "--plot", "/proc/vehicle-estimation-test.png"],
    ["reproduce", "--out", "/proc/vehicle-estimation-test"],
    ["calibrate", "--out", "/proc/vehicle-estimation-test"],
    ["profiles", "record", "roundabout-v0", "--out", "/proc/vehicle-estimation-test.npz"],
])
def test_an_output_that_cannot_be_created_is_refused_up_front(capsys, argv):
    """/proc takes no new files even for root (whom os.access lets through): every command tries, then refuses."""
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and ("--plot" in err[0] or "--out" in err[0])
