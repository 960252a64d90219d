"""The measurements of the realistic-world page that no CLI command makes: the whiteness test's power by window
length, the Ljung-Box false-alarm rate of white series by length, and ``--latency auto`` on simulated logs.

    python examples/realistic_checks.py [--runs 16] [--duration 60] [--series 4000] [--out docs/results/realistic]

Writes two stamped Markdown files (the date, the machine, the versions, this command line) that
``docs/realistic.md`` includes:

* ``whiteness.md``: held-out vehicles (passenger-car ranges) on a multisine drive, full-state sensor, the dual
  UKF from a prior 30 % off; the share of runs the whiteness test flags at the end of the drive, for the
  healthy plant (model = plant: every flag is a false alarm) and three plants that differ from the model
  (inputs logged 30 ms late, a gyro offset of 0.005 rad/s, Magic-Formula tyres at friction 0.5), each with a
  window of 100, 1000 (the default: 10 s) and 2000 steps; and the share of white Gaussian series of 100 and
  1000 samples whose Ljung-Box statistic (10 lags) exceeds the chi-square(10) 0.99 quantile.
* ``latency.md``: ``latency_profile`` (what ``estimate --latency auto`` runs) on 30 s simulated multisine logs
  whose plant moved under its inputs 0 and 30 ms after they were logged.

The window is changed for this measurement only, through the estimators' hook ``_whiteness_window`` (the
monitor's window is not an estimator option). Seeds differ from those of ``tests/test_whiteness.py``.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import tempfile
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from estimators.analysis import runs
from estimators.analysis.logs import latency_profile, read_log, write_log
from estimators.apps.cli.common import write_markdown
from estimators.core.base import Estimator
from estimators.core.innovations import ljung_box
from estimators.core.params import prior_draw
from vehicle_env.params import PASSENGER_CAR_RANGES
from vehicle_env.profiles import make_profile

PROGRAM = "python examples/realistic_checks.py"
WINDOWS = (100, 1000, 2000)
#: the plants: (label, fixed true parameters, env keywords)
PLANTS = (
    ("healthy (model = plant)", {}, {}),
    ("inputs logged 30 ms late", {}, {"input_delay": 0.03}),
    ("gyro offset 0.005 rad/s", {"b_r": 0.005}, {}),
    ("Magic-Formula tyres, friction 0.5", {"mu": 0.5}, {"tyre": "magic-formula"}),
)


@contextlib.contextmanager
def whiteness_window(steps: int):
    """Every estimator made inside uses a whiteness window of ``steps`` steps."""
    old = Estimator._whiteness_window
    Estimator._whiteness_window = lambda self, nis_window: max(int(nis_window), int(steps))
    try:
        yield
    finally:
        Estimator._whiteness_window = old


def _flagged(N: int, duration: float, seed: int, true: dict, plant: dict, window: int) -> np.ndarray:
    prof = make_profile("multisine", "four-wheel", duration=duration, seed=seed)
    sim = runs.simulate("four-wheel", prof, dict(true) or None, seeds=N, seed=5000 + seed, duration=duration,
                        param_ranges=dict(PASSENGER_CAR_RANGES), **plant)
    names = ("m", "Cx", "Cy")
    truth = {n: np.broadcast_to(np.asarray(sim.params[n], float), (N,)) for n in names}
    init = prior_draw(truth, names, 0.3, seed)
    with whiteness_window(window):
        h = runs.estimate(sim, "dukf", init=init, seed=0).final.health
    return np.asarray(h.correlated, bool)


def whiteness(N: int, duration: float, series: int, seed: int) -> str:
    rows = []
    for label, true, plant in PLANTS:
        cells = []
        for w in WINDOWS:
            flag = _flagged(N, duration, seed, true, plant, w)
            cells.append(f"{flag.sum()} of {N} ({100 * flag.mean():.0f} %)")
            print(f"{label}, window {w}: {cells[-1]}", flush=True)
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
    rng = np.random.default_rng(seed)
    thr = chi2.isf(0.01, 10)
    white = []
    for n in (100, 1000):
        k = int((ljung_box(rng.standard_normal((series, n, 1)), 10)[:, 0] > thr).sum())
        white.append(f"| {n} | {series} | {k} ({100 * k / series:.2f} %) |")
    head = " | ".join(f"window {w} steps ({w * 0.01:g} s)" for w in WINDOWS)
    return "\n".join([
        f"Dual UKF, {N} held-out vehicles per plant (passenger-car ranges), a {duration:g} s multisine drive, "
        "full-state sensor, prior 30 % off; runs flagged by the whiteness test at the end of the drive "
        f"(seed {seed}):", "",
        f"| plant | {head} |", "|---|" + "---|" * len(WINDOWS), *rows, "",
        "White Gaussian series, Ljung-Box with 10 lags against the chi-square(10) 0.99 quantile (a 1 % level):", "",
        "| samples | series | above the quantile |", "|---|---|---|", *white])


def latency(duration: float, seed: int) -> str:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for delay in (0.0, 0.03):
            sim = runs.simulate("four-wheel", "multisine", seeds=1, seed=seed, duration=duration, input_delay=delay)
            um = sim.u if sim.u_measured is None else sim.u_measured          # the inputs as logged
            t = np.concatenate([[0.0], sim.t])
            u = np.concatenate([um[:, 0], um[-1:, 0]])
            z = np.concatenate([sim.z0[:1], sim.z[:, 0]])
            path = write_log(Path(tmp) / f"late{int(round(1000 * delay))}.csv", t, u, z)
            prof = latency_profile(read_log(path), "dukf")
            ll, d = prof.log_likelihood, prof.delays
            order = np.argsort(ll)[::-1]
            lo, hi = prof.interval
            ms = lambda s: f"{1000 * s:.0f}"                                   # noqa: E731
            rows.append(f"| {ms(delay)} ms | {ms(prof.best)} ms | [{ms(lo)}, {ms(hi)}] ms | "
                        f"{ll[order[0]] - ll[d == 0.0][0]:.1f} | {ll[order[0]] - ll[order[1]]:.1f} |")
            print(rows[-1], flush=True)
    return "\n".join([
        f"Simulated {duration:g} s multisine logs (dual UKF, full-state sensor, seed {seed}, the measured inputs), "
        "`latency_profile` over the 0-200 ms grid (what `estimate --latency auto` runs):", "",
        "| true delay | found | 95 % interval | LL(best) - LL(0 ms) | LL(best) - LL(second best) |",
        "|---|---|---|---|---|", *rows])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=16, help="held-out vehicles per plant (default 16)")
    ap.add_argument("--duration", type=float, default=60.0, help="seconds per whiteness drive (default 60)")
    ap.add_argument("--series", type=int, default=4000, help="white series per length (default 4000)")
    ap.add_argument("--latency-duration", type=float, default=30.0, help="seconds per latency log (default 30)")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", default="docs/results/realistic", help="folder of whiteness.md and latency.md")
    args = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else list(argv)
    out = Path(args.out)
    p = write_markdown(out / "latency.md", latency(args.latency_duration, 3), argv, program=PROGRAM)
    print(f"written: {p}")
    p = write_markdown(out / "whiteness.md", whiteness(args.runs, args.duration, args.series, args.seed), argv,
                       program=PROGRAM)
    print(f"written: {p}")


if __name__ == "__main__":
    main()
