"""``vehicle-estimation mismatch``: the four-wheel experiment on plants that differ from the estimators' model.

Magic-Formula tyres at two steering levels, CA told 10 % wrong (with and without
its uncertainty), slip inputs measured with noise; for each estimator the bias,
the reported std, the fraction of runs with |error| > 3 std and the fraction
flagged by health, plus the Cramér-Rao bounds that show what identifies m.
Writes ``mismatch.md``, ``mismatch.csv`` and ``mismatch.png`` to ``--out``.
``reproduce --mismatch`` runs the same inside the full report (tidy rows under
table ``mismatch`` in ``tables.csv``).
"""

from __future__ import annotations

import argparse

from .shared import add_estimators


def add_parser(sub) -> None:
    p = sub.add_parser("mismatch", help="the four-wheel experiment where the plant is not the model",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="results", metavar="DIR", help="output directory (default results)")
    p.add_argument("--seeds", type=int, default=10, help="noise realisations per condition (default 10)")
    p.add_argument("--duration", type=float, default=60.0, help="seconds per run (default 60)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    add_estimators(p, "all five built-ins")
    p.add_argument("--quick", action="store_true", help="3 seeds, 20 s, for a smoke run")
