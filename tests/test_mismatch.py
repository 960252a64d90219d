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

from estimators.cli import main
from estimators.experiments import mismatch, runs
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
    for r in low + high:
        assert 0 <= r["beyond_3sigma"] <= 1 and 0 <= r["flagged_end"] <= r["flagged_ever"] <= 1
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
    from estimators.experiments import reproduce as rp

    two = mismatch.conditions()[:2]
    monkeypatch.setattr(mismatch, "conditions", lambda: two)
    rows = rp._mismatch_rows(tmp_path, ("dekf",), seeds=1, duration_scale=2.0 / 60.0, jobs=1,
                             progress=lambda m: None)
    assert {r.table for r in rows} == {"mismatch"} and len(rows) == 2 * 3 * 5
    assert {r.quantity.split(":")[0] for r in rows} == {"m", "Cx", "Cy"}
    assert (tmp_path / "mismatch.md").exists() and (tmp_path / "mismatch.png").stat().st_size > 1000
