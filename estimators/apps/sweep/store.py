"""Results on disk: one Parquet file per finished batch, written atomically; resume.

Layout of a sweep directory ``DIR``::

    DIR/sweep.json               the spec, the package version, the run count, the status
    DIR/runs/batch-<id>.parquet  one row per (run, estimator): see :func:`row_schema`
    DIR/traces/batch-<id>.parquet  decimated time series in long format (spec ``traces = true``)
    DIR/.tmp/                    files being written (never read as results)

A batch file is written to ``DIR/.tmp`` and then renamed into place
(``os.replace``, atomic on one file system), traces first, then runs: a
``runs`` file exists only complete, and it is the mark that its batch is done.
Killed at any moment, the directory holds whole batches only; :meth:`Store.prepare_resume`
removes what an interrupted sweep left half-done (temporary files, trace files
whose runs file never appeared) and :meth:`Store.done_run_ids` says which runs
to skip. ``pandas.read_parquet("DIR/runs")`` and ``pyarrow.dataset.dataset("DIR/runs")``
read the dataset (files starting with ``.`` or ``_`` are ignored by both).
"""

from __future__ import annotations

import json
import os
import uuid
from pathlib import Path
from typing import Sequence

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from vehicle_env.errors import VehicleEstimationError

__all__ = ["Store", "StoreError", "row_schema", "trace_schema", "trace_table", "SWEEP_JSON"]

SWEEP_JSON = "sweep.json"


class StoreError(VehicleEstimationError):
    """A sweep directory whose files cannot be read (a corrupt sweep.json, a damaged batch file): the message
    names the file and what is wrong."""


def row_schema(model_params: Sequence[str], estimate: Sequence[str], axes: Sequence[str],
               state_names: Sequence[str]) -> pa.Schema:
    """The columns of ``DIR/runs`` (the same in every batch file, whatever the batch holds).

    ``estimate``: the parameters with estimate columns (the estimated ones, then those known with an
    uncertainty). The plant columns ``tyre``, ``friction`` (unless it is an axis), ``input_noise`` (text,
    as `run --input-noise`) and ``known`` (text, as `run --known`; empty: told the truth) follow ``sensor``.
    """
    f64, s, b, i64 = pa.float64(), pa.string(), pa.bool_(), pa.int64()
    fields = [("run_id", s), ("sweep", s), ("estimator", s), ("model", s), ("profile", s), ("vehicle", s),
              ("seed", i64)]
    fields += [(a, f64) for a in axes]
    fields += [("sensor", s), ("duration_s", f64), ("tyre", s)]
    if "friction" not in axes:
        fields += [("friction", f64)]
    fields += [("input_noise", s), ("known", s)]
    fields += [(f"true_{p}", f64) for p in model_params]
    for p in estimate:
        fields += [(f"init_{p}", f64), (f"final_{p}", f64), (f"std_{p}", f64), (f"error_pct_{p}", f64)]
    fields += [("nees", f64), ("nis_mean", f64), ("convergence_time_s", f64), ("diverged", b),
               ("inconsistent", b), ("terminated_early", b), ("termination_reason", s), ("steps", i64),
               ("log_likelihood", f64), ("whiteness", f64), ("whiteness_high", f64), ("correlated", b)]
    fields += [(f"state_rmse_{x}", f64) for x in state_names]
    fields += [("wall_time_s", f64), ("batch", s), ("warnings", s), ("error", s)]
    return pa.schema(fields)


def trace_schema() -> pa.Schema:
    """The columns of ``DIR/traces`` (long format: one row per run, time and variable)."""
    return pa.schema([("run_id", pa.dictionary(pa.int32(), pa.string())),
                      ("estimator", pa.dictionary(pa.int32(), pa.string())),
                      ("t", pa.float64()),
                      ("variable", pa.dictionary(pa.int32(), pa.string())),
                      ("value", pa.float64())])


def read_column(path: Path, column: str) -> list:
    """One column of a batch file; :class:`StoreError` naming the file when it is not a readable Parquet file
    with that column."""
    try:
        return pq.read_table(path, columns=[column], use_threads=False).column(column).to_pylist()
    except Exception as exc:  # noqa: BLE001 - whatever pyarrow raises for a damaged file is one clear error
        raise StoreError(f"{str(path)!r}: not a readable batch file ({type(exc).__name__}: "
                         f"{' '.join(str(exc).split())[:200]})") from None


class Store:
    """The output directory of one sweep (see the module docstring)."""

    def __init__(self, out) -> None:
        self.out = Path(out)
        self.runs_dir = self.out / "runs"
        self.traces_dir = self.out / "traces"
        self.tmp_dir = self.out / ".tmp"

    # ---------------------------------------------------------------- state
    def exists(self) -> bool:
        """True when the directory already holds a sweep (its sweep.json or any batch file)."""
        return (self.out / SWEEP_JSON).exists() or (self.runs_dir.is_dir() and any(self.runs_dir.iterdir()))

    def read_meta(self) -> dict | None:
        """``DIR/sweep.json`` (``None`` if absent); :class:`StoreError` naming the file when it is not a JSON
        object."""
        p = self.out / SWEEP_JSON
        if not p.exists():
            return None
        try:
            with open(p, encoding="utf-8") as fh:
                meta = json.load(fh)
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise StoreError(f"{str(p)!r} is not readable JSON ({' '.join(str(exc).split())})") from None
        if not isinstance(meta, dict) or not isinstance(meta.get("spec", {}), dict):
            raise StoreError(f"{str(p)!r} is not a sweep's metadata (a JSON object with the spec)")
        return meta

    def write_meta(self, meta: dict) -> None:
        self._atomic(self.out / SWEEP_JSON, lambda tmp: tmp.write_text(json.dumps(meta, indent=2) + "\n",
                                                                       encoding="utf-8"))

    def batch_files(self) -> list[Path]:
        if not self.runs_dir.is_dir():
            return []
        return sorted(p for p in self.runs_dir.glob("*.parquet") if not p.name.startswith((".", "_")))

    def done_run_ids(self) -> set[str]:
        """Run ids of every finished batch (reads only the ``run_id`` column)."""
        done: set[str] = set()
        for p in self.batch_files():
            done.update(read_column(p, "run_id"))
        return done

    def prepare(self) -> None:
        """Create the directories (nothing else is written before the first batch finishes)."""
        for d in (self.runs_dir, self.tmp_dir):
            d.mkdir(parents=True, exist_ok=True)

    def prepare_resume(self) -> None:
        """Remove what an interrupted sweep left half-done: temporary files and orphan trace files."""
        self.prepare()
        for p in self.tmp_dir.iterdir():
            p.unlink()
        if self.traces_dir.is_dir():
            done = {p.name for p in self.batch_files()}
            for p in self.traces_dir.glob("*.parquet"):
                if p.name not in done:
                    p.unlink()

    # ---------------------------------------------------------------- writing
    def write_batch(self, batch_id: str, rows: pa.Table, traces: pa.Table | None = None) -> Path:
        """Write one finished batch: its traces (if any), then its rows, each atomically."""
        name = f"batch-{batch_id}.parquet"
        if traces is not None:
            self.traces_dir.mkdir(parents=True, exist_ok=True)
            self._atomic(self.traces_dir / name, lambda tmp: pq.write_table(traces, tmp))
        target = self.runs_dir / name
        self._atomic(target, lambda tmp: pq.write_table(rows, tmp))
        return target

    def _atomic(self, target: Path, write) -> None:
        self.tmp_dir.mkdir(parents=True, exist_ok=True)
        tmp = self.tmp_dir / f"{target.name}.{uuid.uuid4().hex}.tmp"
        try:
            write(tmp)
            with open(tmp, "rb+") as fh:      # on disk before the rename makes it visible
                os.fsync(fh.fileno())
            os.replace(tmp, target)
        finally:
            if tmp.exists():
                tmp.unlink()

    def cleanup(self) -> None:
        """Remove the (empty) temporary directory at the end of a sweep."""
        try:
            self.tmp_dir.rmdir()
        except OSError:
            pass


def trace_table(task, runs, sim, trace, state_names):
    """A batch's decimated traces in long format (``task``, its ``runs``, their simulation and estimator trace; the
    model's ``state_names``): ``<p>``, ``std_<p>``, ``error_<x>`` (estimate - truth), ``std_<x>``."""
    every = max(1, int(round(task.trace_dt / sim.dt)))
    idx = np.arange(every - 1, sim.t.shape[0], every)
    names = trace.param_names
    blocks = [trace.theta[idx], trace.theta_std[idx], trace.x[idx] - sim.x[idx], trace.x_std[idx]]
    variables = list(names) + [f"std_{p}" for p in names] + [f"error_{x}" for x in state_names] + \
        [f"std_{x}" for x in state_names]
    vals = np.concatenate(blocks, axis=2)                      # (n_t, B, n_var)
    nt, B, nv = vals.shape
    vals = vals.transpose(1, 0, 2)                             # (B, n_t, n_var): run, time, variable
    run_idx = np.repeat(np.arange(B, dtype=np.int32), nt * nv)
    t = np.tile(np.repeat(sim.t[idx], nv), B)
    var_idx = np.tile(np.arange(nv, dtype=np.int32), B * nt)
    cols = {
        "run_id": pa.DictionaryArray.from_arrays(pa.array(run_idx), pa.array([r.run_id for r in runs])),
        "estimator": pa.DictionaryArray.from_arrays(pa.array(np.zeros(run_idx.size, np.int32)),
                                                    pa.array([task.estimator])),
        "t": pa.array(t),
        "variable": pa.DictionaryArray.from_arrays(pa.array(var_idx), pa.array(variables)),
        "value": pa.array(vals.reshape(-1)),
    }
    return pa.table(cols, schema=trace_schema())
