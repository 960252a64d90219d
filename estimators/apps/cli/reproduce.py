"""``vehicle-estimation reproduce``: the paper's experiments, an honest comparison, tables and figures.

What the command does; its arguments, defaults and ``--help`` text are in
:mod:`estimators.apps.cli.parsers.reproduce`.
"""

from __future__ import annotations

import argparse
import os
import sys

import estimators
from estimators.apps.experiments import reproduce as experiment
from estimators.core.limits import batch_bytes, particles_of, run_bytes, steps_of
from vehicle_env.models import DEFAULT_DT
from vehicle_env.profiles import make_profile

from .common import UsageError, build_profile, check_fits, fail, names_list, writable_dir, writable_file, write_markdown


def main(args: argparse.Namespace) -> int:
    try:
        kw = validate(args)
    except UsageError as exc:
        return fail("reproduce", exc)

    progress = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    report = experiment.reproduce(out=args.out, jobs=args.jobs, duration_scale=0.2 if args.quick else 1.0,
                       roc=not args.no_roc, progress=progress, mismatch=args.mismatch, **kw)
    print(report["markdown"])
    if args.markdown:
        write_markdown(args.markdown, report["markdown"], getattr(args, "command_line", None),
                   revision=getattr(args, "revision", None), demote=1)
    return 0


def _check_size(seeds: int, names, args) -> None:
    """The data sets (``seeds`` runs each) stay in memory; the jobs estimate on them in parallel, each a batch
    of ``seeds`` runs (the region-of-convergence jobs at most 35)."""
    scale = 0.2 if args.quick else 1.0
    steps = {k: steps_of(ds.duration * scale, DEFAULT_DT[ds.model]) for k, ds in experiment.DATA.items()}
    data = sum(run_bytes(ds.model, steps[k], seeds) for k, ds in experiment.DATA.items())
    jobs = min(args.jobs or os.cpu_count() or 1, 3 * len(names) * 2)
    particles = max(particles_of(n) for n in names)
    job = max(batch_bytes(ds.model, steps[k], seeds, 3, particles) for k, ds in experiment.DATA.items())
    check_fits(data + jobs * job, "--seeds", seeds,
               f"{len(experiment.DATA)} data sets of {seeds} runs and {jobs} parallel estimation jobs")


def validate(args) -> dict:
    """Check every argument (and that ``--out`` can be written) before anything runs."""
    seeds = (3 if args.quick else 10) if args.seeds is None else args.seeds
    if seeds < 1:
        raise UsageError(f"--seeds must be >= 1, got {seeds}")
    if args.jobs is not None and args.jobs < 1:
        raise UsageError(f"--jobs must be >= 1, got {args.jobs}")
    names = names_list(args.estimators, "--estimators", estimators.available(), "estimator") or experiment.ESTIMATORS
    writable_dir(args.out, "--out")
    if args.markdown:
        writable_file(args.markdown, "--markdown", (".md",))
    _check_size(seeds, names, args)
    profiles = {}
    for model, name in (("kinematic", args.kinematic_profile), ("four-wheel", args.four_wheel_profile)):
        if name is not None:
            profiles[model], _ = build_profile(lambda: make_profile(name, model), name, f"--{model}-profile")
    return {"seeds": seeds, "estimators_": names, "profiles": profiles}
