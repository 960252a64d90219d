"""What one sweep task costs a fresh worker process in memory (part (e) of ``vehicle-estimation bench``).

Run in a fresh (spawned) process: this module imports what a sweep's worker imports (and nothing else of
the benchmark), so that the RSS after the imports is the worker's baseline.
"""

from __future__ import annotations

from ..sweep.execute import run_task
from ..sweep.store import row_schema  # noqa: F401  (the worker's imports, before the baseline)

__all__ = ["proc_status_mb", "task_memory"]


def proc_status_mb(field: str) -> float:
    """``VmRSS`` / ``VmHWM`` of this process from ``/proc/self/status`` in MB (Linux; NaN elsewhere). ``VmHWM``
    is the peak of this process image (``getrusage``'s maxrss would include the parent's at fork)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith(field + ":"):
                    return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def task_memory(task) -> tuple[float, float]:
    """In a fresh worker process: ``(RSS after the imports, peak RSS after running the task)``, MB."""
    before = proc_status_mb("VmRSS")
    res = run_task(task)
    if res.n_failed:
        raise RuntimeError(f"memory benchmark: {res.n_failed} runs failed")
    return before, proc_status_mb("VmHWM")
