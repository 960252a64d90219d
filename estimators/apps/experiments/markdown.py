"""The reproduction's ``report.md``, written from the tidy rows (:mod:`estimators.apps.experiments.rows`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from estimators.apps.experiments import paper
from estimators.apps.experiments.datasets import DATA, LATERAL_ACCEL_LIMIT
from estimators.apps.experiments.rows import Row

#: project targets (median |error| over seeds, percent, project settings), reported met or missed
TARGET_PCT = {"dukf": 1.0, "dekf": 2.0, "pf-ukf": 2.0}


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


def markdown(rows: list[Row], seeds: int, estimators_, warnings_: list[str], figs: list[Path]) -> list[str]:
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

