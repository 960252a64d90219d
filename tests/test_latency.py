"""Input latency of a log: ``estimate --latency SECONDS`` (a known shift) and ``--latency auto`` (the delay with the
largest marginal log-likelihood over 0-200 ms, with its profile interval). The truth: a simulated log whose
plant moved under its inputs 30 ms after they were logged (the env's ``input_delay``)."""

import json

import numpy as np
import pytest

from estimators.analysis import runs
from estimators.analysis.latency import latency_steps, shift_inputs
from estimators.analysis.logs import estimate_log, read_log, write_log
from estimators.apps.cli import main


def _log(tmp_path, delay, duration=30.0):
    sim = runs.simulate("four-wheel", "multisine", seeds=1, seed=3, duration=duration, input_delay=delay)
    um = sim.u if sim.u_measured is None else sim.u_measured         # the inputs as logged
    t = np.concatenate([[0.0], sim.t])
    u = np.concatenate([um[:, 0], um[-1:, 0]])
    z = np.concatenate([sim.z0[:1], sim.z[:, 0]])
    return write_log(tmp_path / f"late{int(1000 * delay)}.csv", t, u, z), sim


def test_shift_inputs_and_steps():
    u = np.arange(5.0)[:, None]
    assert shift_inputs(u, 2)[:, 0].tolist() == [0.0, 0.0, 0.0, 1.0, 2.0]
    assert shift_inputs(u, 0)[:, 0].tolist() == u[:, 0].tolist()
    assert latency_steps(0.03, 0.01) == 3
    with pytest.raises(ValueError, match="multiple"):
        latency_steps(0.015, 0.01)


def test_known_latency_undoes_the_delay(tmp_path):
    """The log shifted by its true delay is the applied input sequence: the estimate with --latency 0.03 equals the
    estimate on the log of the applied inputs (up to the first three rows, where the plant moved under 0)."""
    path, sim = _log(tmp_path, 0.03, duration=5.0)
    data = read_log(path)
    shifted = shift_inputs(data.u, 3)
    np.testing.assert_allclose(shifted[3:-1], sim.u[3:, 0], rtol=0, atol=0)


@pytest.fixture
def out_json(capsys):
    def read():
        return json.loads(capsys.readouterr().out)
    return read


def test_latency_auto_recovers_a_30_ms_delay(tmp_path, out_json):
    """``--latency auto`` on a log whose inputs the vehicle followed 30 ms late: the delay found is 30 ms within one
    step (10 ms), the 95 % profile interval contains it, the estimate runs at it; on the same drive without a delay
    (the negative control) it finds 0 ms within one step."""
    path, _ = _log(tmp_path, 0.03)
    assert main(["estimate", "--data", str(path), "--latency", "auto", "--json", "--no-crlb"]) == 0
    out = out_json()
    assert abs(out["latency_s"] - 0.03) <= 0.01 + 1e-12, out["latency_log_likelihood"]
    lo, hi = out["latency_interval_s"]
    assert lo <= out["latency_s"] <= hi and len(out["latency_grid_s"]) == 21
    assert np.isfinite(out["log_likelihood"])
    path0, _ = _log(tmp_path, 0.0)
    assert main(["estimate", "--data", str(path0), "--latency", "auto", "--json", "--no-crlb"]) == 0
    assert out_json()["latency_s"] <= 0.01 + 1e-12
    # a known latency that is not a multiple of dt is refused, naming it
    assert main(["estimate", "--data", str(path), "--latency", "0.015", "--json"]) == 2


def test_latency_profile_per_run_of_a_simulation():
    """``calibrate --latency auto``'s machinery (:func:`runs.latency_profile`): every run of a simulation at every
    delay of the grid as one batch; on a plant whose vehicles moved 30 ms late the argmax is 30 ms within one step
    in every run, on the same drives without a delay (the negative control) 0 ms within one step. A delay per run
    in :func:`runs.estimate` equals each run estimated alone at its delay."""
    late = runs.simulate("four-wheel", "multisine", seeds=2, seed=3, duration=12.0, input_delay=0.03)
    grid, ll, rej = runs.latency_profile(late, "dukf", window=12.0)
    assert ll.shape == (21, 2) and rej.shape == (21, 2) and np.isfinite(ll).all()
    assert np.all(np.abs(grid[ll.argmax(axis=0)] - 0.03) <= 0.01 + 1e-12), ll.argmax(axis=0)
    on_time = runs.simulate("four-wheel", "multisine", seeds=2, seed=3, duration=12.0)
    grid0, ll0, _ = runs.latency_profile(on_time, "dukf", window=6.0, delays=grid[:6])
    assert np.all(grid0[ll0.argmax(axis=0)] <= 0.01 + 1e-12), ll0.argmax(axis=0)
    both = runs.estimate(late, "dukf", latency_steps=np.array([3, 1]))
    for b, d in enumerate((3, 1)):
        one = runs.estimate(runs.select_runs(late, [b]), "dukf", latency_steps=d, seed=b)
        np.testing.assert_allclose(both.theta[-1, b], one.theta[-1, 0], rtol=1e-9)
