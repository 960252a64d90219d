"""``vehicle-estimation run``: one estimation run, scriptable.

Example::

    vehicle-estimation run --model four-wheel --estimator dukf --profile sine-steer \\
      --true m=1700,lf=1.5,lr=1.5,Cx=150000,Cy=50000 --init m=1500,Cx=180000,Cy=40000 \\
      --duration 30 --seed 0 --json

``--model cascade`` runs the paper's method: a kinematic phase for ``lf, lr``,
then a four-wheel phase for ``m, Cx, Cy`` with ``lf, lr`` fixed at the kinematic
estimate. A run whose episode ends early (e.g. the speed fell below the
four-wheel model's ``min_speed``) is scored on the steps it lasted, and the
summary says when and why it ended; inputs the environment had to clip are
reported too. Invalid arguments exit with status 2 and a one-line message naming
the offender; nothing is written then, and everything is checked before the run
starts.
"""

from __future__ import annotations

import argparse

from .shared import add_estimate, add_json

MODELS = ("kinematic", "four-wheel", "cascade")
SENSORS = ("full-state", "imu")


def add_parser(sub) -> None:
    p = sub.add_parser("run", help="one estimation run (summary, --json, --plot)", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default="four-wheel", help=f"one of {', '.join(MODELS)} (default four-wheel)")
    p.add_argument("--estimator", default="dukf", help="estimator name (see README; default dukf)")
    p.add_argument("--profile", default="sine-steer",
                   help="input profile: a built-in name, highway:<scenario> or a recorded .csv/.npz file")
    p.add_argument("--true", default="", metavar="NAME=VALUE,...",
                   help="true vehicle parameters (names not given take the default vehicle)")
    p.add_argument("--init", default="", metavar="NAME=VALUE,...",
                   help="initial parameter guess (default: the estimator's default prior)")
    p.add_argument("--estimator-tyre", default="linear", choices=("linear", "magic-formula"),
                   help="the estimator's tyres (default linear; --tyre is the plant's): magic-formula estimates "
                        "with saturating tyres, mu and the offsets b_r, b_ay, b_delta become estimable "
                        "(numpy reference)")
    p.add_argument("--estimator-input-noise", default=None, metavar="STD[,STD...]",
                   help="the input noise the estimator is told (default 0; --input-noise is the plant's): dukf, "
                        "dekf, jukf and jekf model the true input as a latent state, its walk measured from the logged inputs")
    add_estimate(p)
    p.add_argument("--duration", type=float, default=None, help="seconds to simulate (default: the profile's)")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise and of the estimator (>= 0; default 0)")
    p.add_argument("--sensor", default=None,
                   help="four-wheel sensor: full-state (default) or imu; the kinematic model measures its state")
    p.add_argument("--plot", default=None, metavar="PNG", help="write a figure of the run")
    add_json(p)
    add_plant_options(p)
    add_backend_option(p)


def add_plant_options(p) -> None:
    """``--tyre``, ``--friction``, ``--input-noise`` (the simulated plant) and ``--known`` (the estimator)."""
    p.add_argument("--known", default="", metavar="NAME=VALUE[+-STD],...",
                   help="what the estimator is told about parameters it does not estimate (default: the truth); "
                        "NAME=MEAN+-STD gives an uncertainty, e.g. CA=0.55+-0.055")
    p.add_argument("--tyre", default="linear", help="plant tyres: linear (the estimators' model) or magic-formula")
    p.add_argument("--friction", type=float, default=None, help="plant friction coefficient (magic-formula; 1.0)")
    p.add_argument("--input-noise", default=None, metavar="STD[,STD...]",
                   help="std of the measured action (one value, or one per action channel); the estimator gets "
                        "the measured action")


def add_backend_option(p) -> None:
    """``--backend auto|numba|numpy`` of ``run`` and ``estimate`` (:mod:`estimators.apps.cli.tier`)."""
    p.add_argument("--backend", default="auto", choices=("auto", "numba", "numpy"),
                   help="auto (default): the compiled kernels when they are in the kernel cache, else the numpy "
                        "reference for this run while the kernels compile in the background for the next run "
                        "(VEHICLE_ESTIMATION_BACKGROUND_COMPILE=0: no background compile); numba: compile in this "
                        "process if needed; numpy: the reference")
