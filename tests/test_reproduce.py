"""The reproduction: the paper's settings read as documented, and a shortened run writing every table and figure."""

import csv

import numpy as np
import pytest

from estimators.experiments import reproduce as rep


def test_paper_settings_reading():
    est, reset = rep.paper_settings("four-wheel")
    # the paper's R (process noise) is written as variances: R_s = diag([1.2^2, 1.2^2, 0.45^2])
    assert est["process_noise"] == [1.2, 1.2, 0.45]
    # its Q (measurement noise): Q = diag([0.2^2, 0.2^2, 0.5^2])
    assert est["measurement_noise"] == [0.2, 0.2, 0.5]
    # R_p = diag([5^2, 575^2, 275^2]) becomes a relative (log-space) std per step around the initial guess
    np.testing.assert_allclose(est["param_noise"], [5 / 1500, 575 / 1.8e5, 275 / 4e4])
    # Sigma_p = diag([200, 2e4, 1.5e4]) read as standard deviations, relative to the guess
    np.testing.assert_allclose(reset["theta_std0"], [200 / 1500, 2e4 / 1.8e5, 1.5e4 / 4e4])
    est_k, reset_k = rep.paper_settings("kinematic")
    assert est_k["measurement_noise"] == [1.0, 1.0, 1.5, 0.1]
    np.testing.assert_allclose(est_k["param_noise"], [1.25 / 1.05, 1.25 / 1.95])
    assert reset_k["x_std0"] == [1.0, 1.0, 0.2, 2.0]


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    messages = []
    report = rep.reproduce(out=out, seeds=2, estimators_=("dukf", "pf-ukf"), jobs=2, duration_scale=0.1,
                           roc=True, progress=messages.append)
    return out, report, messages


def test_reproduce_writes_tables_figures_and_progress(quick_report):
    out, report, messages = quick_report
    md = (out / "report.md").read_text()
    for title in ("Table I", "Table II", "Table III", "Region of convergence", "Stability", "How the paper's"):
        assert title in md
    with open(out / "tables.csv") as fh:
        rows = list(csv.DictReader(fh))
    keyed = {(r["table"], r["setting"], r["estimator"], r["quantity"]): r for r in rows}
    # the paper's published values stand beside ours
    assert float(keyed[("III", "paper", "dukf", "m")]["paper"]) == 1750.0
    assert float(keyed[("III", "tuned", "pf-ukf", "Cx")]["paper"]) == 137400.0
    assert float(keyed[("I", "tuned", "dukf", "lr")]["paper"]) == 1.5463
    assert float(keyed[("II", "tuned", "dukf", "vy")]["paper"]) == 0.0546
    for r in rows:
        assert np.isfinite(float(r["mean"]))
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert "region_of_convergence.png" in pngs and "fig8_m.png" in pngs and "fig6_param_variance.png" in pngs
    assert len(pngs) == 16
    for p in out.glob("*.png"):
        assert p.read_bytes()[:4] == b"\x89PNG"
    assert any("[" in m and "/" in m for m in messages)      # per-job progress lines
    assert report["targets"]                                   # target lines are reported either way


def test_reproduce_table_means_are_the_estimates(quick_report):
    """The CSV's Table III mean is the mean over runs of the estimator's final estimate on the same data."""
    out, _, _ = quick_report
    from estimators.experiments import runs
    from vehicle_env.profiles import make_profile

    name, pkw = rep.PROFILE["four-wheel"]
    dur = rep.DURATION["four-wheel"] * 0.1
    sim = runs.simulate("four-wheel", make_profile(name, "four-wheel", duration=dur, **pkw), None, seeds=2,
                        duration=dur, **rep.ENV_KWARGS["four-wheel"])
    trace = runs.estimate(sim, "dukf", init=runs.PAPER_INIT["four-wheel"], estimate_names=("m", "Cx", "Cy"))
    with open(out / "tables.csv") as fh:
        rows = {(r["table"], r["setting"], r["estimator"], r["quantity"]): r for r in csv.DictReader(fh)}
    for i, n in enumerate(("m", "Cx", "Cy")):
        assert float(rows[("III", "tuned", "dukf", n)]["mean"]) == pytest.approx(trace.theta[-1, :, i].mean(), rel=1e-9)


def test_reproduce_cli_rejects_bad_arguments(capsys, tmp_path):
    from estimators.cli import main

    assert main(["reproduce", "--out", str(tmp_path / "r"), "--four-wheel-profile", "zigzag"]) == 2
    assert "zigzag" in capsys.readouterr().err
    assert main(["reproduce", "--out", str(tmp_path / "r"), "--estimators", "dukf,kalman9000"]) == 2
    assert "kalman9000" in capsys.readouterr().err
    assert main(["reproduce", "--out", str(tmp_path / "r"), "--seeds", "0"]) == 2
    assert not (tmp_path / "r").exists()
