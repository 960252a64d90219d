"""``vehicle-estimation rl-bench``: excitation policies on VehicleExcitation-v0, held-out vehicles and seeds.

Evaluates, on the same ``--episodes`` held-out episodes (vehicles drawn from the task's passenger-car
ranges, seeds ``1_000_000 + 1000 * --seed + i``, never used for training; the task's horizon, threshold
and safety limits): a constant input, uniform random actions, the built-in ``sine-steer`` and
``multisine`` profiles replayed open loop, and a parametric excitation optimised with CMA-ES (``cma``)
on training episodes (seeds from ``--seed``, below 1_000_000): by default the closed-loop speed-band
excitation (``--policy speed-band``) trained on full-horizon episodes for the evaluation's own criterion
(``--objective identification-time``: the median time to identification plus the safety penalties),
``--generations`` generations or ``--budget`` CPU seconds, whichever ends first. Reports per policy the
mean return, the median time at which every parameter's relative std fell below the task's threshold
(2 %; an episode that never gets there counts as never, so the median is "never" when fewer than half
do), the identified fraction, the final errors and how often they were within 2 std, and the time
spent outside the safety limits; then the CMA-ES policy's median identification time over the best
built-in profile's (target <= 0.7), and the run's CPU and wall time.
"""

from __future__ import annotations

import argparse

from .shared import add_json, add_markdown

#: default CMA-ES generations: with the default population (11) and 6 episodes per candidate about 3.3 CPU s
#: each on this project's 2-core machine, so that training and evaluation fit in 2 minutes
DEFAULT_GENERATIONS = 28


def add_parser(sub) -> None:
    p = sub.add_parser("rl-bench", help="baselines and a CMA-ES excitation on VehicleExcitation-v0",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_json(p, "one JSON object (a record per policy)")
    p.add_argument("--episodes", type=int, default=64, help="held-out evaluation episodes per policy (default 64)")
    p.add_argument("--generations", type=int, default=DEFAULT_GENERATIONS,
                   help=f"CMA-ES generations (default {DEFAULT_GENERATIONS})")
    p.add_argument("--budget", type=float, default=100.0,
                   help="CMA-ES training CPU time cap in seconds (default 100; at most 120)")
    p.add_argument("--policy", default="speed-band",
                   help="parametrisation: speed-band (default, closed-loop speed) or multisine (open loop)")
    p.add_argument("--objective", default="identification-time",
                   help="CMA-ES objective: identification-time (default) or return")
    p.add_argument("--popsize", type=int, default=None, help="CMA-ES population (default cma's, 11 for speed-band)")
    p.add_argument("--train-episodes", type=int, default=6,
                   help="training episodes per candidate and generation (default 6)")
    p.add_argument("--horizon", type=float, default=None,
                   help="evaluation episode length in s (default the task's, 20)")
    p.add_argument("--train-horizon", type=float, default=None,
                   help="training episode length in s (default the evaluation horizon)")
    p.add_argument("--seed", type=int, default=0, help="seeds training and the held-out evaluation set (default 0)")
    p.add_argument("--quick", action="store_true", help="16 episodes, 3 generations (a smoke run)")
    add_markdown(p, "the table")
