"""``vehicle-estimation calibrate``: is each estimator's reported std honest on held-out vehicles?

What the command does; its arguments, defaults and ``--help`` text are in
:mod:`estimators.apps.cli.parsers.calibrate`.
"""

from __future__ import annotations

import argparse
import os
import sys

import estimators
from estimators.apps.experiments import calibration, calibration_report
from estimators.core.base import DEFAULT_ESTIMATE
from estimators.core.limits import batch_bytes, particles_of, steps_of
from vehicle_env.models import DEFAULT_DT, MODELS as MODEL_INFO
from vehicle_env.profiles import profile_names

from .common import (UsageError, check_duration, check_fits, fail, names_list, strict_json, writable_dir, writable_file,
                     write_markdown)


MODELS = ("four-wheel", "kinematic")


def _fail(msg) -> int:
    return fail("calibrate", msg)


DEFAULT_ESTIMATORS = ("dekf", "dukf", "pf-ukf", "jekf", "jukf", "dekf-paper", "dukf-paper")


def _check_size(args, names, models) -> None:
    """One profile's runs go through an estimator as one batch: refuse a batch this machine cannot hold."""
    particles = max(particles_of(n) for n in names)
    for model in models:
        duration = MODEL_INFO[model].duration if args.duration is None else args.duration
        steps = steps_of(duration, MODEL_INFO[model].dt)
        check_fits(batch_bytes(model, steps, args.runs, len(DEFAULT_ESTIMATE[model]), particles), "--runs",
                   args.runs, f"a batch of {args.runs} {model} runs of {steps:.3g} steps")


def main(args: argparse.Namespace) -> int:
    try:
        names = names_list(args.estimators, "--estimators", estimators.available(), "estimator") or DEFAULT_ESTIMATORS
    except UsageError as exc:
        return _fail(exc)
    if args.model not in MODELS + ("both",):
        return _fail(f"--model: unknown model {args.model!r}; valid: four-wheel, kinematic, both")

    world = calibration.WORLDS[args.world]
    models = tuple(m for m in MODELS if m in world.models) if args.model == "both" else (args.model,)
    if any(m not in world.models for m in models):
        return _fail(f"--world {args.world}: a {' / '.join(world.models)} plant; --model {args.model} is not")
    profiles = None
    if args.profiles is not None:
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

    progress = None if args.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    results = []
    for model in models:
        for name in names:
            if progress:
                progress(f"calibrating {name} on the {model} model ({args.runs} vehicles per profile)")
            results.append(calibration.calibrate(name, model, args.runs, duration=args.duration, seed=args.seed,
                                     progress=progress, world=world, profiles=profiles, options=args.options,
                                     latency=args.latency))
    rep = calibration_report.write_report(out, results)
    if args.markdown:
        write_markdown(args.markdown, rep["text"], getattr(args, "command_line", None),
                   revision=getattr(args, "revision", None), demote=1)
    if args.json:
        print(strict_json({"results": [c.summary() for c in results], "out": out}))
    else:
        print(rep["text"])
        print(f"\nwritten: {rep['markdown']}, {rep['csv']}, {rep['figure']}")
    return 0
