"""``vehicle-estimation bench``: speed against the filterpy and Gymnasium baselines, as ratios.

What the command does; its arguments, defaults and ``--help`` text are in
:mod:`estimators.apps.cli.parsers.bench`.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys

from estimators.apps.bench import run as bench_run
from estimators.apps.bench.report import format_table, missed_targets
from estimators.core.limits import estimator_bytes, particles_of, run_bytes

from . import main as cli_main
from .common import UsageError, check_fits, cpu_name, fail, strict_json, writable_file, write_markdown


def _check_size(batch: int) -> None:
    """(b) runs every estimator at ``batch`` (the particle filter with its 1000 particles per run) on synthetic
    data of 50 steps; (d) the joint UKF at ``batch`` in dynamax too (about the same again)."""
    need = 2 * estimator_bytes("four-wheel", batch, 3, particles_of("pf-ukf")) + run_bytes("four-wheel", 51, batch)
    check_fits(need, "--batch", batch, f"the estimators at B = {batch}")


def main(args: argparse.Namespace) -> int:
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
        res = bench_run.run_bench(batch=args.batch, quick=args.quick, progress=progress,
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
