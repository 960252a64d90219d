"""``vehicle-estimation calibrate``: is each estimator's reported std honest on held-out vehicles?

Runs a Monte Carlo per estimator and model (vehicles drawn from passenger-car
ranges, several built-in profiles, default noise, the prior drawn from the
prior the estimator is told) and writes ``calibration.md``, ``calibration.csv``
and ``calibration.png`` (empirical against nominal coverage) to ``--out``:
coverage of the ±2σ interval per parameter, the rate of runs wrong by more
than 3σ while ``health`` is clear, and the false-alarm rates of ``health`` on
runs that are fine. Plugins work too (``--estimators my-filter``).
``--world realistic`` drives a plant that differs from the estimators' model as a
car does (Magic-Formula tyres at friction 0.5-1.0, noisy slips and steering, gyro
and lateral-acceleration offsets, inputs logged 20 ms late, the imu sensor; the
four-wheel model only) with today's filters: how often health flags the runs
that end beyond 3 std; with ``--options on`` the estimators match that world
(Magic-Formula tyres with mu and the offsets estimated, the input noise told
where the filter has a latent input, the delay known).
Invalid arguments exit with status 2 and one line naming the offender.
"""

from __future__ import annotations

import argparse
import os
import sys

from .common import UsageError, check_duration, check_fits, fail, strict_json, writable_dir, writable_file

MODELS = ("four-wheel", "kinematic")


def add_parser(sub) -> None:
    p = sub.add_parser("calibrate", help="check the estimators' uncertainty on held-out vehicles",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--estimators", default=None,
                   help="comma-separated estimators (default: dekf,dukf,pf-ukf,jekf,jukf,dekf-paper,dukf-paper)")
    p.add_argument("--model", default="both", help="four-wheel, kinematic or both (default both)")
    p.add_argument("--runs", type=int, default=32, help="held-out vehicles per profile (default 32)")
    p.add_argument("--duration", type=float, default=None, help="seconds per run (default: each profile's)")
    p.add_argument("--seed", type=int, default=0, help="seed of the vehicles, noise and priors (default 0)")
    p.add_argument("--world", default="ideal", choices=("ideal", "realistic"),
                   help="the plant: ideal (= the estimators' model, default) or realistic (issue 21's: Magic-Formula "
                        "tyres, noisy and delayed inputs, sensor offsets; four-wheel only)")
    p.add_argument("--options", default="off", choices=("off", "on"),
                   help="the estimators' options: off (today's filters, default) or on (matching the world: "
                        "Magic-Formula tyres with mu and the offsets estimated, input noise told, delay known)")
    p.add_argument("--profiles", default=None,
                   help="comma-separated profiles (default: multisine,sine-steer,chirp,double-lane-change / the "
                        "kinematic set)")
    p.add_argument("--out", default="calibration", help="output directory (default ./calibration)")
    p.add_argument("--json", action="store_true", help="print one JSON object (a summary per estimator and model)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.add_argument("--markdown", default=None, metavar="PATH",
                   help="also write calibration.md's table to PATH, after a line that says when, on which machine, "
                        "with which versions and by which command it was made (for the documentation)")
    p.set_defaults(func=main)


def _fail(msg) -> int:
    return fail("calibrate", msg)


DEFAULT_ESTIMATORS = ("dekf", "dukf", "pf-ukf", "jekf", "jukf", "dekf-paper", "dukf-paper")


def _check_size(args, names, models) -> None:
    """One profile's runs go through an estimator as one batch: refuse a batch this machine cannot hold."""
    from estimators.core.base import DEFAULT_ESTIMATE
    from estimators.core.limits import batch_bytes, particles_of, steps_of
    from vehicle_env.models import MODELS

    particles = max(particles_of(n) for n in names)
    for model in models:
        duration = MODELS[model].duration if args.duration is None else args.duration
        steps = steps_of(duration, MODELS[model].dt)
        check_fits(batch_bytes(model, steps, args.runs, len(DEFAULT_ESTIMATE[model]), particles), "--runs",
                   args.runs, f"a batch of {args.runs} {model} runs of {steps:.3g} steps")


def main(args: argparse.Namespace) -> int:
    import estimators

    names = DEFAULT_ESTIMATORS
    if args.estimators is not None:
        names = tuple(s.strip() for s in args.estimators.split(","))
        if not all(names):
            return _fail(f"--estimators: empty name in {args.estimators!r}")
        bad = [n for n in names if n not in estimators.available()]
        if bad:
            return _fail(f"--estimators: unknown estimator {', '.join(bad)}; available: "
                         f"{', '.join(estimators.available())}")
        if len(set(names)) != len(names):
            return _fail(f"--estimators: {args.estimators!r} names an estimator twice")
    if args.model not in MODELS + ("both",):
        return _fail(f"--model: unknown model {args.model!r}; valid: four-wheel, kinematic, both")
    from estimators.apps.experiments.calibration import WORLDS

    world = WORLDS[args.world]
    models = tuple(m for m in MODELS if m in world.models) if args.model == "both" else (args.model,)
    if any(m not in world.models for m in models):
        return _fail(f"--world {args.world}: a {' / '.join(world.models)} plant; --model {args.model} is not")
    profiles = None
    if args.profiles is not None:
        from vehicle_env.profiles import profile_names

        profiles = tuple(s.strip() for s in args.profiles.split(","))
        bad = [p for p in profiles if p not in profile_names()]
        if bad or not all(profiles):
            return _fail(f"--profiles: unknown profile {', '.join(bad) or repr(args.profiles)}; available: "
                         f"{', '.join(profile_names())}")
    if args.runs < 2:
        return _fail(f"--runs must be >= 2, got {args.runs}")
    if args.duration is not None and not (0 < args.duration <= 3600):
        return _fail(f"--duration must be in (0, 3600] seconds, got {args.duration}")
    try:
        from vehicle_env.models import DEFAULT_DT

        for m in models:
            check_duration(args.duration, "--duration", DEFAULT_DT[m], f"one step of the {m} model")
    except UsageError as exc:
        return _fail(str(exc))
    if args.seed < 0:
        return _fail(f"--seed must be >= 0, got {args.seed}")
    try:
        writable_dir(args.out, "--out")     # tried, not guessed from permissions (root passes os.access)
        if args.markdown:
            writable_file(args.markdown, "--markdown", (".md",))
        _check_size(args, names, models)
    except UsageError as exc:
        return _fail(str(exc))
    out = os.path.abspath(args.out)
    from estimators.apps.experiments.calibration import calibrate, write_report

    progress = None if args.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    results = []
    for model in models:
        for name in names:
            if progress:
                progress(f"calibrating {name} on the {model} model ({args.runs} vehicles per profile)")
            results.append(calibrate(name, model, args.runs, duration=args.duration, seed=args.seed,
                                     progress=progress, world=world, profiles=profiles, options=args.options))
    rep = write_report(out, results)
    if args.markdown:
        from .common import write_markdown

        write_markdown(args.markdown, rep["text"], getattr(args, "command_line", None),
                   revision=getattr(args, "revision", None), demote=1)
    if args.json:
        print(strict_json({"results": [c.summary() for c in results], "out": out}))
    else:
        print(rep["text"])
        print(f"\nwritten: {rep['markdown']}, {rep['csv']}, {rep['figure']}")
    return 0
