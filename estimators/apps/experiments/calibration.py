"""Calibration of an estimator's uncertainty over a Monte Carlo of held-out runs.

An estimator's standard deviation is a promise: ``|error| <= 2 std`` in about
95 % of runs, ``|error| > 3 std`` in fewer than 1 %, and where it cannot keep the
promise its ``health`` must say so. :func:`calibrate` checks the promise the way
a user meets it: vehicles drawn from wide passenger-car ranges
(:data:`PASSENGER_CAR_RANGES`, never the default vehicle), several built-in
profiles, the default sensor and process noise, and a prior that is itself a
draw from the prior the estimator is told (``theta0 = truth * exp(s eps)``,
``s^2 = log(1 + theta_std0^2)``, so the filter's Bayesian promise applies).

The result holds, per run, the final normalised errors ``z = (estimate - truth)
/ std`` of every estimated parameter and the health flags, from which
:class:`Calibration` derives the coverage of nominal intervals, the rate of
"confidently wrong" runs (some ``|z| > 3`` while ``health`` is clear: neither
diverged nor inconsistent at the end) and the false-alarm rates of ``health``
on runs that are fine (every ``|z| <= 3``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np
from scipy.stats import binom

from estimators.analysis import metrics, runs
from estimators.analysis.latency import latency_steps
from estimators.core.base import DEFAULT_ESTIMATE, DEFAULT_THETA_STD0
from estimators.core.params import prior_draw
from estimators.core.registry import get
from estimators.filters.latent import input_walk_from
from vehicle_env.models import make_model
from vehicle_env.params import PASSENGER_CAR_RANGES
from vehicle_env.profiles import make_profile


__all__ = ["PASSENGER_CAR_RANGES", "DEFAULT_PROFILES", "Calibration", "calibrate", "binomial_bounds",
           "NOMINAL_LEVELS", "WORLDS", "World"]

DEFAULT_PROFILES: dict[str, tuple[str, ...]] = {
    "four-wheel": ("multisine", "sine-steer", "chirp", "double-lane-change"),
    "kinematic": ("sine-steer", "multisine", "chirp", "double-lane-change")}
#: nominal two-sided levels of the calibration plot
NOMINAL_LEVELS = (0.5, 0.68, 0.8, 0.9, 0.95, 0.99)


@dataclass(frozen=True)
class World:
    """The plant of a calibration: sensor, the env's keywords, fixed true parameters and extra parameter ranges."""

    name: str
    description: str
    sensor: str = "full-state"
    plant: Mapping = field(default_factory=dict)     #: env keywords (tyre, input_noise, input_delay, ...)
    true: Mapping = field(default_factory=dict)      #: fixed true parameters beyond the drawn vehicle (offsets)
    ranges: Mapping = field(default_factory=dict)    #: parameter ranges beyond the vehicle's (mu)
    models: tuple = ("four-wheel", "kinematic")


#: the worlds of ``vehicle-estimation calibrate --world``: ``ideal`` (the plant is the estimators' model) and
#: ``realistic`` (issue 21's: what a car's log differs by; the same settings as ``examples/realistic_sweep.toml``)
WORLDS: dict[str, World] = {
    "ideal": World("ideal", "the plant is the estimators' model (linear tyres, no offsets, exact inputs)"),
    "realistic": World(
        "realistic", "Magic-Formula tyres at friction 0.5-1.0 (uniform), slips measured with noise 0.002, steering "
        "with noise 0.1 deg, gyro offset 0.005 rad/s, lateral-acceleration offset 0.05 m/s^2, inputs logged 20 ms "
        "late, the imu sensor with its default noise", sensor="imu",
        plant={"tyre": "magic-formula", "input_noise": (0.002, 0.002, 0.002, 0.002, float(np.radians(0.1))),
               "input_delay": 0.02},
        true={"b_r": 0.005, "b_ay": 0.05}, ranges={"mu": (0.5, 1.0)}, models=("four-wheel",)),
}


#: probability that a standard normal lies beyond +-3
BEYOND3 = 0.0026997960632601866


def binomial_bounds(n: int, p: float, alpha: float = 1e-3) -> tuple[int, int]:
    """Counts ``(lo, hi)`` outside which ``Binomial(n, p)`` falls with probability at most ``alpha`` (two-sided)."""
    return int(binom.ppf(alpha / 2, n, p)), int(binom.isf(alpha / 2, n, p))


@dataclass(frozen=True)
class Calibration:
    """Final-estimate statistics of ``N`` held-out runs of one estimator on one model."""

    estimator: str
    model: str
    param_names: tuple
    profile: np.ndarray             #: (N,) profile of each run
    z: np.ndarray                   #: (N, k) (estimate - truth) / reported std, final
    rel_error: np.ndarray           #: (N, k) estimate / truth - 1
    rel_std: np.ndarray             #: (N, k) reported std / estimate
    diverged: np.ndarray            #: (N,) health.diverged at the end
    inconsistent: np.ndarray        #: (N,) health.inconsistent at the end
    inconsistent_steps: np.ndarray  #: (N,) steps flagged inconsistent during the run
    steps: int                      #: steps per run
    wall_time_s: float = 0.0
    meta: dict = field(default_factory=dict)
    error: np.ndarray | None = None  #: (N, k) estimate - truth, final (physical units)
    cov: np.ndarray | None = None    #: (N, k, k) the reported covariance of the final estimate
    correlated: np.ndarray | None = None  #: (N,) health.correlated at the end (the whiteness test)
    world: str = "ideal"

    @property
    def nees(self) -> np.ndarray:
        """``(N,)`` final parameter NEES ``e' P^-1 e`` with the reported covariance: chi-square with ``k`` dof for
        a calibrated Gaussian estimate (the joint check the marginal ``z`` cannot make: the parameters'
        errors are correlated)."""
        return np.einsum("bi,bi->b", self.error, np.linalg.solve(self.cov, self.error[..., None])[..., 0])

    @property
    def n(self) -> int:
        return int(self.z.shape[0])

    @property
    def flagged(self) -> np.ndarray:
        """(N,) health not clear at the end: diverged, inconsistent or correlated (the whiteness test)."""
        corr = np.zeros_like(self.diverged) if self.correlated is None else self.correlated
        return self.diverged | self.inconsistent | corr

    @property
    def beyond3(self) -> np.ndarray:
        """(N,) some ``|z| > 3`` (health flagged or not)."""
        return (np.abs(self.z) > 3.0).any(axis=1)

    def coverage(self, levels=NOMINAL_LEVELS) -> np.ndarray:
        """``(L, k)`` empirical coverage of the nominal Gaussian intervals (:func:`estimators.analysis.metrics.coverage`)."""
        return metrics.coverage(self.z, np.ones_like(self.z), levels)

    @property
    def covered2(self) -> np.ndarray:
        """``(k,)`` number of runs with ``|z| <= 2`` per parameter."""
        return (np.abs(self.z) <= 2.0).sum(axis=0)

    @property
    def confidently_wrong(self) -> np.ndarray:
        """(N,) some ``|z| > 3`` while health is clear."""
        return (np.abs(self.z) > 3.0).any(axis=1) & ~self.flagged

    @property
    def confidently_wrong_each(self) -> np.ndarray:
        """(k,) share of runs whose parameter ``j`` ends beyond 3 std while health is clear (one parameter at a time:
        a calibrated Gaussian estimate does so in :data:`BEYOND3` of runs for each)."""
        return ((np.abs(self.z) > 3.0) & ~self.flagged[:, None]).mean(axis=0)

    @property
    def calibrated_beyond3_any(self) -> float:
        """The share of runs in which SOME of the ``k`` parameters ends beyond 3 std for a calibrated Gaussian
        estimate with independent errors, ``1 - (1 - BEYOND3)^k`` (1.6 % for k = 6): what "beyond 3 std" of the
        any-parameter column means for a filter that keeps its promise (correlated errors make it smaller)."""
        return float(1.0 - (1.0 - BEYOND3) ** self.z.shape[1])

    @property
    def fine(self) -> np.ndarray:
        """(N,) every ``|z| <= 3`` (the runs on which a health flag is a false alarm)."""
        return ~(np.abs(self.z) > 3.0).any(axis=1)

    def summary(self) -> dict:
        """JSON-able summary (one record)."""
        fine = self.fine
        nf = max(int(fine.sum()), 1)
        cov = self.coverage()
        return {
            "estimator": self.estimator, "model": self.model, "runs": self.n, "steps": self.steps,
            "param_names": list(self.param_names),
            "coverage_2sigma": {p: float(c) for p, c in zip(self.param_names, self.covered2 / self.n)},
            "coverage_1sigma": {p: float(c) for p, c in
                                zip(self.param_names, (np.abs(self.z) <= 1.0).sum(axis=0) / self.n)},
            "beyond_3sigma_rate": float(self.beyond3.mean()),
            "flagged_beyond_3sigma": (None if not self.beyond3.any() else
                                      float((self.flagged & self.beyond3).sum() / self.beyond3.sum())),
            "whiteness_false_alarm_end_rate": float(
                ((np.zeros_like(self.diverged) if self.correlated is None else self.correlated) & fine).sum() / nf),
            "world": self.world,
            "coverage": {f"{lvl:g}": {p: float(c) for p, c in zip(self.param_names, row)}
                         for lvl, row in zip(NOMINAL_LEVELS, cov)},
            "max_abs_z": {p: float(v) for p, v in zip(self.param_names, np.abs(self.z).max(axis=0))},
            "median_abs_error_pct": {p: float(v) for p, v in
                                     zip(self.param_names, 100 * np.median(np.abs(self.rel_error), axis=0))},
            "median_rel_std_pct": {p: float(v) for p, v in zip(self.param_names, 100 * np.median(self.rel_std, 0))},
            "confidently_wrong_rate": float(self.confidently_wrong.mean()),
            "confidently_wrong_rate_each": {p: float(v) for p, v in zip(self.param_names, self.confidently_wrong_each)},
            "calibrated_beyond_3sigma_any": self.calibrated_beyond3_any,
            "latency_s": self.meta.get("latency_s"),
            "flagged_rate": float(self.flagged.mean()),
            "false_alarm_end_rate": float((self.flagged & fine).sum() / nf),
            "false_alarm_ever_rate": float(((self.inconsistent_steps > 0) & fine).sum() / nf),
            "false_alarm_step_rate": float(self.inconsistent_steps[fine].sum() / (nf * self.steps)),
            "diverged_rate": float(self.diverged.mean()),
            "inconsistent_rate": float(self.inconsistent.mean()),
            "correlated_rate": float(((np.zeros_like(self.diverged) if self.correlated is None else self.correlated)
                                      ).mean()),
            "fine_runs": int(fine.sum()),
            "wall_time_s": self.wall_time_s,
        }


#: ``calibrate --options on --latency auto``: the leading stretch of each drive whose likelihood picks its delay (s)
LATENCY_WINDOW = 10.0

#: ``calibrate --options on``: the estimators' options that match the realistic world (:func:`matching_options`)
OPTIONS_ON_ESTIMATE = ("m", "Cx", "Cy", "mu", "b_r", "b_ay")


def matching_options(w: World, sim, model: str) -> tuple[tuple, dict]:
    """The estimated names and the estimator keywords that match the plant of world ``w`` (``--options on``):
    Magic-Formula tyres with ``mu`` and the offsets estimated, the input noise told (a latent input, its walk
    measured from the logged inputs: :func:`estimators.filters.latent.input_walk_from`) and the input delay
    known (the inputs realigned). Only estimators with a latent input take the input noise (the dual and joint
    Gaussian filters; not pf-ukf)."""
    kw: dict = {"tyre": w.plant.get("tyre", "linear"), "layout": "full"}
    noise = w.plant.get("input_noise")
    if noise is not None:
        u = sim.u if sim.u_measured is None else sim.u_measured
        kw.update(input_noise=list(noise), input_walk=input_walk_from(u, noise, window=round(10.0 / sim.dt)))
    if w.plant.get("input_delay"):
        kw["latency_steps"] = latency_steps(float(w.plant["input_delay"]), sim.dt)
    names = OPTIONS_ON_ESTIMATE if kw["tyre"] == "magic-formula" else tuple(n for n in OPTIONS_ON_ESTIMATE if n != "mu")
    return names, kw


def calibrate(estimator: str, model: str, runs_per_profile: int = 32, profiles: Sequence[str] | None = None,
              duration: float | None = None, seed: int = 0, theta_std0: float = DEFAULT_THETA_STD0,
              ranges: Mapping[str, tuple[float, float]] | None = None, estimate: Sequence[str] | None = None,
              progress: Callable[[str], None] | None = None, world: str | World = "ideal", options: str = "off",
              latency: str = "auto", latency_window: float | None = LATENCY_WINDOW, **est_kwargs) -> Calibration:
    """Run ``estimator`` on ``runs_per_profile`` held-out vehicles per profile and collect the final statistics.

    Every run: a vehicle drawn from ``ranges`` (default :data:`PASSENGER_CAR_RANGES`) by the vector env, the
    profile driven open loop, default noise; the known parameters told exactly; the prior drawn from the
    prior (``theta_std0``, relative). ``duration`` defaults to each profile's. Runs of one profile go through
    the estimator as one batch. ``world``: the plant (:data:`WORLDS`; ``"realistic"``: Magic-Formula tyres, noisy
    and delayed inputs, sensor offsets); the estimators are today's (their model's parameters told exactly, the
    plant's others unknown to them). ``options="on"``: the estimators' options that match the world
    (:func:`matching_options`: Magic-Formula tyres, ``mu`` and the offsets estimated, input noise told) and the
    input delay ``latency="auto"`` (default): estimated per run as ``estimate --latency auto`` does, the delay of the
    0-200 ms grid with the largest marginal log-likelihood of the run's filter (:func:`estimators.analysis.runs.
    latency_profile`, over the first ``latency_window`` seconds of the drive, default 10 s: the grid's 21 filters
    per run cost 21 drives over the whole drive), then the estimate at that delay; ``"known"``: the world's delay
    told. ``estimate`` is then :data:`OPTIONS_ON_ESTIMATE`.
    """
    w = WORLDS[world] if isinstance(world, str) else world
    if model not in w.models:
        raise ValueError(f"the {w.name} world is a {' / '.join(w.models)} plant, not {model}")

    if options not in ("off", "on"):
        raise ValueError(f"options must be 'off' or 'on', got {options!r}")
    if latency not in ("auto", "known"):
        raise ValueError(f"latency must be 'auto' or 'known', got {latency!r}")
    names = tuple(DEFAULT_ESTIMATE[model] if estimate is None else estimate)
    profiles = tuple(DEFAULT_PROFILES[model] if profiles is None else profiles)
    ranges = dict(PASSENGER_CAR_RANGES if ranges is None else ranges)
    if model == "kinematic":
        ranges = {k: v for k, v in ranges.items() if k in ("lf", "lr")}
    ranges.update(w.ranges)
    zs, errs, sds, div, inc, incs, prof_of, abs_err, covs, cor = [], [], [], [], [], [], [], [], [], []
    steps = 0
    wall = 0.0
    lat_s: list = []
    for i, pname in enumerate(profiles):
        prof = make_profile(pname, model, duration=duration, seed=seed + i)
        sim = runs.simulate(model, prof, dict(w.true) or None, seeds=runs_per_profile, seed=seed * 7919 + 1000 * i,
                            duration=duration, param_ranges=ranges, sensor=w.sensor, **w.plant)
        B = sim.u.shape[1]
        kw = dict(est_kwargs)
        if options == "on":
            names, on = matching_options(w, sim, model)
            if not estimators_latent(estimator):
                on = {k: v for k, v in on.items() if k not in ("input_noise", "input_walk")}
            kw.update(on)
        truth = {n: np.broadcast_to(np.asarray(sim.all_params[n], float), (B,)) for n in names}
        init = prior_draw(truth, names, theta_std0, seed * 104729 + i)

        # the estimators' model (classic, or full with options on): told the others exactly
        model_names = make_model(model, tyre=kw.get("tyre") or "linear", layout=kw.get("layout")).param_names
        known = {n: v for n, v in {**runs.plant_known(sim), **sim.extra_params}.items() if n in model_names}
        if options == "on" and latency == "auto" and w.plant.get("input_delay"):
            kw.pop("latency_steps", None)      # the delay estimated per run, as `estimate --latency auto`
            grid, ll, _ = runs.latency_profile(
                sim, estimator, init=init, estimate_names=names, seed=seed + 31 * i, window=latency_window,
                known={k_: v for k_, v in known.items() if k_ not in names},
                reset_kwargs={"theta_std0": {n: theta_std0 for n in names if n not in ("b_r", "b_ay", "b_delta")}},
                **kw)
            best = np.nanargmax(np.where(np.isfinite(ll), ll, -np.inf), axis=0)
            kw["latency_steps"] = np.round(grid[best] / sim.dt).astype(int)
            lat_s.append(grid[best])
        elif "latency_steps" in kw:
            lat_s.append(np.full(B, kw["latency_steps"] * sim.dt))
        tr = runs.estimate(sim, estimator, init=init, estimate_names=names, seed=seed + 31 * i, known=known,
                           reset_kwargs={"theta_std0": {n: theta_std0 for n in names if n not in ("b_r", "b_ay",
                                                                                              "b_delta")}}, **kw)
        th, sd = tr.theta[-1], tr.theta_std[-1]
        tv = np.stack([truth[n] for n in names], axis=1)
        zs.append((th - tv) / sd)
        errs.append(th / tv - 1.0)
        abs_err.append(th - tv)
        covs.append(np.asarray(tr.final.theta_cov, float))
        sds.append(sd / th)
        h = tr.final.health
        div.append(np.asarray(h.diverged, bool))
        inc.append(np.asarray(h.inconsistent, bool))
        cor.append(np.asarray(h.correlated, bool))
        incs.append(np.asarray(tr.inconsistent_steps))
        prof_of += [pname] * B
        steps = sim.u.shape[0]
        wall += tr.wall_time_s
        if progress:
            progress(f"  {estimator} {model} {pname}: {B} runs, ±2σ covers "
                     f"{np.round((np.abs(zs[-1]) <= 2).mean(axis=0), 2).tolist()}")
    return Calibration(estimator, model, names, np.array(prof_of), np.concatenate(zs), np.concatenate(errs),
                       np.concatenate(sds), np.concatenate(div), np.concatenate(inc), np.concatenate(incs), steps,
                       wall, {"profiles": list(profiles), "duration": duration, "seed": seed, "options": options,
                              "theta_std0": theta_std0, "ranges": ranges, "world": w.name,
                              "world_description": w.description,
                              "latency": None if not lat_s else ("auto" if latency == "auto" else "known"),
                              "latency_window_s": latency_window if latency == "auto" else None,
                              "latency_s": None if not lat_s else np.concatenate(lat_s).tolist(),
                              "true_latency_s": float(w.plant.get("input_delay") or 0.0)},
                       np.concatenate(abs_err), np.concatenate(covs), np.concatenate(cor),
                       w.name if options == "off" else f"{w.name} (options on)")


def estimators_latent(name: str) -> bool:
    """Whether the registered estimator ``name`` takes ``input_noise`` (a latent input)."""
    return bool(getattr(get(name), "supports_input_noise", False))
