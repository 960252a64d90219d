"""Scenario sweeps: many runs from one TOML spec, batched, on a process pool or Ray, into a Parquet dataset.

::

    from estimators.apps.sweep import load_spec, run_sweep, make_report
    spec = load_spec("examples/sweep.toml")
    outcome = run_sweep(spec, "out/sweep", workers=2)      # DIR/runs: one row per (run, estimator)
    make_report("out/sweep")                               # DIR/report.md, DIR/summary.csv, figures

Modules: :mod:`~estimators.apps.sweep.spec` (parsing, validation), :mod:`~estimators.apps.sweep.plan`
(the grid, batches), :mod:`~estimators.apps.sweep.execute` (the batch runner, local pool, Ray),
:mod:`~estimators.apps.sweep.store` (Parquet, atomic writes, resume), :mod:`~estimators.apps.sweep.report`.
The command line: ``vehicle-estimation sweep`` and ``vehicle-estimation report``.
"""

from .driver import SweepError, SweepOutcome, run_sweep
from .report import make_report
from .spec import SpecError, SweepSpec, load_spec, parse_spec

__all__ = ["load_spec", "parse_spec", "run_sweep", "make_report", "SpecError", "SweepError", "SweepSpec",
           "SweepOutcome"]
