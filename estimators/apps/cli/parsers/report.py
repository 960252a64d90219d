"""``vehicle-estimation report``: the summary and figures of a sweep directory.

Example::

    vehicle-estimation sweep examples/sweep.toml --out out/sweep
    vehicle-estimation report out/sweep      # out/sweep/report.md, summary.csv, errors.png, ...

Writes DIR/report.md and DIR/summary.csv (per estimator and axis value: median
and 90th-percentile |error| per parameter, coverage of the ±2σ interval,
divergence and inconsistency rates, converged share and median convergence
time) and the figures (PNG): error distributions per estimator, error against
each vary axis, and a calibration plot (empirical against nominal coverage).
Runs whose row carries an error are counted, not averaged. Works on a sweep
that is still running or was interrupted (it reports the rows written so far).
"""

from __future__ import annotations

import argparse


def add_parser(sub) -> None:
    p = sub.add_parser("report", help="summary table and figures of a sweep directory",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dir", metavar="DIR", help="a sweep output directory (vehicle-estimation sweep --out DIR)")
