"""``vehicle-estimation estimate``: estimation on a measured log (no simulator, no truth).

Example::

    vehicle-estimation estimate --data drive.csv --model four-wheel --sensor imu --estimator dukf \\
      --init m=1500,Cx=180000,Cy=40000 --known lf=1.3,lr=1.6,CA=0.5+-0.05 --json --out estimates.csv

The log (CSV, Parquet or NPZ) has a time column ``t`` (s) and the model's
columns by name (four-wheel inputs ``s_FL, s_FR, s_RL, s_RR, delta`` and
measurements ``vx, vy, r`` or ``vx, ay, r``; kinematic ``delta, a`` and
``x, y, psi, v``), SI units and radians; an empty or NaN measurement cell is a
missing measurement. ``--json`` prints one object (``model, estimator, steps,
final, final_std, crlb_std, diverged, inconsistent, ...``); the Cramér-Rao
bound is computed along the estimated trajectory at the estimated parameters.
A log that cannot be read exits 2 naming the file, the column and the row.
"""

from __future__ import annotations

import argparse

from .run import add_backend_option
from .shared import add_estimate, add_json


def add_parser(sub) -> None:
    p = sub.add_parser("estimate", help="estimate the parameters from a measured log (--data LOG)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, metavar="LOG", help="the log: .csv, .parquet or .npz")
    p.add_argument("--model", default="four-wheel", help="four-wheel (default) or kinematic")
    p.add_argument("--sensor", default="full-state", help="four-wheel sensor: full-state (default) or imu")
    p.add_argument("--estimator", default="dukf", help="estimator name (default dukf)")
    p.add_argument("--tyre", default="linear", choices=("linear", "magic-formula"),
                   help="the estimator's tyres: linear (default) or magic-formula (saturating, with the friction "
                        "coefficient mu and the sensor offsets b_r, b_ay, b_delta as parameters; numpy reference)")
    p.add_argument("--compare-tyres", action="store_true",
                   help="run linear and Magic-Formula tyres on the log and report both log-likelihoods and which "
                        "the data prefer (--estimate names both estimate; mu only the Magic-Formula one)")
    add_estimate(p)
    p.add_argument("--init", default="", metavar="NAME=VALUE,...", help="initial guess (default: the default car)")
    p.add_argument("--init-std", type=float, default=None, metavar="REL",
                   help="relative prior std of every estimated parameter (default 0.3)")
    p.add_argument("--known", default="", metavar="NAME=VALUE[+-STD],...",
                   help="the parameters not estimated (default: the default car's); NAME=MEAN+-STD gives an "
                        "uncertainty, e.g. CA=0.5+-0.05")
    p.add_argument("--measurement-noise", default=None, metavar="STD[,STD...]",
                   help="sensor noise std (one value or one per measured channel; default the automotive defaults)")
    p.add_argument("--process-noise", default=None, metavar="STD[,STD...]",
                   help="process noise std per state per step (default the environments')")
    p.add_argument("--input-noise", default=None, metavar="STD[,STD...]",
                   help="std of the logged inputs (one value, or one per input channel; default 0: exact): the "
                        "Gaussian filters (dukf, dekf, jukf, jekf) model the true input as a latent state, its walk measured "
                        "from the log")
    p.add_argument("--latency", default="0", metavar="SECONDS|auto",
                   help="the inputs' delay: the vehicle moved under the input logged SECONDS before (a multiple of "
                        "dt; the first rows get the first input), or auto: the delay of 0-200 ms (steps of dt) with "
                        "the largest marginal log-likelihood, with its 95 %% profile-likelihood interval (default 0)")
    add_json(p)
    add_backend_option(p)
    p.add_argument("--out", default=None, metavar="FILE", help="write the time series (.csv, .parquet or .npz)")
    p.add_argument("--plot", default=None, metavar="PNG", help="write a figure of the estimates with +-2 std")
    p.add_argument("--no-crlb", action="store_true", help="skip the Cramér-Rao bound")
