"""``vehicle-estimation run``: one estimation run, scriptable.

Example::

    vehicle-estimation run --model four-wheel --estimator dukf --profile sine-steer \\
      --true m=1700,lf=1.5,lr=1.5,Cx=150000,Cy=50000 --init m=1500,Cx=180000,Cy=40000 \\
      --duration 30 --seed 0 --json

``--model cascade`` runs the paper's method: a kinematic phase for ``lf, lr``,
then a four-wheel phase for ``m, Cx, Cy`` with ``lf, lr`` fixed at the kinematic
estimate. Invalid arguments exit with status 2 and a one-line message naming
the offender; nothing is written then.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

from .options import OptionError, add_plant_options, parse_known, plant_kwargs

MODELS = ("kinematic", "four-wheel", "cascade")


class UsageError(Exception):
    """An invalid argument: exit status 2, one line on stderr."""


def add_parser(sub) -> None:
    p = sub.add_parser("run", help="one estimation run (summary, --json, --plot)", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default="four-wheel", help=f"one of {', '.join(MODELS)} (default four-wheel)")
    p.add_argument("--estimator", default="dukf", help="estimator name (see README; default dukf)")
    p.add_argument("--profile", default="sine-steer",
                   help="input profile: a built-in name, highway:<scenario> or a recorded .csv/.npz file")
    p.add_argument("--true", default="", metavar="NAME=VALUE,...",
                   help="true vehicle parameters (names not given take the default vehicle)")
    p.add_argument("--init", default="", metavar="NAME=VALUE,...",
                   help="initial parameter guess (default: the estimator's default prior)")
    p.add_argument("--estimate", default=None, metavar="NAMES",
                   help="comma-separated parameters to estimate (default lf,lr kinematic; m,Cx,Cy four-wheel)")
    p.add_argument("--duration", type=float, default=None, help="seconds to simulate (default: the profile's)")
    p.add_argument("--seed", type=int, default=0, help="environment seed (noise)")
    p.add_argument("--sensor", default="full-state", help="four-wheel sensor: full-state or imu")
    p.add_argument("--plot", default=None, metavar="PNG", help="write a figure of the run")
    p.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    add_plant_options(p)
    p.set_defaults(func=main)


def parse_assignments(text: str, option: str) -> dict[str, float]:
    """``"m=1700,Cx=1.5e5"`` -> ``{"m": 1700.0, "Cx": 150000.0}``, validated."""
    from vehicle_env.params import ALL_PARAM_NAMES

    out: dict[str, float] = {}
    if not text.strip():
        return out
    for item in text.split(","):
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise UsageError(f"{option}: malformed item {item!r}; expected NAME=VALUE, e.g. m=1700")
        if name not in ALL_PARAM_NAMES:
            raise UsageError(f"{option}: unknown parameter {name!r}; valid names are {', '.join(ALL_PARAM_NAMES)}")
        try:
            v = float(value)
        except ValueError:
            raise UsageError(f"{option}: value of {name!r} is not a number: {value!r}") from None
        if not math.isfinite(v) or v <= 0:
            raise UsageError(f"{option}: {name} must be a positive finite number, got {value!r}")
        if name in out:
            raise UsageError(f"{option}: parameter {name!r} given twice")
        out[name] = v
    return out


def validate(args) -> dict:
    """Check every argument before anything runs; returns the parsed pieces."""
    import estimators
    from estimators.base import DEFAULT_ESTIMATE
    from vehicle_env.models import make_model
    from vehicle_env.params import VehicleParams

    if args.model not in MODELS:
        raise UsageError(f"--model: unknown model {args.model!r}; valid models are {', '.join(MODELS)}")
    names = estimators.available()
    if args.estimator not in names:
        raise UsageError(f"--estimator: unknown estimator {args.estimator!r}; available: {', '.join(names)}")
    if args.sensor not in ("full-state", "imu"):
        raise UsageError(f"--sensor: unknown sensor {args.sensor!r}; valid sensors are full-state, imu")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError(f"--duration must be a positive number of seconds, got {args.duration}")
    true = parse_assignments(args.true, "--true")
    init = parse_assignments(args.init, "--init")
    try:
        VehicleParams.from_any(true)
    except ValueError as exc:
        raise UsageError(f"--true: {exc}") from None
    models = ("kinematic", "four-wheel") if args.model == "cascade" else (args.model,)
    all_est = set()
    est_names = {}
    for m in models:
        if args.estimate and args.model != "cascade":
            est = tuple(s.strip() for s in args.estimate.split(",") if s.strip())
        else:
            est = DEFAULT_ESTIMATE[m]
        valid = make_model(m).param_names
        bad = [n for n in est if n not in valid]
        if bad or not est:
            raise UsageError(f"--estimate: {','.join(bad) or '(empty)'} cannot be estimated with the {m} model; "
                             f"choose from {', '.join(valid)}")
        est_names[m] = est
        all_est.update(est)
    extra = [n for n in init if n not in all_est]
    if extra:
        raise UsageError(f"--init: {', '.join(extra)} is not estimated (estimated: {', '.join(sorted(all_est))})")
    from vehicle_env.profiles import make_profile

    profiles = {}
    for m in models:   # built once here, used by the run (a highway-env scenario may take seconds)
        try:
            profiles[m] = make_profile(args.profile, m, params=VehicleParams.from_any(true), duration=args.duration,
                                       seed=args.seed)
        except (ValueError, FileNotFoundError) as exc:
            raise UsageError(f"--profile: {exc}") from None
    if args.plot is not None and not args.plot.lower().endswith(".png"):
        raise UsageError(f"--plot: expected a .png path, got {args.plot!r}")
    try:
        known = parse_known(args.known)
        env = {} if args.model == "cascade" else plant_kwargs(args, args.model)
    except OptionError as exc:
        raise UsageError(str(exc)) from None
    if args.model == "cascade" and (known or args.tyre != "linear" or args.friction is not None
                                    or args.input_noise is not None):
        raise UsageError("--known/--tyre/--friction/--input-noise: not available with --model cascade")
    both = [n for n in known if any(n in e for e in est_names.values())]
    if both:
        raise UsageError(f"--known: {', '.join(both)} is also estimated")
    return {"true": true, "init": init, "estimate": est_names, "profiles": profiles, "known": known, "env": env}


def _single(args, parsed, model: str) -> tuple[dict, object, object]:
    from estimators.experiments import runs

    with_sensor = args.sensor if model == "four-wheel" else "full-state"
    sim = runs.simulate(model, parsed["profiles"][model], parsed["true"], seeds=1, seed=args.seed,
                        sensor=with_sensor, duration=args.duration, **parsed.get("env", {}))
    init = {n: parsed["init"][n] for n in parsed["estimate"][model] if n in parsed["init"]} or None
    known = {**runs.plant_known(sim), **parsed.get("known", {})}   # told the truth unless --known says otherwise
    trace = runs.estimate(sim, args.estimator, init=init, estimate_names=parsed["estimate"][model], seed=args.seed,
                          known=known)
    considered = {n: v[0] for n, v in parsed.get("known", {}).items() if isinstance(v, tuple)}
    summary = runs.summarize(sim, trace, init={**(init or {}), **considered})
    summary["steps"] = int(sim.t.shape[0])
    priors = {n: v[1] for n, v in parsed.get("known", {}).items() if isinstance(v, tuple)}
    summary["crlb_std"] = runs.crlb_std(sim, trace.param_names, priors)
    return summary, sim, trace


def _cascade(args, parsed) -> dict:
    """Both phases of the paper's cascade on one run (B = 1); the JSON keys of a single run, for all five."""
    import numpy as np

    from estimators import metrics
    from estimators.cascade import run_cascade
    from vehicle_env.params import DEFAULT_PARAMS

    res = run_cascade(true_params=parsed["true"], estimator=args.estimator,
                      kinematic_profile=parsed["profiles"]["kinematic"],
                      four_wheel_profile=parsed["profiles"]["four-wheel"], kinematic_duration=args.duration,
                      four_wheel_duration=args.duration, seed=args.seed, batch_size=1,
                      init=parsed["init"] or None, sensor=args.sensor)
    names = ("lf", "lr", "m", "Cx", "Cy")
    conv = {}
    for phase in (res.kinematic, res.four_wheel):
        for i, n in enumerate(phase.param_names):
            ct = float(metrics.convergence_time(phase.t, phase.mean[:, 0, i], res.truth[n]))
            conv[n] = None if np.isnan(ct) else round(ct, 6)
    return {
        "steps": int(len(res.kinematic.t) - 1 + len(res.four_wheel.t) - 1),
        "true": {n: res.truth[n] for n in names},
        "initial": {n: float(parsed["init"].get(n, getattr(DEFAULT_PARAMS, n))) for n in names},
        "final": {n: float(res.params[n][0]) for n in names},
        "final_std": {n: float(res.params_std[n][0]) for n in names},
        "error_pct": {n: float(100 * res.errors[n][0]) for n in names},
        "convergence_time_s": conv,
        "state_rmse": None,   # the cascade does not record the true states
        "diverged": bool(res.kinematic.estimate.health.diverged[0] or res.four_wheel.estimate.health.diverged[0]),
    }


def main(args: argparse.Namespace) -> int:
    try:
        parsed = validate(args)
    except UsageError as exc:
        print(f"vehicle-estimation run: {exc}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    if args.model == "cascade":
        summary = _cascade(args, parsed)
        sims = None
    else:
        summary, sim, trace = _single(args, parsed, args.model)
        sims = (sim, trace)
    out = {"model": args.model, "estimator": args.estimator, "profile": args.profile, "seed": args.seed}
    out.update(summary)
    out["wall_time_s"] = round(time.perf_counter() - start, 4)
    if args.plot and sims is not None:
        from estimators.experiments.plots import plot_run

        plot_run(*sims, args.plot, title=f"{args.estimator} on {args.model}, profile {args.profile}, seed {args.seed}")
    if args.json:
        print(json.dumps(out))
    else:
        print(format_summary(out))
        if args.plot and sims is not None:
            print(f"figure written to {args.plot}")
    return 0


def format_summary(out: dict) -> str:
    lines = [f"{out['estimator']} on the {out['model']} model, profile {out['profile']}, seed {out['seed']}: "
             f"{out.get('steps', '?')} steps in {out['wall_time_s']:.2f} s"
             + ("  [DIVERGED]" if out.get("diverged") else ""),
             "", "| parameter | true | initial | final ± std | error | converged (±2 %) at |",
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
