"""Scenario sweeps: spec validation, grouping invariance, `run --json` equality, failed runs, resume after
kill -9, the report's numbers, Ray, the example spec."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.dataset as pads
import pytest

import estimators
from estimators.apps.cli import main
from estimators.analysis import runs
from estimators.apps.sweep import load_spec, make_report, parse_spec, run_sweep
from estimators.apps.sweep.plan import expand, plan_tasks
from estimators.apps.sweep.spec.parse import tomllib
from estimators.apps.sweep.store import Store

from _helpers import spec_toml

ROOT = Path(__file__).resolve().parent.parent
#: columns allowed to differ between two executions of the same sweep
VOLATILE = ("wall_time_s", "batch")

KINEMATIC = spec_toml(name="k", model="kinematic", estimators=["dukf", "pf-ukf"], profiles=["sine-steer", "multisine"],
                      duration=8.0, seeds=[3, 7], vehicles=[{"name": "short", "lf": 1.2, "lr": 1.4}],
                      vehicle_ranges={"count": 2, "lf": [1.0, 2.0], "lr": [1.0, 2.0]},
                      vary={"init_scale": [0.8, 1.25], "measurement_noise_scale": [1.0, 2.0]})


def _write(tmp_path, text, name="spec.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _rows(out) -> pd.DataFrame:
    return pd.read_parquet(Path(out) / "runs").sort_values("run_id").reset_index(drop=True)


def _assert_same_results(a: pd.DataFrame, b: pd.DataFrame, rtol=1e-9) -> None:
    assert list(a["run_id"]) == list(b["run_id"])
    for c in a.columns:
        if c in VOLATILE:
            continue
        if a[c].dtype.kind == "f":
            np.testing.assert_allclose(a[c].to_numpy(), b[c].to_numpy(), rtol=rtol, atol=0, equal_nan=True,
                                       err_msg=c)
        else:
            assert list(a[c]) == list(b[c]), c


# ------------------------------------------------------------------------------------ spec validation
BAD_SPECS = [
    ("colour = 1", "colour"),                                              # unknown key
    ("model = 'boat'", "model"),
    ("model = 3", "model"),
    ("estimators = ['kalman9000']", "kalman9000"),
    ("estimators = 3", "estimators"),
    ("estimators = []", "estimators"),                                     # empty grid
    ("estimators = ['dukf', 'dukf']", "estimators"),
    ("profiles = ['zigzag']", "zigzag"),
    ("profiles = ['highway:nowhere-v0']", "nowhere-v0"),
    ("profiles = ['missing.csv']", "missing.csv"),
    ("profiles = []", "profiles"),
    ("duration = -1.0", "duration"),
    ("duration = 'long'", "duration"),
    ("duration = 0.01", "duration"),                                       # less than one 0.1 s step
    ("seeds = 0", "seeds"),
    ("seeds = []", "seeds"),
    ("seeds = [-1]", "seeds"),
    ("seeds = [1, 1]", "seeds"),
    ("seeds = 'many'", "seeds"),
    ("seeds = true", "seeds"),
    ("estimate = ['m']", "estimate"),                                      # not a kinematic parameter
    ("estimate = 'lf, lr'", "estimate"),
    ("sensor = 'imu'", "sensor"),                                          # kinematic has no imu
    ("vehicles = [{lf = 1.2}]", "vehicles[0]"),
    ("vehicles = [{name = 'a', mass = 1500.0}]", "mass"),
    ("vehicles = [{name = 'a', lf = -1.0}]", "vehicles[0].lf"),
    ("vehicles = [{name = 'a', mu = 0.6}]", "mu"),                           # not a vehicle parameter
    ("vehicles = [{name = 'a'}, {name = 'a'}]", "'a'"),
    ("vehicles = 'a'", "vehicles"),
    ("vehicle_ranges = {count = 0, lf = [1.0, 2.0]}", "vehicle_ranges.count"),
    ("vehicle_ranges = {lf = [1.0, 2.0]}", "vehicle_ranges.count"),
    ("vehicle_ranges = {count = 2, lf = [2.0, 1.0]}", "vehicle_ranges.lf"),
    ("vehicle_ranges = {count = 2, length = [2.0, 3.0]}", "length"),
    ("vehicle_ranges = {count = 2}", "vehicle_ranges"),
    ("vary = {speed = [1.0]}", "speed"),
    ("vary = {init_scale = []}", "vary.init_scale"),
    ("vary = {init_scale = [-0.5]}", "vary.init_scale"),
    ("vary = {init_scale = 0.8}", "vary.init_scale"),
    ("vary = {measurement_noise_scale = [1.0, 1.0]}", "vary.measurement_noise_scale"),
    ("init = {m = 1500.0}", "init"),                                       # m is not estimated
    ("init = {lf = 1.2}\nvary = {init_scale = [0.8]}", "init"),
    ("estimator_options = {dukf = {no_such_option = 1}}", "estimator_options.dukf"),
    ("estimator_options = {dukf = {nis_window = 1}}", "estimator_options.dukf"),
    ("estimator_options = {dekf = {nis_window = 200}}", "dekf"),           # dekf is not in the sweep
    ("traces = 'yes'", "traces"),
    ("trace_dt = -1.0", "trace_dt"),
    ("batch_size = 0", "batch_size"),
    ("batch_size = 2.5", "batch_size"),
    ("model = ", "TOML"),                                                  # not TOML at all
    # the plant and what the estimators are told (issue 10)
    ("model = 'four-wheel'\ntyre = 'pacejka'", "'tyre'"),
    ("tyre = 'magic-formula'", "'tyre'"),                                  # the kinematic model has no tyres
    ("model = 'four-wheel'\ntyre = 'magic-formula'\nfriction = -1.0", "'friction'"),
    ("model = 'four-wheel'\nfriction = 0.8", "'friction'"),                # linear tyres
    ("model = 'four-wheel'\nvary = {friction = [0.8]}", "'vary.friction'"),
    ("input_noise = [0.01, 0.01, 0.01]", "'input_noise'"),                 # kinematic: delta, a
    ("input_noise = -0.01", "'input_noise'"),
    ("known = {CA = 0.5}", "'CA'"),                                        # not a kinematic parameter
    ("known = {lf = 1.2}", "'known'"),                                     # lf is estimated
    ("model = 'four-wheel'\nknown = {CA = [0.6, 0.0]}", "'known.CA'"),      # std <= 0
    ("model = 'four-wheel'\nknown = {CA = '0.6+-0'}", "'known.CA'"),
    # the estimator's tyre (issue 21): the estimated names checked against each estimator's model
    ("model = 'four-wheel'\ntyre = 'magic-formula'\nestimate = ['m', 'mu']", "'estimate'"),   # dukf: classic
    ("model = 'four-wheel'\ntyre = 'magic-formula'\nestimate = ['m', 'mu']\n"
     "estimator_options = {dukf = {tyre = 'pacejka'}}", "'estimator_options.dukf'"),
    ("model = 'four-wheel'\nestimate = ['m', 'mu']\nestimator_options = {dukf = {tyre = 'magic-formula'}}",
     "'estimate'"),                                                        # mu of a linear-tyre plant
    ("model = 'four-wheel'\nestimate = ['m', 'b_q']\nestimator_options = {dukf = {layout = 'full'}}",
     "'estimate'"),
]
VALID_BASE = {"model": "model = 'kinematic'", "estimators": "estimators = ['dukf']",
              "profiles": "profiles = ['sine-steer']"}


def _spec_text(line: str) -> str:
    key = line.split("=")[0].strip()
    base = [v for k, v in VALID_BASE.items() if k != key]
    return "\n".join(base + [line]) + "\n"


@pytest.mark.parametrize("line, offender", BAD_SPECS)
def test_spec_errors_exit_2_with_one_line_naming_the_key(tmp_path, capsys, line, offender):
    spec = _write(tmp_path, _spec_text(line))
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--quiet"]) == 2
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and offender in lines[0], cap.err
    assert cap.out == ""
    assert not out.exists()                        # nothing created


def test_missing_required_keys_and_missing_file(tmp_path, capsys):
    for key in VALID_BASE:
        text = "\n".join(v for k, v in VALID_BASE.items() if k != key) + "\n"
        assert main(["sweep", str(_write(tmp_path, text)), "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and repr(key) in err[0]
    assert main(["sweep", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "nope.toml" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_ray_missing_says_how_to_install(tmp_path, capsys, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_ray(name, *a, **kw):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real_import(name, *a, **kw)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    spec = _write(tmp_path, _spec_text("seeds = 1"))
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--executor", "ray"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'pip install' in err[0] and "[ray]" in err[0]
    assert not (tmp_path / "o").exists()


def test_existing_output_needs_resume_and_the_same_spec(tmp_path, capsys):
    spec = _write(tmp_path, _spec_text("duration = 2.0"))
    out = tmp_path / "o"
    assert main(["sweep", str(spec), "--out", str(out), "--quiet", "--workers", "1"]) == 0
    before = sorted(p.name for p in (out / "runs").iterdir())
    assert main(["sweep", str(spec), "--out", str(out), "--quiet"]) == 2
    assert "--resume" in capsys.readouterr().err
    (tmp_path / "x").mkdir()
    other = _write(tmp_path / "x", _spec_text("duration = 3.0"))          # same name, another duration
    assert main(["sweep", str(other), "--out", str(out), "--quiet", "--resume"]) == 2
    err = capsys.readouterr().err
    assert "differs" in err and "duration" in err
    assert sorted(p.name for p in (out / "runs").iterdir()) == before
    assert main(["sweep", str(spec), "--out", str(out), "--quiet", "--resume"]) == 0   # nothing left to do


# ------------------------------------------------------------------------------------ the grid
def test_grid_is_full_factorial_and_every_plan_covers_each_run_once(tmp_path):
    spec = load_spec(_write(tmp_path, KINEMATIC))
    assert spec.run_count == 2 * 2 * 3 * 2 * 2 * 2           # estimators, profiles, vehicles, seeds, axes
    ids = [r.run_id for g in expand(spec).values() for r in g]
    assert len(ids) == len(set(ids)) == spec.run_count
    for bs, workers in ((1, 1), (5, 2), (64, 1), (1000, 4)):
        tasks = plan_tasks(spec, batch_size=bs, workers=workers)
        planned = [r.run_id for t in tasks for r in t.runs]
        assert sorted(planned) == sorted(ids)
        assert max(t.size for t in tasks) <= bs
        assert all(len({(r.profile, r.estimator) for r in t.runs}) == 1 for t in tasks)   # one group per batch
    skip = set(ids[:10])
    assert sorted(r.run_id for t in plan_tasks(spec, skip=skip) for r in t.runs) == sorted(set(ids) - skip)


def test_drawn_vehicles_are_uniform_in_their_ranges_and_stable(tmp_path):
    base = "\n".join(VALID_BASE.values())
    big = load_spec(_write(tmp_path, base + "\n[vehicle_ranges]\ncount = 400\nlf = [1.0, 2.0]\nm = [1000.0, 2000.0]\n"))
    small = load_spec(_write(tmp_path, base + "\n[vehicle_ranges]\ncount = 3\nlf = [1.0, 2.0]\nm = [1000.0, 2000.0]\n",
                             "small.toml"))
    lf = np.array([v.values["lf"] for v in big.vehicles])
    assert lf.min() >= 1.0 and lf.max() <= 2.0
    # uniform on [1, 2]: mean 1.5, std 1/sqrt(12); 400 draws: the mean is within 4 standard errors
    assert abs(lf.mean() - 1.5) < 4 / np.sqrt(12 * 400)
    assert big.vehicles[:3] == small.vehicles           # vehicle i does not depend on count


# ------------------------------------------------------------------------------------ per-run simulate
def test_simulate_per_run_settings_equal_each_run_alone():
    true = {"lf": np.array([1.2, 1.5, 1.9]), "lr": np.array([1.6, 1.5, 1.1])}
    scale = np.array([1.0, 0.5, 3.0])
    sim = runs.simulate("kinematic", "multisine", true, seeds=[4, 9, 2], duration=5.0,
                        measurement_noise_scale=scale)
    for b, s in enumerate((4, 9, 2)):
        one = runs.simulate("kinematic", "multisine", {"lf": true["lf"][b], "lr": true["lr"][b]}, seeds=1, seed=s,
                            duration=5.0, measurement_noise=scale[b] * np.array([0.5, 0.5, 0.01, 0.1]))
        np.testing.assert_allclose(sim.z[:, b], one.z[:, 0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(sim.x[:, b], one.x[:, 0], rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(sim.u[:, b], one.u[:, 0])
    assert sim.seeds == (4, 9, 2)


# ------------------------------------------------------------------------------------ grouping invariance
@pytest.fixture(scope="module")
def kinematic_sweeps(tmp_path_factory):
    """The same sweep with 1 worker and batches of 1, 1 worker and batches of 64, 2 workers and batches of 5."""
    tmp = tmp_path_factory.mktemp("sweeps")
    spec = load_spec(_write(tmp, KINEMATIC))
    outs = {}
    for label, workers, bs in (("w1-b1", 1, 1), ("w1-b64", 1, 64), ("w2-b5", 2, 5)):
        outs[label] = tmp / label
        res = run_sweep(spec, outs[label], workers=workers, batch_size=bs, quiet=True)
        assert res.failed == 0 and res.ran == spec.run_count
    return spec, outs


def test_results_do_not_depend_on_workers_or_batch_size(kinematic_sweeps):
    spec, outs = kinematic_sweeps
    ref = _rows(outs["w1-b1"])
    assert len(ref) == spec.run_count and ref["run_id"].is_unique
    assert (ref["error"] == "").all()
    for label in ("w1-b64", "w2-b5"):
        got = _rows(outs[label])
        assert not got["warnings"].str.contains("redone alone").any()     # the batches really ran batched
        _assert_same_results(ref, got)
    # the particle filter's own random stream is per run too (pf-ukf rows are part of the comparison)
    assert (ref["estimator"] == "pf-ukf").sum() == spec.run_count // 2


def test_dataset_columns_and_readers(kinematic_sweeps):
    spec, outs = kinematic_sweeps
    out = outs["w1-b64"]
    df = pd.read_parquet(out / "runs")
    table = pads.dataset(str(out / "runs"), format="parquet").to_table()
    assert table.num_rows == len(df) == spec.run_count
    need = ["run_id", "estimator", "model", "profile", "vehicle", "seed", "init_scale", "measurement_noise_scale",
            "nees", "nis_mean", "convergence_time_s", "diverged", "inconsistent", "terminated_early", "steps",
            "wall_time_s", "error"]
    need += [f"{k}_{p}" for p in ("lf", "lr") for k in ("true", "init", "final", "std", "error_pct")]
    assert set(need) <= set(df.columns)
    row = df.iloc[0]
    for p in ("lf", "lr"):
        assert row[f"error_pct_{p}"] == pytest.approx(100 * (row[f"final_{p}"] / row[f"true_{p}"] - 1))
        assert row[f"init_{p}"] == pytest.approx(row["init_scale"] * row[f"true_{p}"], rel=1e-15)
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["run_count"] == spec.run_count and meta["status"] == "complete" and meta["failed"] == 0
    assert meta["version"] == estimators_version()
    assert meta["spec"]["vary"]["init_scale"] == [0.8, 1.25]
    assert not (out / ".tmp").exists()


def estimators_version():
    from importlib.metadata import version

    return version("vehicle-estimation")


def test_measurement_noise_scale_reaches_the_plant(kinematic_sweeps):
    """The estimator is told the default noise, so twice the plant's sensor noise shows in the NIS: per dof
    about 4 (the variance ratio 2^2) instead of about 1."""
    _, outs = kinematic_sweeps
    df = _rows(outs["w1-b64"])
    d = df[df["estimator"] == "dukf"]
    lo, hi = d.loc[d["measurement_noise_scale"] == 1.0, "nis_mean"], d.loc[d["measurement_noise_scale"] == 2.0, "nis_mean"]
    assert lo.between(0.5, 1.6).all(), lo
    assert hi.between(2.5, 6.0).all(), hi


# ------------------------------------------------------------------------------------ a row is `run --json`
def _run_json(capsys, *argv):
    assert main(["run", "--json", *argv]) == 0
    return json.loads(capsys.readouterr().out)


def _assert_row_is_run(row, out, names):
    for p in names:
        assert out["true"][p] == row[f"true_{p}"]
        assert out["initial"][p] == row[f"init_{p}"]
        for key, col in (("final", "final_"), ("final_std", "std_"), ("error_pct", "error_pct_")):
            assert out[key][p] == pytest.approx(row[col + p], rel=1e-9, abs=1e-12), (key, p)
    conv = out["convergence_time_s"]
    if any(conv[p] is None for p in names):
        assert np.isnan(row["convergence_time_s"])
    else:
        assert max(conv[p] for p in names) == pytest.approx(row["convergence_time_s"], abs=1e-6)
    assert out["steps"] == row["steps"]
    assert out["diverged"] == row["diverged"]
    assert out.get("terminated_early", False) == row["terminated_early"]


def test_kinematic_rows_equal_run_json(kinematic_sweeps, capsys):
    _, outs = kinematic_sweeps
    df = _rows(outs["w2-b5"])
    picks = df[(df["measurement_noise_scale"] == 1.0)].groupby(["estimator", "profile"]).head(1)
    for _, row in picks.iterrows():
        true = f"lf={row['true_lf']!r},lr={row['true_lr']!r}"
        init = f"lf={row['init_lf']!r},lr={row['init_lr']!r}"
        out = _run_json(capsys, "--model", "kinematic", "--estimator", row["estimator"], "--profile", row["profile"],
                        "--true", true, "--init", init, "--duration", "8", "--seed", str(row["seed"]))
        _assert_row_is_run(row, out, ("lf", "lr"))


def test_four_wheel_rows_equal_run_json(tmp_path, capsys):
    spec = load_spec(_write(tmp_path, spec_toml(
        model="four-wheel", estimators=["dekf"], profiles=["sine-steer"], sensor="imu", duration=1.5, seeds=[0, 5],
        vehicles=[{"name": "heavy", "m": 2100.0, "Cy": 65000.0}, {"name": "default"}])))
    run_sweep(spec, tmp_path / "o", workers=1, quiet=True)
    df = _rows(tmp_path / "o")
    assert len(df) == 4
    for _, row in df.iterrows():
        true = "m=2100.0,Cy=65000.0" if row["vehicle"] == "heavy" else ""
        out = _run_json(capsys, "--model", "four-wheel", "--estimator", "dekf", "--profile", "sine-steer",
                        "--sensor", "imu", "--true", true, "--duration", "1.5", "--seed", str(row["seed"]))
        _assert_row_is_run(row, out, ("m", "Cx", "Cy"))


def test_estimator_tyre_in_the_sweep_spec(tmp_path):
    """``[estimator_options.<name>] tyre = "magic-formula"``: the estimator's Magic-Formula model with ``mu`` and
    the offsets estimated; the rows carry their truths (``true_mu`` the plant's friction, ``true_b_r`` its offset),
    the same final estimates as the API on the same data; the message of a wrong name is the API's."""
    import estimators as E
    from estimators.core.arguments import ArgumentError
    from vehicle_env.models import make_model

    spec = load_spec(_write(tmp_path, """
model = "four-wheel"
estimators = ["jekf"]
profiles = ["double-lane-change"]
sensor = "imu"
duration = 1.0
tyre = "magic-formula"
friction = 0.7
offsets = {b_r = 0.004}
estimate = ["m", "Cx", "Cy", "mu", "b_r"]
[estimator_options.jekf]
tyre = "magic-formula"
"""))
    run_sweep(spec, tmp_path / "o", workers=1, quiet=True)
    row = _rows(tmp_path / "o").iloc[0]
    assert row["error"] == "" and row["true_mu"] == 0.7 and row["true_b_r"] == 0.004
    for p in ("mu", "b_r"):
        assert np.isfinite(row[f"final_{p}"]) and row[f"std_{p}"] > 0
    with pytest.raises(ArgumentError) as api:
        E.make("jekf", sensor="imu", estimate=("m", "b_q"), tyre="magic-formula")
    with pytest.raises(ArgumentError) as check:
        E.get("jekf").check_settings({"tyre": "magic-formula"}, make_model("four-wheel", sensor="imu"), ("m", "b_q"))
    assert str(api.value) == str(check.value) and "b_q" in str(api.value)


# ------------------------------------------------------------------------------------ failed runs
class _Flaky:
    """A Dual EKF that refuses vehicles with a front axle beyond 1.9 m (a stand-in for any failing run)."""

    def __new__(cls, **kw):
        lf = np.asarray((kw.get("known") or {}).get("lf", 1.5))
        if np.any(lf > 1.9):
            raise RuntimeError(f"flaky filter: lf {float(lf.max()):.2f} m\nis too long")
        return estimators.make("dekf", **kw)


@pytest.fixture
def flaky():
    from estimators.core import registry

    estimators.register("flaky", _Flaky)
    yield "flaky"
    registry._registered.pop("flaky", None)


def test_a_failing_run_becomes_a_row_and_the_sweep_goes_on(tmp_path, capsys, flaky):
    spec = _write(tmp_path, spec_toml(
        model="kinematic", estimators=["flaky", "dekf"], profiles=["sine-steer"], estimate=["lr"], duration=4.0,
        seeds=3, vehicles=[{"name": "ok", "lf": 1.4}, {"name": "long", "lf": 2.0}]))
    out = tmp_path / "o"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "1", "--quiet"]) == 1
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1].startswith("3 of 12 runs failed")
    df = _rows(out)
    bad = df[df["error"] != ""]
    assert set(bad["vehicle"]) == {"long"} and set(bad["estimator"]) == {"flaky"} and len(bad) == 3
    assert (bad["error"] == "RuntimeError: flaky filter: lf 2.00 m is too long").all()    # one line
    assert bad["final_lr"].isna().all() and (bad["true_lf"] == 2.0).all()
    # the flaky filter's good runs equal dekf's on the same runs (the failing ones did not disturb the batch)
    good = df[(df["estimator"] == "flaky") & (df["error"] == "")].sort_values("seed")
    ref = df[(df["estimator"] == "dekf") & (df["vehicle"] == "ok")].sort_values("seed")
    np.testing.assert_allclose(good["final_lr"].to_numpy(), ref["final_lr"].to_numpy(), rtol=1e-12)
    assert json.loads((out / "sweep.json").read_text())["failed"] == 3


# ------------------------------------------------------------------------------------ resume after kill -9
def test_resume_after_kill_9(tmp_path):
    spec_text = """
model = "kinematic"
estimators = ["dekf", "dukf"]
profiles = ["sine-steer"]
duration = 6.0
seeds = 30
traces = true
trace_dt = 1.0
[vary]
init_scale = [0.8, 1.2]
"""
    spec_path = _write(tmp_path, spec_text)
    spec = load_spec(spec_path)
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "estimators.apps.cli", "sweep", str(spec_path), "--out", str(out), "--workers", "2",
           "--batch-size", "2", "--quiet"]
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                            env=env)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            files = list((out / "runs").glob("*.parquet")) if (out / "runs").is_dir() else []
            if files:
                break
            time.sleep(0.02)
        assert proc.poll() is None, "the sweep ended before it could be killed"
        os.killpg(proc.pid, signal.SIGKILL)          # the CLI and its pool's workers (one process group)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    written = len(list((out / "runs").glob("*.parquet")))
    assert 1 <= written < spec.run_count // 2              # killed part-way (batches of 2)
    assert main(["sweep", str(spec_path), "--out", str(out), "--resume", "--quiet", "--workers", "1"]) == 0
    df = _rows(out)
    assert df["run_id"].is_unique and len(df) == spec.run_count
    ref_out = tmp_path / "whole"
    run_sweep(spec, ref_out, workers=1, quiet=True)
    _assert_same_results(_rows(ref_out), df)
    tr, ref_tr = (pd.read_parquet(o / "traces").astype({"run_id": str, "variable": str, "estimator": str})
                  .sort_values(["run_id", "variable", "t"]).reset_index(drop=True) for o in (out, ref_out))
    assert len(tr) == len(ref_tr)                         # no duplicated trace rows either
    np.testing.assert_allclose(tr["value"], ref_tr["value"], rtol=1e-9)
    assert not list((out / ".tmp").glob("*")) if (out / ".tmp").exists() else True


def _sigint_default() -> None:
    """The CLI child gets Ctrl-C as from a terminal: a suite started in the background (``pytest &`` from a
    script, nohup) runs with SIGINT ignored, which a child inherits and Python then keeps ignoring (the sweep
    finished with exit 0 instead of 130 so)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_stops_the_workers_and_resume_finishes(tmp_path):
    # 120 s drives: the 30 runs must outlast the moment the first result appears by seconds, not a fraction of one
    # (with 6 s drives two workers finished the other 29 runs in about 2 s, and under load the signal came too late)
    spec_path = _write(tmp_path, """
model = "kinematic"
estimators = ["dekf"]
profiles = ["sine-steer"]
duration = 120.0
seeds = 30
""")
    out = tmp_path / "o"
    proc = subprocess.Popen([sys.executable, "-m", "estimators.apps.cli", "sweep", str(spec_path), "--out", str(out),
                             "--workers", "2", "--batch-size", "1", "--quiet"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, preexec_fn=_sigint_default)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None and not list(out.glob("runs/*.parquet")):
            time.sleep(0.02)
        assert proc.poll() is None, "the sweep ended before it could be interrupted"
        os.kill(proc.pid, signal.SIGINT)              # Ctrl-C: the signal a terminal sends (here: to the CLI only)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130
    assert err.strip().splitlines()[-1].endswith("rerun with --resume to finish")
    time.sleep(0.5)
    with pytest.raises(ProcessLookupError):            # no worker left behind in the group
        os.killpg(proc.pid, 0)
    assert json.loads((out / "sweep.json").read_text())["status"] == "interrupted"
    assert main(["sweep", str(spec_path), "--out", str(out), "--resume", "--quiet", "--workers", "1"]) == 0
    df = _rows(out)
    assert len(df) == 30 and df["run_id"].is_unique


def _die(task):   # a worker that dies as if killed (out of memory, a crash in native code)
    os._exit(3)


def test_a_dying_worker_stops_the_sweep_with_one_line(tmp_path, capsys, monkeypatch):
    from estimators.apps.sweep import execute

    monkeypatch.setattr(execute, "run_task", _die)         # the forked workers see it too
    spec = _write(tmp_path, _spec_text("seeds = 4"))
    out = tmp_path / "o"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "2", "--batch-size", "1", "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "worker process died" in err[0] and "--resume" in err[0]
    assert json.loads((out / "sweep.json").read_text())["status"] == "interrupted"
    monkeypatch.undo()
    assert main(["sweep", str(spec), "--out", str(out), "--resume", "--quiet", "--workers", "1"]) == 0
    assert len(_rows(out)) == 4


def test_resume_removes_half_written_files(tmp_path):
    store = Store(tmp_path)
    store.prepare()
    (store.tmp_dir / "batch-x.parquet.123.tmp").write_bytes(b"half")
    store.traces_dir.mkdir()
    (store.traces_dir / "batch-orphan.parquet").write_bytes(b"no runs file")
    store.prepare_resume()
    assert not list(store.tmp_dir.iterdir()) and not list(store.traces_dir.iterdir())


# ------------------------------------------------------------------------------------ the report
def test_report_numbers_equal_a_hand_computation(kinematic_sweeps, capsys):
    _, outs = kinematic_sweeps
    out = outs["w1-b64"]
    assert main(["report", str(out)]) == 0
    summary = pd.read_csv(out / "summary.csv")
    df = pd.read_parquet(out / "runs")
    for est in ("dukf", "pf-ukf"):
        for axis, value in (("all", None), ("init_scale", 1.25), ("measurement_noise_scale", 2.0)):
            sel = df[df["estimator"] == est] if value is None else df[(df["estimator"] == est) & (df[axis] == value)]
            row = summary[(summary["estimator"] == est) & (summary["axis"] == axis)
                          & (summary["value"] == ("all" if value is None else repr(value)))].iloc[0]
            assert row["runs"] == len(sel)
            for p in ("lf", "lr"):
                err = sorted(abs(x) for x in sel[f"error_pct_{p}"])
                n = len(err)
                median = (err[(n - 1) // 2] + err[n // 2]) / 2
                pos = 0.9 * (n - 1)                     # linear interpolation between order statistics
                p90 = err[int(pos)] + (pos - int(pos)) * (err[min(int(pos) + 1, n - 1)] - err[int(pos)])
                cover = sum(abs(f - t) <= 2 * s for f, t, s in zip(sel[f"final_{p}"], sel[f"true_{p}"], sel[f"std_{p}"]))
                assert row[f"median_abs_error_pct_{p}"] == pytest.approx(median, rel=1e-12)
                assert row[f"p90_abs_error_pct_{p}"] == pytest.approx(p90, rel=1e-12)
                assert row[f"coverage_2sigma_{p}"] == pytest.approx(cover / n, rel=1e-12)
            assert row["divergence_rate"] == pytest.approx(sum(sel["diverged"]) / len(sel))
            assert row["inconsistency_rate"] == pytest.approx(sum(sel["inconsistent"]) / len(sel))
            times = sorted(t if np.isfinite(t) else np.inf for t in sel["convergence_time_s"])
            med_t = (times[(len(times) - 1) // 2] + times[len(times) // 2]) / 2
            assert row["median_convergence_time_s"] == pytest.approx(med_t) or (np.isinf(med_t) and
                                                                                np.isinf(row["median_convergence_time_s"]))
    for png in ("errors.png", "error_vs_init_scale.png", "error_vs_measurement_noise_scale.png", "calibration.png",
                "error_vs_profile.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"
    text = (out / "report.md").read_text()
    assert "## By init_scale" in text and "calibration.png" in text


def test_report_of_a_non_sweep_exits_2(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


# ------------------------------------------------------------------------------------ progress
def test_progress_on_stderr_and_quiet(tmp_path, capsys):
    spec = _write(tmp_path, _spec_text("duration = 2.0"))
    assert main(["sweep", str(spec), "--out", str(tmp_path / "a"), "--workers", "1"]) == 0
    err = capsys.readouterr().err
    assert "run/s" in err and "1/1" in err
    assert main(["sweep", str(spec), "--out", str(tmp_path / "b"), "--workers", "1", "--quiet"]) == 0
    assert capsys.readouterr().err == ""


# ------------------------------------------------------------------------------------ Ray
def test_ray_executor_on_a_local_instance_gives_the_same_rows(kinematic_sweeps, tmp_path):
    ray = pytest.importorskip("ray")
    spec, outs = kinematic_sweeps
    small = parse_spec({**{k: v for k, v in tomllib.loads(KINEMATIC).items()}, "estimators": ["dukf"],
                        "profiles": ["sine-steer"]}, default_name="k")
    res = run_sweep(small, tmp_path / "ray", executor="ray", workers=2, batch_size=8, quiet=True)
    assert not ray.is_initialized()                   # the instance it started is shut down
    assert res.failed == 0 and res.ran == small.run_count
    got = _rows(tmp_path / "ray")
    ref = _rows(outs["w1-b1"])
    ref = ref[ref["run_id"].isin(got["run_id"])].reset_index(drop=True)
    assert len(ref) == len(got) == small.run_count
    _assert_same_results(ref, got)


# ------------------------------------------------------------------------------------ the example spec
def test_example_spec_runs_shortened(tmp_path):
    data = tomllib.loads((ROOT / "examples" / "sweep.toml").read_text())
    full = parse_spec(data, base_dir=ROOT / "examples")
    assert full.run_count == 720
    data.update(duration=1.0, seeds=1, estimators=["dukf", "pf-ukf"], profiles=["multisine"])
    data["vehicle_ranges"]["count"] = 1
    data["vary"]["init_scale"] = [0.8]
    spec = parse_spec(data, base_dir=ROOT / "examples")
    res = run_sweep(spec, tmp_path / "ex", workers=1, quiet=True)
    df = _rows(tmp_path / "ex")
    assert res.failed == 0 and len(df) == spec.run_count == 2 * 3 * 2
    assert set(df["vehicle"]) == {"compact", "suv", "drawn-0000"}
    # the report's summary is the rows' own statistics, recomputed here with pandas
    summary = make_report(tmp_path / "ex")["summary"]
    every = summary[summary["axis"] == "all"].set_index("estimator")
    for est, rows in df.groupby("estimator"):
        assert every.loc[est, "runs"] == len(rows) == 6 and every.loc[est, "failed"] == 0
        for p in ("m", "Cx", "Cy"):
            assert every.loc[est, f"median_abs_error_pct_{p}"] == pytest.approx(rows[f"error_pct_{p}"].abs().median(),
                                                                                rel=1e-12)
            inside = (rows[f"final_{p}"] - rows[f"true_{p}"]).abs() <= 2 * rows[f"std_{p}"]
            assert every.loc[est, f"coverage_2sigma_{p}"] == pytest.approx(inside.mean(), rel=1e-12)


def test_realistic_example_spec_runs_shortened(tmp_path):
    """``examples/realistic_sweep.toml``: the realistic world's plant (Magic-Formula tyres, input noise, 20 ms input
    delay, gyro and accelerometer offsets) reaches the simulation, and the rows carry the likelihood and whiteness."""
    from estimators.apps.sweep.execute import plant_kwargs, simulate_batch
    from estimators.apps.sweep.spec import SpecError

    data = tomllib.loads((ROOT / "examples" / "realistic_sweep.toml").read_text())
    full = parse_spec(data, base_dir=ROOT / "examples")
    assert full.run_count == 384 and full.input_delay == 0.02 and dict(full.offsets) == {"b_r": 0.005, "b_ay": 0.05}
    data.update(duration=2.0, estimators=["dukf"], profiles=["multisine"])
    data["vehicle_ranges"]["count"] = 1
    data["vary"]["friction"] = [0.5]
    spec = parse_spec(data, base_dir=ROOT / "examples")
    res = run_sweep(spec, tmp_path / "rw", workers=1, quiet=True)
    df = _rows(tmp_path / "rw")
    assert res.failed == 0 and len(df) == 1
    assert np.isfinite(df["log_likelihood"]).all() and df["whiteness_high"].iloc[0] > 0
    task = plan_tasks(spec)[0]
    kw = plant_kwargs(task, [r.axis_values for r in task.runs])
    assert kw["tyre"] == "magic-formula" and kw["input_delay"] == 0.02 and kw["input_noise"][4] == 0.001745
    sim, _ = simulate_batch(task, list(task.runs))
    assert sim.u_measured is not None                     # the estimators get the inputs as logged
    r = list(sim_model_names(sim)).index("r")
    assert np.mean(sim.z[:, 0, r] - sim.x[:, 0, 2]) == pytest.approx(0.005, abs=0.002)    # the gyro's offset
    with pytest.raises(SpecError, match="input_delay"):
        parse_spec({**data, "input_delay": 0.015}, base_dir=ROOT / "examples")
    with pytest.raises(SpecError, match="b_ay"):
        parse_spec({**data, "sensor": "full-state"}, base_dir=ROOT / "examples")


def sim_model_names(sim):
    from vehicle_env.models import make_model

    return make_model(sim.model, sensor=sim.sensor).measurement_names
