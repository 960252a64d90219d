"""Sweep spec keys of the plant and of what the estimators are told (issue 10): ``tyre``, ``friction``,
``input_noise``, ``known`` and the ``vary.friction`` axis.

* every bad value is a :class:`SpecError` naming the key and the value;
* a sweep's rows equal ``runs.simulate(tyre=..., friction=..., input_noise=...)`` + ``runs.estimate(known=...)``
  called directly with the same seeds, whatever the batch size;
* the plant really changes: Magic-Formula tyres saturate at ``friction x`` the wheel load, so the lateral
  acceleration stays below ``friction g`` where the linear plant's exceeds it, and the departure from the
  linear plant grows as the friction drops;
* ``known`` really reaches the estimators: told ``CA`` 10 % high, ``m`` (and ``Cx``, ``Cy``) come out about
  10 % high (the four-wheel dynamics with ``J`` derived see only ``m, Cx, Cy, CA`` up to a common scale).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from estimators.apps.cli import main
from estimators.apps.cli.options import OptionError
from estimators.apps.cli.options import parse_known as cli_parse_known
from estimators.analysis import runs
from estimators.apps.sweep import SpecError, load_spec, parse_spec, run_sweep
from estimators.apps.sweep.execute import simulate_batch
from estimators.apps.sweep.plan import plan_tasks
from estimators.apps.sweep.spec import KEYS, SIM_AXES, VARY_AXES
from estimators.apps.sweep.spec.parse import tomllib
from vehicle_env.params import VehicleParams

from _helpers import spec_toml

ROOT = Path(__file__).resolve().parent.parent
FW = {"model": "four-wheel", "estimators": ["dukf"], "profiles": ["sine-steer"]}
KIN = {"model": "kinematic", "estimators": ["dukf"], "profiles": ["sine-steer"]}


def _rows(out) -> pd.DataFrame:
    return pd.read_parquet(Path(out) / "runs").sort_values("run_id").reset_index(drop=True)


# ------------------------------------------------------------------------------------ spec errors
#: (spec, the key the message must name, the value it must show)
BAD = [
    ({**FW, "tyre": "pacejka"}, "tyre", "pacejka"),
    ({**FW, "tyre": 3}, "tyre", "3"),
    ({**KIN, "tyre": "magic-formula"}, "tyre", "magic-formula"),
    ({**FW, "tyre": "magic-formula", "friction": -1.0}, "friction", "-1.0"),
    ({**FW, "tyre": "magic-formula", "friction": 0}, "friction", "0"),
    ({**FW, "tyre": "magic-formula", "friction": "high"}, "friction", "high"),
    ({**FW, "friction": 0.8}, "friction", "0.8"),                              # linear tyres
    ({**KIN, "friction": 0.8}, "friction", "0.8"),
    ({**FW, "tyre": "magic-formula", "friction": 0.8, "vary": {"friction": [0.6]}}, "friction", "vary.friction"),
    ({**FW, "vary": {"friction": [0.6, 1.0]}}, "vary.friction", "0.6"),         # linear tyres
    ({**FW, "tyre": "magic-formula", "vary": {"friction": [0.0]}}, "vary.friction", "0.0"),
    ({**FW, "input_noise": -0.1}, "input_noise", "-0.1"),
    ({**FW, "input_noise": [0.003, 0.003]}, "input_noise", "[0.003, 0.003]"),  # four-wheel: 5 channels
    ({**KIN, "input_noise": [0.01, -0.01]}, "input_noise", "-0.01"),
    ({**KIN, "input_noise": "low"}, "input_noise", "low"),
    ({**FW, "known": {"mu": 0.6}}, "known", "mu"),
    ({**KIN, "known": {"CA": 0.5}}, "known", "CA"),                           # not a kinematic parameter
    ({**FW, "known": {"m": 1500.0}}, "known", "m"),                           # m is estimated
    ({**KIN, "estimate": ["lf"], "known": {"lf": 1.2}}, "known", "lf"),
    ({**FW, "known": {"CA": [0.6, 0.0]}}, "known.CA", "0.0"),                 # std <= 0
    ({**FW, "known": {"CA": [0.6, -0.06]}}, "known.CA", "-0.06"),
    ({**FW, "known": {"CA": "0.6+-0"}}, "known.CA", "'0'"),
    ({**FW, "known": {"CA": "0.6+-abc"}}, "known.CA", "abc"),
    ({**FW, "known": {"CA": [0.6]}}, "known.CA", "[0.6]"),
    ({**FW, "known": {"CA": [0.6, 0.06, 1.0]}}, "known.CA", "[0.6, 0.06, 1.0]"),
    ({**FW, "known": {"CA": -0.6}}, "known.CA", "-0.6"),
    ({**FW, "known": {"CA": True}}, "known.CA", "True"),
    ({**FW, "known": 3}, "known", "3"),
]


@pytest.mark.parametrize("data, key, value", BAD, ids=[f"{k}:{v}" for _, k, v in BAD])
def test_bad_plant_and_known_values_name_the_key_and_the_value(tmp_path, capsys, data, key, value):
    with pytest.raises(SpecError) as info:
        parse_spec(data)
    msg = str(info.value)
    assert f"'{key}'" in msg and value in msg, msg
    # through the command line: status 2, one line, nothing created
    spec = tmp_path / "s.toml"
    spec.write_text(spec_toml(data))
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"'{key}'" in err[0] and value in err[0], err
    assert not (tmp_path / "o").exists()


def test_known_forms_parse_as_the_cli_known_option():
    """``CA = 0.6``, ``CA = [0.6, 0.06]`` and ``CA = "0.6+-0.06"`` mean what ``--known`` means."""
    spec = parse_spec({**FW, "known": {"CA": [0.6, 0.06], "lf": "1.4", "lr": 1.6, "J": "3500+-350"}})
    assert dict(spec.known) == {**cli_parse_known("CA=0.6+-0.06,lf=1.4,lr=1.6,J=3500+-350")}
    assert spec.known == (("lf", 1.4), ("lr", 1.6), ("CA", (0.6, 0.06)), ("J", (3500.0, 350.0)))  # model order
    assert spec.considered == ("CA", "J")
    with pytest.raises(OptionError, match=r"--known: std of 'CA' must be a positive finite number, got '0'"):
        cli_parse_known("CA=0.6+-0")


def test_defaults_and_sweep_json():
    spec = parse_spec(FW)
    assert (spec.tyre, spec.friction, spec.input_noise, spec.known) == ("linear", 1.0, None, ())
    d = spec.to_dict()
    assert (d["tyre"], d["friction"], d["input_noise"], d["known"]) == ("linear", 1.0, None, {})
    spec = parse_spec({**FW, "tyre": "magic-formula", "friction": 0.7, "input_noise": 0.002,
                       "known": {"CA": "0.55+-0.055"}})
    d = json.loads(json.dumps(spec.to_dict()))
    assert (d["tyre"], d["friction"], d["input_noise"], d["known"]) == ("magic-formula", 0.7, 0.002,
                                                                        {"CA": [0.55, 0.055]})
    assert "friction" in VARY_AXES and "friction" in SIM_AXES


def test_resume_refuses_a_changed_plant_or_known(tmp_path, capsys):
    base = {**KIN, "duration": 1.0, "estimate": ["lf"]}
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "s.toml").write_text(spec_toml(base))
    out = tmp_path / "o"
    assert main(["sweep", str(tmp_path / "a" / "s.toml"), "--out", str(out), "--quiet", "--workers", "1"]) == 0
    capsys.readouterr()
    for key, extra in (("input_noise", {"input_noise": 0.01}), ("known", {"known": {"lr": 1.6}})):
        (tmp_path / key).mkdir()
        p = tmp_path / key / "s.toml"      # the same name, one key more
        p.write_text(spec_toml({**base, **extra}))
        assert main(["sweep", str(p), "--out", str(out), "--quiet", "--resume"]) == 2
        err = capsys.readouterr().err
        assert "differs" in err and repr(key) in err, err


def test_docs_spec_table_is_keys():
    """The spec-key table of the sweeps page lists exactly :data:`KEYS` and the ``vary`` axes, with their meaning."""
    text = (ROOT / "docs" / "sweeps.md").read_text(encoding="utf-8")
    section = text[text.index("## Spec keys"):]
    section = section[:section.index("\n\n", section.index("| key |"))]
    rows = {}
    for line in section.splitlines()[4:]:
        cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
        rows[cells[0].strip("`")] = cells
    assert set(rows) == set(KEYS) | {f"vary.{a}" for a in VARY_AXES}
    for k in ("tyre", "friction", "input_noise", "known"):
        assert rows[k][1] == KEYS[k][0]
        assert re.sub(r"[`\\]", "", rows[k][2]) == re.sub(r"[`\\]", "", KEYS[k][1]), k
    assert re.sub(r"`", "", rows["vary.friction"][2]) == VARY_AXES["friction"]
    # the page's example of the plant keys is a valid spec
    example = text[text.index("**The plant and what the estimators are told.**"):]
    example = example[example.index("```toml") + len("```toml"):]
    spec = parse_spec(tomllib.loads(example[:example.index("```")]))
    assert (spec.tyre, dict(spec.known), dict(spec.vary)) == ("magic-formula", {"CA": 0.55},
                                                               {"friction": (1.0, 0.6, 0.3)})


# ------------------------------------------------------------------------------------ rows = runs.* directly
CA_TOLD = (0.55 * 1.1, 0.055)
SLIP_NOISE = [0.003, 0.003, 0.003, 0.003, 0.001]
VEHICLES = {"heavy": {"m": 2100.0, "Cy": 65000.0}, "default": {}}


@pytest.fixture(scope="module")
def plant_sweeps(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("plant")
    data = {"model": "four-wheel", "estimators": ["dukf", "dekf"], "profiles": ["sine-steer"], "duration": 3.0,
            "seeds": [0, 4], "tyre": "magic-formula", "friction": 0.8, "input_noise": SLIP_NOISE,
            "known": {"CA": list(CA_TOLD)},
            "vehicles": [{"name": n, **v} for n, v in VEHICLES.items()]}
    (tmp / "plant.toml").write_text(spec_toml(data))
    spec = load_spec(tmp / "plant.toml")
    assert dict(spec.known)["CA"] == CA_TOLD                        # the very floats of the direct call
    outs = {}
    for bs in (1, 64):
        outs[bs] = tmp / f"b{bs}"
        res = run_sweep(spec, outs[bs], workers=1, batch_size=bs, quiet=True)
        assert res.failed == 0 and res.ran == spec.run_count == 8
    return spec, outs


def test_rows_equal_simulate_and_estimate_called_directly(plant_sweeps):
    spec, outs = plant_sweeps
    a, b = _rows(outs[1]), _rows(outs[64])
    assert list(a["run_id"]) == list(b["run_id"])
    assert not b["warnings"].str.contains("redone alone").any()        # batches of 4 really ran batched
    for df in (a, b):
        assert (df["error"] == "").all() and len(df) == 8
        assert set(df["tyre"]) == {"magic-formula"} and set(df["friction"]) == {0.8}
        assert set(df["input_noise"]) == {"0.003,0.003,0.003,0.003,0.001"}
        assert set(df["known"]) == {f"CA={CA_TOLD[0]!r}+-{CA_TOLD[1]!r}"}
    for i_row in range(len(a)):
        row = a.iloc[i_row]
        sim = runs.simulate("four-wheel", "sine-steer", VehicleParams.from_any(VEHICLES[row["vehicle"]]),
                            seeds=1, seed=int(row["seed"]), duration=3.0, tyre="magic-formula", friction=0.8,
                            input_noise=SLIP_NOISE)
        assert sim.u_measured is not None                        # the estimators get the measured action
        tr = runs.estimate(sim, row["estimator"], seed=int(row["seed"]),
                           known={**runs.plant_known(sim), "CA": CA_TOLD})
        assert tr.param_names == ("m", "Cx", "Cy", "CA")         # CA told with a std: estimated with that prior
        for df in (a, b):
            r = df.iloc[i_row]
            for i, p in enumerate(tr.param_names):
                np.testing.assert_allclose(r[f"final_{p}"], tr.theta[-1, 0, i], rtol=1e-12, atol=0, err_msg=p)
                np.testing.assert_allclose(r[f"std_{p}"], tr.theta_std[-1, 0, i], rtol=1e-12, atol=0, err_msg=p)
                assert r[f"true_{p}"] == float(np.broadcast_to(sim.params[p], (1,))[0])
            assert r["init_CA"] == CA_TOLD[0]                        # its prior mean is the told mean
            assert r["true_CA"] == 0.5


def test_select_runs_keeps_the_measured_action():
    sim = runs.simulate("four-wheel", "sine-steer", None, seeds=[2, 5], duration=0.2, input_noise=0.01)
    sub = runs.select_runs(sim, [1, 1, 0])
    np.testing.assert_array_equal(sub.u_measured, sim.u_measured[:, [1, 1, 0]])


# ------------------------------------------------------------------------------------ the plant really changed
G = 9.81


def _lateral_accel(x, dt):
    """``vy' + vx r`` (m/s^2) per run from the true states ``x (T, B, [vx, vy, r])``."""
    return np.gradient(x[..., 1], dt, axis=0) + x[..., 0] * x[..., 2]


def _sims(data):
    spec = parse_spec(data)
    (task,) = plan_tasks(spec, batch_size=1000, workers=1)
    sim, _ = simulate_batch(task, list(task.runs))
    return spec, task, sim


def test_magic_formula_sweep_data_saturate_and_differ_from_linear():
    """The same drive and noise (process noise off, so that vy' is a clean difference quotient) on the linear
    plant and on Magic-Formula plants of friction 1.0 and 0.3. A tyre's force is at most friction x its
    wheel load and the static loads sum to m g, so the lateral acceleration stays below about 0.3 g (+5 %
    for the steered front tyres' longitudinal force, which the bound leaves out); the linear plant corners
    at ~3.8 m/s^2 > 0.3 g. The lower the friction, the further the plant departs from the linear one."""
    base = {**FW, "duration": 5.0, "seeds": [0], "vary": {"process_noise_scale": [0.0]}}
    _, _, lin = _sims(base)
    spec, task, mf = _sims({**base, "tyre": "magic-formula", "vary": {"friction": [1.0, 0.3],
                                                                        "process_noise_scale": [0.0]}})
    fr = [r.axis_values["friction"] for r in task.runs]
    assert fr == [1.0, 0.3]
    ay_lin = np.abs(_lateral_accel(lin.x, lin.dt)).max()
    ay_mf = np.abs(_lateral_accel(mf.x, mf.dt)).max(axis=0)
    assert ay_lin > 1.2 * 0.3 * G
    assert ay_mf[1] <= 1.05 * 0.3 * G, ay_mf
    dev = np.abs(mf.x - lin.x).max(axis=0)[:, 0]                  # vx departure (m/s) per friction
    assert 0.05 < dev[0] < dev[1], dev
    # each run of the friction axis is the plant simulate() builds with that friction
    for b, f in enumerate(fr):
        one = runs.simulate("four-wheel", "sine-steer", None, seeds=1, seed=0, duration=5.0, tyre="magic-formula",
                            friction=f, process_noise=0.0)
        np.testing.assert_allclose(mf.x[:, b], one.x[:, 0], rtol=1e-12, atol=1e-12)
    assert run_ids_name_the_friction(spec)


def run_ids_name_the_friction(spec) -> bool:
    from estimators.apps.sweep.plan import expand

    ids = [r.run_id for g in expand(spec).values() for r in g]
    return sorted(ids) == sorted(f"dukf|sine-steer|default|seed=0|process_noise_scale=0.0|friction={f!r}"
                                 for f in (1.0, 0.3))


def test_a_wrong_known_CA_biases_m_by_the_CA_error(tmp_path):
    """With J derived from m, lf, lr, the four-wheel dynamics are unchanged when m, Cx, Cy and CA are all
    scaled by one factor: told CA 10 % high, the data are explained by m, Cx, Cy 10 % high. After 10 s of
    sine-steer the filter has moved most of the way (1.08 at 5 s, 1.098 at 10 s on these seeds): the ratio of
    the estimates with the wrong and the true CA is 1.1 within 1.5 %."""
    data = {**FW, "duration": 10.0, "seeds": [0, 1]}
    (tmp_path / "t").mkdir()
    (tmp_path / "w").mkdir()
    (tmp_path / "t" / "s.toml").write_text(spec_toml(data))
    (tmp_path / "w" / "s.toml").write_text(spec_toml({**data, "known": {"CA": 0.55}}))
    told_truth, told_wrong = [], []
    for d, acc in (("t", told_truth), ("w", told_wrong)):
        out = tmp_path / d / "o"
        run_sweep(load_spec(tmp_path / d / "s.toml"), out, workers=1, quiet=True)
        acc.append(_rows(out))
    a, b = told_truth[0], told_wrong[0]
    assert list(a["known"]) == ["", ""] and list(b["known"]) == ["CA=0.55", "CA=0.55"]
    assert "final_CA" not in b.columns                            # told exactly: not estimated
    for p in ("m", "Cx", "Cy"):
        ratio = b[f"final_{p}"].to_numpy() / a[f"final_{p}"].to_numpy()
        np.testing.assert_allclose(ratio, 1.1, rtol=0.015, err_msg=p)
    assert np.all(np.abs(a["error_pct_m"]) < 3.0)                 # told the truth: m within 3 %


# ------------------------------------------------------------------------------------ a failing four-wheel run
class _RefuseLong:
    """A Dual EKF that refuses vehicles with a front axle beyond 1.9 m (a stand-in for any failing run)."""

    def __new__(cls, **kw):
        if np.any(np.asarray((kw.get("known") or {}).get("lf", 1.5)) > 1.9):
            raise RuntimeError("refused: lf too long")
        import estimators

        return estimators.make("dekf", **kw)


def test_a_failing_four_wheel_run_is_a_row_with_the_told_columns(tmp_path):
    """A four-wheel error row has the columns of the others: ``J`` true is the derived inertia (the env's),
    the uncertain known ``CA`` has its NaN estimate columns, the plant columns are filled in."""
    import estimators
    from estimators.core import registry

    estimators.register("refuse-long", _RefuseLong)
    try:
        data = {**FW, "estimators": ["refuse-long"], "duration": 0.5, "tyre": "magic-formula", "friction": 0.9,
                "known": {"CA": [0.55, 0.055]},
                "vehicles": [{"name": "ok", "lf": 1.4}, {"name": "long", "lf": 2.0}]}
        res = run_sweep(parse_spec(data), tmp_path / "o", workers=1, quiet=True)
    finally:
        registry._registered.pop("refuse-long", None)
    assert res.failed == 1
    df = _rows(tmp_path / "o").set_index("vehicle")
    bad, good = df.loc["long"], df.loc["ok"]
    assert bad["error"] == "RuntimeError: refused: lf too long" and good["error"] == ""
    assert bad["true_J"] == pytest.approx(((2.0 + 1.5) / 2) ** 2 * 1700.0, rel=1e-12)   # ((lf + lr) / 2)^2 m
    assert good["true_J"] == pytest.approx(((1.4 + 1.5) / 2) ** 2 * 1700.0, rel=1e-12)
    assert np.isnan(bad["final_CA"]) and np.isfinite(good["final_CA"])
    assert (bad["tyre"], bad["friction"], bad["known"]) == ("magic-formula", 0.9, "CA=0.55+-0.055")
