"""The reproduction's results as tidy rows: one :class:`Row` per cell of a table of the report (``tables.csv``
holds exactly these rows)."""

from __future__ import annotations

from collections import Counter
from typing import NamedTuple

import numpy as np
from scipy.stats import binom

from estimators.analysis import metrics
from estimators.apps.experiments import paper
from estimators.apps.experiments.datasets import LATERAL_ACCEL_LIMIT, lateral_acceleration
from estimators.apps.experiments.jobs import Job
from vehicle_env.params import UNITS

#: nominal levels of the calibration table and figure
COVERAGE_LEVELS = (0.5, 0.683, 0.8, 0.9, 0.95, 0.99)


class Row(NamedTuple):
    """One cell of one table of the report (``tables.csv`` holds exactly these rows)."""

    table: str                #: "profiles", "I", "II", "III", "ROC", "calibration", "equivalence"
    data: str                 #: the data set's key (A, C, B0)
    setting: str = ""         #: "paper" | "project"
    algorithm: str = ""       #: the paper's algorithm family (Dual EKF, Dual UKF, PF+UKF, joint EKF, ...)
    implementation: str = ""  #: "paper" (typos corrected only) | "project" | "plugin"
    estimator: str = ""       #: the registered estimator name
    quantity: str = ""        #: parameter, state, offset, nominal level, ...
    value: float = float("nan")   #: mean over the runs not flagged as diverged (NaN: every run diverged)
    std: float = float("nan")     #: sample std over those runs
    median_abs_error_pct: float = float("nan")
    paper: float = float("nan")   #: the paper's published value
    true: float = float("nan")
    runs: int = 0
    diverged: int = 0
    unit: str = ""
    note: str = ""                #: the diverged runs' reasons (health), the calibration range, ...



def _stats(values: np.ndarray, ok: np.ndarray) -> tuple[float, float]:
    v = values[ok]
    if v.size == 0:
        return float("nan"), float("nan")
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else float("nan")


def _why(r: dict, ok: np.ndarray) -> str:
    """Why the runs not ``ok`` diverged, counted: ``"inconsistent ... (7), non-finite numbers (3)"``."""
    counts = Counter(w for b in np.flatnonzero(~ok) for w in (r["why"][b] or "flagged").split(", "))
    return "; ".join(f"{w} ({n})" for w, n in counts.most_common())


def _param_rows(table: str, r: dict, setting: str, est: str) -> list[Row]:
    fam, impl = paper.family(est)
    ok = ~np.asarray(r["diverged"], bool)
    published = (paper.TABLE_I if table == "I" else paper.TABLE_III).get(fam)
    rows = []
    for i, n in enumerate(r["param_names"]):
        fin, true = r["theta_final"][:, i], r["true"][:, i]
        value, std = _stats(fin, ok)
        err = np.abs(metrics.error_pct(fin[ok], true[ok]))
        rows.append(Row(table, r["job"].data, setting, fam, impl, est, n, value, std,
                        float(np.median(err)) if err.size else float("nan"),
                        float("nan") if published is None else published[i], float(true[0]), len(ok),
                        int((~ok).sum()), _unit(n), _why(r, ok)))
    return rows


def _unit(name: str) -> str:
    return {"vx": "m/s", "vy": "m/s", "r": "rad/s"}.get(name, UNITS.get(name, ""))


def build_rows(results: dict, sims: dict, profs: dict, estimators_, settings) -> list[Row]:
    """Every cell of the report as one :class:`Row` (see the module docstring)."""
    rows: list[Row] = []
    for key, sim in sims.items():       # the data: what the vehicles did
        a = np.abs(lateral_acceleration(sim))
        v = np.hypot(sim.x[..., 0], sim.x[..., 1]) if sim.model == "four-wheel" else sim.x[..., 3]
        steer = np.abs(sim.u[..., 0 if sim.model == "kinematic" else 4])
        limit = f"limit {LATERAL_ACCEL_LIMIT:g} m/s^2 (kinematic model)" if sim.model == "kinematic" else ""
        noise = ", ".join(f"{s:g}" for s in np.atleast_1d(sim.measurement_noise))
        rows += [Row("profiles", key, quantity="peak lateral acceleration", value=float(a.max()), unit="m/s^2",
                     runs=a.shape[1], note=limit),
                 Row("profiles", key, quantity="lowest speed", value=float(v.min()), unit="m/s", runs=a.shape[1]),
                 Row("profiles", key, quantity="highest speed", value=float(v.max()), unit="m/s", runs=a.shape[1]),
                 Row("profiles", key, quantity="largest steering angle", value=float(steer.max()), unit="rad",
                     runs=a.shape[1]),
                 Row("profiles", key, quantity="duration", value=float(sim.t[-1]), unit="s", runs=a.shape[1],
                     note=f"profile {profs[key].name}; sensor noise std ({noise})")]
    for setting in settings:
        for est in estimators_:
            fam, impl = paper.family(est)
            for key, table in (("A", "I"), ("C", "III")):
                r = results.get(Job(key, est, setting))
                if r is not None:
                    rows += _param_rows(table, r, setting, est)
            for key in ("C", "B0"):
                r = results.get(Job(key, est, setting))
                if r is None:
                    continue
                ok = ~np.asarray(r["diverged"], bool)
                published = paper.TABLE_II.get(fam)
                for i, n in enumerate(("vx", "vy", "r")):
                    value, std = _stats(r["state_mae"][:, i], ok)
                    rows.append(Row("II", key, setting, fam, impl, est, n, value, std,
                                    paper=float("nan") if published is None else published[i], runs=len(ok),
                                    diverged=int((~ok).sum()), unit=_unit(n), note=_why(r, ok)))
            rows += _calibration_rows(results, est, setting)
    for est in estimators_:
        r = results.get(Job("C", est, "project", roc=True))
        if r is None:
            continue
        fam, impl = paper.family(est)
        for o, s, d in zip(r["offsets"], r["success"], r["diverged"]):
            rows.append(Row("ROC", "C", "project", fam, impl, est, f"{o:+.0%}", float(s), runs=int(r["runs"]),
                            diverged=int(np.sum(d)), unit="share converged"))
    for setting in settings:
        for key in ("A", "C"):
            a, b = results.get(Job(key, "dekf", setting)), results.get(Job(key, "jekf", setting))
            if a is None or b is None:
                continue
            rel = np.abs(a["theta_final"] / b["theta_final"] - 1.0)
            rows.append(Row("equivalence", key, setting, "Dual EKF vs joint EKF", "", "dekf vs jekf",
                            "largest relative difference of the final estimates", float(rel.max()),
                            runs=rel.shape[0]))
    return rows


def _calibration_rows(results: dict, est: str, setting: str) -> list[Row]:
    errors, stds = [], []
    for key in ("A", "C"):
        r = results.get(Job(key, est, setting))
        if r is None:
            continue
        ok = ~np.asarray(r["diverged"], bool)
        errors.append((r["theta_final"] - r["true"])[ok].ravel())
        stds.append(r["theta_std_final"][ok].ravel())
    if not errors:
        return []
    e, s = np.concatenate(errors), np.concatenate(stds)
    fam, impl = paper.family(est)
    cov = metrics.coverage(e, s, COVERAGE_LEVELS) if e.size else np.full(len(COVERAGE_LEVELS), np.nan)
    rows = []
    for p, c in zip(COVERAGE_LEVELS, cov):
        lo, hi = (binom.ppf([0.025, 0.975], e.size, p) / e.size) if e.size else (np.nan, np.nan)
        rows.append(Row("calibration", "A+C", setting, fam, impl, est, f"{p:.1%}", float(c), runs=int(e.size),
                        unit="share of |error| within the interval",
                        note=f"95 % range if calibrated: {lo:.2f}-{hi:.2f}"))
    return rows

