"""The command line: `run` (JSON keys, numbers, exit status 2 on bad arguments), dispatcher, --help."""

import json

import numpy as np
import pytest

from estimators.cli import main
from estimators.experiments import runs

RUN_KEYS = {"model", "estimator", "profile", "seed", "steps", "true", "initial", "final", "final_std", "error_pct",
            "convergence_time_s", "state_rmse", "diverged", "wall_time_s"}


def _run_json(capsys, *argv):
    assert main(["run", "--json", *argv]) == 0
    out = capsys.readouterr().out
    return json.loads(out)  # exactly one JSON object on stdout


def test_run_json_keys_and_consistent_numbers(capsys):
    out = _run_json(capsys, "--model", "four-wheel", "--estimator", "dukf", "--profile", "sine-steer",
                    "--true", "m=1800,lf=1.4", "--init", "m=1500,Cx=180000,Cy=40000", "--duration", "2", "--seed", "3")
    assert RUN_KEYS <= set(out)
    assert out["steps"] == 200                      # 2 s at the four-wheel default dt 0.01 s
    assert out["true"] == {"m": 1800.0, "Cx": 150000.0, "Cy": 50000.0}   # names not given: default vehicle
    assert out["initial"] == {"m": 1500.0, "Cx": 180000.0, "Cy": 40000.0}
    for n in ("m", "Cx", "Cy"):
        expected = 100 * (out["final"][n] - out["true"][n]) / out["true"][n]
        assert out["error_pct"][n] == pytest.approx(expected)
        assert out["final_std"][n] > 0
    assert set(out["state_rmse"]) == {"vx", "vy", "r"}
    assert isinstance(out["diverged"], bool)


def test_run_equals_the_python_api(capsys):
    """The CLI is a thin layer: the same run through runs.simulate/estimate gives the same final values."""
    out = _run_json(capsys, "--model", "kinematic", "--estimator", "dekf", "--profile", "sine-steer",
                    "--duration", "5", "--seed", "1", "--init", "lf=1.05,lr=1.95")
    sim = runs.simulate("kinematic", "sine-steer", None, seeds=1, seed=1, duration=5.0)
    trace = runs.estimate(sim, "dekf", init={"lf": 1.05, "lr": 1.95})
    np.testing.assert_allclose([out["final"]["lf"], out["final"]["lr"]], trace.theta[-1, 0], rtol=1e-12)


@pytest.mark.parametrize("argv, offender", [
    (["--estimator", "kalman9000"], "kalman9000"),
    (["--profile", "zigzag"], "zigzag"),
    (["--true", "mass=1700"], "mass"),
    (["--true", "m=-5"], "m"),
    (["--true", "m=0"], "m"),
    (["--true", "m=nan"], "m"),
    (["--true", "m1700"], "m1700"),
    (["--true", "m=abc"], "abc"),
    (["--init", "lf=1.2"], "lf"),           # lf is not estimated by default on the four-wheel model
    (["--estimate", "m,Jz"], "Jz"),
    (["--model", "boat"], "boat"),
    (["--sensor", "lidar"], "lidar"),
    (["--duration", "-1"], "-1"),
])
def test_run_invalid_arguments_exit_2_with_one_line(capsys, tmp_path, argv, offender):
    plot = tmp_path / "fig.png"
    assert main(["run", "--duration", "1", "--plot", str(plot), *argv]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and offender in lines[0]
    assert not plot.exists()                 # nothing is written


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


def test_run_cascade_reports_all_five(capsys):
    out = _run_json(capsys, "--model", "cascade", "--estimator", "jukf", "--duration", "4",
                    "--true", "lf=1.3,lr=1.7", "--init", "lf=1.2,lr=1.8,m=1500")
    assert RUN_KEYS <= set(out)
    assert set(out["final"]) == {"lf", "lr", "m", "Cx", "Cy"}
    assert out["true"]["lf"] == 1.3 and out["initial"]["m"] == 1500.0 and out["initial"]["Cx"] == 150000.0
    assert out["steps"] == 40 + 400            # 4 s of each phase: kinematic dt 0.1 s, four-wheel 0.01 s
    for n in out["final"]:
        assert out["error_pct"][n] == pytest.approx(100 * (out["final"][n] / out["true"][n] - 1))


def test_particle_filter_runs_are_reproducible(capsys):
    first = _run_json(capsys, "--estimator", "pf-ukf", "--duration", "1", "--seed", "5")
    second = _run_json(capsys, "--estimator", "pf-ukf", "--duration", "1", "--seed", "5")
    assert first["final"] == second["final"]
