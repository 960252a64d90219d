"""``vehicle-estimation profiles``: list the input profiles, record highway-env ones.

Examples::

    vehicle-estimation profiles                      # built-ins and highway-env scenarios
    vehicle-estimation profiles record roundabout-v0 --seed 1 --duration 20 --out roundabout.npz
    vehicle-estimation profiles record highway:merge-v0 --model four-wheel --frequency 50 --out merge.csv

``record`` writes the profile converted for ``--model`` (default ``raw``: the
ego's recorded ``[delta, a]`` at the simulation frequency with its pose and
speed, which ``make_profile(FILE, "kinematic" | "four-wheel")`` converts on
load). The recording is taken from / stored in the cache (``highway/`` of
``$VEHICLE_ESTIMATION_CACHE``, default ``$XDG_CACHE_HOME/vehicle-estimation`` or
``~/.cache/vehicle-estimation``).
Invalid arguments exit with status 2 and a one-line message naming the offender.
"""

from __future__ import annotations

import argparse

MODELS = ("raw", "kinematic", "four-wheel")


def add_parser(sub) -> None:
    p = sub.add_parser("profiles", help="list input profiles; record highway-env scenarios", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    actions = p.add_subparsers(dest="profiles_action", metavar="ACTION")
    r = actions.add_parser("record", help="record a highway-env scenario to a .csv/.npz profile file",
                           description="Record a highway-env scenario (ego driven by highway-env's IDM) to a "
                                       "profile file.")
    r.add_argument("scenario", metavar="SCENARIO", help="scenario id, e.g. roundabout-v0 (or highway:roundabout-v0)")
    r.add_argument("--seed", type=int, default=0, help="scenario seed (default 0)")
    r.add_argument("--duration", type=float, default=None, help="seconds to record (default 40; the scenario "
                                                                "may end earlier)")
    r.add_argument("--frequency", type=int, default=None, metavar="HZ", help="simulation frequency (default 20)")
    r.add_argument("--model", default="raw", help=f"one of {', '.join(MODELS)} (default raw)")
    r.add_argument("--dt", type=float, default=None, help="sample period of the converted profile "
                                                         "(default: the model's env dt)")
    r.add_argument("--out", required=True, metavar="FILE", help="output file, .csv or .npz")
    r.add_argument("--no-cache", action="store_true", help="re-simulate even if a cached recording exists")
    r.set_defaults(handler="estimators.apps.cli.profiles:record_main")
