"""Estimation on measured logs: the reader's error paths, the formats, gaps, and the estimate itself.

The logs are written by the tests from simulations (the synthetic multisine drive and a recorded
highway-env drive), so the truth is known to the test and not to the estimator. Facts from outside
the code: the estimator run on the log equals the same estimator run on the simulation it was written
from (runs.estimate), the final estimate lies within 3 of its reported std of the truth, and the
Cramér-Rao bound along the estimated trajectory is close to the one along the true trajectory.
"""

import json
import warnings

import numpy as np
import pytest

from estimators.apps.cli import main
from estimators.analysis import runs
from estimators.apps.experiments.paper import PAPER_GUESS
from estimators.analysis.logs import LogError, estimate_log, read_log, write_log


def _log_arrays(sim, b=0):
    """Rows t_0 .. t_T: row 0 the reset observation, row k's input the one applied over [t_k, t_k+1)."""
    t = np.concatenate([[0.0], sim.t])
    u = np.concatenate([sim.u[:, b], sim.u[-1:, b]])
    z = np.concatenate([sim.z0[b:b + 1], sim.z[:, b]])
    return t, u, z


@pytest.fixture(scope="module")
def sim():
    return runs.simulate("four-wheel", "multisine", seeds=1, duration=4.0)


@pytest.fixture(scope="module")
def csv_log(sim, tmp_path_factory):
    return write_log(tmp_path_factory.mktemp("logs") / "drive.csv", *_log_arrays(sim))


def test_log_estimate_equals_runs_estimate_in_every_format(sim, tmp_path):
    init = PAPER_GUESS
    ref = runs.estimate(sim, "dekf", init=init)
    for ext in (".csv", ".parquet", ".npz"):
        path = write_log(tmp_path / f"drive{ext}", *_log_arrays(sim))
        res = estimate_log(path, estimator="dekf", init=init, known={"lf": 1.5, "lr": 1.5}, crlb=False)
        assert res.log.dt == 0.01 and res.t.shape == (sim.t.shape[0] + 1,)
        np.testing.assert_allclose(res.theta[1:], ref.theta[:, 0], rtol=1e-10)
        np.testing.assert_allclose(res.theta_std[1:], ref.theta_std[:, 0], rtol=1e-8)


def test_gaps_and_missing_cells_are_missing_measurements(sim, tmp_path):
    t, u, z = _log_arrays(sim)
    keep = np.ones(t.shape[0], bool)
    keep[100:105] = False                                  # a 5-row logger drop-out
    z = z.copy()
    z[200, 1] = np.nan                                     # one missing vy
    data = read_log(write_log(tmp_path / "gap.csv", t[keep], u[keep], z[keep]))
    assert data.filled == 5 and data.t.shape == t.shape
    assert np.isnan(data.z[100:105]).all() and np.isnan(data.z[200, 1]) and np.isfinite(data.z[200, [0, 2]]).all()
    np.testing.assert_array_equal(data.u[100:105], np.repeat(u[99:100], 5, axis=0))   # input held
    res = estimate_log(data, crlb=False)
    assert res.estimate.health.missing[0] == 5 * 3 + 1


def _csv(tmp_path, text, name="bad.csv"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


HEADER = "t,s_FL,s_FR,s_RL,s_RR,delta,vx,vy,r\n"
ROW = "{t},0.01,0.01,0,0,0.0,20,0,0\n"


@pytest.mark.parametrize("body, match", [
    (HEADER + ROW.format(t=0) + ROW.format(t=0.01) + ROW.format(t=0.01), r"column 't', row 3 \(line 4\).*not increasing"),
    (HEADER.replace(",vy", "") .replace(",0,0\n", ",0\n") + "0,0.01,0.01,0,0,0,20,0\n" * 2, "missing column.*vy"),
    (HEADER + ROW.format(t=0) + "0.01,0.01,abc,0,0,0,20,0,0\n", r"column 's_FR', row 2 \(line 3\).*'abc' is not a number"),
    (HEADER + ROW.format(t=0) + "0.01,0.01,,0,0,0,20,0,0\n", r"column 's_FR', row 2.*input must be given"),
    (HEADER + "".join(ROW.format(t=t) for t in (0, 0.01, 0.02, 0.035)), r"column 't', row 4.*off the sampling grid"),
    (HEADER + ROW.format(t=0) + "0.01,0.01,0.01,0,0,0,20,0\n", r"line 3 has 8 cells"),
    ("", "empty log"),
    (HEADER + ROW.format(t=0), "at least 2"),
])
def test_bad_logs_name_file_column_and_row(tmp_path, body, match):
    path = _csv(tmp_path, body)
    with pytest.raises(LogError, match=match) as exc:
        read_log(path)
    assert path in str(exc.value)


def test_bad_npz_and_parquet_name_the_column(tmp_path):
    p = tmp_path / "bad.npz"
    cols = {c: np.zeros(3) for c in ("t", "s_FL", "s_FR", "s_RL", "s_RR", "delta", "vx", "vy", "r")}
    cols["t"] = np.array([0.0, 0.01, 0.005])
    np.savez(p, **cols)
    with pytest.raises(LogError, match=r"bad.npz: column 't', row 3.*not increasing"):
        read_log(p)
    cols["t"] = np.array([0.0, 0.01, 0.02])
    cols["vx"] = np.array(["20", "x", "20"])
    np.savez(p, **cols)
    with pytest.raises(LogError, match=r"column 'vx', row 2: 'x' is not a number"):
        read_log(p)
    (tmp_path / "junk.parquet").write_bytes(b"not parquet")
    with pytest.raises(LogError, match="junk.parquet: not a readable Parquet"):
        read_log(tmp_path / "junk.parquet")
    with pytest.raises(LogError, match="unknown log format"):
        read_log(tmp_path / "x.txt")


def test_cli_estimate_json_out_plot(sim, csv_log, tmp_path, capsys):
    out, png = tmp_path / "est.csv", tmp_path / "est.png"
    assert main(["estimate", "--data", csv_log, "--estimator", "dekf", "--init", "m=1500,Cx=180000,Cy=40000",
                 "--known", "CA=0.5+-0.05", "--json", "--out", str(out), "--plot", str(png)]) == 0
    o = json.loads(capsys.readouterr().out)
    for key in ("model", "estimator", "steps", "final", "final_std", "diverged", "inconsistent", "crlb_std"):
        assert key in o
    assert set(o["final"]) == {"m", "Cx", "Cy", "CA"} and o["steps"] == 400
    # the bound along the estimated trajectory at the estimate is the bound along the true trajectory at the
    # truth (the simulation the log was written from, CA's prior 0.05 added), to within 10 %: measured 0.8-2.5 %
    # (the estimates are within 2 % of the truth after these 4 s); CA's is its prior's 0.05, the data adding
    # nothing (J derived: only CA/m is seen)
    ref = runs.crlb_std(sim, ("m", "Cx", "Cy", "CA"), priors={"CA": 0.05})
    for n in ("m", "Cx", "Cy"):
        assert o["crlb_std"][n] == pytest.approx(ref[n], rel=0.1), (n, o["crlb_std"][n], ref[n])
    assert o["crlb_std"]["CA"] == pytest.approx(0.05, rel=1e-6)
    assert out.read_text().splitlines()[0].startswith("t,m,m_std,Cx,Cx_std") and png.stat().st_size > 1000


def test_cli_estimate_bad_log_exit_2_names_file_column_row(tmp_path, capsys):
    path = _csv(tmp_path, HEADER + ROW.format(t=0) + ROW.format(t=0.01).replace(",20,", ",fast,"))
    assert main(["estimate", "--data", path]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and path in err[0] and "'vx'" in err[0] and "row 2" in err[0]


def test_highway_drive_log_estimate_within_its_std_and_bound(tmp_path, monkeypatch):
    """A recorded highway-env drive (merge-v0, the ego's own IDM/planner), driven through the four-wheel env
    with the imu sensor, written as a log; the estimate from the log alone lands within 3 reported std of
    the truth, and the CRLB along the estimated trajectory is within 20 % of the one along the true one."""
    from vehicle_env.profiles import make_profile

    monkeypatch.setenv("VEHICLE_ESTIMATION_CACHE", str(tmp_path / "cache"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prof = make_profile("highway:merge-v0", "four-wheel", seed=0, duration=15.0)
    sim = runs.simulate("four-wheel", prof, None, seeds=1, seed=0, sensor="imu")
    path = write_log(tmp_path / "merge.parquet", *_log_arrays(sim), sensor="imu")
    res = estimate_log(path, sensor="imu", init=PAPER_GUESS)
    truth = {"m": 1700.0, "Cx": 150000.0, "Cy": 50000.0}
    for i, n in enumerate(res.param_names):
        assert abs(res.theta[-1, i] - truth[n]) <= 3 * res.theta_std[-1, i], (n, res.theta[-1, i], res.theta_std[-1, i])
    ref = runs.crlb_std(sim, res.param_names)
    for n in ("m", "Cx"):
        assert res.crlb_std[n] == pytest.approx(ref[n], rel=0.2)
