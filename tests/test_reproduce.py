"""The reproduction: the paper's numbers read as printed, tables equal to a hand computation from the raw
estimates, the data within the kinematic model's validity, the noise flowing from the data to the filters."""

import csv
import warnings

import numpy as np
import pytest

from estimators.apps.experiments import jobs, paper
from estimators.analysis import runs
from estimators.apps.experiments import datasets, markdown
from estimators.apps.experiments import reproduce as rep
from estimators.apps.experiments.rows import Row


def test_paper_settings_reading():
    est, reset = paper.filter_settings("four-wheel")
    # the paper's R (process noise) is printed as variances: R_s = diag([1.2^2, 1.2^2, 0.45^2])
    assert est["process_noise"] == [1.2, 1.2, 0.45]
    # its Q (measurement noise): Q = diag([0.2^2, 0.2^2, 0.5^2])
    assert est["measurement_noise"] == [0.2, 0.2, 0.5]
    # R_p = diag([5^2, 575^2, 275^2]) becomes a relative (log-space) std per step around the initial guess
    np.testing.assert_allclose(est["param_noise"], [5 / 1500, 575 / 1.8e5, 275 / 4e4])
    # Sigma_p = diag([200, 2e4, 1.5e4]) read as standard deviations, relative to the guess [1500; 18e4; 4e4]
    np.testing.assert_allclose(reset["theta_std0"], [200 / 1500, 2e4 / 1.8e5, 1.5e4 / 4e4])
    est_k, reset_k = paper.filter_settings("kinematic")
    assert est_k["measurement_noise"] == [1.0, 1.0, 1.5, 0.1]
    np.testing.assert_allclose(est_k["param_noise"], [1.25 / 1.05, 1.25 / 1.95])
    assert reset_k["x_std0"] == [1.0, 1.0, 0.2, 2.0]
    # the published tables, as printed
    assert paper.TABLE_I["Dual UKF"] == (1.4407, 1.5463)
    assert paper.TABLE_II["PF+UKF"] == (0.0316, 0.1091, 0.0412)
    assert paper.TABLE_III["Dual UKF"] == (1750.0, 150290.0, 48630.0)


def test_the_simulation_records_its_noise_and_the_project_setting_is_told_it():
    from vehicle_env.defaults import MEASUREMENT_NOISE, PROCESS_NOISE

    sim = runs.simulate("kinematic", "sine-steer", None, seeds=2, duration=1.0, measurement_noise=0.1)
    np.testing.assert_array_equal(sim.measurement_noise, [0.1] * 4)
    np.testing.assert_array_equal(sim.process_noise, PROCESS_NOISE["kinematic"])
    est_kw, reset_kw = jobs.settings("project", sim)
    np.testing.assert_array_equal(est_kw["measurement_noise"], [0.1] * 4) and reset_kw == {}
    sim = runs.simulate("four-wheel", "sine-steer", None, seeds=1, duration=0.1)
    np.testing.assert_array_equal(sim.measurement_noise, MEASUREMENT_NOISE["four-wheel"]["full-state"])


def test_lateral_acceleration_is_v_times_the_heading_rate():
    """Against finite differences of the true heading of a noise-free drive (O(dt) agreement)."""
    prof = datasets.build_profile(datasets.DATA["A"], 40.0)
    sim = runs.simulate("kinematic", prof, None, seeds=1, duration=40.0, process_noise=0.0)
    psi, v = sim.x[:, 0, 2], sim.x[:, 0, 3]
    fd = v[1:] * np.diff(psi) / sim.dt
    a = datasets.lateral_acceleration(sim)[1:, 0]
    assert np.max(np.abs(a - fd)) < 0.05 * np.max(np.abs(fd))
    # the schedule: the steady v^2 sin(beta) / lr reaches the design value at the sine's peaks and never exceeds it
    assert np.max(np.abs(fd)) == pytest.approx(datasets.LATERAL_ACCEL_A, rel=0.03)


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    messages = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        report = rep.reproduce(out=out, seeds=3, estimators_=("dukf", "dekf", "jekf", "pf-ukf"), jobs=2,
                               duration_scale=0.05, roc=True, progress=messages.append)
    return out, report, messages, caught


def _csv(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


def test_reproduce_writes_tables_figures_progress_and_no_warning(quick_report):
    out, report, messages, caught = quick_report
    assert [str(w.message) for w in caught] == [] and report["warnings"] == []
    md = (out / "report.md").read_text()
    for title in ("Table I", "Table II", "Table III", "Region of convergence", "Calibration", "How this project reads",
                  "peak lateral acceleration", "dekf equals jekf"):
        assert title in md
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert {"region_of_convergence.png", "fig8_m.png", "fig6_param_variance.png", "calibration.png",
            "stability.png"} <= set(pngs)
    for p in out.glob("*.png"):
        assert p.read_bytes()[:4] == b"\x89PNG"
    assert any("[" in m and "/" in m for m in messages)      # per-job progress lines


def test_tables_equal_a_hand_computation_from_the_raw_estimates(quick_report):
    out, report, _, _ = quick_report
    raw = _csv(out / "final_estimates.csv")
    rows = [r for r in _csv(out / "tables.csv") if r["table"] in ("I", "III")]
    assert rows
    for r in rows:
        data = "A" if r["table"] == "I" else "C"
        mine = [x for x in raw if (x["data"], x["setting"], x["estimator"], x["parameter"]) ==
                (data, r["setting"], r["estimator"], r["quantity"])]
        ok = [x for x in mine if x["diverged"] == "0"]
        est = np.array([float(x["estimate"]) for x in ok])
        true = np.array([float(x["true"]) for x in ok])
        assert int(r["runs"]) == len(mine) == 3 and int(r["diverged"]) == len(mine) - len(ok)
        if not ok:
            assert r["value"] == ""
            continue
        assert float(r["value"]) == pytest.approx(sum(est) / len(est), rel=1e-12)
        assert float(r["std"]) == pytest.approx(np.sqrt(np.sum((est - est.mean()) ** 2) / (len(est) - 1)), rel=1e-9)
        assert float(r["median_abs_error_pct"]) == pytest.approx(np.median(np.abs(est / true - 1)) * 100, rel=1e-9)
    # the paper's published values stand beside ours, by algorithm family
    keyed = {(r["table"], r["setting"], r["estimator"], r["quantity"]): r for r in rows}
    assert float(keyed[("III", "paper", "dukf", "m")]["paper"]) == 1750.0
    assert float(keyed[("I", "project", "pf-ukf", "lr")]["paper"]) == 1.2431
    assert keyed[("III", "project", "dekf", "m")]["paper"] == ""     # the paper gives no Dual EKF numbers there


def test_raw_estimates_are_the_estimators_on_the_same_data(quick_report):
    """An independent re-run: simulate data set C again, run dukf with the project's settings."""
    out, _, _, _ = quick_report
    ds = datasets.DATA["C"]
    dur = ds.duration * 0.05
    sim = runs.simulate(ds.model, datasets.build_profile(ds, dur), None, seeds=3, duration=dur, **ds.env)
    trace = runs.estimate(sim, "dukf", init=paper.PAPER_GUESS, estimate_names=("m", "Cx", "Cy"),
                          measurement_noise=sim.measurement_noise)
    raw = {(int(x["run"]), x["parameter"]): float(x["estimate"]) for x in _csv(out / "final_estimates.csv")
           if (x["data"], x["setting"], x["estimator"]) == ("C", "project", "dukf")}
    for b in range(3):
        for i, n in enumerate(("m", "Cx", "Cy")):
            assert raw[(b, n)] == pytest.approx(trace.theta[-1, b, i], rel=1e-12)


def test_the_markdown_shows_the_rows_and_says_diverged_in_words(quick_report):
    out, report, _, _ = quick_report
    md = (out / "report.md").read_text()
    for r in report["rows"]:
        if r.table in ("I", "III", "II") and r.diverged < r.runs:
            assert markdown._num(r.value, r.std) in md
    row = Row("I", "A", "paper", "PF+UKF", "project", "pf-ukf", "lf", float("nan"), float("nan"), float("nan"),
                  1.7785, 1.5, runs=10, diverged=10, unit="m")
    table = "\n".join(markdown._param_table([row, row._replace(quantity="lr", paper=1.2431)], "I", ("lf", "lr"), "T"))
    assert "diverged (10/10 runs)" in table and "%" not in table.split("pf-ukf")[1].split("|")[4]


#: largest relative difference of dekf's and jekf's final estimates in the quick report (5 % of each duration):
#: measured A paper 3.9e-3, A project 9.2e-5, C paper 3.7e-6, C project 3.3e-6 (the full report: at most 2.0e-4,
#: README); the bounds 2.5-30x the measured, far below what a real difference of the two filters gives (the
#: dual EKF without its cross covariance ends 9 % (C) and 93 % (A) from jekf on the same quick data)
EQUIVALENCE = {("A", "paper"): 1e-2, ("A", "project"): 1e-3, ("C", "paper"): 1e-4, ("C", "project"): 1e-4}


def test_dekf_equals_jekf_to_rounding(quick_report):
    _, report, _, _ = quick_report
    eq = {(r.data, r.setting): r.value for r in report["rows"] if r.table == "equivalence"}
    assert set(eq) == set(EQUIVALENCE)
    for key, bound in EQUIVALENCE.items():
        assert eq[key] < bound, (key, eq[key])


@pytest.mark.parametrize("seeds", [3, 4])
def test_tiny_reproduce_runs_for_three_and_four_seeds(tmp_path, seeds):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        report = rep.reproduce(out=tmp_path, seeds=seeds, estimators_=("pf-ukf", "dukf-paper"), jobs=1,
                               duration_scale=0.03, roc=False, progress=lambda m: None)
    assert [str(w.message) for w in caught] == [] and report["warnings"] == []
    cells = [r for r in report["rows"] if r.table in ("I", "III")]
    assert cells and all(r.runs == seeds for r in cells)
    assert all(np.isfinite(r.value) or r.diverged == r.runs for r in cells)


def test_experiment_a_is_within_the_kinematic_model(quick_report):
    _, report, _, _ = quick_report
    peak = {r.data: r.value for r in report["rows"] if r.table == "profiles" and r.quantity ==
            "peak lateral acceleration"}
    assert peak["A"] <= datasets.LATERAL_ACCEL_LIMIT and peak["C"] <= datasets.LATERAL_ACCEL_LIMIT


def test_reproduce_cli_rejects_bad_arguments_before_running(capsys, tmp_path, monkeypatch):
    from estimators.apps.cli import main

    monkeypatch.setattr(rep, "reproduce", lambda **k: pytest.fail("reproduce started before the checks"))
    (tmp_path / "a_file").write_text("")
    for argv, offender in ((["--four-wheel-profile", "zigzag"], "zigzag"),
                           (["--estimators", "dukf,kalman9000"], "kalman9000"),
                           (["--estimators", "dukf,dukf"], "--estimators"),
                           (["--estimators", ""], "--estimators"),
                           (["--seeds", "0"], "--seeds"),
                           (["--jobs", "0"], "--jobs"),
                           (["--out", str(tmp_path / "a_file" / "r")], "--out"),
                           (["--out", str(tmp_path / "a_file")], "--out"),
                           (["--markdown", str(tmp_path / "no_folder" / "r.md")], "--markdown"),
                           (["--markdown", str(tmp_path / "r.txt")], "--markdown")):
        assert main(["reproduce", "--out", str(tmp_path / "r"), *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and offender in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


def test_reproduce_quick_from_the_command_line(tmp_path, capsys):
    """``reproduce --quick`` end to end: exit 0, the report on stdout, 3 seeds per cell, every file written."""
    from estimators.apps.cli import main

    assert main(["reproduce", "--quick", "--no-roc", "--estimators", "dukf", "--out", str(tmp_path / "r"),
                 "--markdown", str(tmp_path / "page.md")]) == 0
    out = capsys.readouterr().out
    assert out.startswith("# Reproduction of the paper's experiments (3 seeds")
    rows = _csv(tmp_path / "r" / "tables.csv")
    assert {r["runs"] for r in rows if r["table"] in ("I", "II", "III")} == {"3"}
    assert (tmp_path / "r" / "report.md").read_text().rstrip("\n") == out.rstrip("\n")
    assert (tmp_path / "r" / "final_estimates.csv").exists() and (tmp_path / "r" / "calibration.png").exists()
    # --markdown: the same tables for a page, after the stamp, headings one level down
    stamp, _, body = (tmp_path / "page.md").read_text().partition("\n\n")
    assert stamp.startswith("Written 20") and " cores" in stamp and "`vehicle-estimation reproduce --quick" in stamp
    assert body.startswith("## Reproduction of the paper's experiments (3 seeds")
    assert body.count("\n### Table III") == 1 and "\n## Table" not in body
