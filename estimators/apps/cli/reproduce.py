"""``vehicle-estimation reproduce``: the paper's experiments, an honest comparison, tables and figures.

Simulates each data set once (A: kinematic, lf and lr; C: four-wheel, m, Cx, Cy and the states; B0: the
four-wheel drive at the sensor noise the paper's filter assumes) over N seeds and runs every estimator on
the same data with two settings, the paper's (as read, see report.md) and the project's (the estimator's
defaults told the simulated sensor noise). The paper's own algorithms are the estimators dekf-paper and
dukf-paper, so Tables I and III read as {paper, project algorithm} x {paper, project settings}. Also the
region of convergence, calibration of the reported std, the peak lateral acceleration of every data set and
the equality of dekf and jekf. Writes report.md, tables.csv (one row per table cell), final_estimates.csv
(every run's final estimate) and PNG figures to --out, prints the report; progress on stderr. Invalid
arguments exit with status 2 and one line naming the option before anything runs.
"""

from __future__ import annotations

import argparse
import sys

from .common import UsageError, build_profile, check_fits, fail, names_list, writable_dir, writable_file


def add_parser(sub) -> None:
    p = sub.add_parser("reproduce", help="reproduce the paper's Tables I-III and figures",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="results", help="output directory (default ./results)")
    p.add_argument("--seeds", type=int, default=None, help="number of seeds per experiment (default 10; 3 with --quick)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: one per core)")
    p.add_argument("--estimators", default=None,
                   help="comma-separated estimators (default: dekf-paper, dekf, dukf-paper, dukf, pf-ukf, jekf, jukf)")
    p.add_argument("--quick", action="store_true",
                   help="a smoke test: every run a fifth of its duration and 3 seeds (unless --seeds is given); "
                        "the numbers are not comparable")
    p.add_argument("--no-roc", action="store_true", help="skip the region-of-convergence sweep")
    p.add_argument("--mismatch", action="store_true",
                   help="also the plant-model mismatch experiment (Magic-Formula tyres, CA told wrong, slip-input "
                        "noise: mismatch.md/.csv/.png and table 'mismatch' rows; about 10 more minutes)")
    p.add_argument("--kinematic-profile", default=None, metavar="NAME",
                   help="input profile of experiment A (default: sine-steer with the steering scheduled for a "
                        "steady lateral acceleration of 3 m/s^2)")
    p.add_argument("--four-wheel-profile", default=None, metavar="NAME",
                   help="input profile of experiments B/C (default: multisine), e.g. highway:merge-v0")
    p.add_argument("--markdown", default=None, metavar="PATH",
                   help="also write report.md's tables to PATH, headings one level down and after a line that "
                        "says when, on which machine, with which versions and by which command they were made "
                        "(for the documentation)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    try:
        kw = validate(args)
    except UsageError as exc:
        return fail("reproduce", exc)
    from estimators.apps.experiments.reproduce import reproduce

    progress = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    report = reproduce(out=args.out, jobs=args.jobs, duration_scale=0.2 if args.quick else 1.0,
                       roc=not args.no_roc, progress=progress, mismatch=args.mismatch, **kw)
    print(report["markdown"])
    if args.markdown:
        from .common import write_markdown

        write_markdown(args.markdown, report["markdown"], getattr(args, "command_line", None),
                   revision=getattr(args, "revision", None), demote=1)
    return 0


def _check_size(seeds: int, names, args) -> None:
    """The data sets (``seeds`` runs each) stay in memory; the jobs estimate on them in parallel, each a batch
    of ``seeds`` runs (the region-of-convergence jobs at most 35)."""
    import os

    from estimators.apps.experiments.reproduce import DATA
    from estimators.core.limits import batch_bytes, particles_of, run_bytes, steps_of
    from vehicle_env.models import DEFAULT_DT

    scale = 0.2 if args.quick else 1.0
    steps = {k: steps_of(ds.duration * scale, DEFAULT_DT[ds.model]) for k, ds in DATA.items()}
    data = sum(run_bytes(ds.model, steps[k], seeds) for k, ds in DATA.items())
    jobs = min(args.jobs or os.cpu_count() or 1, 3 * len(names) * 2)
    particles = max(particles_of(n) for n in names)
    job = max(batch_bytes(ds.model, steps[k], seeds, 3, particles) for k, ds in DATA.items())
    check_fits(data + jobs * job, "--seeds", seeds, f"{len(DATA)} data sets of {seeds} runs and {jobs} parallel "
               "estimation jobs")


def validate(args) -> dict:
    """Check every argument (and that ``--out`` can be written) before anything runs."""
    import estimators
    from estimators.apps.experiments.reproduce import ESTIMATORS
    from vehicle_env.profiles import make_profile

    seeds = (3 if args.quick else 10) if args.seeds is None else args.seeds
    if seeds < 1:
        raise UsageError(f"--seeds must be >= 1, got {seeds}")
    if args.jobs is not None and args.jobs < 1:
        raise UsageError(f"--jobs must be >= 1, got {args.jobs}")
    names = names_list(args.estimators, "--estimators", estimators.available(), "estimator") or ESTIMATORS
    writable_dir(args.out, "--out")
    if args.markdown:
        writable_file(args.markdown, "--markdown", (".md",))
    _check_size(seeds, names, args)
    profiles = {}
    for model, name in (("kinematic", args.kinematic_profile), ("four-wheel", args.four_wheel_profile)):
        if name is not None:
            profiles[model], _ = build_profile(lambda: make_profile(name, model), name, f"--{model}-profile")
    return {"seeds": seeds, "estimators_": names, "profiles": profiles}
