"""The calibration's report: its tidy rows, the verdict, ``calibration.md`` / ``.csv`` / ``.png``
(:func:`write_report`), the figure of coverage by nominal level. The runs themselves are
:mod:`estimators.apps.experiments.calibration`'s."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Sequence

import numpy as np

from estimators.analysis import metrics
from estimators.analysis.plots import COLORS, LINESTYLES, _plt
from vehicle_env.models import make_model
from vehicle_env.params import PASSENGER_CAR_RANGES

from .calibration import NOMINAL_LEVELS, WORLDS, Calibration, binomial_bounds

__all__ = ["tidy_rows", "write_report", "plot_calibration", "ONE_SIGMA"]

def tidy_rows(results: Sequence[Calibration]) -> list[dict]:
    """One row per (estimator, model, parameter): coverage at every nominal level, max |z|, errors, and the
    run-level rates (confidently wrong, flagged, false alarms) repeated on each parameter's row."""
    rows = []
    for c in results:
        s = c.summary()
        cov = c.coverage()
        for j, p in enumerate(c.param_names):
            row = {"world": c.world, "estimator": c.estimator, "model": c.model, "parameter": p, "runs": c.n,
                   "coverage_2sigma": float(c.covered2[j] / c.n), "coverage_1sigma": s["coverage_1sigma"][p]}
            row.update({f"coverage_{lvl:g}": float(cov[i, j]) for i, lvl in enumerate(NOMINAL_LEVELS)})
            row.update(max_abs_z=s["max_abs_z"][p], median_abs_error_pct=s["median_abs_error_pct"][p],
                       median_rel_std_pct=s["median_rel_std_pct"][p],
                       confidently_wrong_rate=s["confidently_wrong_rate"],
                       confidently_wrong_rate_parameter=s["confidently_wrong_rate_each"][p],
                       calibrated_beyond_3sigma_any=s["calibrated_beyond_3sigma_any"], flagged_rate=s["flagged_rate"],
                       false_alarm_end_rate=s["false_alarm_end_rate"], false_alarm_ever_rate=s["false_alarm_ever_rate"],
                       false_alarm_step_rate=s["false_alarm_step_rate"], diverged_rate=s["diverged_rate"],
                       beyond_3sigma_rate=s["beyond_3sigma_rate"], flagged_beyond_3sigma=s["flagged_beyond_3sigma"],
                       whiteness_false_alarm_end_rate=s["whiteness_false_alarm_end_rate"])
            rows.append(row)
    return rows


#: probability that a standard normal lies within +-1
ONE_SIGMA = 0.6826894921370859


def _verdict(c: Calibration) -> str:
    """``"calibrated"`` (the issue's criterion: +-2 std covers 90-99 % of runs, binomially, and fewer than 1 %
    confidently wrong with health clear), then also checked at +-1 std, where a std several times too large
    shows (the +-2 std test cannot tell 100 % from 95 % on a hundred runs): ``"under-confident"`` /
    ``"over-confident"`` when the +-1 std coverage of some parameter is outside the binomial range of
    68.3 % (alpha = 1e-3); ``"NOT calibrated"`` when the first criterion fails."""
    lo, hi = binomial_bounds(c.n, 0.90), binomial_bounds(c.n, 0.99)
    ok_cov = all(lo[0] <= k <= hi[1] for k in c.covered2)
    ok_wrong = c.confidently_wrong.sum() <= binomial_bounds(c.n, 0.01)[1]
    if not (ok_cov and ok_wrong):
        return "NOT calibrated"
    lo1, hi1 = binomial_bounds(c.n, ONE_SIGMA)
    covered1 = (np.abs(c.z) <= 1.0).sum(axis=0)
    under = [p for p, k in zip(c.param_names, covered1) if k > hi1]
    over = [p for p, k in zip(c.param_names, covered1) if k < lo1]
    if under or over:
        side, names = ("under-confident", under) if under else ("over-confident", over)
        return f"{side} (±1σ covers " + ", ".join(
            f"{p} {k / c.n:.0%}" for p, k in zip(c.param_names, covered1) if p in names) + \
            f"; calibrated: {lo1 / c.n:.0%}-{hi1 / c.n:.0%})"
    return "calibrated"


def write_report(out, results: Sequence[Calibration]) -> dict:
    """Write ``calibration.md``, ``calibration.csv`` and ``calibration.png`` to ``out``; returns their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = tidy_rows(results)
    with open(out / "calibration.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    worlds = sorted({c.world for c in results})
    md = ["# Calibration on held-out vehicles", "",
          "Vehicles drawn uniformly from passenger-car ranges "
          + ", ".join(f"{k} {lo:g}-{hi:g}" for k, (lo, hi) in PASSENGER_CAR_RANGES.items())
          + "; default sensor and process noise; prior = truth x exp(s eps) with the relative prior std the filter "
            "is told; profiles: " + "; ".join(sorted({f"{c.model}: {', '.join(c.meta['profiles'])}" for c in results}))
          + ". World: " + "; ".join(f"{w}: {WORLDS[w.split(' (')[0]].description}" for w in worlds
                                    if w.split(" (")[0] in WORLDS)
          + ("" if not any(w.endswith("(options on)") for w in worlds) else
             ". Options on: the estimators' model matches the world: Magic-Formula tyres with the friction mu and "
             "the offsets b_r, b_ay estimated (priors: mu 30 % relative, b_r 0.01 rad/s, b_ay 0.1 m/s^2 absolute), "
             "the input noise told (a latent input in the dual and joint filters; the particle filter gets the rest), "
             + _latency_words(results))
          + ". A calibrated estimator covers the truth with +-2 std in 95.4 % of runs (accepted: binomially "
            "compatible with 90-99 %, alpha = 1e-3) and is wrong by more than 3 std with health clear in fewer than "
            "1 % (binomially compatible); its +-1 std covers 68.3 % (binomially compatible, else the verdict says "
            "under- or over-confident). Health = diverged, NIS-inconsistent or whiteness-correlated at the end.", "",
          "| world | estimator | model | runs | ±2σ coverage per parameter | ±1σ coverage | max \\|z\\| | beyond 3σ | "
          "of those flagged | >3σ with health clear: any parameter (calibrated) | >3σ with health clear, each "
          "parameter (calibrated: 0.27 % each) | flagged at the end (diverged / NIS / whiteness) | false alarms "
          "(healthy runs: ever / per step; whiteness at the end) | median \\|error\\| | verdict |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in results:
        s = c.summary()
        cov = ", ".join(f"{p} {v:.1%}" for p, v in s["coverage_2sigma"].items())
        cov1 = ", ".join(f"{p} {v:.1%}" for p, v in s["coverage_1sigma"].items())
        mz = ", ".join(f"{v:.1f}" for v in s["max_abs_z"].values())
        err = ", ".join(f"{v:.2f} %" for v in s["median_abs_error_pct"].values())
        fb = "-" if s["flagged_beyond_3sigma"] is None else f"{s['flagged_beyond_3sigma']:.1%}"
        md.append(f"| {c.world} | {c.estimator} | {c.model} | {c.n} | {cov} | {cov1} | {mz} | "
                  f"{s['beyond_3sigma_rate']:.1%} | {fb} | {s['confidently_wrong_rate']:.1%} "
                  f"({s['calibrated_beyond_3sigma_any']:.1%}) | "
                  + ", ".join(f"{p} {v:.1%}" for p, v in s["confidently_wrong_rate_each"].items()) + " | "
                  f"{s['flagged_rate']:.1%} ({s['diverged_rate']:.0%} / {s['inconsistent_rate']:.0%} / "
                  f"{s['correlated_rate']:.0%}) | "
                  + (f"{s['false_alarm_ever_rate']:.1%} / {s['false_alarm_step_rate']:.2%}; "
                     f"{s['whiteness_false_alarm_end_rate']:.1%} ({s['fine_runs']} runs)" if s["fine_runs"] else
                     "- (no healthy run)")
                  + f" | {err} | {_verdict(c)} |")
    md += ["", "The column '>3σ with health clear: any parameter' counts a run when ANY estimated parameter ends beyond "
           "3 std with health clear (the issue's target: at most 1 %); with k estimated parameters a calibrated "
           "Gaussian estimate with independent errors ends so in 1 - 0.9973^k of the runs (in brackets), so the "
           "per-parameter column (0.27 % each for a calibrated estimate) is the like-for-like reading.", ""]
    lat = _latency_table(results)
    if lat:
        md += lat + [""]
    md += ["The NIS window test runs at a two-sided level of 0.1 % per step: on healthy runs about that fraction "
           "of steps is flagged, which over a drive of thousands of steps makes a flag at some moment common "
           "(the 'ever' column); `health.inconsistent` and `health.correlated` are the current state, divergence is "
           "sticky.", "",
           "![calibration](calibration.png)", ""]
    (out / "calibration.md").write_text("\n".join(md))
    fig_path = out / "calibration.png"
    plot_calibration(results, fig_path)
    return {"markdown": out / "calibration.md", "csv": out / "calibration.csv", "figure": fig_path,
            "text": "\n".join(md)}


def _latency_words(results: Sequence[Calibration]) -> str:
    modes = {c.meta.get("latency") for c in results if c.world.endswith("(options on)")} - {None}
    if modes == {"known"}:
        return "the input delay known (inputs realigned)"
    if modes == {"auto"}:
        win = {c.meta.get("latency_window_s") for c in results if c.meta.get("latency") == "auto"}
        w = ", ".join("the whole drive" if v is None else f"the first {v:g} s" for v in sorted(win, key=str))
        return ("the input delay estimated per run (the 0-200 ms grid's delay of largest marginal log-likelihood "
                f"over {w} of the drive, as estimate --latency auto), the estimate then run at it")
    return "the input delay known or estimated (see each row)"


def _latency_table(results: Sequence[Calibration]) -> list[str]:
    """Lines on the per-run delay estimates of ``--latency auto`` (empty when no row estimated it)."""
    rows = [c for c in results if c.meta.get("latency") == "auto" and c.meta.get("latency_s")]
    if not rows:
        return []
    out = ["Input delay estimated per run (true delay in brackets): within one step of the truth / median / range.",
           "", "| estimator | runs | within one step | median | range |", "|---|---|---|---|---|"]
    for c in rows:
        d = np.asarray(c.meta["latency_s"], float)
        true = c.meta.get("true_latency_s", 0.0)
        dt = float(make_model(c.model).dt)
        ok = np.abs(d - true) <= dt * (1 + 1e-9)
        out.append(f"| {c.estimator} | {d.size} | {ok.mean():.1%} ({true * 1000:g} ms) | "
                   f"{np.median(d) * 1000:g} ms | {d.min() * 1000:g}-{d.max() * 1000:g} ms |")
    return out


def plot_calibration(results: Sequence[Calibration], path) -> None:
    """Empirical against nominal coverage, one panel per model, one line per estimator (all parameters pooled)."""
    plt = _plt()
    models = sorted({c.model for c in results})
    fig, axes = plt.subplots(1, len(models), figsize=(5.2 * len(models), 4.2), squeeze=False)
    levels = np.asarray(NOMINAL_LEVELS)
    for ax, model in zip(axes[0], models):
        ax.plot([0.4, 1.0], [0.4, 1.0], color="k", lw=1, ls="--", label="calibrated")
        for c in results:
            if c.model != model:
                continue
            pooled = metrics.coverage(c.z.reshape(-1), np.ones(c.z.size), levels)
            ax.plot(levels, pooled, marker="o", ls=LINESTYLES.get(c.estimator, "-"), lw=1.3, ms=4,
                    color=COLORS.get(c.estimator), label=c.estimator)   # the paper variants dashed
        ax.set_xlabel("nominal coverage")
        ax.set_ylabel("empirical coverage")
        ax.set_title(f"{model}: held-out vehicles")
        ax.set_xlim(0.45, 1.0)
        ax.set_ylim(0.3, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
