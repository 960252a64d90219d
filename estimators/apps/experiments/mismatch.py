r"""The mismatch experiment: the four-wheel experiment where the estimators' model is *not* the plant.

Every other result of this project is measured where the estimators' model is the
plant. Here the plant differs in the ways a real car does, one at a time, on the
paper's four-wheel experiment (Table III: ``m, Cx, Cy`` from ``[1500, 1.8e5, 4e4]``,
60 s of the speed-varying ``multisine`` profile, default sensor and process noise,
``seeds`` noise realisations per condition):

* ``tyre``: the plant's tyres are linear (the model's, a reference) or Pacejka's
  Magic Formula (:mod:`vehicle_env.models.magic_formula`, friction 1);
* ``steer``: two steering levels, ``low`` (``lateral_accel=2``, ``amplitude=0.05``:
  slip angles up to ~0.015 rad, inside the linear range) and ``high``
  (``lateral_accel=14``, ``amplitude=0.3``: up to ~0.1 rad on the linear model,
  beyond the linear range on the Magic-Formula plant); the measured maximum
  ``|alpha|`` of the plant is in every row;
* ``known``: the estimator is told the true ``CA`` (0.5), ``CA = 0.55`` (10 %
  wrong), or ``CA = 0.55 +- 0.055`` (10 % wrong with its uncertainty:
  ``known={"CA": (0.55, 0.055)}``, estimated with that prior);
* ``input``: exact slip inputs, or slips measured with 0.003 std noise
  (``input_noise``; the slip signal is about 0.01).

For every estimator and parameter: the bias (mean error, % of the truth), the
spread of the errors over the seeds, the mean reported std (%), the fraction of
runs with ``|error| > 3 std`` (confidently wrong) and the fractions flagged by
``health`` (diverged or inconsistent at the end; ever inconsistent). Whatever
the numbers are, they are reported as measured. :func:`run_mismatch` returns the
tidy rows; :func:`write_mismatch` writes ``mismatch.md``, ``mismatch.csv`` and
``mismatch.png``; ``vehicle-estimation mismatch`` runs it.

:func:`identifiability_rows` measures what makes ``m`` identifiable: the
Cramér-Rao bound (with process noise) of ``m`` on the same drive with ``CA``
known or estimated, and ``J`` derived from ``m`` or given independently.
"""

from __future__ import annotations

import csv
import os
import sys
import warnings
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from estimators.analysis.fisher.model import fisher_information
from vehicle_env.defaults import measurement_noise, process_noise
from vehicle_env.models import make_model
from vehicle_env.models.tyre import slip_angles
from vehicle_env.profiles import make_profile

from ...analysis import runs
from .paper import PAPER_GUESS

# matplotlib is imported in the function that draws the figure (its import time, and a headless backend
# chosen first).


ESTIMATORS = ("dekf", "dukf", "pf-ukf", "jekf", "jukf")
STEER = {"low": {"lateral_accel": 2.0, "amplitude": 0.05}, "high": {"lateral_accel": 14.0, "amplitude": 0.3}}
TRUE = {"m": 1700.0, "lf": 1.5, "lr": 1.5, "Cx": 150000.0, "Cy": 50000.0, "CA": 0.5}
SLIP_NOISE = 0.003


@dataclass(frozen=True)
class Condition:
    name: str
    tyre: str            #: plant tyres
    steer: str           #: "low" | "high"
    known: str           #: "exact" | "CA +10 %" | "CA +10 % +- 10 %"
    input_noise: float   #: std of the measured slips

    def env_kwargs(self) -> dict:
        kw = {} if self.tyre == "linear" else {"tyre": self.tyre}
        if self.input_noise:
            kw["input_noise"] = [self.input_noise] * 4 + [0.0]
        return kw

    def known_values(self) -> dict:
        base = {"lf": TRUE["lf"], "lr": TRUE["lr"]}
        if self.known == "exact":
            return {**base, "CA": TRUE["CA"]}
        if self.known == "CA +10 %":
            return {**base, "CA": 1.1 * TRUE["CA"]}
        return {**base, "CA": (1.1 * TRUE["CA"], 0.11 * TRUE["CA"])}


def conditions() -> list[Condition]:
    out = []
    for steer in STEER:
        out.append(Condition(f"linear, {steer} steer", "linear", steer, "exact", 0.0))
        out.append(Condition(f"MF, {steer} steer", "magic-formula", steer, "exact", 0.0))
        out.append(Condition(f"MF, {steer} steer, CA told +10 %", "magic-formula", steer, "CA +10 %", 0.0))
        out.append(Condition(f"MF, {steer} steer, CA +10 % ± 10 %", "magic-formula", steer, "CA +10 % +- 10 %", 0.0))
        out.append(Condition(f"MF, {steer} steer, slip noise {SLIP_NOISE}", "magic-formula", steer, "exact",
                             SLIP_NOISE))
    return out


def _profile(steer: str, duration: float):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)          # beyond-linear steering: that is the point
        return make_profile("multisine", "four-wheel", params=TRUE, duration=duration, seed=0, **STEER[steer])


def _max_slip_angle(sim) -> float:
    x, u = sim.x, sim.u
    aF, aR = slip_angles(x[..., 0], x[..., 1], x[..., 2], u[..., 4], TRUE["lf"], TRUE["lr"])
    return float(np.nanmax(np.maximum(np.abs(aF), np.abs(aR))))


def run_condition(cond: Condition, estimators: Sequence[str] = ESTIMATORS, seeds: int = 10,
                  duration: float = 60.0) -> list[dict]:
    """The tidy rows of one condition: one per estimator and parameter."""
    sim = runs.simulate("four-wheel", _profile(cond.steer, duration), TRUE, seeds=seeds, seed=0,
                        **cond.env_kwargs())
    alpha = _max_slip_angle(sim)
    rows = []
    for name in estimators:
        tr = runs.estimate(sim, name, init=PAPER_GUESS, known=cond.known_values(), seed=0)
        h = tr.final.health
        flagged_end = h.diverged | h.inconsistent
        ever = flagged_end | (tr.inconsistent_steps > 0)
        for i, p in enumerate(tr.param_names):
            if p not in ("m", "Cx", "Cy"):
                continue
            err = tr.theta[-1, :, i] / TRUE[p] - 1.0
            sd = tr.theta_std[-1, :, i] / TRUE[p]
            rows.append({
                "condition": cond.name, "tyre": cond.tyre, "steer": cond.steer, "known": cond.known,
                "input_noise": cond.input_noise, "max_abs_slip_angle": round(alpha, 4), "estimator": name,
                "parameter": p, "runs": int(seeds), "bias_pct": float(100 * err.mean()),
                "error_spread_pct": float(100 * err.std(ddof=1)) if seeds > 1 else 0.0,
                "reported_std_pct": float(100 * sd.mean()),
                "beyond_3sigma": float(np.mean(np.abs(err) > 3 * sd)),
                "flagged_end": float(flagged_end.mean()), "flagged_ever": float(ever.mean()),
                "diverged": float(h.diverged.mean()),
            })
    return rows


def _job(args):
    cond, estimators, seeds, duration = args
    return run_condition(cond, estimators, seeds, duration)


def run_mismatch(estimators: Sequence[str] = ESTIMATORS, seeds: int = 10, duration: float = 60.0, jobs: int = 1,
                 progress: bool = True) -> list[dict]:
    """All conditions (:func:`conditions`); ``jobs`` worker processes. Progress on stderr."""
    conds = conditions()
    work = [(c, tuple(estimators), int(seeds), float(duration)) for c in conds]
    rows: list[dict] = []
    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as ex:
            for c, res in zip(conds, ex.map(_job, work)):
                rows.extend(res)
                if progress:
                    print(f"mismatch: {c.name} done", file=sys.stderr)
    else:
        for c, w in zip(conds, work):
            rows.extend(_job(w))
            if progress:
                print(f"mismatch: {c.name} done", file=sys.stderr)
    return rows


def identifiability_rows(duration: float = 60.0) -> list[dict]:
    """CRLB (with process noise) of ``m`` on the multisine drive, ``m, Cx, Cy`` estimated plus ``CA`` known or
    estimated, ``J`` derived from ``m`` or given (the true 3825 kg m^2) independently."""
    model = make_model("four-wheel")
    sim = runs.simulate("four-wheel", "multisine", TRUE, seeds=1, duration=duration)   # the Table III drive
    rows = []
    for J in (np.nan, 2.25 * TRUE["m"]):          # derived (moves with m) or the same value given independently
        theta = np.array([TRUE[n] for n in model.param_names[:6]] + [J])
        for names in (("m", "Cx", "Cy"), ("m", "Cx", "Cy", "CA")):
            res = fisher_information(model, sim.u, sim.x0, theta, names, measurement_noise("four-wheel"),
                                     process_noise("four-wheel"), covariance_terms=False)
            rel = res.crlb_rel_std[0]
            rows.append({"J": "derived ((lf+lr)/2)^2 m" if np.isnan(J) else f"given ({J:g} kg m^2)",
                         "CA": "estimated" if "CA" in names else "known",
                         **{f"{n}_crlb_pct": (float(100 * rel[i]) if np.isfinite(rel[i]) else None)
                            for i, n in enumerate(names)}})
    return rows


def identifiability_filter(seeds: int = 10, duration: float = 60.0, estimator: str = "dukf") -> list[dict]:
    """The filter on the same drive estimating ``m, Cx, Cy, CA`` (CA's guess 10 % high, 30 % prior) with ``J``
    told independently of ``m`` (the plant's 3825 kg m^2): the bias and reported std of each parameter."""
    J = 2.25 * TRUE["m"]
    sim = runs.simulate("four-wheel", "multisine", {**TRUE, "J": J}, seeds=seeds, duration=duration)
    tr = runs.estimate(sim, estimator, init={**PAPER_GUESS, "CA": 0.55},
                       estimate_names=("m", "Cx", "Cy", "CA"), known={"lf": 1.5, "lr": 1.5, "J": J})
    rows = []
    for i, p in enumerate(tr.param_names):
        err = tr.theta[-1, :, i] / TRUE[p] - 1.0
        sd = tr.theta_std[-1, :, i] / TRUE[p]
        rows.append({"estimator": estimator, "parameter": p, "runs": seeds, "bias_pct": float(100 * err.mean()),
                     "error_spread_pct": float(100 * err.std(ddof=1)) if seeds > 1 else 0.0,
                     "reported_std_pct": float(100 * sd.mean()),
                     "beyond_3sigma": float(np.mean(np.abs(err) > 3 * sd)),
                     "diverged": float(tr.diverged.mean())})
    return rows


# ----------------------------------------------------------------------------- output
def _fmt(v, spec=".2f"):
    return "unidentifiable" if v is None else format(v, spec)


def compact(rows: list[dict], parameter: str) -> list[str]:
    """One line per condition, one cell per estimator: ``bias / reported std (% of the truth), |err|>3σ,
    flagged``."""
    sel = [r for r in rows if r["parameter"] == parameter]
    ests = list(dict.fromkeys(r["estimator"] for r in sel))
    out = [f"**{parameter}**: bias / reported std (% of the truth), share of runs with |error| > 3σ, share "
           "flagged by health at the end", "",
           "| condition | max \\|α\\| | " + " | ".join(ests) + " |", "|---|---|" + "---|" * len(ests)]
    for cond in dict.fromkeys(r["condition"] for r in sel):
        cells = {r["estimator"]: r for r in sel if r["condition"] == cond}
        alpha = next(iter(cells.values()))["max_abs_slip_angle"]
        out.append(f"| {cond} | {float(alpha):.3f} | " + " | ".join(
            f"{float(cells[e]['bias_pct']):+.1f} / {float(cells[e]['reported_std_pct']):.1f}, "
            f"{float(cells[e]['beyond_3sigma']):.0%}, {float(cells[e]['flagged_end']):.0%}" for e in ests) + " |")
    return out


def markdown(rows: list[dict], ident: list[dict] | None = None, ident_filter: list[dict] | None = None) -> str:
    out = ["## Mismatch: the plant is not the model", "",
           "Four-wheel experiment (m, Cx, Cy from [1500, 1.8e5, 4e4], 60 s multisine, default noise), "
           f"{rows[0]['runs'] if rows else 0} seeds per condition. bias = mean error, spread = std of the errors "
           "over the seeds, reported = mean reported std (all % of the truth); |err|>3σ = fraction of runs "
           "confidently wrong; flagged = health diverged or inconsistent at the end (ever inconsistent).", "",
           *compact(rows, "m"), "", *compact(rows, "Cy"), "", "All rows:", "",
           "| condition | max \\|α\\| [rad] | estimator | parameter | bias % | spread % | reported std % | "
           "\\|err\\|>3σ | flagged (ever) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['condition']} | {r['max_abs_slip_angle']:.3f} | {r['estimator']} | {r['parameter']} | "
                   f"{r['bias_pct']:+.2f} | {r['error_spread_pct']:.2f} | {r['reported_std_pct']:.2f} | "
                   f"{r['beyond_3sigma']:.0%} | {r['flagged_end']:.0%} ({r['flagged_ever']:.0%}) |")
    if ident:
        out += ["", "## What identifies m (Cramér-Rao bound with process noise, % of the truth)", "",
                "| J | CA | m | Cx | Cy | CA |", "|---|---|---|---|---|---|"]
        for r in ident:
            out.append(f"| {r['J']} | {r['CA']} | {_fmt(r.get('m_crlb_pct'), '.3f')} | "
                       f"{_fmt(r.get('Cx_crlb_pct'), '.3f')} | {_fmt(r.get('Cy_crlb_pct'), '.3f')} | "
                       f"{_fmt(r.get('CA_crlb_pct'), '.3f') if 'CA_crlb_pct' in r else 'known'} |")
    if ident_filter:
        r0 = ident_filter[0]
        out += ["", f"{r0['estimator']} estimating m, Cx, Cy and CA (guess CA 0.55, 30 % prior) with J given "
                f"(3825 kg m^2), {r0['runs']} seeds:", "",
                "| parameter | bias % | spread % | reported std % | \\|err\\|>3σ |", "|---|---|---|---|---|"]
        for r in ident_filter:
            out.append(f"| {r['parameter']} | {r['bias_pct']:+.2f} | {r['error_spread_pct']:.2f} | "
                       f"{r['reported_std_pct']:.2f} | {r['beyond_3sigma']:.0%} |")
    return "\n".join(out) + "\n"


def figure(rows: list[dict], path: str, parameter: str = "m") -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sel = [r for r in rows if r["parameter"] == parameter]
    conds = list(dict.fromkeys(r["condition"] for r in sel))
    ests = list(dict.fromkeys(r["estimator"] for r in sel))
    fig, axes = plt.subplots(2, 1, figsize=(11, 7), sharex=True)
    w = 0.8 / max(len(ests), 1)
    for j, e in enumerate(ests):
        rr = {r["condition"]: r for r in sel if r["estimator"] == e}
        xs = np.arange(len(conds)) + (j - (len(ests) - 1) / 2) * w
        axes[0].bar(xs, [rr[c]["bias_pct"] for c in conds], w, yerr=[3 * rr[c]["reported_std_pct"] for c in conds],
                    capsize=2, label=e)
        axes[1].bar(xs, [rr[c]["beyond_3sigma"] for c in conds], w, label=e)
    axes[0].axhline(0, color="k", lw=0.6)
    axes[0].set_ylabel(f"{parameter} bias % (bars: ±3 reported std)")
    axes[1].set_ylabel(f"runs with |error| > 3 std")
    axes[1].set_ylim(0, 1.05)
    axes[1].set_xticks(np.arange(len(conds)))
    axes[1].set_xticklabels(conds, rotation=35, ha="right", fontsize=8)
    axes[0].legend(ncol=len(ests), fontsize=8)
    fig.suptitle("Plant-model mismatch: bias against the reported uncertainty")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_mismatch(rows: list[dict], out_dir: str, ident: list[dict] | None = None,
                   ident_filter: list[dict] | None = None) -> dict:
    os.makedirs(out_dir, exist_ok=True)
    md = os.path.join(out_dir, "mismatch.md")
    with open(md, "w", encoding="utf-8") as fh:
        fh.write(markdown(rows, ident, ident_filter))
    csvp = os.path.join(out_dir, "mismatch.csv")
    with open(csvp, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    png = figure(rows, os.path.join(out_dir, "mismatch.png"))
    return {"markdown": md, "csv": csvp, "figure": png}
