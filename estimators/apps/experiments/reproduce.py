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
from typing import Callable

import numpy as np

from estimators.analysis import runs
from estimators.apps.experiments import figures, paper
from estimators.apps.experiments import mismatch as mm
from estimators.apps.experiments.datasets import DATA, build_profile
from estimators.apps.experiments.jobs import SETTINGS, Job, run_job
from estimators.apps.experiments.markdown import markdown
from estimators.apps.experiments.rows import Row, build_rows

#: the estimators run by default: the paper's algorithms beside the project's
ESTIMATORS = ("dekf-paper", "dekf", "dukf-paper", "dukf", "pf-ukf", "jekf", "jukf")
#: families whose Table II row the paper publishes: only they run on the data at the paper's noise
TABLE_II_FAMILIES = tuple(paper.TABLE_II)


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

# ---------------------------------------------------------------------------------------------- files
def _mismatch_rows(out: Path, estimators_, seeds: int, duration_scale: float, jobs: int, progress) -> list[Row]:
    """The mismatch experiment as tidy rows (one value per row: bias, spread, reported std, confidently
    wrong, flagged), its own Markdown, CSV and figure written to ``out``."""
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
    md = markdown(rows, seeds, estimators_, warnings_, figs)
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
