"""Reproduce the paper's experiments (section III), with its settings and with ours.

Experiments (every estimator, ``N`` seeds run as one batch, mean ± std):

* **A** kinematic model, ``lf, lr`` from 30 % off (Table I, Figs. 4-6);
* **B** four-wheel state errors (Table II, Fig. 7) and
* **C** four-wheel ``m, Cx, Cy`` from ``[1500, 1.8e5, 4e4]`` (Table III, Figs. 8-10),
  both from the same runs;
* region of convergence: success rate (all parameters within ±2 % at the end)
  against the initial-guess offset, batched over offsets × seeds;
* stability: share of runs the estimators flag as diverged.

Each is run twice: with **the paper's settings** (as we read them, see
:data:`PAPER_READING`) and with **this project's tuned defaults**.
"""

from __future__ import annotations

import csv
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from estimators import metrics
from estimators.experiments import runs
from vehicle_env.params import DEFAULT_PARAMS

ESTIMATORS = ("dekf", "dukf", "pf-ukf", "jekf", "jukf")
SETTINGS = ("paper", "tuned")

#: the paper's published numbers
PAPER_TABLE_I = {"dekf": (1.5914, 1.5868), "dukf": (1.4407, 1.5463), "pf-ukf": (1.7785, 1.2431)}
PAPER_TABLE_II = {"dukf": (0.0117, 0.0546, 0.0138), "pf-ukf": (0.0316, 0.1091, 0.0412)}
PAPER_TABLE_III = {"dukf": (1750.0, 150290.0, 48630.0), "pf-ukf": (1700.0, 137400.0, 39850.0)}

PAPER_READING = """\
How the paper's settings are read (they are partly ambiguous):
- R is the paper's *process* noise and Q its *measurement* noise (Thrun's notation, the opposite of filterpy).
- R_s, R_p and Q are written as squares, so their diagonals are variances (per step); Sigma_s and Sigma_p are
  read as standard deviations: Sigma_p = diag([200, 2e4, 1.5e4]) then matches the initial-guess offsets
  (200 kg, 3e4 N, 1e4 N/rad); read as variances it would be a 14 kg prior on a 200 kg error.
- Parameter noise is converted to our log-parameter space relative to the initial guess: std(log theta) = std / theta0.
- dt is not given: 0.1 s for the kinematic model (1000 iterations = 100 s) and 0.01 s for the four-wheel model.
- "simulation noise = 0.1" (experiment A) is the std of every measured channel of the simulated data; experiments
  B/C state no simulation noise and use this project's default (automotive-grade) sensor noise.
- The paper's input signals are not given: experiment A uses a 0.2 rad sine steer at 8-16 m/s, B/C the
  speed-varying multisine profile (15-29 m/s; the mass is only identifiable through the air drag).
- Both settings run on the same simulated data; "tuned" means this project's estimator defaults, told the
  sensor's noise level (experiment A: 0.1 on every channel).
- The MATLAB vehicledata input set is not redistributable: experiments B/C use the built-in speed-varying profiles.
- The paper initialises PF+UKF "from zero", impossible for positive parameters: it starts from the same guess.
- gamma (parameter-noise decay) is not given: each estimator's default is used."""

DURATION = {"kinematic": 100.0, "four-wheel": 60.0}
PROFILE = {"kinematic": ("sine-steer", {"amplitude": 0.2}), "four-wheel": ("multisine", {})}
#: the simulated data of each experiment (both settings use the same data)
ENV_KWARGS = {"kinematic": {"measurement_noise": 0.1}, "four-wheel": {}}
#: what "tuned" tells the estimators beyond their defaults: the sensor noise of the data
TUNED_KWARGS = {"kinematic": {"measurement_noise": 0.1}, "four-wheel": {}}
ROC_OFFSETS = (-0.5, -0.3, -0.15, 0.15, 0.3, 0.6, 1.0)
#: runs per offset in the region-of-convergence sweep (the first ones of the experiment's seeds)
ROC_SEEDS = 5
#: targets with the project's defaults (median |error| over seeds, percent)
TARGET_PCT = {"dukf": 1.0, "dekf": 2.0, "pf-ukf": 2.0}


def paper_settings(model: str) -> tuple[dict, dict]:
    """``(estimator kwargs, reset kwargs)`` of the paper's filter settings for ``model`` (see :data:`PAPER_READING`)."""
    init = runs.PAPER_INIT[model]
    names = tuple(init)
    theta0 = np.array([init[n] for n in names])
    if model == "kinematic":
        est = {"process_noise": [0.5, 0.5, 0.2, 1.0], "measurement_noise": [1.0, 1.0, 1.5, 0.1],
               "param_noise": list(np.array([1.25, 1.25]) / theta0)}
        reset = {"x_std0": [1.0, 1.0, 0.2, 2.0], "theta_std0": list(np.array([5.0, 5.0]) / theta0)}
    else:
        est = {"process_noise": [1.2, 1.2, 0.45], "measurement_noise": [0.2, 0.2, 0.5],
               "param_noise": list(np.array([5.0, 575.0, 275.0]) / theta0)}
        reset = {"x_std0": [1.0, 1.0, 0.2], "theta_std0": list(np.array([200.0, 2e4, 1.5e4]) / theta0)}
    return est, reset


def _downsample(T: int, points: int = 600) -> np.ndarray:
    return np.unique(np.linspace(0, T - 1, min(points, T)).round().astype(int))


@dataclass(frozen=True)
class Job:
    experiment: str          # "A" (kinematic) | "C" (four-wheel: Tables II and III) | "ROC"
    estimator: str
    setting: str


def _run_job(job: Job, sim: runs.Simulation, roc_offsets=ROC_OFFSETS) -> dict:
    """Run one estimator on one recorded data set; returns small, picklable arrays."""
    model = sim.model
    init = dict(runs.PAPER_INIT[model])
    est_kw, reset_kw = (dict(TUNED_KWARGS[model]), {}) if job.setting == "tuned" else paper_settings(model)
    start = time.perf_counter()
    if job.experiment == "ROC":
        true = np.array([sim.params[n] for n in init])
        sim = _select(sim, min(ROC_SEEDS, sim.u.shape[1]))
        G, S = len(roc_offsets), sim.u.shape[1]
        tiled = _tile(sim, G)
        starts = (true[None, :] * (1.0 + np.asarray(roc_offsets))[:, None])      # (G, k)
        theta0 = np.repeat(starts, S, axis=0)                                     # (G*S, k)
        trace = runs.estimate(tiled, job.estimator, init=None, estimate_names=tuple(init),
                              reset_kwargs={"theta0": theta0}, **est_kw)
        final = trace.theta[-1].reshape(G, S, -1)
        return {"job": job, "offsets": list(roc_offsets), "success": metrics.region_of_convergence(roc_offsets, final, true),
                "diverged": trace.diverged.reshape(G, S), "wall": time.perf_counter() - start}
    trace = runs.estimate(sim, job.estimator, init=init, estimate_names=tuple(init),
                          reset_kwargs=reset_kw, **est_kw)
    idx = _downsample(sim.t.shape[0])
    abs_err = np.abs(trace.x - sim.x)
    return {
        "job": job, "param_names": trace.param_names, "t": sim.t[idx],
        "theta_final": trace.theta[-1], "theta_std_final": trace.theta_std[-1],
        "theta_trace": trace.theta[idx], "theta_std_trace": trace.theta_std[idx],
        "state_mae": metrics.state_mae(trace.x, sim.x), "state_abs_err_trace": abs_err[idx],
        "state_std_trace": trace.x_std[idx],
        "diverged": trace.diverged, "nees_mean": float(np.nanmean(trace.nees)),
        "conv_time": np.stack([metrics.convergence_time(sim.t, trace.theta[:, :, i],
                                                         sim.params[n]) for i, n in enumerate(trace.param_names)], -1),
        "wall": time.perf_counter() - start, "steps": int(sim.t.shape[0]),
    }


def _select(sim: runs.Simulation, n: int) -> runs.Simulation:
    """The first ``n`` runs of ``sim``."""
    from dataclasses import replace

    return replace(sim, u=sim.u[:, :n], z=sim.z[:, :n], x=sim.x[:, :n], x0=sim.x0[:n],
                   z0=None if sim.z0 is None else sim.z0[:n], seeds=sim.seeds[:n], terminated=sim.terminated[:n])


def _tile(sim: runs.Simulation, G: int) -> runs.Simulation:
    """The same recorded runs repeated ``G`` times along the batch axis."""
    from dataclasses import replace

    rep = lambda a: np.tile(a, (1, G) + (1,) * (a.ndim - 2))  # noqa: E731
    return replace(sim, u=rep(sim.u), z=rep(sim.z), x=rep(sim.x), x0=np.tile(sim.x0, (G, 1)),
                   z0=None if sim.z0 is None else np.tile(sim.z0, (G, 1)),
                   seeds=sim.seeds * G, terminated=np.tile(sim.terminated, G))


def reproduce(out: str | Path = "results", seeds: int = 10, estimators_: tuple = ESTIMATORS,
              settings: tuple = SETTINGS, jobs: int | None = None, duration_scale: float = 1.0,
              roc: bool = True, profiles: dict | None = None, progress: Callable[[str], None] = print) -> dict:
    """Run everything, write tables (Markdown + CSV) and figures to ``out``; return the results.

    ``profiles`` overrides the input profile per model, e.g. ``{"four-wheel": "highway:merge-v0"}``
    (a profile name, a recorded file or a profile object); the default is :data:`PROFILE`.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    from vehicle_env.profiles import make_profile

    sims = {}
    for model in ("kinematic", "four-wheel"):
        dur = DURATION[model] * duration_scale
        name, pkw = PROFILE[model] if not (profiles or {}).get(model) else (profiles[model], {})
        prof = make_profile(name, model, duration=dur, **pkw) if isinstance(name, str) else name
        dur = min(dur, float(prof.duration))           # a recorded scenario may be shorter
        progress(f"simulating {model} data: {seeds} runs of {dur:g} s, profile {getattr(prof, 'name', name)} "
                 f"{pkw or ''}")
        sim = runs.simulate(model, prof, None, seeds=seeds, duration=dur, **ENV_KWARGS[model])
        for setting in settings:
            sims[(setting, model)] = sim
    job_list = []
    if roc and "tuned" in settings:   # the longest jobs first, so the pool stays busy to the end
        job_list += [(Job("ROC", est, "tuned"), sims[("tuned", "four-wheel")]) for est in estimators_]
    for setting in settings:
        for est in estimators_:
            job_list.append((Job("A", est, setting), sims[(setting, "kinematic")]))
            job_list.append((Job("C", est, setting), sims[(setting, "four-wheel")]))
    results: dict = {}
    n_jobs = jobs or min(len(job_list), os.cpu_count() or 1)
    progress(f"running {len(job_list)} estimation jobs on {n_jobs} process(es)")
    if n_jobs > 1:
        with ProcessPoolExecutor(max_workers=n_jobs) as pool:
            futs = {pool.submit(_run_job, j, s): j for j, s in job_list}
            for i, f in enumerate(as_completed(futs), 1):
                r = f.result()
                results[r["job"]] = r
                progress(f"  [{i}/{len(job_list)}] {_job_label(r['job'])}: {r['wall']:.1f} s")
    else:
        for i, (j, s) in enumerate(job_list, 1):
            r = _run_job(j, s)
            results[j] = r
            progress(f"  [{i}/{len(job_list)}] {_job_label(j)}: {r['wall']:.1f} s")
    report = write_report(out, results, sims, estimators_, settings, seeds)
    report["wall_time_s"] = time.perf_counter() - t0
    progress(f"done in {report['wall_time_s']:.1f} s; tables and figures in {out}/")
    return report


def _job_label(j: Job) -> str:
    name = {"A": "experiment A (kinematic)", "C": "experiments B/C (four-wheel)", "ROC": "region of convergence"}
    return f"{name[j.experiment]}, {j.estimator}, {j.setting} settings"


def _ms(values) -> str:
    v = np.asarray(values, float)
    return f"{v.mean():.5g} ± {v.std():.2g}"


def write_report(out: Path, results: dict, sims: dict, estimators_, settings, seeds) -> dict:
    from estimators.experiments import figures

    md = [f"# Reproduction of the paper's experiments ({seeds} seeds, mean ± std over seeds)", "",
          PAPER_READING, ""]
    csv_rows = []
    summary: dict = {"tables": {}, "targets": []}
    true_k = {n: getattr(DEFAULT_PARAMS, n) for n in ("lf", "lr")}
    true_d = {n: getattr(DEFAULT_PARAMS, n) for n in ("m", "Cx", "Cy")}
    for setting in settings:
        label = "the paper's settings" if setting == "paper" else "this project's defaults"
        # Table I
        md += [f"## Table I: lf, lr from the kinematic model, {label}", "",
               "| estimator | lf [m] | lr [m] | median abs error | paper lf | paper lr | paper error |",
               "|---|---|---|---|---|---|---|", f"| actual | {true_k['lf']} | {true_k['lr']} | | 1.5 | 1.5 | |"]
        for est in estimators_:
            r = results.get(Job("A", est, setting))
            if r is None:
                continue
            fin = r["theta_final"]
            err = np.median(np.abs(metrics.error_pct(fin, [true_k["lf"], true_k["lr"]])), axis=0)
            p = PAPER_TABLE_I.get(est)
            perr = "" if p is None else f"{max(abs(p[0] - 1.5), abs(p[1] - 1.5)) / 1.5 * 100:.1f} %"
            div = _div_note(r)
            md.append(f"| {est} | {_ms(fin[:, 0])} | {_ms(fin[:, 1])} | {err.max():.2f} %{div} | "
                      f"{'' if p is None else p[0]} | {'' if p is None else p[1]} | {perr} |")
            for i, n in enumerate(("lf", "lr")):
                csv_rows.append(("I", setting, est, n, fin[:, i].mean(), fin[:, i].std(), err[i],
                                 "" if p is None else p[i], true_k[n], int(r["diverged"].sum())))
            _check_target(summary, setting, "I", est, err.max())
        md.append("")
        # Table II
        md += [f"## Table II: mean absolute state error, four-wheel model, {label}", "",
               "| estimator | vx [m/s] | vy [m/s] | r [rad/s] | paper vx | paper vy | paper r |",
               "|---|---|---|---|---|---|---|"]
        for est in estimators_:
            r = results.get(Job("C", est, setting))
            if r is None:
                continue
            mae = r["state_mae"]
            p = PAPER_TABLE_II.get(est, ("", "", ""))
            md.append(f"| {est} | {_ms(mae[:, 0])} | {_ms(mae[:, 1])} | {_ms(mae[:, 2])} | {p[0]} | {p[1]} | {p[2]} |")
            for i, n in enumerate(("vx", "vy", "r")):
                csv_rows.append(("II", setting, est, n, mae[:, i].mean(), mae[:, i].std(), "",
                                 p[i], "", int(r["diverged"].sum())))
            if setting == "tuned":
                ref = PAPER_TABLE_II["dukf"]
                worse = [n for n, v, pv in zip(("vx", "vy", "r"), mae.mean(axis=0), ref) if v > pv]
                summary["targets"].append(
                    f"Table II, {est}: mean state errors {'at or below' if not worse else 'ABOVE'} the paper's "
                    f"Dual UKF row" + (f" ({', '.join(worse)})" if worse else ""))
        md.append("")
        # Table III
        md += [f"## Table III: m, Cx, Cy from the four-wheel model, {label}", "",
               "| estimator | m [kg] | Cx [N] | Cy [N/rad] | median abs error | paper m | paper Cx | paper Cy | paper error |",
               "|---|---|---|---|---|---|---|---|---|",
               f"| actual | {true_d['m']:g} | {true_d['Cx']:g} | {true_d['Cy']:g} | | 1700 | 150000 | 50000 | |"]
        for est in estimators_:
            r = results.get(Job("C", est, setting))
            if r is None:
                continue
            fin = r["theta_final"]
            tv = [true_d[n] for n in ("m", "Cx", "Cy")]
            err = np.median(np.abs(metrics.error_pct(fin, tv)), axis=0)
            p = PAPER_TABLE_III.get(est)
            perr = "" if p is None else f"{max(abs(a - b) / b for a, b in zip(p, tv)) * 100:.1f} %"
            md.append(f"| {est} | {_ms(fin[:, 0])} | {_ms(fin[:, 1])} | {_ms(fin[:, 2])} | {err.max():.2f} %"
                      f"{_div_note(r)} | " + " | ".join("" if p is None else f"{v:g}" for v in (p or (None,) * 3))
                      + f" | {perr} |")
            for i, n in enumerate(("m", "Cx", "Cy")):
                csv_rows.append(("III", setting, est, n, fin[:, i].mean(), fin[:, i].std(), err[i],
                                 "" if p is None else p[i], tv[i], int(r["diverged"].sum())))
            _check_target(summary, setting, "III", est, err.max())
        md.append("")
    # region of convergence and stability
    roc = {j.estimator: r for j, r in results.items() if j.experiment == "ROC"}
    if roc:
        offs = next(iter(roc.values()))["offsets"]
        md += [f"## Region of convergence (four-wheel, m, Cx, Cy all offset by the same factor; success = all "
               f"within ±2 % at the end; {ROC_SEEDS} runs per offset), this project's defaults", "",
               "| estimator | " + " | ".join(f"{o:+.0%}" for o in offs) + " |", "|---|" + "---|" * len(offs)]
        for est, r in roc.items():
            md.append(f"| {est} | " + " | ".join(f"{s:.0%}" for s in r["success"]) + " |")
        md.append("")
    md += ["## Stability: share of runs flagged as diverged", "", "| estimator | " +
           " | ".join(f"A {s} | B/C {s}" for s in settings) + " |", "|---|" + "---|" * (2 * len(settings))]
    for est in estimators_:
        cells = []
        for s in settings:
            for e in ("A", "C"):
                r = results.get(Job(e, est, s))
                cells.append("" if r is None else f"{r['diverged'].mean():.0%}")
        md.append(f"| {est} | " + " | ".join(cells) + " |")
    md.append("")
    if summary["targets"]:
        md += ["## Targets (project defaults: median |error| below 1 % for dukf, 2 % for dekf and pf-ukf; "
               "state errors at or below the paper's Dual UKF row)", ""]
        md += [f"- {t}" for t in summary["targets"]]
        md.append("")
    figs = figures.write_all(out, results, sims, estimators_, settings)
    md += ["## Figures", ""] + [f"- `{p.name}`" for p in figs] + [""]
    (out / "report.md").write_text("\n".join(md))
    with open(out / "tables.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["table", "setting", "estimator", "quantity", "mean", "std", "median_abs_error_pct",
                    "paper", "true", "diverged_runs"])
        w.writerows(csv_rows)
    summary["markdown"] = "\n".join(md)
    summary["figures"] = [str(p) for p in figs]
    (out / "summary.json").write_text(json.dumps({"targets": summary["targets"], "figures": summary["figures"]},
                                                 indent=2))
    return summary


def _div_note(r) -> str:
    n = int(np.sum(r["diverged"]))
    return f" ({n} diverged)" if n else ""


def _check_target(summary, setting, table, est, worst_pct) -> None:
    if setting != "tuned" or est not in TARGET_PCT:
        return
    ok = worst_pct < TARGET_PCT[est]
    summary["targets"].append(f"Table {table}, {est}: worst median |error| {worst_pct:.2f} % "
                              f"{'meets' if ok else 'MISSES'} the {TARGET_PCT[est]:g} % target")
