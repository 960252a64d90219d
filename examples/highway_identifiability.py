"""What the estimators learn from each highway-env scenario: the tables of the scenarios page.

    python examples/highway_identifiability.py [--runs 8] [--estimator dukf] [--scenarios NAMES] [--out DIR]

For every scenario profile (``make_profile("highway:<scenario>", model, params=true, seed=S)``, the IDM ego
recorded at 20 Hz, 40 s requested, the scenario seeds of the page), ``--runs`` noise realisations in one
batch (vector-env seed 0, the default sensor and process noise) through the real pipeline
(``runs.simulate`` -> ``runs.estimate``):

* the kinematic model estimating ``lf, lr`` from 30 % off, on two vehicles (1.5/1.5 from 1.05/1.95 and
  1.2/1.6 from 1.56/1.12);
* the four-wheel model estimating ``m, Cx, Cy`` from the paper's guess (1500, 1.8e5, 4e4), ``lf, lr`` known.

Each cell: the median over the runs of the final ``|error|`` in % of the true value, then (the median
reported std in %; the largest ``|error| / std``); for the combinations ``L = lf + lr``, ``lf / L``,
``Cx / m``, ``Cy / m`` the median ``|error|`` in % of the combination. Writes ``tables.md`` stamped with the
date, the machine, the versions and this command line. Recordings are cached (``VEHICLE_ESTIMATION_CACHE``).
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

from estimators.analysis import runs
from estimators.apps.cli.common import write_markdown
from estimators.apps.experiments.paper import PAPER_GUESS
from vehicle_env.profiles import make_profile

PROGRAM = "python examples/highway_identifiability.py"
#: (label, scenario, seed, highway-env config)
SCENARIOS = (
    ("highway-v0 (1)", "highway-v0", 1, {"vehicles_count": 10}),
    ("highway-v0 (3, straight)", "highway-v0", 3, {"vehicles_count": 10}),
    ("merge-v0 (1)", "merge-v0", 1, None),
    ("roundabout-v0 (1)", "roundabout-v0", 1, None),
    ("intersection-v0 (2)", "intersection-v0", 2, None),
    ("racetrack-v0 (1)", "racetrack-v0", 1, None),
    ("u-turn-v0 (1)", "u-turn-v0", 1, None),
)
#: kinematic vehicles: (label, truth, initial guess 30 % off)
KIN_CASES = (("1.5/1.5", {"lf": 1.5, "lr": 1.5}, {"lf": 1.05, "lr": 1.95}),
             ("1.2/1.6", {"lf": 1.2, "lr": 1.6}, {"lf": 1.56, "lr": 1.12}))


def _profile(scenario, seed, cfg, model, true):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)         # the beyond-linear-tyre warning: in the metadata
        return make_profile(f"highway:{scenario}", model, params=true or None, seed=seed, config=cfg)


def _cells(sim, trace, names):
    th, sd = trace.theta[-1], trace.theta_std[-1]             # (B, k)
    B = th.shape[0]
    tv = np.array([np.broadcast_to(np.asarray(sim.params[n], float), (B,)) for n in names]).T
    err = np.abs(th - tv)
    rel, rsd = 100 * err / tv, 100 * sd / tv
    cells = [f"{np.median(rel[:, j]):.1f} ({np.median(rsd[:, j]):.1f}; {np.max(err[:, j] / sd[:, j]):.1f})"
             for j in range(len(names))]
    return cells, th, tv


def _combo(est, true):
    return f"{100 * np.median(np.abs(est / true - 1)):.2g}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=8, help="noise realisations per drive, one batch (default 8)")
    ap.add_argument("--estimator", default="dukf", help="the estimator (default dukf)")
    ap.add_argument("--scenarios", default=None,
                    help="comma-separated scenario names of the table (default all: "
                         + ", ".join(dict.fromkeys(s[1] for s in SCENARIOS)) + ")")
    ap.add_argument("--out", default="docs/results/scenarios", help="folder of tables.md")
    args = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else list(argv)
    B, name = args.runs, args.estimator
    known = {s[1] for s in SCENARIOS}
    wanted = known if args.scenarios is None else {s.strip() for s in args.scenarios.split(",") if s.strip()}
    if wanted - known:
        ap.error(f"--scenarios: unknown {sorted(wanted - known)}; valid are {sorted(known)}")

    kin_rows, fw_rows, drives = [], [], []
    for label, scenario, seed, cfg in SCENARIOS:
        if scenario not in wanted:
            continue
        for vlabel, true, init in KIN_CASES:
            prof = _profile(scenario, seed, cfg, "kinematic", true)
            sim = runs.simulate("kinematic", prof, true, seeds=B, seed=0)
            cells, th, tv = _cells(sim, runs.estimate(sim, name, init=init), ("lf", "lr"))
            L, split = th.sum(axis=1), th[:, 0] / th.sum(axis=1)
            moved = " (unmoved)" if np.allclose(th, np.array([init["lf"], init["lr"]]), rtol=1e-3) else ""
            kin_rows.append(f"| {label} | {vlabel} | {cells[0]} | {cells[1]} | {_combo(L, tv.sum(axis=1))}{moved} | "
                            f"{_combo(split, tv[:, 0] / tv.sum(axis=1))} |")
            print(kin_rows[-1], flush=True)
        prof = _profile(scenario, seed, cfg, "four-wheel", {})
        sim = runs.simulate("four-wheel", prof, None, seeds=B, seed=0)
        names = ("m", "Cx", "Cy")
        cells, th, tv = _cells(sim, runs.estimate(sim, name, init=PAPER_GUESS), names)
        steer = np.asarray(sim.u[:, 0, -1])
        drives.append(f"| {label} | {prof.duration:g} | {np.abs(steer).max():.3g} | "
                      f"{'yes' if prof.metadata.get('linear_tyre_range', True) else 'no'} |")
        fw_rows.append(f"| {label} | {' | '.join(cells)} | {_combo(th[:, 1] / th[:, 0], tv[:, 1] / tv[:, 0])} | "
                       f"{_combo(th[:, 2] / th[:, 0], tv[:, 2] / tv[:, 0])} |")
        print(fw_rows[-1], flush=True)

    body = "\n".join([
        f"Estimator `{name}`, {B} noise realisations per drive in one batch (vector-env seed 0); cells: median final "
        "|error| in % of the truth (median reported std %; max |error| / std); combinations: median |error| %.", "",
        "### The drives (four-wheel recording)", "",
        "| scenario (seed) | driven (s) | max \\|steering\\| (rad) | slip angles inside the linear range |",
        "|---|---|---|---|", *drives, "",
        "### Kinematic model, `lf, lr`", "",
        "| scenario (seed) | vehicle | lf | lr | L | split |", "|---|---|---|---|---|---|", *kin_rows, "",
        "### Four-wheel model, `m, Cx, Cy`", "",
        "| scenario (seed) | m | Cx | Cy | Cx/m | Cy/m |", "|---|---|---|---|---|---|", *fw_rows])
    p = write_markdown(Path(args.out) / "tables.md", body, argv, program=PROGRAM)
    print(f"written: {p}")


if __name__ == "__main__":
    main()
