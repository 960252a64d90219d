r"""Estimation on measured logs: no simulator, no truth.

A log is a table with a time column ``t`` (seconds, increasing) and the model's
columns by name (SI units, radians):

=============  =====================================  ===========================================
model          inputs                                 measurements
=============  =====================================  ===========================================
four-wheel     ``s_FL, s_FR, s_RL, s_RR, delta``      ``vx, vy, r`` (full-state) or ``vx, ay, r`` (imu)
kinematic      ``delta, a``                           ``x, y, psi, v``
=============  =====================================  ===========================================

Formats: CSV (a header line; ``#`` comment lines and blank lines skipped), Parquet
(pyarrow) and NPZ (one 1-D array per column). Other columns are ignored. An empty
or NaN measurement cell is a missing measurement (the filter only predicts on that
channel). Inputs must be complete. Row ``k``'s input is the one applied from
``t_k`` to ``t_{k+1}`` (what a logger records at ``t_k``) and its measurement is
taken at ``t_k``: step ``k`` of the estimator predicts with the input of row
``k - 1`` and conditions on the measurement of row ``k``; row 0's measurement
starts the state belief (the directly measured channels; ``vy`` of the imu
sensor starts at 0 with 1 m/s std).

The time step is the median of the time differences; every ``t`` must lie on
that grid to 10 % of a step. A gap of several steps (a logger drop-out) is
filled with missing measurements and the held input. Anything else is an
error: :class:`LogError` (a ``ValueError``) naming the file, the column and the
row (1-based data rows; CSV: the line too).

:func:`estimate_log` runs an estimator on a log and returns a :class:`LogResult`
with the final estimate, its std, the health flags, the time series, and the
Cramér-Rao bound computed **along the estimated trajectory at the estimated
parameters** (there is no truth: it says what the data would allow if the
estimates were the truth).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

import estimators
from vehicle_env.defaults import INITIAL_STATE
from vehicle_env.errors import VehicleEstimationError
from vehicle_env.models import MODELS, make_model
from vehicle_env.simulation import Recording

from ..core.innovations import innovation_fields
from ..core.limits import RequestTooLarge, check, log_bytes
from .fisher.model import crlb_from_info, fisher_information
from .latency import LatencyProfile, latency_grid, latency_steps, shift_inputs

# pyarrow is imported in the functions that read or write Parquet logs (the library must not import it at
# import time: import-linter contract).


__all__ = ["LogError", "LogData", "LogResult", "read_log", "write_log", "estimate_log", "log_columns",
           "latency_profile", "compare_tyres"]

FORMATS = (".csv", ".parquet", ".npz")


class LogError(VehicleEstimationError):
    """A log that cannot be read: the message names the file, the column and the row."""


def log_columns(model: str, sensor: str = "full-state") -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``(input columns, measurement columns)`` of a log for ``model`` and ``sensor``."""
    m = make_model(model, sensor=sensor)
    return m.input_names, m.measurement_names


@dataclass(frozen=True)
class LogData(Recording):
    """A log (the file ``path``) on its uniform grid: ``t (T,)``, ``u (T, nu)`` inputs, ``z (T, nz)`` measurements
    (NaN missing)."""

    path: str
    filled: int = 0     #: rows inserted for gaps (all measurements missing, input held)


def _read_table(path: str) -> tuple[dict[str, np.ndarray], dict[str, list]]:
    """Columns by name as float arrays (NaN for empty cells) and, for errors, the raw cells (CSV: with lines)."""
    ext = os.path.splitext(path)[1].lower()
    if ext not in FORMATS:
        raise LogError(f"{path}: unknown log format {ext!r}; expected one of {', '.join(FORMATS)}")
    if not os.path.isfile(path):
        raise LogError(f"{path}: no such file")
    if ext == ".csv":
        return _read_csv(path)
    if ext == ".npz":
        try:
            with np.load(path, allow_pickle=False) as data:
                raw = {k: data[k] for k in data.files}
        except Exception as exc:  # noqa: BLE001 - any unreadable file is one clear error
            raise LogError(f"{path}: not a readable .npz file ({type(exc).__name__})") from None
    else:
        try:
            import pyarrow.parquet as pq
        except ImportError:  # pragma: no cover - pyarrow is a dependency
            raise LogError(f"{path}: reading Parquet needs pyarrow (pip install pyarrow)") from None
        import pyarrow as pa

        try:
            schema = pq.read_schema(path)
        except Exception as exc:  # noqa: BLE001
            raise LogError(f"{path}: not a readable Parquet file ({type(exc).__name__})") from None
        _no_duplicates(path, schema.names)
        for f in schema:
            if pa.types.is_nested(f.type) or pa.types.is_dictionary(f.type) or pa.types.is_binary(f.type):
                raise LogError(f"{path}: column {f.name!r} has type {f.type}; a log column holds one number per "
                               "row")
        try:
            table = pq.read_table(path)
        except Exception as exc:  # noqa: BLE001
            raise LogError(f"{path}: not a readable Parquet file ({type(exc).__name__})") from None
        raw = {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}
    cols, cells = {}, {}
    for name, arr in raw.items():
        arr = np.asarray(arr)
        if arr.ndim != 1:
            raise LogError(f"{path}: column {name!r} must be one-dimensional, got shape {arr.shape}")
        if arr.dtype.kind == "c":
            raise LogError(f"{path}: column {name!r} holds complex numbers; a log column holds real numbers")
        cells[name] = list(arr)
        try:
            cols[name] = np.array([np.nan if v is None else v for v in arr], dtype=float)
        except (TypeError, ValueError):
            cols[name] = None          # not numbers: reported with the row when the column is needed
    return cols, cells


def _read_csv(path: str):
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            lines = [(i + 1, ln) for i, ln in enumerate(fh.read().splitlines())]
    except UnicodeDecodeError:
        raise LogError(f"{path}: not a text CSV file") from None
    lines = [(n, ln) for n, ln in lines if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise LogError(f"{path}: empty log (no header line)")
    rows = list(csv.reader([ln for _, ln in lines]))
    header = [h.strip() for h in rows[0]]
    _no_duplicates(path, header)
    cells = {h: [] for h in header}
    lineno = {}
    for (n, _), row in zip(lines[1:], rows[1:]):
        if len(row) != len(header):
            raise LogError(f"{path}: line {n} has {len(row)} cells, the header has {len(header)}")
        for h, v in zip(header, row):
            cells[h].append(v.strip())
    lineno = [n for n, _ in lines[1:]]
    cols = {}
    for h, vals in cells.items():
        out = np.empty(len(vals))
        for i, v in enumerate(vals):
            if v == "" or v.lower() == "nan":
                out[i] = np.nan
                continue
            try:
                out[i] = float(v)
            except ValueError:
                out = None
                break
        cols[h] = out
    cells["__line__"] = lineno
    return cols, cells


def _no_duplicates(path: str, names) -> None:
    """A column named twice: which one a reader would take is arbitrary, so the log is refused."""
    names = list(names)
    dup = next((n for i, n in enumerate(names) if n in names[:i]), None)
    if dup is not None:
        where = [i + 1 for i, n in enumerate(names) if n == dup]
        raise LogError(f"{path}: column {dup!r} appears {len(where)} times (columns {', '.join(map(str, where))}); "
                       "each column must be named once")


def _where(cells, i: int) -> str:
    lines = cells.get("__line__")
    return f"row {i + 1}" + (f" (line {lines[i]})" if lines else "")


def read_log(path: str | os.PathLike, model: str = "four-wheel", sensor: str = "full-state") -> LogData:
    """Read and check a log (see the module docstring); :class:`LogError` naming file, column and row."""
    path = os.fspath(path)
    if model not in MODELS:
        raise LogError(f"unknown model {model!r}; valid models are {list(MODELS)}")
    try:
        inputs, meas = log_columns(model, sensor)
    except ValueError as exc:
        raise LogError(str(exc)) from None
    cols, cells = _read_table(path)
    need = ("t",) + inputs + meas
    missing = [c for c in need if c not in cols]
    if missing:
        raise LogError(f"{path}: missing column(s) {', '.join(missing)} (a {model} log with the {sensor} sensor "
                       f"needs t, {', '.join(inputs)}, {', '.join(meas)})")
    n = len(cols["t"]) if cols["t"] is not None else len(cells["t"])
    if n < 2:
        raise LogError(f"{path}: the log has {n} data row(s); at least 2 are needed")
    for c in need:
        arr = cols[c]
        if arr is None or np.isinf(arr).any():
            i = next(i for i, v in enumerate(cells[c]) if not _is_number_or_empty(v)) if arr is None \
                else int(np.argmax(np.isinf(arr)))
            raise LogError(f"{path}: column {c!r}, {_where(cells, i)}: {_cell(cells[c][i])!r} is not a number")
        if c != "t" and c not in meas and np.isnan(arr).any():
            i = int(np.argmax(np.isnan(arr)))
            raise LogError(f"{path}: column {c!r}, {_where(cells, i)}: an input must be given in every row "
                           "(only measurements may be missing)")
    t = cols["t"]
    if np.isnan(t).any():
        i = int(np.argmax(np.isnan(t)))
        raise LogError(f"{path}: column 't', {_where(cells, i)}: the time is missing")
    d = np.diff(t)
    if (d <= 0).any():
        i = int(np.argmax(d <= 0)) + 1
        raise LogError(f"{path}: column 't', {_where(cells, i)}: time {float(t[i])!r} is not increasing "
                       f"(previous {float(t[i - 1])!r})")
    dt = float(f"{float(np.median(d)):.9g}")          # the logger's step, without the round-off of t
    k = np.rint((t - t[0]) / dt).astype(np.int64)
    off = np.abs((t - t[0]) / dt - k)
    if (off > 0.1).any():
        i = int(np.argmax(off > 0.1))
        raise LogError(f"{path}: column 't', {_where(cells, i)}: time {float(t[i])!r} is off the sampling grid of "
                       f"dt = {dt:g} s (median step) by {off[i]:.2f} steps")
    T = int(k[-1]) + 1
    if T > n:       # gaps: the grid is longer than the log; is it too long for this machine?

        i = int(np.argmax(np.diff(k))) + 1
        try:
            check(log_bytes(model, T), f"{path}: the log on its uniform grid (dt = {dt:g} s, gaps filled; the largest "
                                       f"gap, {float(t[i] - t[i - 1]):g} s, before {_where(cells, i)}) of {T:.3g} rows")
        except RequestTooLarge as exc:
            raise LogError(str(exc)) from None
    u = np.stack([cols[c] for c in inputs], axis=-1)
    z = np.stack([cols[c] for c in meas], axis=-1)
    U, Z = np.empty((T, len(inputs))), np.full((T, len(meas)), np.nan)
    Z[k] = z
    held = np.zeros(T, dtype=np.int64)
    held[k] = np.arange(n)
    held = np.maximum.accumulate(np.where(np.isin(np.arange(T), k), held, 0))
    U[:] = u[held]
    return LogData(model, sensor, dt, t[0] + np.arange(T) * dt, U, Z, path=path, filled=T - n)


def _cell(v):
    """A cell as plain Python (for messages)."""
    return v.item() if isinstance(v, np.generic) else v


def _is_number_or_empty(v) -> bool:
    if v is None or (isinstance(v, str) and (v.strip() == "" or v.strip().lower() == "nan")):
        return True
    try:
        return math.isfinite(float(v)) or math.isnan(float(v))
    except (TypeError, ValueError):
        return False


def write_log(path: str | os.PathLike, t, u, z, model: str = "four-wheel", sensor: str = "full-state",
              extra: Mapping[str, Any] | None = None) -> str:
    """Write ``t (T,)``, ``u (T, nu)``, ``z (T, nz)`` as a log (format from the suffix); ``extra`` columns too."""
    path = os.fspath(path)
    inputs, meas = log_columns(model, sensor)
    cols = {"t": np.asarray(t, float)}
    cols.update({c: np.asarray(u, float)[:, j] for j, c in enumerate(inputs)})
    cols.update({c: np.asarray(z, float)[:, j] for j, c in enumerate(meas)})
    cols.update({k: np.asarray(v, float) for k, v in (extra or {}).items()})
    _write_columns(path, cols)
    return path


def _write_columns(path: str, cols: Mapping[str, np.ndarray]) -> None:
    ext = os.path.splitext(path)[1].lower()
    if ext == ".npz":
        np.savez(path, **cols)
    elif ext == ".parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        pq.write_table(pa.table({k: np.asarray(v) for k, v in cols.items()}), path)
    elif ext == ".csv":
        names = list(cols)
        data = np.stack([np.asarray(cols[n], float) for n in names], axis=-1)
        with open(path, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(names)
            for row in data:
                w.writerow(["" if np.isnan(v) else repr(float(v)) for v in row])
    else:
        raise ValueError(f"{path}: unknown format {ext!r}; expected one of {', '.join(FORMATS)}")


@dataclass(frozen=True)
class LogResult:
    """An estimator run on a log. Time series ``(T,)`` / ``(T, k)`` / ``(T, nx)``; ``final`` etc. by name."""

    log: LogData
    estimator: str
    param_names: tuple
    t: np.ndarray
    theta: np.ndarray
    theta_std: np.ndarray
    x: np.ndarray
    x_std: np.ndarray
    nis: np.ndarray
    estimate: Any = field(repr=False)
    crlb_std: dict | None = None
    inconsistent_steps: int = 0
    latency: dict | None = None     #: the input delay used (s) and, when estimated, its profile
    backend: str = "numpy"          #: the backend that ran (a full-layout model: the numpy reference)
    tyre: str = "linear"            #: the estimator's tyre law

    def summary(self) -> dict:
        """The JSON object of ``vehicle-estimation estimate --json``."""
        h = self.estimate.health
        return {
            "model": self.log.model, "sensor": self.log.sensor, "estimator": self.estimator, "log": self.log.path,
            "tyre": self.tyre, "backend": self.backend,
            "steps": int(self.t.shape[0] - 1), "dt": self.log.dt, "gap_rows_filled": int(self.log.filled),
            "final": {n: float(self.theta[-1, i]) for i, n in enumerate(self.param_names)},
            "final_std": {n: float(self.theta_std[-1, i]) for i, n in enumerate(self.param_names)},
            "crlb_std": self.crlb_std,
            "diverged": bool(h.diverged[0]), "divergence_reasons": h.reasons(0),
            "inconsistent": bool(h.inconsistent[0]),
            "nis_mean": None if not np.isfinite(h.nis_mean[0]) else float(h.nis_mean[0]),
            "inconsistent_fraction": float(self.inconsistent_steps / max(self.t.shape[0] - 1, 1)),
            "missing": int(h.missing[0]), "rejected": int(h.rejected[0]),
            **innovation_fields(h, 0),
            **(self.latency or {"latency_s": 0.0}),
        }

    def write(self, path: str | os.PathLike) -> str:
        """The time series of the estimates and their std (CSV, Parquet or NPZ by suffix)."""
        path = os.fspath(path)
        cols = {"t": self.t}
        for i, n in enumerate(self.param_names):
            cols[n] = self.theta[:, i]
            cols[f"{n}_std"] = self.theta_std[:, i]
        for i, n in enumerate(self.estimate.state_names):
            cols[n] = self.x[:, i]
            cols[f"{n}_std"] = self.x_std[:, i]
        cols["nis"] = self.nis
        _write_columns(path, cols)
        return path


def _initial_state(model, z0, R):
    """Row 0's measurement as the initial state where the sensor measures a state channel directly."""
    x0 = np.array(INITIAL_STATE[model.name], dtype=float)
    sd = np.ones(model.nx)
    r = np.sqrt(np.diag(R))
    for j, name in enumerate(model.measurement_names):
        if name in model.state_names and np.isfinite(z0[j]):
            i = model.state_names.index(name)
            x0[i], sd[i] = z0[j], r[j]
    if model.name == "four-wheel" and "vy" not in model.measurement_names:
        x0[1] = 0.0
    return x0, sd


def estimate_log(log: LogData | str | os.PathLike, model: str = "four-wheel", sensor: str = "full-state",
                 estimator: str = "dukf", init: Mapping | None = None, known: Mapping | None = None,
                 estimate: Sequence[str] | None = None, theta_std0=None, seed: int = 0, crlb: bool = True,
                 latency: float | str = 0.0, **est_kwargs) -> LogResult:
    """Run ``estimator`` on a log (a path or a :class:`LogData`); ``init`` the parameter guess (default the
    default vehicle), ``known`` what the estimator is told (forms of :class:`estimators.core.base.Estimator`,
    ``(mean, std)`` for an uncertainty), ``est_kwargs`` the estimator's other settings (noise levels ...).
    With ``crlb`` the Cramér-Rao bound is computed along the estimated trajectory at the final estimate.
    ``latency``: the inputs' delay in seconds (the vehicle moved under the input logged that long before;
    :func:`estimators.analysis.latency.shift_inputs`) or ``"auto"``: the delay of the 0-200 ms grid with the largest
    marginal log-likelihood (:func:`latency_profile`), then the estimate at it."""
    data = log if isinstance(log, LogData) else read_log(log, model, sensor)
    lat = None
    if isinstance(latency, str):
        if latency != "auto":
            raise ValueError(f"latency must be seconds or 'auto', got {latency!r}")
        prof = latency_profile(data, estimator, init=init, known=known, estimate=estimate, theta_std0=theta_std0,
                               seed=seed, **est_kwargs)
        lat = prof.summary()
        latency = prof.best
    d = latency_steps(float(latency), data.dt)
    lat = {**(lat or {}), "latency_s": float(latency)}
    if d:
        data = dataclasses.replace(data, u=shift_inputs(data.u, d))
    est = estimators.make(estimator, model=data.model, sensor=data.sensor, dt=data.dt, estimate=estimate,
                          known=known, batch_size=1, **est_kwargs)
    x0, sd0 = _initial_state(est.model, data.z[0], est.R[0])
    e = est.reset(x0=x0, x_std0=sd0, theta0=init, theta_std0=theta_std0, seed=seed)
    T = data.t.shape[0]
    k = len(est.param_names)
    th, thsd = np.empty((T, k)), np.empty((T, k))
    xs, xsd, nis = np.empty((T, est.model.nx)), np.empty((T, est.model.nx)), np.zeros(T)
    th[0], thsd[0], xs[0], xsd[0] = e.theta[0], np.sqrt(np.diag(e.theta_cov[0])), e.x[0], e.x_std[0]
    incons = 0
    for i in range(1, T):
        e = est.step(data.u[i - 1][None], data.z[i][None])
        th[i], thsd[i], xs[i], xsd[i], nis[i] = e.theta[0], np.sqrt(np.diag(e.theta_cov[0])), e.x[0], e.x_std[0], \
            e.health.nis[0]
        incons += int(e.health.inconsistent[0])
    bound = _crlb_along(est, data, xs, e) if crlb else None
    return LogResult(data, estimator, est.param_names, data.t, th, thsd, xs, xsd, nis, e, bound, incons, lat,
                     est.backend, est.model.tyre)


def compare_tyres(log: LogData | str | os.PathLike, model: str = "four-wheel", sensor: str = "full-state",
                  estimate: Sequence[str] | None = None, init: Mapping | None = None, **kwargs) -> dict:
    """Linear and Magic-Formula tyres on the same log (:func:`estimate_log` twice, the same settings; the linear
    filter estimates the same names without ``mu``, which it has not): both results, their marginal
    log-likelihoods and which the data prefer (the larger; the Magic-Formula model has ``mu`` more, so a gain
    below about 1 is no evidence: see the docs). Returns ``{"linear": LogResult, "magic-formula": LogResult,
    "log_likelihood": {tyre: ll}, "preferred": tyre, "gain": ll_mf - ll_lin}``."""
    data = log if isinstance(log, LogData) else read_log(log, model, sensor)
    names = tuple(estimate) if estimate is not None else ("m", "Cx", "Cy", "mu")
    out: dict = {}
    for tyre in ("linear", "magic-formula"):
        nm = tuple(n for n in names if tyre == "magic-formula" or n != "mu")
        ini = None if init is None else {n: v for n, v in init.items() if n in nm}
        out[tyre] = estimate_log(data, estimate=nm, init=ini, tyre=tyre, layout="full", **kwargs)
    ll = {t: float(out[t].estimate.log_likelihood[0]) for t in ("linear", "magic-formula")}
    out["log_likelihood"] = ll
    out["preferred"] = max(ll, key=lambda t: (np.nan_to_num(ll[t], nan=-np.inf), t == "linear"))
    out["gain"] = ll["magic-formula"] - ll["linear"]
    return out


def _crlb_along(est, data: LogData, xs, e) -> dict | None:
    """CRLB std by name along the estimated trajectory at the final estimate (``None`` where unidentifiable,
    or all ``None`` if the estimated trajectory leaves the model's domain)."""
    theta = est.full_theta(est.phi_of(e.theta))[0]
    names = est.param_names
    obs = np.isfinite(data.z[1:])
    try:
        res = fisher_information(est.model, data.u[:-1, None], xs[0], theta, names,
                                 np.sqrt(np.diag(est.R[0])), np.sqrt(np.diag(est.Q[0])),
                                 x=xs[1:, None], observed=obs[:, None], covariance_terms=False)
    except ValueError:
        return {n: None for n in names}
    info = np.array(res.info)
    for j, n in enumerate(names):          # uncertain known parameters: add their prior information
        if n in est.considered:
            info[:, j, j] += 1.0 / float(est._uncertain[n][1][0]) ** 2
    cov, ident = crlb_from_info(info)
    sd = np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1))[0]
    return {n: (float(sd[j]) if ident[0, j] and np.isfinite(sd[j]) else None) for j, n in enumerate(names)}


def latency_profile(data, estimator: str = "dukf", init=None, known=None, estimate=None, theta_std0=None,
                    delays=None, seed: int = 0, **est_kwargs) -> LatencyProfile:
    """The log-likelihood of the log ``data`` (:class:`estimators.analysis.logs.LogData`) at every delay of
    ``delays`` (s; default 0 to :data:`MAX_AUTO_LATENCY` in steps of ``dt``): one batch of ``len(delays)`` filters,
    each on the inputs shifted by its delay, started as :func:`estimate_log` starts one (see
    :mod:`estimators.analysis.latency`)."""
    if delays is None:
        delays = latency_grid(data.dt)
    delays = np.asarray(delays, dtype=float)
    steps = [latency_steps(float(d), data.dt) for d in delays]
    G = len(steps)
    est = estimators.make(estimator, model=data.model, sensor=data.sensor, dt=data.dt, estimate=estimate,
                          known=known, batch_size=G, **est_kwargs)
    x0, sd0 = _initial_state(est.model, data.z[0], est.R[0])
    est.reset(x0=x0, x_std0=sd0, theta0=init, theta_std0=theta_std0, seed=seed)
    u = np.stack([shift_inputs(data.u, s)[:-1] for s in steps], axis=1)          # (T - 1, G, nu)
    z = np.ascontiguousarray(np.broadcast_to(data.z[1:, None, :], (data.z.shape[0] - 1, G, data.z.shape[1])))
    seq = est.filter(u, z)
    h = seq.at(seq.t.shape[0] - 1).health
    return LatencyProfile(delays, np.asarray(h.log_likelihood, float), np.asarray(h.rejected))
