"""The reproduction's figures (PNG): the paper's Figs. 4-10 plus region of convergence and stability."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from estimators.experiments.plots import COLORS, _plt
from vehicle_env.params import DEFAULT_PARAMS, UNITS

PARAM_FIGS = {"lf": ("fig4", "A"), "lr": ("fig5", "A"), "m": ("fig8", "C"), "Cx": ("fig9", "C"), "Cy": ("fig10", "C")}


def _param_figure(path, results, estimators_, setting, name, experiment):
    from estimators.experiments.reproduce import Job

    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.6))
    true = getattr(DEFAULT_PARAMS, name)
    for est in estimators_:
        r = results.get(Job(experiment, est, setting))
        if r is None or name not in r["param_names"]:
            continue
        i = r["param_names"].index(name)
        mu = r["theta_trace"][:, :, i].mean(axis=1)
        sd = r["theta_std_trace"][:, :, i].mean(axis=1)
        c = COLORS.get(est)
        ax.plot(r["t"], mu, color=c, lw=1.3, label=est)
        ax.fill_between(r["t"], mu - 2 * sd, mu + 2 * sd, color=c, alpha=0.13, lw=0)
    ax.axhline(true, color="k", ls="--", lw=1, label="true")
    ax.set_ylim(0.5 * true, 1.5 * true)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"{name} [{UNITS[name]}]")
    which = "paper's settings" if setting == "paper" else "project defaults"
    ax.set_title(f"estimate of {name} (mean over seeds, band ±2σ), {which}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=6, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _variance_figure(path, results, setting):
    from estimators.experiments.reproduce import Job

    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), sharey=True)
    for ax, (i, name) in zip(axes, enumerate(("lf", "lr"))):
        for est in ("dekf", "dukf"):
            r = results.get(Job("A", est, setting))
            if r is None:
                continue
            ax.semilogy(r["t"], (r["theta_std_trace"][:, :, i] ** 2).mean(axis=1), color=COLORS[est], label=est)
        ax.set_title(f"variance of {name} [m²]")
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.suptitle("parameter variance, Dual EKF vs Dual UKF (kinematic model)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _state_error_figure(path, results, estimators_, setting):
    from estimators.experiments.reproduce import Job

    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(8, 6.5), sharex=True)
    for j, (ax, name, unit) in enumerate(zip(axes, ("vx", "vy", "r"), ("m/s", "m/s", "rad/s"))):
        for est in estimators_:
            r = results.get(Job("C", est, setting))
            if r is None:
                continue
            ax.plot(r["t"], r["state_abs_err_trace"][:, :, j].mean(axis=1), color=COLORS.get(est), lw=1, label=est)
        ax.set_ylabel(f"|error {name}| [{unit}]")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=8, ncol=5)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("state estimation error, four-wheel model (mean over seeds)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _roc_figure(path, results):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for job, r in results.items():
        if job.experiment != "ROC":
            continue
        ax.plot(np.asarray(r["offsets"]) * 100, np.asarray(r["success"]) * 100, "o-", color=COLORS.get(job.estimator),
                label=job.estimator)
    ax.set_xlabel("initial-guess offset of m, Cx, Cy [%]")
    ax.set_ylabel("runs converged within ±2 % [%]")
    ax.set_ylim(-5, 105)
    ax.set_title("region of convergence (four-wheel model, project defaults)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _stability_figure(path, results, estimators_, settings):
    from estimators.experiments.reproduce import Job

    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.2))
    groups = [(e, s) for s in settings for e in ("A", "C")]
    width = 0.8 / max(len(groups), 1)
    x = np.arange(len(estimators_))
    for g, (e, s) in enumerate(groups):
        vals = [100 * np.mean(results[Job(e, est, s)]["diverged"]) if Job(e, est, s) in results else np.nan
                for est in estimators_]
        ax.bar(x + g * width, vals, width, label=f"{'A' if e == 'A' else 'B/C'}, {s}")
    ax.set_xticks(x + width * (len(groups) - 1) / 2, estimators_)
    ax.set_ylabel("runs flagged diverged [%]")
    ax.set_ylim(0, 100)
    ax.set_title("stability")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_all(out: Path, results: dict, sims: dict, estimators_, settings) -> list[Path]:
    out = Path(out)
    paths = []
    for setting in settings:
        suffix = "" if setting == "tuned" else "_paper_settings"
        for name, (stem, exp) in PARAM_FIGS.items():
            p = out / f"{stem}_{name}{suffix}.png"
            _param_figure(p, results, estimators_, setting, name, exp)
            paths.append(p)
        p = out / f"fig6_param_variance{suffix}.png"
        _variance_figure(p, results, setting)
        paths.append(p)
        p = out / f"fig7_state_errors{suffix}.png"
        _state_error_figure(p, results, estimators_, setting)
        paths.append(p)
    if any(j.experiment == "ROC" for j in results):
        p = out / "region_of_convergence.png"
        _roc_figure(p, results)
        paths.append(p)
    p = out / "stability.png"
    _stability_figure(p, results, estimators_, settings)
    paths.append(p)
    return paths
