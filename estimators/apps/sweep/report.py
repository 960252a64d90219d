"""The report of a sweep: summary table (CSV, Markdown) and figures (PNG) from the Parquet rows.

Statistics (:func:`summarize_rows`), per estimator and per value of each axis
(``all``, the spec's ``vary`` axes, and ``profile`` / ``vehicle`` when the sweep has
2 to 12 of them), over the runs that did not fail (``error == ""``):

* ``median_abs_error_pct_<p>``, ``p90_abs_error_pct_<p>``: median and 90th
  percentile of ``|error_pct_<p>|`` (``numpy.percentile``, linear interpolation);
* ``coverage_2sigma_<p>``: share of runs with ``|final_<p> - true_<p>| <= 2 std_<p>``
  (a calibrated Gaussian estimate: 95.4 %);
* ``divergence_rate``, ``inconsistency_rate``: share of runs flagged ``diverged`` /
  ``inconsistent`` at the end;
* ``converged_rate`` (every parameter stayed within ±2 % from some time on) and
  ``median_convergence_time_s``, a run that never converged counting as infinitely
  late (so the median is ``inf`` when fewer than half converged);
* ``runs``, ``failed``.

Figures: ``errors.png`` (distribution of ``|error|`` per parameter and estimator),
``error_vs_<axis>.png`` (median and 90th percentile against each axis),
``calibration.png`` (empirical against nominal coverage of the central
``z sigma`` interval, pooled over the parameters).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from estimators.analysis.plots import COLORS
from estimators.core.limits import OutputError, RequestTooLarge, check, check_output_dir
from vehicle_env.errors import VehicleEstimationError

from .store import Store, StoreError

# pandas, pyarrow, matplotlib and scipy are imported in the functions that use them: the test extra's heavy
# libraries, loaded only when a report is written (`import estimators.apps.sweep` stays light).


__all__ = ["make_report", "load_rows", "summarize_rows", "ReportError", "NOMINAL_LEVELS"]

#: ``profile`` / ``vehicle`` become report axes when a sweep has 2 to this many of them
MAX_CATEGORIES = 12
#: nominal coverage levels of the calibration plot
NOMINAL_LEVELS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.683, 0.8, 0.9, 0.954, 0.99)


class ReportError(VehicleEstimationError):
    """Not a sweep directory, one without rows, or one whose files cannot be read (the message names the file)."""


#: the columns the report reads from every batch file
REQUIRED_COLUMNS = ("run_id", "estimator", "profile", "vehicle", "error", "diverged", "inconsistent",
                    "convergence_time_s")


def load_rows(out):
    """``(rows DataFrame, sweep.json dict)`` of the sweep in ``out``."""
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq



    out = Path(out)
    meta_path = out / "sweep.json"
    if not meta_path.is_file():
        raise ReportError(f"{str(out)!r} is not a sweep directory (no sweep.json)")
    store = Store(out)
    try:
        meta = store.read_meta()
    except StoreError as exc:
        raise ReportError(str(exc)) from None
    files = store.batch_files()
    if not files:
        raise ReportError(f"{str(out)!r} has no results yet (no batch file in {str(out / 'runs')!r})")
    try:   # a generous guess: a compressed Parquet file taken as ten times its size in memory (not measured)
        check(10.0 * sum(p.stat().st_size for p in files), f"the {len(files)} batch files of {str(out)!r}")
    except RequestTooLarge as exc:
        raise ReportError(str(exc)) from None
    tables = []
    for p in files:
        try:
            tables.append(pq.read_table(p, use_threads=False))
        except Exception as exc:  # noqa: BLE001 - whatever pyarrow raises for a damaged file is one clear error
            raise ReportError(f"{str(p)!r}: not a readable batch file ({type(exc).__name__}: "
                              f"{' '.join(str(exc).split())[:200]})") from None
        missing = [c for c in REQUIRED_COLUMNS if c not in tables[-1].column_names]
        if missing:
            raise ReportError(f"{str(p)!r}: not a batch file of a sweep (no column {', '.join(missing)})")
    try:
        table = pa.concat_tables(tables, promote_options="default")
    except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
        raise ReportError(f"{str(out / 'runs')!r}: the batch files do not share one schema "
                          f"({' '.join(str(exc).split())[:200]})") from None
    return table.to_pandas(), meta


def _axes(df, meta) -> list[str]:
    spec = meta.get("spec", {})
    axes = [a for a in spec.get("vary", {}) if a in df.columns]
    for extra in ("profile", "vehicle"):
        if 1 < df[extra].nunique() <= MAX_CATEGORIES:
            axes.append(extra)
    return axes


def _params(df, meta) -> list[str]:
    est = meta.get("spec", {}).get("estimate")
    if est:
        return [p for p in est if f"error_pct_{p}" in df.columns]
    return [c[len("error_pct_"):] for c in df.columns if c.startswith("error_pct_")]


def _stats(sub, failed: int, params) -> dict:
    out = {"runs": int(len(sub)), "failed": int(failed)}
    for p in params:
        err = np.abs(sub[f"error_pct_{p}"].to_numpy(float))
        inside = np.abs(sub[f"final_{p}"].to_numpy(float) - sub[f"true_{p}"].to_numpy(float)) <= \
            2.0 * sub[f"std_{p}"].to_numpy(float)
        out[f"median_abs_error_pct_{p}"] = float(np.median(err)) if err.size else np.nan
        out[f"p90_abs_error_pct_{p}"] = float(np.percentile(err, 90)) if err.size else np.nan
        out[f"coverage_2sigma_{p}"] = float(np.mean(inside)) if err.size else np.nan
    n = len(sub)
    ct = sub["convergence_time_s"].to_numpy(float)
    out["divergence_rate"] = float(sub["diverged"].mean()) if n else np.nan
    out["inconsistency_rate"] = float(sub["inconsistent"].mean()) if n else np.nan
    out["converged_rate"] = float(np.mean(np.isfinite(ct))) if n else np.nan
    out["median_convergence_time_s"] = float(np.median(np.where(np.isfinite(ct), ct, np.inf))) if n else np.nan
    return out


def summarize_rows(df, meta) -> "object":
    """The summary table (a DataFrame): one row per estimator and axis value (see the module docstring)."""
    import pandas as pd

    params = _params(df, meta)
    axes = _axes(df, meta)
    ok = df[df["error"] == ""]
    records = []
    for est in sorted(df["estimator"].unique()):
        d_all, d_ok = df[df["estimator"] == est], ok[ok["estimator"] == est]
        records.append({"estimator": est, "axis": "all", "value": "all",
                        **_stats(d_ok, len(d_all) - len(d_ok), params)})
        for axis in axes:
            for v in sorted(df[axis].unique()):
                a, o = d_all[d_all[axis] == v], d_ok[d_ok[axis] == v]
                records.append({"estimator": est, "axis": axis, "value": _label(v),
                                **_stats(o, len(a) - len(o), params)})
    return pd.DataFrame.from_records(records)


def _label(v) -> str:
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    return str(v)


# ----------------------------------------------------------------------------------- figures
def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _color(est: str, i: int) -> str:
    return COLORS.get(est, f"C{i % 10}")


def _fig_errors(ok, params, ests, path) -> None:
    plt = _plt()
    fig, axs = plt.subplots(1, len(params), figsize=(3.2 * len(params) + 1.0, 3.6), squeeze=False)
    for ax, p in zip(axs[0], params):
        data = [np.abs(ok.loc[ok["estimator"] == e, f"error_pct_{p}"].to_numpy(float)) for e in ests]
        floor = 1e-4
        ax.boxplot([np.maximum(d, floor) if d.size else [np.nan] for d in data], whis=(5, 95), showfliers=True,
                   flierprops={"markersize": 2})
        ax.set_xticks(range(1, len(ests) + 1), ests, rotation=30)
        ax.set_yscale("log")
        ax.set_title(f"|error| of {p}")
        ax.set_ylabel("|error| [%]")
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle("Final error distribution per estimator (box: quartiles, whiskers: 5-95 %)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig_axis(ok, params, ests, axis, path) -> None:
    plt = _plt()
    vals = sorted(ok[axis].unique())
    numeric = all(isinstance(v, (int, float, np.integer, np.floating)) for v in vals)
    xs = np.asarray(vals, float) if numeric else np.arange(len(vals))
    fig, axs = plt.subplots(1, len(params), figsize=(3.4 * len(params) + 1.0, 3.4), squeeze=False)
    for ax, p in zip(axs[0], params):
        for i, e in enumerate(ests):
            d = ok[ok["estimator"] == e]
            med, p90 = [], []
            for v in vals:
                err = np.abs(d.loc[d[axis] == v, f"error_pct_{p}"].to_numpy(float))
                med.append(np.median(err) if err.size else np.nan)
                p90.append(np.percentile(err, 90) if err.size else np.nan)
            c = _color(e, i)
            ax.plot(xs, med, "o-", color=c, label=f"{e} median")
            ax.plot(xs, p90, "x--", color=c, alpha=0.7, label=f"{e} 90th pct")
        if not numeric:
            ax.set_xticks(xs, [str(v) for v in vals], rotation=30)
        ax.set_xlabel(axis)
        ax.set_ylabel(f"|error {p}| [%]")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
    axs[0, -1].legend(fontsize=7)
    fig.suptitle(f"Final |error| against {axis}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def calibration(ok, params, levels=NOMINAL_LEVELS) -> dict:
    """``{estimator: (levels, empirical coverage)}``: share of |final - true| <= z_p std, pooled over params."""
    from scipy.stats import norm

    z = norm.ppf(0.5 + np.asarray(levels) / 2.0)
    out = {}
    for e in sorted(ok["estimator"].unique()):
        d = ok[ok["estimator"] == e]
        r = np.concatenate([np.abs(d[f"final_{p}"].to_numpy(float) - d[f"true_{p}"].to_numpy(float))
                            / d[f"std_{p}"].to_numpy(float) for p in params])
        out[e] = (np.asarray(levels), np.array([np.mean(r <= zz) for zz in z]))
    return out


def _fig_calibration(ok, params, path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.6, 4.4))
    for i, (e, (lv, emp)) in enumerate(calibration(ok, params).items()):
        ax.plot(lv, emp, "o-", color=_color(e, i), label=e)
    ax.plot([0, 1], [0, 1], "k--", lw=1, label="calibrated")
    ax.set_xlabel("nominal coverage of the ±z·σ interval")
    ax.set_ylabel("empirical coverage")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Calibration (pooled over parameters)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ----------------------------------------------------------------------------------- report
def _md_table(summary, params) -> list[str]:
    cols = (["estimator", "value", "runs", "failed"] + [f"median_abs_error_pct_{p}" for p in params]
            + [f"p90_abs_error_pct_{p}" for p in params] + [f"coverage_2sigma_{p}" for p in params]
            + ["divergence_rate", "inconsistency_rate", "converged_rate", "median_convergence_time_s"])
    head = (["estimator", "value", "runs", "failed"] + [f"median \\|err {p}\\| %" for p in params]
            + [f"p90 \\|err {p}\\| %" for p in params] + [f"±2σ cover {p}" for p in params]
            + ["diverged", "inconsistent", "converged", "median conv. time [s]"])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in summary.iterrows():
        cells = []
        for c in cols:
            v = r[c]
            if c in ("estimator", "value"):
                cells.append(str(v))
            elif c in ("runs", "failed"):
                cells.append(str(int(v)))
            elif "rate" in c or c.startswith("coverage"):
                cells.append("" if not np.isfinite(v) else f"{100 * v:.1f} %")
            elif c == "median_convergence_time_s":
                cells.append("never" if np.isinf(v) else ("" if np.isnan(v) else f"{v:.2f}"))
            else:
                cells.append("" if not np.isfinite(v) else f"{v:.3g}")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def make_report(out, progress=None) -> dict:
    """Write ``report.md``, ``summary.csv`` and the figures into the sweep directory ``out``.

    Returns ``{"markdown": text, "summary": DataFrame, "files": [paths]}``."""
    out = Path(out)
    df, meta = load_rows(out)
    try:
        check_output_dir(out, "DIR")
    except OutputError as exc:
        raise ReportError(str(exc)) from None
    params = _params(df, meta)
    axes = _axes(df, meta)
    summary = summarize_rows(df, meta)
    files = []
    csv_path = out / "summary.csv"
    summary.to_csv(csv_path, index=False)
    files.append(csv_path)
    ok = df[df["error"] == ""]
    ests = sorted(df["estimator"].unique())
    figs = []
    if len(ok) and params:
        _fig_errors(ok, params, ests, out / "errors.png")
        figs.append(("Error distribution", "errors.png"))
        for axis in axes:
            name = f"error_vs_{axis}.png"
            _fig_axis(ok, params, ests, axis, out / name)
            figs.append((f"Error against {axis}", name))
        _fig_calibration(ok, params, out / "calibration.png")
        figs.append(("Calibration", "calibration.png"))
    files += [out / f for _, f in figs]
    spec = meta.get("spec", {})
    n_failed = int((df["error"] != "").sum())
    lines = [f"# Sweep {meta.get('name', '')}", "",
             f"{len(df)} rows of {meta.get('run_count', '?')} planned ({meta.get('status', '?')}); "
             f"{n_failed} failed. Model {spec.get('model')}, estimators {', '.join(spec.get('estimators', []))}, "
             f"profiles {', '.join(spec.get('profiles', []))}, {spec.get('duration')} s per run; "
             f"vehicle-estimation {meta.get('version', '?')}.", "",
             "Statistics over the runs that did not fail: median and 90th percentile of |final error|, the share "
             "of runs whose truth lies within ±2σ of the final estimate (95.4 % if calibrated), the share "
             "flagged diverged / inconsistent, the share converged (within ±2 % to the end) and the median "
             "convergence time (a run that never converged counts as infinitely late).", ""]
    for axis in ["all"] + axes:
        sub = summary[summary["axis"] == axis]
        lines += [f"## {'All runs' if axis == 'all' else 'By ' + axis}", ""] + _md_table(sub, params) + [""]
    for title, f in figs:
        lines += [f"## {title}", "", f"![{title}]({f})", ""]
    text = "\n".join(lines)
    (out / "report.md").write_text(text, encoding="utf-8")
    files.insert(0, out / "report.md")
    return {"markdown": text, "summary": summary, "files": files}
