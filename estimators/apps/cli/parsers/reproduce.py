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

from .shared import add_estimators, add_markdown


def add_parser(sub) -> None:
    p = sub.add_parser("reproduce", help="reproduce the paper's Tables I-III and figures",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="results", help="output directory (default ./results)")
    p.add_argument("--seeds", type=int, default=None, help="number of seeds per experiment (default 10; 3 with --quick)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: one per core)")
    add_estimators(p, "dekf-paper, dekf, dukf-paper, dukf, pf-ukf, jekf, jukf")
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
    add_markdown(p, "report.md's tables", headings=True)
