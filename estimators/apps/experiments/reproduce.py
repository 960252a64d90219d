"""Reproduce the paper's experiments (section III) and compare honestly: algorithms × settings, same data.

Data sets (``N`` seeds, simulated once, every estimator and setting runs on the same data):

* **A** kinematic model, ``lf, lr`` from 30 % off (Table I, Figs. 4-6), the paper's 1000 iterations at
  its "simulation noise 0.1". The steering is scheduled with the planned speed so that the steady lateral
  acceleration of the planned drive is 3.0 m/s^2 where the steering shape peaks (the kinematic model is only
  valid at small lateral acceleration; the limit is 4 m/s^2, the margin is for the plant's random walk in
  speed, see :data:`LATERAL_ACCEL_A`);
* **C** four-wheel model, ``m, Cx, Cy`` from the paper's ``[1500, 1.8e5, 4e4]`` (Table III, Figs. 8-10) and
  the state errors of Table II (Fig. 7), with this project's automotive-grade sensor noise;
* **B0** the same four-wheel drive with the sensor noise the paper's filter assumes (its
  ``Q = diag([0.2^2, 0.2^2, 0.5^2])``), the only level its Table II can be compared with.

Every estimator runs with two settings (:mod:`estimators.apps.experiments.jobs`): **the paper's** (as
:data:`estimators.apps.experiments.paper.READING` reads them) and **the project's** (the estimator's defaults
told the simulation's sensor noise). The paper's own algorithms are the registered ``dekf-paper`` and
``dukf-paper`` (Algorithms 1 and 2, typos corrected only), so Tables I and III separate what the algorithm
does from what the settings do: rows {paper, project algorithm} × {paper, project settings}.

Also: the region of convergence (success against the initial-guess offset), calibration (empirical
against nominal coverage of the reported std, :func:`estimators.analysis.metrics.coverage`), the peak lateral
acceleration of every data set, and the equality of ``dekf`` and ``jekf``. Everything the report says is
one list of tidy rows (:class:`Row`, one per table cell); ``report.md`` and ``tables.csv`` are both written
from it, and ``final_estimates.csv`` holds the raw final estimate of every run they summarise.
"""

from __future__ import annotations

import csv
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np
from scipy.stats import binom

from estimators.analysis import metrics
from estimators.apps.experiments import figures, paper
from estimators.analysis import runs
from estimators.apps.experiments.jobs import SETTINGS, Job, run_job
from vehicle_env.models import DEFAULT_DT

#: the estimators run by default: the paper's algorithms beside the project's
ESTIMATORS = ("dekf-paper", "dekf", "dukf-paper", "dukf", "pf-ukf", "jekf", "jukf")
#: families whose Table II row the paper publishes: only they run on the data at the paper's noise
TABLE_II_FAMILIES = tuple(paper.TABLE_II)
#: the kinematic model's validity limit (lateral acceleration, m/s^2) and the design value of experiment A:
#: the plant's speed is a random walk (0.01 m/s per step, std 0.32 m/s after 1000 steps), so at the lowest
#: planned speed (8 m/s) a 3-sigma faster vehicle turns with (9/8)^2 = 1.27 times the design value: 3.0 m/s^2
#: keeps it below the limit
LATERAL_ACCEL_LIMIT = 4.0
LATERAL_ACCEL_A = 3.0
#: nominal levels of the calibration table and figure
COVERAGE_LEVELS = (0.5, 0.683, 0.8, 0.9, 0.95, 0.99)
#: project targets (median |error| over seeds, percent, project settings), reported met or missed
TARGET_PCT = {"dukf": 1.0, "dekf": 2.0, "pf-ukf": 2.0}


class DataSet(NamedTuple):
    key: str
    model: str
    title: str
    profile: str
    duration: float
    env: dict            #: what the simulation is given beyond the defaults (its sensor noise)
    schedule: bool = False   #: steering scheduled for LATERAL_ACCEL_A (built-in kinematic profiles only)


DATA = {
    "A": DataSet("A", "kinematic", "Experiment A: kinematic model, lf and lr (Table I)", "sine-steer",
                 paper.ITERATIONS_A * DEFAULT_DT["kinematic"], {"measurement_noise": paper.SIMULATION_NOISE_A}, schedule=True),
    "C": DataSet("C", "four-wheel", "Experiments B/C: four-wheel model, m, Cx, Cy and the states (Tables II, III)",
                 "multisine", 60.0, {}),
    "B0": DataSet("B0", "four-wheel", "Experiment B at the paper's assumed sensor noise (Table II)", "multisine",
                  60.0, {"measurement_noise": paper.SETTINGS["four-wheel"].measurement_noise}),
}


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


# ---------------------------------------------------------------------------------------------- data
def scheduled_steering(profile, params, lateral_accel: float):
    """The kinematic ``profile`` with its steering shape rescaled at each sample so that the steady lateral
    acceleration ``v^2 sin(beta) / lr`` at the planned speed ``v_ref`` is ``lateral_accel`` where the shape
    peaks (the kinematic bicycle: ``beta = atan(lr / (lf + lr) tan(delta))``)."""
    from vehicle_env.profiles import Profile

    v = np.asarray(profile.signals["v_ref"], float)
    shape = profile.u[:, 0] / np.max(np.abs(profile.u[:, 0]))
    beta = np.arcsin(np.minimum(1.0, lateral_accel * params.lr / v**2))
    delta_max = np.arctan((params.lf + params.lr) / params.lr * np.tan(beta))
    u = profile.u.copy()
    u[:, 0] = delta_max * shape
    md = dict(profile.metadata, amplitude="scheduled", lateral_accel=lateral_accel,
              max_abs_steering=float(np.abs(u[:, 0]).max()))
    return Profile(f"{profile.name} (steering for {lateral_accel:g} m/s^2)", profile.model, u, profile.dt,
                   profile.initial_state, md, dict(profile.signals))


def build_profile(ds: DataSet, duration: float, override=None):
    """The input profile of data set ``ds`` (``override``: a profile object or name replacing the default)."""
    from vehicle_env.params import DEFAULT_PARAMS
    from vehicle_env.profiles import make_profile

    if override is not None and not isinstance(override, str):
        return override
    name = override or ds.profile
    if ds.schedule and override is None:
        return scheduled_steering(make_profile(name, ds.model, duration=duration, amplitude=1.0), DEFAULT_PARAMS,
                                  LATERAL_ACCEL_A)
    return make_profile(name, ds.model, duration=duration)


def lateral_acceleration(sim: runs.Simulation) -> np.ndarray:
    """``(T, B)`` lateral acceleration ``v psi_dot`` along the simulated (true) trajectory.

    Kinematic: ``v`` the state's speed, ``psi_dot`` the model's yaw rate at the true state and the applied
    input; four-wheel: ``v = hypot(vx, vy)``, ``psi_dot = r``.
    """
    from vehicle_env.models import make_model

    model = make_model(sim.model)
    if sim.model == "kinematic":
        B = sim.u.shape[1]
        theta = np.stack([np.broadcast_to(sim.params[n], (B,)) for n in model.param_names], -1)
        psi_dot = model.ode(sim.x, sim.u, np.broadcast_to(theta, sim.x.shape[:2] + theta.shape[-1:]))[..., 2]
        return sim.x[..., 3] * psi_dot
    return np.hypot(sim.x[..., 0], sim.x[..., 1]) * sim.x[..., 2]


# ---------------------------------------------------------------------------------------------- the run
def reproduce(out: str | Path = "results", seeds: int = 10, estimators_: tuple = ESTIMATORS,
              settings: tuple = SETTINGS, jobs: int | None = None, duration_scale: float = 1.0,
              roc: bool = True, profiles: dict | None = None, progress: Callable[[str], None] = print,
              mismatch: bool = False) -> dict:
    """Run everything, write the report (``report.md``, ``tables.csv``, ``final_estimates.csv``, figures) to
    ``out``; return ``{"rows", "markdown", "figures", "warnings", "wall_time_s", "cpu_time_s"}``.

    ``profiles`` overrides the input profile per model, e.g. ``{"four-wheel": "highway:merge-v0"}``
    (a profile name, a recorded file or a profile object). ``mismatch``: also the plant-model mismatch
    experiment (:mod:`estimators.apps.experiments.mismatch`, its rows under table ``"mismatch"``, its
    ``mismatch.md/.csv/.png``).
    """
    out = Path(out)
    t0 = time.perf_counter()
    sims, profs = {}, {}
    for key, ds in DATA.items():
        if key == "B0" and not any(paper.family(e)[0] in TABLE_II_FAMILIES for e in estimators_):
            continue
        dur = ds.duration * duration_scale
        prof = build_profile(ds, dur, (profiles or {}).get(ds.model))
        dur = min(dur, float(prof.duration))           # a recorded scenario may be shorter
        progress(f"simulating data set {key} ({ds.model}): {seeds} runs of {dur:g} s, profile {prof.name}")
        sims[key] = runs.simulate(ds.model, prof, None, seeds=seeds, duration=dur, **ds.env)
        profs[key] = prof
    job_list = []
    if roc and "project" in settings:   # the longest jobs first, so the pool stays busy to the end
        job_list += [Job("C", est, "project", roc=True) for est in estimators_]
    for setting in settings:
        for est in estimators_:
            job_list += [Job(key, est, setting) for key in sims
                         if key != "B0" or paper.family(est)[0] in TABLE_II_FAMILIES]
    job_list.sort(key=lambda j: (not j.roc, j.estimator != "pf-ukf", sims[j.data].model != "four-wheel"))
    results: dict = {}
    n_jobs = max(1, min(jobs or os.cpu_count() or 1, len(job_list)))
    progress(f"running {len(job_list)} estimation jobs on {n_jobs} process(es)")

    def done(i, r):
        results[r["job"]] = r
        progress(f"  [{i}/{len(job_list)}] {_job_label(r['job'])}: {r['wall']:.1f} s ({r['cpu']:.1f} s CPU)")

    if n_jobs > 1:
        with ProcessPoolExecutor(max_workers=n_jobs) as pool:
            futs = [pool.submit(run_job, j, sims[j.data]) for j in job_list]
            for i, f in enumerate(as_completed(futs), 1):
                done(i, f.result())
    else:
        for i, j in enumerate(job_list, 1):
            done(i, run_job(j, sims[j.data]))
    results = {j: results[j] for j in job_list if j in results}   # job order, not completion order (figures)
    rows = build_rows(results, sims, profs, estimators_, settings)
    if mismatch:
        rows += _mismatch_rows(out, estimators_, seeds, duration_scale, n_jobs, progress)
    report = write_report(out, rows, results, sims, estimators_, settings, seeds)
    report["wall_time_s"] = time.perf_counter() - t0
    report["cpu_time_s"] = float(sum(r["cpu"] for r in results.values()))
    progress(f"done in {report['wall_time_s']:.1f} s ({report['cpu_time_s']:.0f} s of estimation CPU time); "
             f"report, tables and figures in {out}/")
    return report


def _job_label(j: Job) -> str:
    what = "region of convergence" if j.roc else f"data set {j.data}"
    return f"{what}, {j.estimator}, {j.setting} settings"


# ---------------------------------------------------------------------------------------------- rows
def _stats(values: np.ndarray, ok: np.ndarray) -> tuple[float, float]:
    v = values[ok]
    if v.size == 0:
        return float("nan"), float("nan")
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else float("nan")


def _why(r: dict, ok: np.ndarray) -> str:
    """Why the runs not ``ok`` diverged, counted: ``"inconsistent ... (7), non-finite numbers (3)"``."""
    from collections import Counter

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
    from vehicle_env.params import UNITS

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


# ---------------------------------------------------------------------------------------------- markdown
def _num(v: float, std: float = float("nan")) -> str:
    if not np.isfinite(v):
        return ""
    return f"{v:.5g}" if not np.isfinite(std) else f"{v:.5g} ± {std:.2g}"


def _cell(row: Row) -> str:
    if row.runs and row.diverged == row.runs:
        return f"diverged ({row.diverged}/{row.runs} runs)"
    return _num(row.value, row.std)


def _div(rows: list[Row]) -> str:
    d, n = max(r.diverged for r in rows), rows[0].runs
    if d == 0:
        return "none"
    return f"{d}/{n} runs" + (", excluded" if d < n else "") + f": {rows[0].note}"


def _group(rows, *fields) -> dict:
    out: dict = {}
    for r in rows:
        out.setdefault(tuple(getattr(r, f) for f in fields), []).append(r)
    return out


SETTING_LABEL = {"paper": "paper's", "project": "project's"}


def _param_table(rows: list[Row], table: str, names: tuple, title: str) -> list[str]:
    sel = [r for r in rows if r.table == table]
    if not sel:
        return []
    units = {r.quantity: r.unit for r in sel}
    true = {r.quantity: r.true for r in sel}
    head = ["algorithm", "whose", "estimator", "settings"] + [f"{n} [{units[n]}]" for n in names] + \
        ["median \\|error\\|, worst parameter", "diverged", "paper"]
    md = [title, "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head),
          "| actual | | | | " + " | ".join(f"{true[n]:g}" for n in names) + " | | | |"]
    for (fam, impl, est, setting), cells in _group(sel, "algorithm", "implementation", "estimator",
                                                   "setting").items():
        by = {r.quantity: r for r in cells}
        worst = max((r.median_abs_error_pct for r in cells), default=np.nan)
        diverged_all = all(r.runs and r.diverged == r.runs for r in cells)
        pub = [by[n].paper for n in names]
        ppr = paper.TABLE_NOTES.get((table, fam), "")
        if all(np.isfinite(pub)):
            perr = max(abs(p - t) / t for p, t in zip(pub, (true[n] for n in names))) * 100
            ppr = ", ".join(f"{p:g}" for p in pub) + f" ({perr:.1f} %)"
        md.append(f"| {fam} | {impl} | `{est}` | {SETTING_LABEL[setting]} | "
                  + " | ".join(_cell(by[n]) for n in names)
                  + f" | {'' if diverged_all or not np.isfinite(worst) else f'{worst:.2f} %'} | {_div(cells)} | "
                  f"{ppr} |")
    ests = dict.fromkeys(r.estimator for r in sel)
    return md + ["", "Estimators: " + "; ".join(f"`{e}` {paper.IMPLEMENTATION.get(e, 'a plugin')}" for e in ests)
                 + ". Worst parameter: the larger median |error| of the parameters; the paper's error likewise.", ""]


def _markdown(rows: list[Row], seeds: int, estimators_, warnings_: list[str], figs: list[Path]) -> list[str]:
    md = [f"# Reproduction of the paper's experiments ({seeds} seeds, mean ± sample std over the runs not flagged "
          "as diverged)", "", "Written by `vehicle-estimation reproduce`; every number below is a row of "
          "`tables.csv`, the raw final estimate of every run is in `final_estimates.csv`.", "", paper.READING, ""]
    prof = [r for r in rows if r.table == "profiles"]
    md += ["## The data (true trajectories of the simulated vehicles)", "",
           "| data set | what | peak lateral acceleration [m/s²] | speed [m/s] | largest steering [rad] | "
           "duration [s] | profile, sensor noise |", "|---|---|---|---|---|---|---|"]
    for (key,), cells in _group(prof, "data").items():
        by = {r.quantity: r for r in cells}
        a = by["peak lateral acceleration"]
        flag = "" if not a.note or a.value <= LATERAL_ACCEL_LIMIT else f" (ABOVE the {LATERAL_ACCEL_LIMIT:g} limit)"
        md.append(f"| {key} | {DATA[key].title} | {a.value:.2f}{flag} | {by['lowest speed'].value:.1f}-"
                  f"{by['highest speed'].value:.1f} | {by['largest steering angle'].value:.3f} | "
                  f"{by['duration'].value:g} | {by['duration'].note} |")
    md += ["", f"The kinematic bicycle is valid only at small lateral acceleration (at most {LATERAL_ACCEL_LIMIT:g} "
           "m/s² here); the four-wheel profiles cap their steady lateral acceleration at 4 m/s² (linear tyres).", ""]
    md += _param_table(rows, "I", ("lf", "lr"), "## Table I: lf, lr from the kinematic model (data set A)")
    md += _param_table(rows, "III", ("m", "Cx", "Cy"),
                       "## Table III: m, Cx, Cy from the four-wheel model (data set C)")
    t2 = [r for r in rows if r.table == "II"]
    if t2:
        md += ["## Table II: mean absolute state error, four-wheel model", "",
               "Data set C has this project's sensor noise (vx, vy 0.1 m/s, r 0.01 rad/s); B0 the noise the paper's "
               "filter assumes (0.2 m/s, 0.2 m/s, 0.5 rad/s). The paper's numbers can only be compared with B0.", "",
               "| data | algorithm | estimator | settings | vx [m/s] | vy [m/s] | r [rad/s] | diverged | paper |",
               "|---|---|---|---|---|---|---|---|---|"]
        for (key, fam, est, setting), cells in _group(t2, "data", "algorithm", "estimator", "setting").items():
            by = {r.quantity: r for r in cells}
            pub = [by[n].paper for n in ("vx", "vy", "r")]
            md.append(f"| {key} | {fam} | `{est}` | {SETTING_LABEL[setting]} | "
                      + " | ".join(_cell(by[n]) for n in ("vx", "vy", "r")) + f" | {_div(cells)} | "
                      + (", ".join(f"{p:g}" for p in pub) if all(np.isfinite(pub)) else "") + " |")
        md.append("")
    roc = [r for r in rows if r.table == "ROC"]
    if roc:
        offs = list(dict.fromkeys(r.quantity for r in roc))
        md += [f"## Region of convergence (data set C, project's settings; m, Cx, Cy all offset by the same factor; "
               f"success = all within ±2 % at the end; {roc[0].runs} runs per offset)", "",
               "| estimator | " + " | ".join(offs) + " |", "|---|" + "---|" * len(offs)]
        for (est,), cells in _group(roc, "estimator").items():
            md.append(f"| `{est}` | " + " | ".join(f"{r.value:.0%}" for r in cells) + " |")
        md.append("")
    cal = [r for r in rows if r.table == "calibration"]
    if cal:
        levels = list(dict.fromkeys(r.quantity for r in cal))
        md += ["## Calibration: share of final errors inside the nominal Gaussian interval of the reported std", "",
               "Final estimates of data sets A and C pooled (every parameter, the runs not flagged as diverged). A "
               "calibrated std puts the share inside the binomial 95 % range given under the table.", "",
               "| estimator | settings | samples | " + " | ".join(f"nominal {q}" for q in levels) + " |",
               "|---|---|---|" + "---|" * len(levels)]
        for (est, setting), cells in _group(cal, "estimator", "setting").items():
            md.append(f"| `{est}` | {SETTING_LABEL[setting]} | {cells[0].runs} | "
                      + " | ".join("" if not np.isfinite(r.value) else f"{r.value:.0%}" for r in cells) + " |")
        ranges = {r.runs: r for r in cal}
        md += [""] + [f"- {n} samples: " + "; ".join(f"{q} -> {r.note.split(': ')[1]}" for q, r in
                                                     zip(levels, [c for c in cal if c.runs == n][:len(levels)]))
                      for n in sorted(ranges)] + [""]
    eq = [r for r in rows if r.table == "equivalence"]
    if eq:
        md += ["## dekf equals jekf", "", "`dekf` is the two-stage (cross-covariance) factorisation of the joint EKF: "
               "the largest relative difference of their final estimates over every run and parameter:", "",
               "| data | settings | largest relative difference |", "|---|---|---|"]
        md += [f"| {r.data} | {SETTING_LABEL[r.setting]} | {r.value:.1e} |" for r in eq] + [""]
    tg = [r for r in rows if r.table in ("I", "III") and r.setting == "project" and r.estimator in TARGET_PCT]
    if tg:
        md += ["## Targets (project's settings: median |error| of the worst parameter below 1 % for dukf, 2 % for "
               "dekf and pf-ukf)", ""]
        for (table, est), cells in _group(tg, "table", "estimator").items():
            worst = max(r.median_abs_error_pct for r in cells)
            met = "met" if worst < TARGET_PCT[est] else "MISSED"
            md.append(f"- Table {table}, `{est}`: {worst:.2f} % against {TARGET_PCT[est]:g} %: {met}")
        md.append("")
    md += ["## Figures", ""] + [f"- `{p.name}`" for p in figs] + [""]
    md += ["## Warnings raised while estimating", ""] + ([f"- {w}" for w in warnings_] or ["none"]) + [""]
    return md


# ---------------------------------------------------------------------------------------------- files
def _mismatch_rows(out: Path, estimators_, seeds: int, duration_scale: float, jobs: int, progress) -> list[Row]:
    """The mismatch experiment as tidy rows (one value per row: bias, spread, reported std, confidently
    wrong, flagged), its own Markdown, CSV and figure written to ``out``."""
    from . import mismatch as mm

    names = tuple(e for e in estimators_ if e in mm.ESTIMATORS) or mm.ESTIMATORS
    progress(f"mismatch experiment: {len(mm.conditions())} conditions x {len(names)} estimators, {seeds} seeds")
    dur = 60.0 * duration_scale
    res = mm.run_mismatch(names, seeds, dur, jobs=jobs, progress=False)
    mm.write_mismatch(res, str(out), mm.identifiability_rows(dur), mm.identifiability_filter(seeds, dur))
    rows = []
    for r in res:
        fam, impl = paper.family(r["estimator"])
        for q, v, unit in (("bias", r["bias_pct"], "%"), ("error spread", r["error_spread_pct"], "%"),
                           ("reported std", r["reported_std_pct"], "%"),
                           ("|error| > 3 std", r["beyond_3sigma"], "fraction of runs"),
                           ("flagged at the end", r["flagged_end"], "fraction of runs")):
            rows.append(Row("mismatch", r["condition"], "project", fam, impl, r["estimator"],
                            f"{r['parameter']}: {q}", float(v), runs=r["runs"],
                            diverged=int(round(r["diverged"] * r["runs"])), unit=unit,
                            note=f"max |slip angle| {r['max_abs_slip_angle']:.3f} rad"))
    return rows


def write_report(out: Path, rows: list[Row], results: dict, sims: dict, estimators_, settings, seeds) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    warnings_ = sorted({f"{_job_label(j)}: {w}" for j, r in results.items() for w in r["warnings"]})
    figs = figures.write_all(out, _figure_data(results, rows, estimators_, settings))
    md = _markdown(rows, seeds, estimators_, warnings_, figs)
    if any(r.table == "mismatch" for r in rows) and (out / "mismatch.md").exists():
        md += ["", (out / "mismatch.md").read_text(), "![mismatch](mismatch.png)"]
    (out / "report.md").write_text("\n".join(md))
    with open(out / "tables.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(Row._fields)
        w.writerows(["" if isinstance(v, float) and not np.isfinite(v) else v for v in r] for r in rows)
    with open(out / "final_estimates.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["data", "setting", "estimator", "run", "parameter", "estimate", "std", "true", "diverged"])
        for j, r in results.items():
            if j.roc:
                continue
            for b in range(r["theta_final"].shape[0]):
                for i, n in enumerate(r["param_names"]):
                    w.writerow([j.data, j.setting, j.estimator, b, n, repr(float(r["theta_final"][b, i])),
                                repr(float(r["theta_std_final"][b, i])), repr(float(r["true"][b, i])),
                                int(r["diverged"][b])])
    return {"rows": rows, "markdown": "\n".join(md), "figures": [str(p) for p in figs], "warnings": warnings_}


def _figure_data(results: dict, rows: list[Row], estimators_, settings) -> dict:
    """Plain arrays for :mod:`estimators.apps.experiments.figures` (it never sees a job)."""
    traces = {}
    for j, r in results.items():
        if j.roc:
            continue
        traces[(j.data, j.estimator, j.setting)] = {
            "t": r["t"], "names": r["param_names"], "true": r["true"][0],
            "mean": r["theta_trace"].mean(axis=1), "std": r["theta_std_trace"].mean(axis=1),
            "state_abs_err": r["state_abs_err_trace"].mean(axis=1)}
    roc = {r.estimator: [] for r in rows if r.table == "ROC"}
    for r in rows:
        if r.table == "ROC":
            roc[r.estimator].append((float(r.quantity.rstrip("%")), r.value))
    stability = {}
    for r in rows:
        if r.table in ("I", "III") and r.runs:
            stability.setdefault((r.estimator, r.setting, r.data), r.diverged / r.runs)
    calibration, samples = {}, {}
    for r in rows:
        if r.table == "calibration":
            calibration.setdefault((r.estimator, r.setting), []).append((float(r.quantity.rstrip("%")) / 100,
                                                                         r.value))
            samples[(r.estimator, r.setting)] = r.runs
    return {"traces": traces, "roc": roc, "stability": stability, "calibration": calibration, "samples": samples,
            "estimators": tuple(estimators_), "settings": tuple(settings)}
