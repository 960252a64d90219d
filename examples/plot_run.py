"""Simulate, estimate and plot one run from Python (what `vehicle-estimation run --plot` does).

    python examples/plot_run.py [--estimator dukf] [--duration 60] [--out run.png]
"""

import argparse

from estimators.analysis import runs
from estimators.apps.experiments.paper import PAPER_GUESS
from estimators.analysis.plots import plot_run


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--estimator", default="dukf")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="run.png")
    args = ap.parse_args(argv)

    # a vehicle with the centre of gravity ahead of the middle, and the paper's initial guess
    sim = runs.simulate("four-wheel", "multisine", {"lf": 1.3, "lr": 1.7, "m": 1900.0}, seeds=1,
                        seed=args.seed, duration=args.duration)
    trace = runs.estimate(sim, args.estimator, init=PAPER_GUESS)
    summary = runs.summarize(sim, trace, init=PAPER_GUESS)
    for name, err in summary["error_pct"].items():
        print(f"{name}: true {summary['true'][name]:g}, estimate {summary['final'][name]:.6g} ({err:+.2f} %)")
    path = plot_run(sim, trace, args.out, title=f"{args.estimator}: m, Cx, Cy of a 1900 kg car (lf 1.3, lr 1.7)")
    print(f"figure written to {path}")
    return summary


if __name__ == "__main__":
    main()
