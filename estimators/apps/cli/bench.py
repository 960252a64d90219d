"""``vehicle-estimation bench``: speed against the filterpy and Gymnasium baselines, as ratios."""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys

from .common import UsageError, check_fits, cpu_name, fail, strict_json, writable_file


def add_parser(sub) -> None:
    p = sub.add_parser(
        "bench", help="measure speed against a filterpy baseline and SyncVectorEnv",
        description=__doc__ + "\n\n(a) one Dual UKF step at B=1 against two interlinked filterpy UKFs; "
        "(b) estimator-steps/s at B=1024 per estimator against that baseline; "
        "(c) the native vector env against gymnasium.vector.SyncVectorEnv; "
        "(d) the joint UKF against dynamax (JAX) online at B=1, batched at B=1024 and over a whole sequence "
        "(needs pip install \".[peers]\"; skipped with a note otherwise); "
        "(e) a sweep of 256 runs batched against the same runs one at a time, its throughput on N = cores workers against 1 (one thread each: sweep_parallel_efficiency), Ray against "
        "the local pool. Also the start: the default run (and each estimator's) in a fresh process with an empty "
        "and a warm kernel cache (cold_start_s, warm_start_s), and with the peers extra dynamax's cold start "
        "(dynamax_cold_start_s, cold_start_ratio).",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object with the raw figures")
    p.add_argument("--batch", type=int, default=1024, help="batch size for (b) (default 1024)")
    p.add_argument("--quick", action="store_true", help="fewer steps (noisier figures)")
    p.add_argument("--no-compile-time", action="store_true",
                   help="skip the cold and warm starts (two fresh processes per estimator, about 2 minutes)")
    p.add_argument("--no-sweep", action="store_true", help="skip (e), the sweep benchmarks (about 3 minutes)")
    p.add_argument("--markdown", default=None, metavar="PATH",
                   help="also write the table to PATH, after a line that says when, on which machine, with which "
                        "versions and by which command it was measured (for the documentation)")
    p.add_argument("--from-json", default=None, metavar="FILE",
                   help="measure nothing: print (and with --markdown write) the table of FILE, the output of an "
                        "earlier bench --json")
    p.set_defaults(func=main)


def _check_size(batch: int) -> None:
    """(b) runs every estimator at ``batch`` (the particle filter with its 1000 particles per run) on synthetic
    data of 50 steps; (d) the joint UKF at ``batch`` in dynamax too (about the same again)."""
    from estimators.core.limits import estimator_bytes, particles_of, run_bytes

    need = 2 * estimator_bytes("four-wheel", batch, 3, particles_of("pf-ukf")) + run_bytes("four-wheel", 51, batch)
    check_fits(need, "--batch", batch, f"the estimators at B = {batch}")


def main(args: argparse.Namespace) -> int:
    from estimators.apps.bench.report import format_table, missed_targets
    from estimators.apps.bench.run import run_bench

    from . import main as cli_main

    if args.batch < 1:
        return fail("bench", f"--batch must be >= 1, got {args.batch}")
    try:
        if args.markdown:
            writable_file(args.markdown, "--markdown", (".md",))
        if args.from_json:
            res = _load(args.from_json)
        else:
            _check_size(args.batch)
    except UsageError as exc:
        return fail("bench", exc)
    if not args.from_json:
        progress = (lambda msg: print(msg, file=sys.stderr)) if args.json else print
        load0 = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
        date = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
        res = run_bench(batch=args.batch, quick=args.quick, progress=progress,
                        compile_time=not args.no_compile_time, sweep=not args.no_sweep, run_cli=cli_main)
        res["date"] = date
        res["python"] = platform.python_version()
        res["machine"] = platform.machine()
        res["cpu"] = cpu_name()
        res["cores"] = os.cpu_count()
        if load0 is not None:
            res["loadavg_start"], res["loadavg_end"] = load0, os.getloadavg()[0]
    if args.markdown:
        _write_markdown(args, res)
    if args.json:
        print(strict_json(res))
    else:
        print()
        print(format_table(res))
        print(f"\nmachine: {res['cpu']}, {res['cores']} cores, Python {res['python']}")
        missed = missed_targets(res)
        print("\nall targets met" if not missed else f"\ntargets missed: {', '.join(missed)}")
    return 0


def _load(path: str) -> dict:
    """An earlier ``bench --json`` output; a file that is not one is a :class:`UsageError`."""
    try:
        with open(path) as fh:
            res = json.load(fh)
    except (OSError, ValueError) as exc:
        raise UsageError(f"--from-json {path!r}: {exc}") from None
    need = ("dukf_step_s", "filterpy_dual_ukf_step_s", "dukf_step_speedup", "batch", "vector_env_speedup")
    missing = [k for k in need if not isinstance(res, dict) or k not in res]
    if missing:
        raise UsageError(f"--from-json {path!r}: not a bench --json output (no {', '.join(missing)})")
    return res


def _write_markdown(args, res: dict) -> None:
    """The table after its stamp: when the figures were measured (``date`` of the JSON), the machine, the load
    and, for ``--from-json``, which file they were read from."""
    from estimators.apps.bench.report import format_table, missed_targets

    from .common import write_markdown

    load = ""
    if res.get("loadavg_start") is not None:
        load = (f" 1-min load average {res['loadavg_start']:.1f} when it started, {res.get('loadavg_end', float('nan')):.1f}"
                " when it ended: other jobs shared the cores, so every timing is noisy (ratios measured in the same"
                " run are less so).")
    where = (f" Figures measured on {res.get('cpu', 'unknown')} ({res.get('cores', '?')} cores), Python "
             f"{res.get('python', '?')}, on {res.get('date', 'an unrecorded date')} and read from "
             f"`{args.from_json}`." if args.from_json else "")
    missed = missed_targets(res)
    body = format_table(res) + "\n\n" + ("All targets met." if not missed else
                                         f"Targets missed: {', '.join(f'`{k}`' for k in missed)}.")
    write_markdown(args.markdown, body, getattr(args, "command_line", None),
                   revision=getattr(args, "revision", None), source=(where + load).strip() or None)
