"""``vehicle-estimation run``: one estimation run, scriptable.

What the command does; its arguments, defaults and ``--help`` text are in
:mod:`estimators.apps.cli.parsers.run`.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np

import estimators
from estimators.analysis import cascade, metrics, runs
from estimators.analysis.plots import plot_run
from estimators.core.arguments import ArgumentError, prior_names_arg, representable_prior
from estimators.core.base import DEFAULT_ESTIMATE, DEFAULT_THETA_STD0, default_theta
from estimators.core.innovations import innovation_fields
from estimators.core.known import KnownError, check_known_names, parse_known as parse_values
from estimators.core.limits import run_bytes, steps_of
from estimators.filters.latent import input_walk_from
from vehicle_env.models import make_model
from vehicle_env.params import FIELD_NAMES, SIGNED_PARAM_NAMES, VehicleParams
from vehicle_env.profiles import make_profile

from .common import UsageError, build_profile, check_fits, fail, names_list, strict_json, writable_file
from .options import OptionError, parse_channels, parse_known, plant_kwargs
from .parsers.run import MODELS, SENSORS
from .tier import Tier, check_backend, choose_backend


def parse_assignments(text: str, option: str) -> dict[str, float]:
    """``"m=1700,Cx=1.5e5"`` -> ``{"m": 1700.0, "Cx": 150000.0}``, validated (the parser of ``--known``,
    :func:`estimators.core.known.parse_known`, without uncertainties)."""
    try:
        out = parse_values(text, FIELD_NAMES)
    except KnownError as exc:
        raise UsageError(f"{option}: {exc}") from None
    for name, v in out.items():
        if isinstance(v, tuple):
            raise UsageError(f"{option}: {name} takes one value (a mean and a std are for --known), got "
                             f"{name}={v[0]!r}+-{v[1]!r}")
    return out


def check_init(names, init: dict, rel_std: float, option: str = "--init", std_option: str = "--init-std") -> None:
    """A prior of the estimated ``names`` (guess ``init``, default the default vehicle; relative std ``rel_std``)
    that float64 cannot hold is refused before the run (the rule of
    :func:`estimators.core.arguments.representable_prior`, which the estimator's ``reset`` applies too)."""
    names = tuple(n for n in names if n not in SIGNED_PARAM_NAMES)     # a signed offset's std is absolute
    theta = np.array([[init.get(n, d) for n, d in zip(names, default_theta(names))]])
    try:
        representable_prior(theta, np.full_like(theta, rel_std), names, option, std_option)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


@dataclass(frozen=True)
class Parsed:
    """The validated arguments of one ``run``: parsed once here, passed on as objects."""

    models: tuple            #: the phases' models (two for the cascade)
    true: object             #: the simulated vehicle (a VehicleParams)
    init: dict               #: initial guesses by name
    estimate: dict           #: model -> estimated names
    profiles: dict           #: model -> the profile the run uses
    sensor: str
    warnings: tuple          #: the profile builder's warnings, reported before the run
    known: dict = field(default_factory=dict)   #: --known: what the estimator is told (default the truth)
    env: dict = field(default_factory=dict)     #: --tyre/--friction/--input-noise: the plant's env keywords
    input_noise: object = None                  #: --estimator-input-noise: what the estimator is told


def validate(args) -> Parsed:
    """Check every argument before anything runs; returns the parsed pieces."""
    if args.model not in MODELS:
        raise UsageError(f"--model: unknown model {args.model!r}; valid models are {', '.join(MODELS)}")
    names = estimators.available()
    if args.estimator not in names:
        raise UsageError(f"--estimator: unknown estimator {args.estimator!r}; available: {', '.join(names)}")
    if args.sensor is not None and args.sensor not in SENSORS:
        raise UsageError(f"--sensor: unknown sensor {args.sensor!r}; valid sensors are {', '.join(SENSORS)}")
    if args.sensor not in (None, "full-state") and args.model == "kinematic":
        raise UsageError(f"--sensor {args.sensor} applies to the four-wheel model only; the kinematic model "
                         "measures its full state (x, y, psi, v)")
    sensor = args.sensor or "full-state"
    check_backend(args.estimator, args.backend)
    if args.seed < 0:
        raise UsageError(f"--seed must be a non-negative integer, got {args.seed}")
    models = ("kinematic", "four-wheel") if args.model == "cascade" else (args.model,)
    if args.duration is not None:
        if not (math.isfinite(args.duration) and args.duration > 0):
            raise UsageError(f"--duration must be a positive number of seconds, got {args.duration:g}")
        for m in models:
            dt = make_model(m).dt
            if args.duration < dt:
                raise UsageError(f"--duration {args.duration:g} s is shorter than one time step of the {m} model "
                                 f"({dt:g} s)")
            steps = steps_of(args.duration, dt)
            check_fits(run_bytes(m, steps), "--duration", f"{args.duration:g}", f"a {steps:.3g}-step {m} run")
    true_d = parse_assignments(args.true, "--true")
    init = parse_assignments(args.init, "--init")
    try:
        true = VehicleParams.from_any(true_d)
    except ValueError as exc:
        raise UsageError(f"--true: {exc}") from None
    if args.model == "cascade" and args.estimate is not None:
        raise UsageError("--estimate does not apply to --model cascade (it estimates lf,lr on the kinematic model, "
                         "then m,Cx,Cy on the four-wheel model)")
    est_names = {}
    if args.estimator_tyre != "linear" and args.model != "four-wheel":
        raise UsageError(f"--estimator-tyre: the {args.model} model has no tyres (four-wheel only)")
    for m in models:
        valid = make_model(m, tyre=args.estimator_tyre if m == "four-wheel" else "linear").param_names
        est = names_list(args.estimate, "--estimate", valid, "parameter") or DEFAULT_ESTIMATE[m]
        est_names[m] = tuple(est)
    all_est = {n for est in est_names.values() for n in est}
    try:
        prior_names_arg(init, sorted(all_est))
    except ArgumentError as exc:
        raise UsageError(f"--init: {exc}") from None
    check_init(sorted(all_est), init, DEFAULT_THETA_STD0, "--init", "the prior std")
    if args.plot is not None:
        if args.model == "cascade":
            raise UsageError("--plot is not available with --model cascade (plot each phase with its own run)")
        writable_file(args.plot, "--plot", (".png",))
    profiles, notes = {}, []
    for m in models:   # built once here, used by the run (a highway-env scenario may take seconds)
        profiles[m], w = _profile(args, m, true, true_d)
        notes += w
        steps = steps_of(float(profiles[m].duration if args.duration is None else args.duration), make_model(m).dt)
        check_fits(run_bytes(m, steps), "--profile", repr(args.profile), f"a {steps:.3g}-step {m} run")
    try:
        known = parse_known(args.known)
        env = {} if args.model == "cascade" else plant_kwargs(args, args.model)
    except OptionError as exc:
        raise UsageError(str(exc)) from None
    if args.model == "cascade" and (known or args.tyre != "linear" or args.friction is not None
                                    or args.input_noise is not None):
        raise UsageError("--known/--tyre/--friction/--input-noise: not available with --model cascade")
    try:
        for m in ([] if args.model == "cascade" else models):
            check_known_names(known, m, make_model(m, tyre=args.estimator_tyre if m == "four-wheel" else "linear"
                                                   ).param_names, est_names[m])
    except KnownError as exc:
        raise UsageError(f"--known: {exc}") from None
    inoise = None
    if args.estimator_input_noise is not None:
        if args.model == "cascade":
            raise UsageError("--estimator-input-noise: not available with --model cascade")
        try:
            inoise = parse_channels(args.estimator_input_noise, "--estimator-input-noise",
                                    make_model(args.model).input_names)
        except OptionError as exc:
            raise UsageError(str(exc)) from None
        if inoise == 0:
            inoise = None
        elif not getattr(estimators.get(args.estimator), "supports_input_noise", False):
            raise UsageError(f"--estimator-input-noise: the {args.estimator} estimator has no latent input yet; use "
                             "--estimator dukf, dekf, jukf or jekf")
    return Parsed(models, true, init, est_names, profiles, sensor, tuple(notes), known, env, inoise)


def _profile(args, model: str, true, true_given: dict):
    def blame(exc):
        """A profile that builds for the default vehicle but not for ``--true``: the vehicle is the offender."""
        if not true_given:
            return
        try:
            build_profile(lambda: make_profile(args.profile, model, duration=args.duration, seed=args.seed),
                          args.profile)
        except UsageError:
            return
        raise UsageError(f"--true {args.true}: the {args.profile!r} profile cannot drive this vehicle "
                         f"({' '.join(str(exc).split()) or type(exc).__name__})")

    return build_profile(lambda: make_profile(args.profile, model, params=true, duration=args.duration,
                                              seed=args.seed), args.profile, blame=blame)


def _tier(args, compiled: bool = True) -> Tier:
    """The backend of this run (``--backend``, :mod:`estimators.apps.cli.tier`); its note on stderr."""
    tier = choose_backend(args.estimator, args.backend, compiled)
    if tier.note and not tier.said:
        print(f"vehicle-estimation run: {tier.note}", file=sys.stderr)
    return tier


def _backend_kw(tier: Tier) -> dict:
    return {} if tier.backend is None else {"backend": tier.backend}


def _single(args, parsed: Parsed, model: str) -> tuple[dict, object, object]:
    sim = runs.simulate(model, parsed.profiles[model], parsed.true, seeds=1, seed=args.seed,
                        sensor=parsed.sensor if model == "four-wheel" else "full-state", duration=args.duration,
                        **parsed.env)
    init = {n: parsed.init[n] for n in parsed.estimate[model] if n in parsed.init} or None
    tyre = getattr(args, "estimator_tyre", "linear")
    kw = {} if tyre == "linear" else {"tyre": tyre}
    if parsed.input_noise is not None:
        um = sim.u if sim.u_measured is None else sim.u_measured
        ekw = {"input_noise": parsed.input_noise, "input_walk": input_walk_from(um, parsed.input_noise)}
    else:
        ekw = {}
    valid = make_model(model, tyre=tyre).param_names
    # told the truth (as far as the estimator's model has the parameter) unless --known says otherwise
    known = {**{n: v for n, v in {**runs.plant_known(sim), **sim.extra_params}.items() if n in valid}, **parsed.known}
    tier = _tier(args, compiled=not kw)
    trace = runs.estimate(sim, args.estimator, init=init, estimate_names=parsed.estimate[model], seed=args.seed,
                          known=known, **kw, **ekw, **_backend_kw(tier))
    considered = {n: v for n, v in parsed.known.items() if isinstance(v, tuple)}
    summary = runs.summarize(sim, trace)        # its "initial": the prior the estimator used
    # the bound of the estimator's own model (its tyres and layout) at the true parameters
    summary["crlb_std"] = runs.crlb_std(sim, trace.param_names, {n: v[1] for n, v in considered.items()},
                                        model=make_model(model, dt=sim.dt, sensor=sim.sensor, tyre=tyre))
    if kw:       # a full-layout estimator: its tyres in the output
        summary["estimator_tyre"] = tyre
    # the backend that ran, and why when it is not the compiled one that --backend auto would give
    summary["backend"], summary["backend_note"] = trace.backend, tier.note
    if kw and trace.backend == "numpy":
        summary["backend_note"] = "backend: numpy reference (the compiled kernels know the classic parameter layout only)"
    return summary, sim, trace


def _cascade(args, parsed: Parsed) -> dict:
    """Both phases of the paper's cascade on one run (B = 1); the JSON keys of a single run, for all five."""
    tier = _tier(args)
    res = cascade.run_cascade(true_params=parsed.true, estimator=args.estimator,
                              kinematic_profile=parsed.profiles["kinematic"],
                              four_wheel_profile=parsed.profiles["four-wheel"], kinematic_duration=args.duration,
                              four_wheel_duration=args.duration, seed=args.seed, batch_size=1,
                              init=parsed.init or None, sensor=parsed.sensor, estimator_kwargs=_backend_kw(tier))
    names = ("lf", "lr", "m", "Cx", "Cy")
    conv = {}
    for phase in (res.kinematic, res.four_wheel):
        for i, n in enumerate(phase.param_names):
            ct = float(metrics.convergence_time(phase.t, phase.mean[:, 0, i], res.truth[n]))
            conv[n] = None if np.isnan(ct) else round(ct, 6)
    ended = [p for p in (res.kinematic, res.four_wheel) if not bool(p.valid[0])]
    # the cascade records whether each phase's episode lasted its whole profile, not the env's reason
    reasons = [f"the {p.model} phase's episode ended before the end of its profile" for p in ended]
    steps = int(len(res.kinematic.t) - 1 + len(res.four_wheel.t) - 1)
    return {
        "steps": steps,
        "duration_s": round(float(res.kinematic.t[-1] + res.four_wheel.t[-1]), 9),
        "true": {n: res.truth[n] for n in names},
        "initial": {**res.kinematic.prior.means(0), **res.four_wheel.prior.means(0)},   # the priors the phases used
        "final": {n: float(res.params[n][0]) for n in names},
        "final_std": {n: float(res.params_std[n][0]) for n in names},
        "error_pct": {n: float(100 * res.errors[n][0]) for n in names},
        "convergence_time_s": conv,
        "state_rmse": None,   # the cascade does not record the true states
        "crlb_std": None,     # nor the bound (two phases, two models)
        "diverged": bool(res.kinematic.estimate.health.diverged[0] or res.four_wheel.estimate.health.diverged[0]),
        "terminated_early": bool(ended),
        "termination_reason": "; ".join(reasons) if ended else None,
        "clipped_steps": None,      # the cascade does not record the applied inputs
        "clipped_channels": None,
        # the innovations: the log-likelihood of both phases' data (independent drives: the sum), the whiteness
        # statistic of the four-wheel phase, correlated if either phase's whiteness test flags
        **_cascade_innovations(res.kinematic.estimate.health, res.four_wheel.estimate.health),
        "backend": tier.runs_on(args.estimator), "backend_note": tier.note,
    }


def _cascade_innovations(hk, hf) -> dict:
    k, f = innovation_fields(hk, 0), innovation_fields(hf, 0)
    ll = None if k["log_likelihood"] is None or f["log_likelihood"] is None else k["log_likelihood"] + \
        f["log_likelihood"]
    return {**f, "log_likelihood": ll, "correlated": k["correlated"] or f["correlated"]}


def main(args: argparse.Namespace) -> int:
    try:
        parsed = validate(args)
    except UsageError as exc:
        return fail("run", exc)
    for w in parsed.warnings:
        print(f"vehicle-estimation run: warning: {w}", file=sys.stderr)
    start = time.perf_counter()
    planned = None
    if args.model == "cascade":
        summary = _cascade(args, parsed)
        sims = None
    else:
        summary, sim, trace = _single(args, parsed, args.model)
        sims = (sim, trace)
        planned = int(sim.t.shape[0])
        if summary.get("estimator_tyre", "linear") != "linear" and trace.backend == "numpy":
            print("vehicle-estimation run: backend: numpy (this filter's compiled kernels know the classic parameter "
                  "layout only)", file=sys.stderr)
    out = {"model": args.model, "estimator": args.estimator, "profile": args.profile, "seed": args.seed}
    out.update(summary)
    out["wall_time_s"] = round(time.perf_counter() - start, 4)
    if args.plot and sims is not None:
        plot_run(*sims, args.plot, title=f"{args.estimator} on {args.model}, profile {args.profile}, seed {args.seed}")
    if args.json:
        print(strict_json(out))
    else:
        print(format_summary(out, planned))
        if args.plot and sims is not None:
            print(f"figure written to {args.plot}")
    return 0


def format_summary(out: dict, planned_steps: int | None = None) -> str:
    """The readable summary of a ``run`` (the JSON object ``out``)."""
    lines = [f"{out['estimator']} on the {out['model']} model, profile {out['profile']}, seed {out['seed']}: "
             f"{out['steps']} steps ({out['duration_s']:g} s simulated) in {out['wall_time_s']:.2f} s"
             + ("  [DIVERGED]" if out.get("diverged") else "")]
    if out.get("terminated_early"):
        of = f" of {planned_steps}" if planned_steps else ""
        lines.append(f"ENDED EARLY after {out['steps']}{of} steps ({out['duration_s']:g} s): "
                     f"{out['termination_reason']}. The results below cover the steps it lasted.")
    if out.get("clipped_steps"):
        chans = ", ".join(f"{c} {n}" for c, n in out["clipped_channels"].items())
        lines.append(f"inputs clipped to the action bounds on {out['clipped_steps']} of {out['steps']} steps "
                     f"(steps per channel: {chans}); the vehicle received the clipped inputs")
    lines += ["", "| parameter | true | initial | final ± std | error | converged (±2 %) at |",
              "|---|---|---|---|---|---|"]
    for n, tv in out["true"].items():
        ct = out["convergence_time_s"].get(n)
        lines.append(f"| {n} | {tv:g} | {out['initial'][n]:g} | {out['final'][n]:.5g} ± {out['final_std'][n]:.2g} | "
                     f"{out['error_pct'][n]:+.2f} % | {'never' if ct is None else f'{ct:.2f} s'} |")
    if out.get("crlb_std"):
        lines.append("")
        lines.append("Cramér-Rao bound (std, with process noise): " + ", ".join(
            f"{k} {'unidentifiable' if v is None else f'{v:.3g}'}" for k, v in out["crlb_std"].items()))
    if out.get("state_rmse"):
        lines.append("")
        lines.append("state RMSE: " + ", ".join(f"{k} {v:.4g}" for k, v in out["state_rmse"].items()))
    return "\n".join(lines)
