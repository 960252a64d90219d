"""Sweep runs on the four-wheel plant: what the batch runner must carry per run."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from estimators.experiments import runs
from estimators.sweep import parse_spec, run_sweep

FW = {"model": "four-wheel", "estimators": ["dukf"], "profiles": ["sine-steer"]}


def _rows(out) -> pd.DataFrame:
    return pd.read_parquet(Path(out) / "runs").sort_values("run_id").reset_index(drop=True)


def test_select_runs_keeps_the_measured_action():
    sim = runs.simulate("four-wheel", "sine-steer", None, seeds=[2, 5], duration=0.2, input_noise=0.01)
    sub = runs.select_runs(sim, [1, 1, 0])
    np.testing.assert_array_equal(sub.u_measured, sim.u_measured[:, [1, 1, 0]])


class _RefuseLong:
    """A Dual EKF that refuses vehicles with a front axle beyond 1.9 m (a stand-in for any failing run)."""

    def __new__(cls, **kw):
        if np.any(np.asarray((kw.get("known") or {}).get("lf", 1.5)) > 1.9):
            raise RuntimeError("refused: lf too long")
        import estimators

        return estimators.make("dekf", **kw)


def test_a_failing_four_wheel_run_is_a_row(tmp_path):
    """A four-wheel error row has the columns of the others: ``J`` true is the derived inertia (the env's)."""
    import estimators
    from estimators import registry

    estimators.register("refuse-long", _RefuseLong)
    try:
        data = {**FW, "estimators": ["refuse-long"], "duration": 0.5,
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
