"""The reproduction's figures (PNG): the paper's Figs. 4-10, region of convergence, stability, calibration.

Plain data in, files out: :func:`write_all` takes the arrays :mod:`estimators.apps.experiments.reproduce`
prepares (traces by ``(data set, estimator, setting)``, success rates, shares) and knows nothing of jobs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.stats import binom

from estimators.analysis.plots import COLORS, LINESTYLES, _plt
from vehicle_env.params import UNITS

#: parameter -> (file stem, data set)
PARAM_FIGS = {"lf": ("fig4", "A"), "lr": ("fig5", "A"), "m": ("fig8", "C"), "Cx": ("fig9", "C"), "Cy": ("fig10", "C")}
SETTING_TITLE = {"paper": "paper's settings", "project": "project's settings"}


def _style(est: str) -> dict:
    return {"color": COLORS.get(est), "ls": LINESTYLES.get(est, "-")}


def _save(fig, path: Path, plt) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def parameter_figure(path: Path, series: dict, name: str, true: float, title: str) -> Path:
    """``series``: ``{estimator: (t (T,), mean (T,), std (T,))}``; the estimate with a ±2σ band (the paper's
    algorithms: dotted band edges), truth dashed."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.6))
    for est, (t, mu, sd) in series.items():
        st = _style(est)
        ax.plot(t, mu, lw=1.3, label=est, **st)
        if st["ls"] == "--":     # the paper's algorithms: band edges only (their bands are wide)
            for edge in (mu - 2 * sd, mu + 2 * sd):
                ax.plot(t, edge, color=st["color"], ls=":", lw=0.7)
        else:
            ax.fill_between(t, mu - 2 * sd, mu + 2 * sd, color=st["color"], alpha=0.1, lw=0)
    ax.axhline(true, color="k", ls="--", lw=1, label="true")
    ax.set_ylim(0.5 * true, 1.5 * true)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"{name} [{UNITS.get(name, '')}]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=4, loc="upper right")
    return _save(fig, path, plt)


def variance_figure(path: Path, series: dict, names: tuple, title: str) -> Path:
    """``series``: ``{estimator: (t, std (T, k))}``; the parameter variance on a log axis, one panel per name."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(names), figsize=(4.5 * len(names), 3.4), sharey=True, squeeze=False)
    for ax, (i, name) in zip(axes[0], enumerate(names)):
        for est, (t, sd) in series.items():
            ax.semilogy(t, sd[:, i] ** 2, label=est, **_style(est))
        ax.set_title(f"variance of {name} [{UNITS.get(name, '')}²]")
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.suptitle(title)
    return _save(fig, path, plt)


def state_error_figure(path: Path, series: dict, title: str) -> Path:
    """``series``: ``{estimator: (t, |error| (T, 3))}`` of the four-wheel states vx, vy, r."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(8, 6.5), sharex=True)
    for j, (ax, name, unit) in enumerate(zip(axes, ("vx", "vy", "r"), ("m/s", "m/s", "rad/s"))):
        for est, (t, err) in series.items():
            ax.plot(t, err[:, j], lw=1, label=est, **_style(est))
        ax.set_ylabel(f"|error {name}| [{unit}]")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=7, ncol=4)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title)
    return _save(fig, path, plt)


def roc_figure(path: Path, roc: dict) -> Path:
    """``roc``: ``{estimator: [(offset in %, share converged), ...]}``."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for est, pts in roc.items():
        o, s = np.array(pts, float).T
        ax.plot(o, 100 * s, marker="o", label=est, **_style(est))
    ax.set_xlabel("initial-guess offset of m, Cx, Cy [%]")
    ax.set_ylabel("runs converged within ±2 % [%]")
    ax.set_ylim(-5, 105)
    ax.set_title("region of convergence (four-wheel model, project's settings)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return _save(fig, path, plt)


def stability_figure(path: Path, shares: dict, estimators_: tuple, groups: list) -> Path:
    """``shares``: ``{(estimator, setting, data set): share of runs flagged diverged}``; ``groups``: the
    ``(setting, data set)`` bars per estimator."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.4))
    width = 0.8 / max(len(groups), 1)
    x = np.arange(len(estimators_))
    for g, (s, d) in enumerate(groups):
        vals = [100 * shares.get((est, s, d), np.nan) for est in estimators_]
        ax.bar(x + g * width, vals, width, label=f"{d}, {SETTING_TITLE[s]}")
    ax.set_xticks(x + width * (len(groups) - 1) / 2, estimators_, fontsize=8)
    ax.set_ylabel("runs flagged diverged [%]")
    ax.set_ylim(0, 100)
    ax.set_title("stability")
    ax.legend(fontsize=7)
    return _save(fig, path, plt)


def calibration_figure(path: Path, curves: dict, settings: tuple, samples: dict) -> Path:
    """``curves``: ``{(estimator, setting): [(nominal, empirical), ...]}``; ``samples``: ``{(estimator,
    setting): n}``. The diagonal is a calibrated std; the grey band its binomial 95 % range (the largest n)."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(settings), figsize=(5 * len(settings), 4.2), sharey=True, squeeze=False)
    for ax, s in zip(axes[0], settings):
        p = np.linspace(0.3, 0.995, 60)
        ns = [n for (e, st), n in samples.items() if st == s]
        if ns:
            n = max(ns)
            ax.fill_between(100 * p, 100 * binom.ppf(0.025, n, p) / n, 100 * binom.ppf(0.975, n, p) / n,
                            color="0.85", lw=0, label=f"95 % range, n = {n}")
        ax.plot([30, 100], [30, 100], color="k", lw=0.8)
        for (est, st), pts in curves.items():
            if st != s:
                continue
            nom, emp = np.array(pts, float).T
            ax.plot(100 * nom, 100 * emp, marker="o", ms=3, label=est, **_style(est))
        ax.set_xlabel("nominal coverage of ±z σ [%]")
        ax.set_title(SETTING_TITLE[s])
        ax.set_xlim(30, 100)
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    axes[0, 0].set_ylabel("final |error| inside the interval [%]")
    fig.suptitle("calibration of the reported parameter std (data sets A and C, final estimates)")
    return _save(fig, path, plt)


def write_all(out: Path, data: dict) -> list[Path]:
    """Every figure of the report into ``out``; returns the paths."""
    out = Path(out)
    tr, ests, settings = data["traces"], data["estimators"], data["settings"]
    paths = []
    for setting in settings:
        suffix = "" if setting == "project" else "_paper_settings"
        for name, (stem, key) in PARAM_FIGS.items():
            series = {e: (v["t"], v["mean"][:, v["names"].index(name)], v["std"][:, v["names"].index(name)])
                      for (d, e, s), v in tr.items() if d == key and s == setting and name in v["names"]}
            if series:
                true = next(v["true"][v["names"].index(name)] for (d, e, s), v in tr.items()
                            if d == key and name in v["names"])
                paths.append(parameter_figure(out / f"{stem}_{name}{suffix}.png", series, name, true,
                                              f"estimate of {name} (mean over seeds, band ±2σ), "
                                              f"{SETTING_TITLE[setting]}"))
        var = {e: (v["t"], v["std"]) for (d, e, s), v in tr.items()
               if d == "A" and s == setting and e in ("dekf", "dukf", "dekf-paper", "dukf-paper")}
        if var:
            paths.append(variance_figure(out / f"fig6_param_variance{suffix}.png", var, ("lf", "lr"),
                                         f"parameter variance, Dual EKF vs Dual UKF (kinematic model), "
                                         f"{SETTING_TITLE[setting]}"))
        errs = {e: (v["t"], v["state_abs_err"]) for (d, e, s), v in tr.items() if d == "C" and s == setting}
        if errs:
            paths.append(state_error_figure(out / f"fig7_state_errors{suffix}.png", errs,
                                            f"state estimation error, four-wheel model (mean over seeds), "
                                            f"{SETTING_TITLE[setting]}"))
    if data["roc"]:
        paths.append(roc_figure(out / "region_of_convergence.png", data["roc"]))
    groups = [(s, d) for s in settings for d in ("A", "C")]
    paths.append(stability_figure(out / "stability.png", data["stability"], ests, groups))
    if data["calibration"]:
        paths.append(calibration_figure(out / "calibration.png", data["calibration"], settings,
                                        data.get("samples", {})))
    return paths
