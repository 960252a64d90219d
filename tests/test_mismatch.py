"""The mismatch experiment and the plant options of ``run``: structure, the design's facts, exit codes.

The numbers themselves are measurements (README); here: the steering levels are where they claim to be
(the plant's measured slip angle inside / beyond the linear-tyre limit of 0.1 rad), the rows are tidy,
the files are written, ``run --json`` carries ``crlb_std`` equal to the Fisher module's bound, and
invalid options exit 2 with one line naming them.
"""

import csv
import json

import numpy as np
import pytest

from estimators.apps.cli import main
from estimators.apps.experiments import mismatch
from estimators.analysis import runs
from vehicle_env.models.tyre import LINEAR_SLIP_ANGLE_LIMIT


def test_condition_rows_and_steering_levels(tmp_path):
    conds = {c.name: c for c in mismatch.conditions()}
    assert len(conds) == 10
    low = mismatch.run_condition(conds["MF, low steer, CA +10 % ± 10 %"], ("dekf",), seeds=2, duration=5.0)
    high = mismatch.run_condition(conds["MF, high steer"], ("dekf",), seeds=1, duration=2.0)
    assert low[0]["max_abs_slip_angle"] < 0.2 * LINEAR_SLIP_ANGLE_LIMIT
    # the high level goes beyond the linear range on the Magic-Formula plant (its full 20 s steering build-up)
    c = conds["MF, high steer"]
    sim = runs.simulate("four-wheel", mismatch._profile("high", 20.0), mismatch.TRUE, seeds=1, **c.env_kwargs())
    assert mismatch._max_slip_angle(sim) > LINEAR_SLIP_ANGLE_LIMIT
    assert [r["parameter"] for r in low] == ["m", "Cx", "Cy"]
    # every share is the count over the runs, recounted here from the same simulation and estimation
    cond = conds["MF, low steer, CA +10 % ± 10 %"]
    sim = runs.simulate("four-wheel", mismatch._profile("low", 5.0), mismatch.TRUE, seeds=2, seed=0,
                        **cond.env_kwargs())
    tr = runs.estimate(sim, "dekf", init=mismatch.PAPER_GUESS, known=cond.known_values(), seed=0)
    h = tr.final.health
    for r in low:
        i = tr.param_names.index(r["parameter"])
        err = tr.theta[-1, :, i] - mismatch.TRUE[r["parameter"]]
        assert r["beyond_3sigma"] == np.mean(np.abs(err) > 3 * tr.theta_std[-1, :, i])
        assert r["bias_pct"] == pytest.approx(100 * np.mean(err) / mismatch.TRUE[r["parameter"]], rel=1e-12)
        assert r["flagged_end"] == np.mean(h.diverged | h.inconsistent)
        assert r["flagged_ever"] == np.mean(h.diverged | h.inconsistent | (tr.inconsistent_steps > 0))
    for r in low + high:
        assert r["flagged_end"] <= r["flagged_ever"]
        for key in ("beyond_3sigma", "flagged_end", "flagged_ever", "diverged"):
            assert r[key] * r["runs"] == pytest.approx(round(r[key] * r["runs"]), abs=1e-9)   # k of n runs
    # told CA +-10 %, the reported std of m includes it (about 10 %)
    assert low[0]["reported_std_pct"] > 5.0
    paths = mismatch.write_mismatch(low + high, str(tmp_path), mismatch.identifiability_rows(5.0))
    with open(paths["csv"]) as fh:
        assert len(list(csv.DictReader(fh))) == 6
    text = open(paths["markdown"]).read()
    assert "MF, high steer" in text and "unidentifiable" in text      # CA estimated with J derived


def test_identifiability_m_through_the_yaw_when_J_is_given():
    rows = {(r["J"].split()[0], r["CA"]): r for r in mismatch.identifiability_rows(8.0)}
    assert rows[("derived", "estimated")]["m_crlb_pct"] is None        # only CA/m is seen
    assert rows[("given", "estimated")]["m_crlb_pct"] is not None      # the yaw dynamics see m through J


def test_run_json_has_crlb_and_plant_options(capsys):
    assert main(["run", "--duration", "2", "--tyre", "magic-formula", "--friction", "0.9", "--input-noise",
                 "0.003,0.003,0,0,0", "--known", "CA=0.55+-0.055", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["final"]) == {"m", "Cx", "Cy", "CA"} and set(out["crlb_std"]) == set(out["final"])
    assert out["crlb_std"]["CA"] <= 0.055 * (1 + 1e-9)                  # the prior bounds it
    assert main(["run", "--duration", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    sim = runs.simulate("four-wheel", "sine-steer", None, seeds=1, duration=2.0)
    ref = runs.crlb_std(sim, ("m", "Cx", "Cy"))
    np.testing.assert_allclose([out["crlb_std"][n] for n in ref], list(ref.values()), rtol=1e-9)


@pytest.mark.parametrize("argv, offender", [
    (["run", "--tyre", "pacejka"], "--tyre"),
    (["run", "--friction", "0.5"], "--friction"),
    (["run", "--input-noise", "-1"], "--input-noise"),
    (["run", "--known", "CA=abc"], "CA"),
    (["run", "--known", "m=1700"], "m"),                                 # m is estimated
    (["mismatch", "--estimators", "kalman9000"], "kalman9000"),
    (["mismatch", "--seeds", "0"], "--seeds"),
])
def test_bad_plant_options_exit_2(capsys, argv, offender):
    assert main([*argv, "--duration", "1"] if argv[0] == "run" else argv) == 2
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert cap.out == "" and len(lines) == 1 and offender in lines[0]


def test_reproduce_mismatch_hook_writes_tidy_rows(tmp_path, monkeypatch):
    from estimators.apps.experiments import reproduce as rp

    two = mismatch.conditions()[:2]
    monkeypatch.setattr(mismatch, "conditions", lambda: two)
    rows = rp._mismatch_rows(tmp_path, ("dekf",), seeds=1, duration_scale=2.0 / 60.0, jobs=1,
                             progress=lambda m: None)
    assert {r.table for r in rows} == {"mismatch"} and len(rows) == 2 * 3 * 5
    assert {r.quantity.split(":")[0] for r in rows} == {"m", "Cx", "Cy"}
    assert (tmp_path / "mismatch.md").exists() and (tmp_path / "mismatch.png").stat().st_size > 1000


# ------------------------------------------------------------------------- the docs' mismatch table, measured
#: the conditions re-run here (the table has ten; these carry its claims: a CA told 10 % wrong is
#: confidently wrong and unflagged, told with its uncertainty it is covered, beyond-linear tyres are flagged;
#: the others cost 10-15 s each), and the estimator whose column is checked (compiled: fast)
README_CONDITIONS = ("MF, low steer, CA told +10 %", "MF, low steer, CA +10 % ± 10 %", "MF, high steer")
README_ESTIMATOR = "dukf"


def _readme_cells(parameter: str) -> dict:
    """``{condition: (bias %, reported std %, beyond 3 sigma, flagged)}`` of the mismatch table of the report the
    paper page includes (docs/results/reproduce/report.md, written by ``reproduce --mismatch --markdown``)."""
    from pathlib import Path

    text = (Path(__file__).resolve().parent.parent / "docs" / "results" / "reproduce" / "report.md").read_text(encoding="utf-8")
    block = text.split(f"**{parameter}**: bias / reported std", 1)[1].split("\n\n", 2)[1]
    lines = [ln for ln in block.splitlines() if ln.startswith("|")]
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    col = head.index(README_ESTIMATOR)
    out = {}
    for ln in lines[2:]:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        bias_std, beyond, flagged = cells[col].split(", ")
        bias, std = (float(v) for v in bias_std.split(" / "))
        out[cells[0]] = (bias, std, float(beyond.rstrip("%")) / 100, float(flagged.rstrip("%")) / 100)
    return out


def test_the_docs_mismatch_table_is_what_the_experiment_measures():
    """The mismatch table's numbers on the paper page (dukf column, m and Cy, three of the ten conditions) re-measured with the same
    experiment (10 seeds, 60 s), within bounds from the Monte Carlo's own spread: the bias within 3 standard
    errors of the mean (spread / sqrt(10)) plus the table's rounding (0.05); the mean reported std within 5 %
    plus the rounding; the shares within 3 binomial standard errors plus half a run (exact where the share is
    0 or 1). A table edited by hand, or an experiment that changed, fails: the negative control compares the same
    measurements with the table's bias moved by 1 % of the truth and its shares of 0 and 1 swapped."""
    conds = {c.name: c for c in mismatch.conditions()}
    expected = {p: _readme_cells(p) for p in ("m", "Cy")}
    measured = {name: {r["parameter"]: r for r in mismatch.run_condition(conds[name], (README_ESTIMATOR,),
                                                                         seeds=10, duration=60.0)}
                for name in README_CONDITIONS}
    assert _mismatches(measured, expected) == []
    edited = {p: {c: (b + 1.0, s, 1.0 - w if w in (0.0, 1.0) else w, f) for c, (b, s, w, f) in t.items()}
              for p, t in expected.items()}
    assert len(_mismatches(measured, edited)) >= 2 * len(README_CONDITIONS)


def _mismatches(measured: dict, expected: dict) -> list:
    """The cells where the measured rows and the table disagree beyond the Monte Carlo's spread."""
    out = []
    for name, rows in measured.items():
        for p in ("m", "Cy"):
            bias, std, beyond, flagged = expected[p][name]
            r = rows[p]
            n = r["runs"]
            if abs(r["bias_pct"] - bias) > 3 * r["error_spread_pct"] / np.sqrt(n) + 0.05:
                out.append((name, p, "bias", r["bias_pct"], bias))
            if abs(r["reported_std_pct"] - std) > 0.05 * std + 0.05:
                out.append((name, p, "reported std", r["reported_std_pct"], std))
            for what, got, want in (("beyond 3 std", r["beyond_3sigma"], beyond), ("flagged", r["flagged_end"],
                                                                                  flagged)):
                if abs(got - want) > 3 * np.sqrt(want * (1 - want) / n) + 0.5 / n:
                    out.append((name, p, what, got, want))
    return out
