"""How big a request is: the one home of the size estimates every entry point checks before it starts.

Each function returns a generous estimate of the bytes a piece of work needs (measured on this project's
machine, then rounded up: the numbers below are upper bounds of what the code allocates, not guesses of
the average), and :func:`check` refuses what cannot fit in this machine's memory
(:func:`vehicle_env.limits.check_memory`): one :class:`RequestTooLarge` line (a ``ValueError``) stating
the size and the limit, raised before anything is allocated or written. Callers name the argument:

    check(run_bytes("four-wheel", steps, runs=B), f"--duration {d:g}: a {steps:.3g}-step four-wheel run")

Sizes (``steps``: time steps of a run; ``runs``: runs simulated or filtered together):

* :func:`run_bytes`: a simulation and its estimation with the recorded traces
  (:mod:`estimators.analysis.runs`): per step and run the inputs, measurements, states, the estimate's
  mean and covariance and the health (measured 250 B per run-step at B = 64, 2.3 kB per step at B = 1,
  where the per-step estimate objects dominate);
* :func:`estimator_bytes`: the belief and work arrays of one batched estimator (particles included);
* :func:`log_bytes`: a measured log on its uniform grid and the estimation along it;
* :func:`plan_bytes`: a sweep's planned runs (measured 520 B per run at the peak of the planning).
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path
from typing import Sequence

from vehicle_env.errors import VehicleEstimationError
from vehicle_env.limits import RequestTooLarge, check_memory, format_bytes, memory_limit
from vehicle_env.models import make_model

from .registry import get

__all__ = ["RequestTooLarge", "check", "run_bytes", "estimator_bytes", "batch_bytes", "log_bytes", "plan_bytes",
           "steps_of", "particles_of", "check_time", "format_bytes", "memory_limit", "PLAN_BYTES_PER_RUN",
           "MAX_RUN_STEPS_PER_S", "OutputError", "check_output_file", "check_output_dir"]

#: bytes per planned run of a sweep (520 B measured at the planning's peak, with the run ids)
PLAN_BYTES_PER_RUN = 1024
#: an upper bound of the speed of any run-step (a model step and an estimator step of one run) on one core: the
#: fastest measured is about 2e5 per second (``bench``: dukf at B = 1024), so work / this rate is a lower bound of
#: the CPU time a request takes
MAX_RUN_STEPS_PER_S = 1e7
#: bytes per time step whatever the batch (the per-step estimate and health objects of a recorded run)
_STEP_BYTES = 3072


def check(n_bytes: float, what: str, remedy: str = "") -> None:
    """Refuse ``what`` when ``n_bytes`` exceed this machine's memory (see :func:`vehicle_env.limits.check_memory`)."""
    check_memory(n_bytes, what, remedy)


def check_time(run_steps: float, what: str, limit_s: float, limit_what: str) -> None:
    """Refuse ``run_steps`` of work that cannot finish within ``limit_s`` CPU seconds even at
    :data:`MAX_RUN_STEPS_PER_S` (a lower bound of the time it takes): :class:`RequestTooLarge`."""
    need = float(run_steps) / MAX_RUN_STEPS_PER_S
    if not (need <= limit_s):
        raise RequestTooLarge(f"{what} is {float(run_steps):.3g} run-steps, at least {need:.3g} CPU s even at "
                              f"{MAX_RUN_STEPS_PER_S:.0e} run-steps/s, more than {limit_what}")


def steps_of(duration: float, dt: float) -> float:
    """Time steps of ``duration`` seconds at ``dt`` (a float: a request may be astronomically long)."""
    steps = float(duration) / float(dt)
    return float(round(steps)) if math.isfinite(steps) else math.inf


def _dims(model: str) -> tuple[int, int, int]:
    m = make_model(model)
    return m.nx, m.nu, m.nz


def run_bytes(model: str, steps: float, runs: float = 1, k: int = 3) -> float:
    """A simulation of ``runs`` runs of ``steps`` steps and its estimation with ``k`` parameters, recorded."""
    nx, nu, nz = _dims(model)
    per_run_step = 8 * (2 * nu + nz + 6 * nx + 4 * k + 16)
    return float(steps) * (_STEP_BYTES + 8 * (4 * nu + 16) + float(runs) * per_run_step)


def estimator_bytes(model: str, batch: float, k: int = 3, particles: int = 0, window: int = 100) -> float:
    """The belief and work arrays of one estimator of ``batch`` runs (sigma points and Jacobians of the
    augmented ``nx + k`` state; for a particle filter ``particles`` per run, each with its state, weights and
    the work arrays of its step), plus the health monitor's NIS window of ``window`` steps and its whiteness
    window (at most 1000 steps: the ring, the packed copies of the compiled backend)."""
    nx, nu, nz = _dims(model)
    n = nx + k
    per_run = 8 * (40 * n * n + 2 * float(window) * (nz + 1)) + 4096       # + the run's random stream
    per_run += 8 * 4 * 1000 * nz
    if particles:
        per_run += 8 * int(particles) * (20 * (k + nx) + 8)
    return float(batch) * per_run


def particles_of(estimator: str, options: dict | None = None) -> int:
    """Particles per run of the registered ``estimator`` with ``options`` (its ``num_particles`` option, else
    the default of its options, :meth:`~estimators.core.base.Estimator.defaults`; 0 for an estimator without
    particles)."""
    if options and "num_particles" in options:
        return int(options["num_particles"])
    defaults = getattr(get(estimator), "defaults", None)
    return int(getattr(defaults(), "num_particles", 0)) if callable(defaults) else 0


def batch_bytes(model: str, steps: float, runs: float, k: int = 3, particles: int = 0) -> float:
    """A batch of ``runs`` runs of ``steps`` steps: the recorded simulation and estimation (:func:`run_bytes`)
    and the estimator's arrays (:func:`estimator_bytes`)."""
    return run_bytes(model, steps, runs, k) + estimator_bytes(model, runs, k, particles)


def log_bytes(model: str, rows: float, k: int = 3) -> float:
    """A log of ``rows`` rows on its uniform grid (gaps filled) and the estimation along it (time series,
    the Cramér-Rao bound's sensitivities)."""
    nx, nu, nz = _dims(model)
    return float(rows) * (_STEP_BYTES + 8 * (4 * (nu + nz) + 4 * nx + 2 * k + nx * k * 4 + k * k + 8))


def plan_bytes(runs: float) -> float:
    """The planned runs of a sweep (held by the process that plans it)."""
    return float(runs) * PLAN_BYTES_PER_RUN


# ------------------------------------------------------------------------------------------ outputs
class OutputError(VehicleEstimationError):
    """An output path that cannot be written: the message names the option and the path."""


def _probe(folder: Path, option: str, value: str) -> None:
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".vehicle-estimation-probe-"):
            pass
    except OSError as exc:
        raise OutputError(f"{option} {value!r}: cannot write in {str(folder)!r} ({exc.strerror or exc})") from None


def check_output_file(path, option: str, suffixes: Sequence[str] = ()) -> Path:
    """Check, before any work, that the file ``path`` can be written: the suffix is one of ``suffixes``, it is
    not a folder, its folder exists and takes a file (tried, not guessed from permissions: root passes
    ``os.access``); nothing is left behind. :class:`OutputError` naming ``option`` otherwise."""
    p = Path(path)
    if suffixes and p.suffix.lower() not in suffixes:
        raise OutputError(f"{option}: expected a {' or '.join(suffixes)} path, got {str(path)!r}")
    if p.is_dir():
        raise OutputError(f"{option} {str(path)!r} is a folder, not a file")
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.is_dir():
        raise OutputError(f"{option} {str(path)!r}: folder {str(folder)!r} does not exist")
    if p.exists() and not os.access(p, os.W_OK):
        raise OutputError(f"{option} {str(path)!r}: the file is not writable")
    _probe(folder, option, str(path))
    return p


def check_output_dir(path, option: str) -> Path:
    """Check, before any work, that the folder ``path`` exists and takes files, or can be created (its nearest
    existing ancestor is a folder that takes files); nothing is created. :class:`OutputError` otherwise."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputError(f"{option} {str(path)!r} exists and is not a folder")
    existing = p
    while not existing.exists():
        if existing.parent == existing:
            break
        existing = existing.parent
    if not existing.is_dir():
        raise OutputError(f"{option} {str(path)!r}: {str(existing)!r} is not a folder")
    _probe(existing, option, str(path))
    return p
