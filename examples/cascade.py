"""The paper's cascade: lf, lr from the kinematic model, then m, Cx, Cy from the four-wheel model.

    python examples/cascade.py [--estimator dukf] [--runs 5] [--scale 1.0]

Phase 1 drives a kinematic bicycle with a strong sine steer and estimates the
axle distances; phase 2 drives the four-wheel model of the same car and
estimates mass and tyre stiffnesses with each run's lf, lr fixed at its phase-1
estimate. ``--scale`` shortens both phases (for a quick look).
"""

import argparse

import numpy as np

from estimators.analysis.cascade import run_cascade
from estimators.apps.experiments.paper import PAPER_GUESS

TRUE = {"lf": 1.3, "lr": 1.7, "m": 1850.0, "Cx": 140000.0, "Cy": 55000.0}
GUESS = {"lf": 1.6, "lr": 1.4, **PAPER_GUESS}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--estimator", default="dukf")
    ap.add_argument("--runs", type=int, default=5, help="noise realisations, run as one batch")
    ap.add_argument("--scale", type=float, default=1.0, help="duration factor (1.0: 300 s + 60 s)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    res = run_cascade(true_params=TRUE, estimator=args.estimator, batch_size=args.runs, seed=args.seed,
                      init=GUESS, kinematic_duration=300.0 * args.scale, four_wheel_duration=60.0 * args.scale,
                      profile_kwargs=({"amplitude": 0.3}, None))
    print(f"{'param':>5} | {'true':>9} | {'guess':>9} | {'estimate (median of runs)':>26} | median |error|")
    for n in ("lf", "lr", "m", "Cx", "Cy"):
        est = np.median(res.params[n])
        print(f"{n:>5} | {TRUE[n]:9.4g} | {GUESS[n]:9.4g} | {est:12.5g} ± {np.median(res.params_std[n]):9.2g}  | "
              f"{100 * res.median_abs_error[n]:.2f} %")
    return res


if __name__ == "__main__":
    main()
