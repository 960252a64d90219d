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
where the filter has a latent input, the delay estimated per run as estimate
--latency auto does, or told with --latency known).
Invalid arguments exit with status 2 and one line naming the offender.
"""

from __future__ import annotations

import argparse

from .shared import add_estimators, add_json, add_markdown


def add_parser(sub) -> None:
    p = sub.add_parser("calibrate", help="check the estimators' uncertainty on held-out vehicles",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_estimators(p, "dekf,dukf,pf-ukf,jekf,jukf,dekf-paper,dukf-paper")
    p.add_argument("--model", default="both", help="four-wheel, kinematic or both (default both)")
    p.add_argument("--runs", type=int, default=32, help="held-out vehicles per profile (default 32)")
    p.add_argument("--duration", type=float, default=None, help="seconds per run (default: each profile's)")
    p.add_argument("--seed", type=int, default=0, help="seed of the vehicles, noise and priors (default 0)")
    p.add_argument("--world", default="ideal", choices=("ideal", "realistic"),
                   help="the plant: ideal (= the estimators' model, default) or realistic (issue 21's: Magic-Formula "
                        "tyres, noisy and delayed inputs, sensor offsets; four-wheel only)")
    p.add_argument("--options", default="off", choices=("off", "on"),
                   help="the estimators' options: off (today's filters, default) or on (matching the world: "
                        "Magic-Formula tyres with mu and the offsets estimated, input noise told, the delay per --latency)")
    p.add_argument("--latency", default="auto", choices=("auto", "known"),
                   help="with --options on, the input delay: auto (default: estimated per run, the 0-200 ms grid's "
                        "delay of largest marginal log-likelihood over the first 10 s of the drive, then the "
                        "estimate at it) or known (the world's 20 ms told)")
    p.add_argument("--profiles", default=None,
                   help="comma-separated profiles (default: multisine,sine-steer,chirp,double-lane-change / the "
                        "kinematic set)")
    p.add_argument("--out", default="calibration", help="output directory (default ./calibration)")
    add_json(p, "one JSON object (a summary per estimator and model)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    add_markdown(p, "calibration.md's table")
