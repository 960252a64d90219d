"""Figures (PNG, matplotlib Agg) of estimation runs."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from vehicle_env.models import make_model
from vehicle_env.params import UNITS

# matplotlib is imported in the functions that draw (the library must not import it: import-linter contract).


COLORS = {"dekf": "tab:blue", "dukf": "tab:orange", "pf-ukf": "tab:green", "jekf": "tab:red", "jukf": "tab:purple",
          "dekf-paper": "tab:blue", "dukf-paper": "tab:orange"}
#: the paper's algorithms dashed in their project counterpart's colour; jekf dotted (it lies on dekf)
LINESTYLES = {"dekf-paper": "--", "dukf-paper": "--", "jekf": ":"}


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def plot_parameters(t, traces: Mapping[str, "object"], true: Mapping[str, float], path, title: str = "",
                    run: int | None = None, names: Sequence[str] | None = None):
    """One panel per parameter: estimate over time with a ±2σ band per estimator, truth dashed.

    ``traces`` maps an estimator label to a :class:`~estimators.analysis.runs.Trace`;
    with ``run=None`` the mean over runs is drawn (band: mean of the 2σ of the runs).
    """
    plt = _plt()
    names = list(names or next(iter(traces.values())).param_names)
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 2.4 * len(names) + 0.6), sharex=True, squeeze=False)
    for ax, n in zip(axes[:, 0], names):
        for label, tr in traces.items():
            if n not in tr.param_names:
                continue
            i = tr.param_names.index(n)
            mean = tr.theta[:, :, i] if run is None else tr.theta[:, run:run + 1, i]
            std = tr.theta_std[:, :, i] if run is None else tr.theta_std[:, run:run + 1, i]
            mu, sd = mean.mean(axis=1), std.mean(axis=1)
            c = COLORS.get(label)
            ax.plot(t, mu, color=c, label=label, lw=1.2)
            ax.fill_between(t, mu - 2 * sd, mu + 2 * sd, color=c, alpha=0.15, lw=0)
        if n in true:
            ax.axhline(true[n], color="k", ls="--", lw=1, label="true")
            lo, hi = 0.6 * true[n], 1.4 * true[n]
            ax.set_ylim(lo, hi)
        ax.set_ylabel(f"{n} [{UNITS.get(n, '')}]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", ncol=min(len(traces) + 1, 6), fontsize=8)
    axes[-1, 0].set_xlabel("time [s]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_run(sim, trace, path, title: str = "", run: int = 0):
    """A single run: parameters with ±2σ (top) and state errors with ±2σ (bottom)."""
    plt = _plt()
    names = list(trace.param_names)
    nx = sim.x.shape[2]

    snames = make_model(sim.model).state_names
    fig, axes = plt.subplots(len(names) + nx, 1, figsize=(8, 1.9 * (len(names) + nx) + 0.6), sharex=True,
                             squeeze=False)
    t = sim.t
    for ax, (i, n) in zip(axes[: len(names), 0], enumerate(names)):
        mu, sd = trace.theta[:, run, i], trace.theta_std[:, run, i]
        ax.plot(t, mu, color="tab:orange", label=trace.estimator)
        ax.fill_between(t, mu - 2 * sd, mu + 2 * sd, color="tab:orange", alpha=0.2, lw=0, label="±2σ")
        ax.axhline(sim.params[n], color="k", ls="--", lw=1, label="true")
        ax.set_ylabel(f"{n} [{UNITS.get(n, '')}]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8, ncol=3)
    for ax, j in zip(axes[len(names):, 0], range(nx)):
        err = trace.x[:, run, j] - sim.x[:, run, j]
        sd = trace.x_std[:, run, j]
        ax.plot(t, err, color="tab:blue", lw=0.8)
        ax.fill_between(t, -2 * sd, 2 * sd, color="tab:blue", alpha=0.15, lw=0)
        ax.set_ylabel(f"error {snames[j]}")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(title or f"{trace.estimator} on the {sim.model} model")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)
