"""Recorded profiles on disk: NPZ and CSV, both readable and writable.

NPZ layout: arrays ``t (T,)``, ``u (T, nu)``, ``initial_state (nx,)``, one array
``signal__<name> (T,)`` per extra signal, and ``metadata``: a 0-d string array
holding JSON ``{"name", "model", "dt", "input_names", "metadata": {...}}``.

CSV layout: a first comment line ``# vehicle-estimation-profile <json>`` (same
JSON, plus ``"initial_state"``), then a header row ``t,<input names>,<signal
names>`` and one row per sample. A CSV written by someone else may omit the
comment line: the model is then inferred from the columns (``delta,a`` ->
kinematic; ``s_FL,s_FR,s_RL,s_RR,delta`` -> four-wheel), the initial state is the
model's default (kinematic: speed from a ``v`` column if present) and the time
column must be uniformly spaced. Extra columns (e.g. ``x,y,psi,v``) become signals.
Blank lines, lines starting with ``#`` and trailing ``# ...`` comments are ignored.

A file that cannot be read as a profile raises ``ValueError`` with one line
naming the file and what is wrong (:func:`load_profile`).
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from ..defaults import INITIAL_STATE
from .base import MODEL_INPUTS, Profile

MAGIC = "# vehicle-estimation-profile "
_SIG = "signal__"


def _header(profile: Profile) -> dict:
    return {"name": profile.name, "model": profile.model, "dt": profile.dt,
            "input_names": list(profile.input_names), "initial_state": profile.initial_state.tolist(),
            "metadata": dict(profile.metadata)}


def save_profile(profile: Profile, path) -> Path:
    """Write ``profile`` to ``path`` (``.npz`` or ``.csv``, by suffix). Returns the path."""
    path = Path(path)
    suffix = path.suffix.lower()
    head = _header(profile)
    if suffix == ".npz":
        arrays = {"t": profile.t, "u": profile.u, "initial_state": profile.initial_state,
                  "metadata": np.array(json.dumps(head, sort_keys=True))}
        arrays.update({_SIG + k: v for k, v in profile.signals.items()})
        with open(path, "wb") as fh:
            np.savez(fh, **arrays)
        return path
    if suffix == ".csv":
        names = list(profile.signals)
        cols = ["t", *profile.input_names, *names]
        data = np.column_stack([profile.t, profile.u, *[profile.signals[k] for k in names]]) if names else \
            np.column_stack([profile.t, profile.u])
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(MAGIC + json.dumps(head, sort_keys=True) + "\n")
            fh.write(",".join(cols) + "\n")
            np.savetxt(fh, data, delimiter=",", fmt="%.17g")
        return path
    raise ValueError(f"cannot write profile file {str(path)!r}: the suffix must be .npz or .csv")


def _uniform_dt(t: np.ndarray, where: str) -> float:
    if t.size == 1:
        raise ValueError(f"{where}: needs at least 2 samples to know its time step")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"{where}: the time column has a non-finite value at sample {int(np.argmin(np.isfinite(t)))}")
    d = np.diff(t)
    dt = float(np.median(d))
    if not (dt > 0 and np.allclose(d, dt, rtol=1e-6, atol=1e-9)):
        raise ValueError(f"{where}: the time column must be uniformly spaced and increasing "
                         f"(steps between {d.min():g} and {d.max():g} s)")
    if abs(t[0]) > 1e-9 * max(1.0, dt):
        raise ValueError(f"{where}: the time column must start at 0, got {t[0]:g}")
    return dt


def load_profile(path) -> Profile:
    """Read a profile written by :func:`save_profile` (or a plain CSV, see the module docstring).

    Anything that is not a readable profile (a missing file, a binary or non-CSV text file named ``.csv``, an
    empty, ragged or non-numeric CSV, a file named ``.npz`` that is no NPZ archive or lacks the profile's
    arrays, metadata that is not JSON) raises ``ValueError`` with one line naming the file and what is wrong.
    """
    path = Path(path)
    where = f"profile file {str(path)!r}"
    if not path.exists():
        raise ValueError(f"{where} does not exist")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return _load_npz(path, where)
    if suffix == ".csv":
        return _load_csv(path, where)
    raise ValueError(f"cannot read {where}: the suffix must be .npz or .csv")


def _json_header(text: str, where: str) -> dict:
    try:
        head = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"{where}: its metadata is not valid JSON ({e.msg} at character {e.pos})") from None
    if not isinstance(head, dict):
        raise ValueError(f"{where}: its metadata must be a JSON object, got {type(head).__name__}")
    missing = [k for k in _HEADER_KEYS if k not in head]
    if missing:
        raise ValueError(f"{where}: its metadata lacks {missing}")
    if not isinstance(head["model"], str) or head["model"] not in MODEL_INPUTS:
        raise ValueError(f"{where}: unknown model {head['model']!r} in its metadata; valid models are "
                         f"{list(MODEL_INPUTS)}")
    return head


def _profile(where: str, *args) -> Profile:
    """``Profile(*args)``, its ``ValueError`` prefixed with the file."""
    try:
        return Profile(*args)
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None


#: keys of the JSON header of a file written by :func:`save_profile`
_HEADER_KEYS = ("name", "model", "dt", "metadata")
_NPZ_ARRAYS = ("u", "initial_state", "metadata")
#: what np.load and reading a member of a damaged or foreign archive raise
_NPZ_ERRORS = (ValueError, OSError, EOFError, zipfile.BadZipFile)


def _load_npz(path: Path, where: str) -> Profile:
    # our own file handle: np.load leaves the file it opened unclosed when the archive is damaged
    with open(path, "rb") as fh:
        try:
            archive = np.load(fh, allow_pickle=False)
        except _NPZ_ERRORS:
            raise ValueError(f"{where} is not an NPZ archive (a .npz profile is a zip of arrays written by "
                             "save_profile)") from None
        if not isinstance(archive, np.lib.npyio.NpzFile):
            raise ValueError(f"{where} holds a single array, not an NPZ archive of a profile's arrays")
        with archive:
            missing = [k for k in _NPZ_ARRAYS if k not in archive.files]
            if missing:
                raise ValueError(f"{where} is not a vehicle-estimation profile: it lacks the array(s) {missing} "
                                 f"(it has {archive.files})")
            try:
                arrays = {k: archive[k] for k in archive.files}
            except _NPZ_ERRORS as e:
                raise ValueError(f"{where}: an array cannot be read ({type(e).__name__}: damaged archive or "
                                 "an object array)") from None
    cplx = [k for k, v in arrays.items() if v.dtype.kind == "c"]
    if cplx:
        raise ValueError(f"{where}: the array {cplx[0]!r} holds complex numbers; a profile holds real numbers")
    meta = arrays["metadata"]
    if meta.shape != () or meta.dtype.kind != "U":
        raise ValueError(f"{where}: the 'metadata' array must be one JSON string, got dtype {meta.dtype} "
                         f"and shape {meta.shape}")
    head = _json_header(str(meta), where)
    signals = {k[len(_SIG):]: v for k, v in arrays.items() if k.startswith(_SIG)}
    return _profile(where, head["name"], head["model"], arrays["u"], head["dt"], arrays["initial_state"],
                    head["metadata"], signals)


def _load_csv(path: Path, where: str) -> Profile:
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{where} is not a text file (a .csv profile is comma-separated UTF-8 text)") from None
    except OSError as e:
        raise ValueError(f"cannot read {where}: {e.strerror}") from None
    lines = text.splitlines()
    head = None
    if lines and lines[0].startswith(MAGIC):
        head = _json_header(lines[0][len(MAGIC):], where)
        if "initial_state" not in head:
            raise ValueError(f"{where}: its metadata lacks ['initial_state']")
    # (line number, content) of the rows: blank lines, comment lines and trailing "# ..." comments dropped
    rows = [(n, line.split("#", 1)[0]) for n, line in enumerate(lines, start=1)]
    rows = [(n, line) for n, line in rows if line.strip()]
    if not rows:
        raise ValueError(f"{where} is empty: a .csv profile needs a header row (e.g. 't,delta,a') and data rows")
    n_head, header = rows[0]
    cols = [c.strip() for c in header.split(",")]
    if "t" not in cols:
        raise ValueError(f"{where} is not a profile CSV: its header row (line {n_head}) {_short(header)!r} has no "
                         "time column 't' (expected e.g. 't,delta,a' or 't,s_FL,s_FR,s_RL,s_RR,delta')")
    dup = sorted({c for c in cols if cols.count(c) > 1})
    if dup:
        raise ValueError(f"{where}: the header row (line {n_head}) repeats the column(s) {dup}")
    if head is not None:
        model = head["model"]
    else:
        model = next((m for m in ("four-wheel", "kinematic") if all(c in cols for c in MODEL_INPUTS[m])), None)
        if model is None:
            raise ValueError(f"{where}: columns {cols} contain neither the kinematic inputs "
                             f"{list(MODEL_INPUTS['kinematic'])} nor the four-wheel inputs "
                             f"{list(MODEL_INPUTS['four-wheel'])}")
    names = MODEL_INPUTS[model]
    missing = [c for c in names if c not in cols]
    if missing:
        raise ValueError(f"{where}: missing input columns {missing} for the {model} model")
    data = _numbers(rows[1:], cols, where)
    col = {c: data[:, i] for i, c in enumerate(cols)}
    dt = _uniform_dt(col["t"], where)
    u = np.column_stack([col[c] for c in names])
    signals = {c: col[c] for c in cols if c != "t" and c not in names}
    if head is not None:
        return _profile(where, head["name"], model, u, head["dt"], head["initial_state"], head["metadata"], signals)
    x0 = np.array(INITIAL_STATE[model], dtype=float)
    if model == "kinematic":
        for i, c in enumerate(("x", "y", "psi", "v")):
            if c in col:
                x0[i] = col[c][0]
    elif "v" in col:
        x0[0] = col["v"][0]
    return _profile(where, str(path), model, u, dt, x0, {"source": "file", "file": str(path)}, signals)


def _short(text: str, n: int = 60) -> str:
    return text if len(text) <= n else text[:n] + "..."


def _numbers(rows: list[tuple[int, str]], cols: list[str], where: str) -> np.ndarray:
    """The data rows as a float array ``(T, len(cols))``; ``ValueError`` naming the line and the column of the
    first cell that is not a number, or the first row of another length."""
    if not rows:
        raise ValueError(f"{where} has a header row but no data rows")
    cells = [line.split(",") for _, line in rows]
    try:
        return np.array(cells, dtype=float)                   # the common case: one conversion
    except ValueError:
        pass                                                  # ragged or not numeric: find the first offender
    data = np.empty((len(rows), len(cols)))
    for r, ((n, _), row) in enumerate(zip(rows, cells)):
        if len(row) != len(cols):
            raise ValueError(f"{where}, line {n}: {len(row)} values for the {len(cols)} columns {cols} (rows of "
                             "different lengths)")
        for j, cell in enumerate(row):
            try:
                data[r, j] = float(cell)
            except ValueError:
                raise ValueError(f"{where}, line {n}, column {cols[j]!r}: {_short(cell.strip())!r} is not a "
                                 "number") from None
    return data
