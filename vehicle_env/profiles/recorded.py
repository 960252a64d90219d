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
"""

from __future__ import annotations

import json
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


def _uniform_dt(t: np.ndarray, path) -> float:
    if t.ndim != 1 or t.size < 1:
        raise ValueError(f"profile file {str(path)!r}: the time column is empty")
    if t.size == 1:
        raise ValueError(f"profile file {str(path)!r}: needs at least 2 samples to know its time step")
    d = np.diff(t)
    dt = float(np.median(d))
    if not (dt > 0 and np.allclose(d, dt, rtol=1e-6, atol=1e-9)):
        raise ValueError(f"profile file {str(path)!r}: the time column must be uniformly spaced and increasing "
                         f"(steps between {d.min():g} and {d.max():g} s)")
    if abs(t[0]) > 1e-9 * max(1.0, dt):
        raise ValueError(f"profile file {str(path)!r}: the time column must start at 0, got {t[0]:g}")
    return dt


def load_profile(path) -> Profile:
    """Read a profile written by :func:`save_profile` (or a plain CSV, see the module docstring)."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"profile file {str(path)!r} does not exist")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        with np.load(path, allow_pickle=False) as f:
            if "metadata" not in f or "u" not in f:
                raise ValueError(f"profile file {str(path)!r} is not a vehicle-estimation profile (no 'u'/'metadata')")
            head = json.loads(str(f["metadata"]))
            signals = {k[len(_SIG):]: f[k] for k in f.files if k.startswith(_SIG)}
            return Profile(head["name"], head["model"], f["u"], head["dt"], f["initial_state"], head["metadata"],
                           signals)
    if suffix == ".csv":
        with open(path, encoding="utf-8") as fh:
            first = fh.readline()
            head = json.loads(first[len(MAGIC):]) if first.startswith(MAGIC) else None
            cols_line = fh.readline() if head is not None else first
        cols = [c.strip() for c in cols_line.strip().split(",")]
        data = np.loadtxt(path, delimiter=",", comments="#", skiprows=2 if head is not None else 1, ndmin=2)
        if data.shape[1] != len(cols):
            raise ValueError(f"profile file {str(path)!r}: {data.shape[1]} columns of data for {len(cols)} names")
        col = {c: data[:, i] for i, c in enumerate(cols)}
        if "t" not in col:
            raise ValueError(f"profile file {str(path)!r}: no time column 't' (columns: {cols})")
        if head is not None:
            model = head["model"]
        else:
            model = next((m for m in ("four-wheel", "kinematic") if all(c in col for c in MODEL_INPUTS[m])), None)
            if model is None:
                raise ValueError(f"profile file {str(path)!r}: columns {cols} contain neither the kinematic inputs "
                                 f"{list(MODEL_INPUTS['kinematic'])} nor the four-wheel inputs "
                                 f"{list(MODEL_INPUTS['four-wheel'])}")
        names = MODEL_INPUTS[model]
        missing = [c for c in names if c not in col]
        if missing:
            raise ValueError(f"profile file {str(path)!r}: missing input columns {missing} for the {model} model")
        dt = _uniform_dt(col["t"], path)
        u = np.column_stack([col[c] for c in names])
        signals = {c: col[c] for c in cols if c != "t" and c not in names}
        if head is not None:
            return Profile(head["name"], model, u, head["dt"], head["initial_state"], head["metadata"], signals)
        x0 = np.array(INITIAL_STATE[model], dtype=float)
        if model == "kinematic":
            for i, c in enumerate(("x", "y", "psi", "v")):
                if c in col:
                    x0[i] = col[c][0]
        elif "v" in col:
            x0[0] = col["v"][0]
        return Profile(str(path), model, u, dt, x0, {"source": "file", "file": str(path)}, signals)
    raise ValueError(f"cannot read profile file {str(path)!r}: the suffix must be .npz or .csv")
