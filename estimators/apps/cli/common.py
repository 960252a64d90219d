"""What the subcommands share: the usage error, and checks that run before any work starts.

The contract of every subcommand: an invalid argument exits with status 2 and ONE
line on stderr naming the option (or file) and the value, nothing is written and
no traceback or warning is shown; and everything that can be checked is checked
before a long run starts (output locations included).
"""

from __future__ import annotations

import datetime
import json
import math
import os
import platform
import shlex
import subprocess
import sys
import warnings
import zipfile
from importlib import metadata
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from estimators.core.arguments import ArgumentError, names_arg
from estimators.core.limits import OutputError, RequestTooLarge, check, check_output_dir, check_output_file
from vehicle_env.errors import VehicleEstimationError


class UsageError(VehicleEstimationError):
    """An invalid argument: exit status 2, one line on stderr."""


def fail(command: str, exc: Exception | str) -> int:
    """Print the one-line error of ``command`` and return the exit status 2."""
    text = " ".join(str(exc).split())   # one line, whatever the message held
    print(f"vehicle-estimation {command}: error: {text}", file=sys.stderr)
    return 2


def names_list(text: str | None, option: str, valid: Sequence[str], what: str = "name") -> tuple[str, ...] | None:
    """``"a,b"`` -> ``("a", "b")`` by the API's rule (:func:`estimators.core.arguments.names_arg`: every name valid,
    none empty, none twice), as a :class:`UsageError`; ``None`` stays ``None`` (default)."""
    if text is None:
        return None
    try:
        return names_arg(tuple(s.strip() for s in text.split(",")), valid, option, what, given=text)
    except ArgumentError as exc:
        raise UsageError(str(exc)) from None


def writable_file(path: str, option: str, suffixes: Sequence[str] = ()) -> Path:
    """Check that ``path`` can be written (its folder exists and takes a file); nothing is left behind
    (:func:`estimators.core.limits.check_output_file`, as a :class:`UsageError`)."""
    try:
        return check_output_file(path, option, suffixes)
    except OutputError as exc:
        raise UsageError(str(exc)) from None


def writable_dir(path: str, option: str) -> Path:
    """Check that the folder ``path`` exists and takes files, or can be created; nothing is created
    (:func:`estimators.core.limits.check_output_dir`, as a :class:`UsageError`)."""
    try:
        return check_output_dir(path, option)
    except OutputError as exc:
        raise UsageError(str(exc)) from None


#: what loading a profile file can raise besides ValueError (numpy / zipfile / json / a missing key)
FILE_ERRORS = (ValueError, OSError, KeyError, TypeError, EOFError, zipfile.BadZipFile)


def build_profile(make: Callable, name: str, option: str = "--profile", blame: Callable | None = None):
    """``make()`` builds a profile; an error becomes one :class:`UsageError` line naming ``option`` and ``name``.

    Floating-point warnings (numpy's RuntimeWarnings) while building are errors (a profile with non-finite inputs is never used), and
    any other warning is returned for the caller to report: ``(profile, [warning messages])``. ``blame``:
    called with the error when building failed; it may raise a more precise :class:`UsageError` (e.g. blaming
    the vehicle rather than the profile).
    """
    is_file = str(name).lower().endswith((".csv", ".npz"))
    errors = FILE_ERRORS if is_file else (ValueError,)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        warnings.simplefilter("error", RuntimeWarning)
        try:
            prof = make()
        except (*errors, RuntimeWarning) as exc:
            if blame is not None:
                blame(exc)
            msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            if isinstance(exc, RuntimeWarning):
                msg = f"the profile's inputs are not finite ({msg})"
            where = "" if str(name) in msg else f" {str(name)!r}"
            raise UsageError(f"{option}{where}: {msg}") from None
    return prof, [str(w.message).splitlines()[0] for w in caught]


def check_duration(value, option: str, dt: float, what: str = "a time step") -> None:
    """A duration option: a finite number of seconds of at least one time step ``dt``; :class:`UsageError`."""
    if value is None:
        return
    if not (math.isfinite(value) and value > 0):
        raise UsageError(f"{option} must be a positive number of seconds, got {value:g}")
    if value < dt:
        raise UsageError(f"{option} {value:g} s is shorter than {what} ({dt:g} s)")


def check_fits(n_bytes: float, option: str, value, what: str, remedy: str | None = None) -> None:
    """Refuse a request whose arrays (``n_bytes``, an estimate of :mod:`estimators.core.limits`) cannot fit in this
    machine's memory: one :class:`UsageError` line naming ``option`` and ``value``, the size and the limit."""
    try:
        check(n_bytes, f"{option} {value}: {what}", remedy or f"choose a smaller {option}")
    except RequestTooLarge as exc:
        raise UsageError(str(exc)) from None


def strict_json(obj) -> str:
    """``obj`` as strict JSON (RFC 8259: no ``NaN`` or ``Infinity``): every non-finite number becomes
    ``null``, and a top-level ``"non_finite"`` object says which (by path, e.g. ``"final_std.m"``) and what
    it was (``"+inf"``, ``"-inf"``, ``"nan"``). numpy scalars and arrays become plain JSON."""
    notes: dict[str, str] = {}

    def clean(v, path: str):
        if isinstance(v, dict):
            return {k: clean(x, f"{path}.{k}" if path else str(k)) for k, x in v.items()}
        if isinstance(v, np.ndarray):
            v = v.tolist()
        if isinstance(v, (list, tuple)):
            return [clean(x, f"{path}[{i}]") for i, x in enumerate(v)]
        if isinstance(v, (bool, np.bool_)):
            return bool(v)
        if isinstance(v, (int, np.integer)):
            return int(v)
        if isinstance(v, (float, np.floating)):
            f = float(v)
            if math.isfinite(f):
                return f
            notes[path] = "nan" if math.isnan(f) else ("+inf" if f > 0 else "-inf")
            return None
        return v

    out = clean(obj, "")
    if notes and isinstance(out, dict):
        out["non_finite"] = notes
    return json.dumps(out, allow_nan=False)


# ---------------------------------------------------------------------------------------------- result files
def cpu_name() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what :mod:`platform` says."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def git_revision() -> str | None:
    """The short commit of the package's checkout (``-dirty`` with uncommitted changes), or ``None`` when the
    package is not in a git checkout (an installed wheel)."""
    here = Path(__file__).resolve().parent
    try:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here, capture_output=True, text=True,
                             timeout=10)
        if sha.returncode != 0:
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return sha.stdout.strip() + ("-dirty" if dirty else "")


def stamp(command_line: Sequence[str] | None, *, date: str | None = None, source: str | None = None,
          revision: str | None = None, program: str = "vehicle-estimation") -> str:
    """The line a result file starts with: when, on which machine, with which versions and by which command.

    ``command_line``: the arguments after ``vehicle-estimation`` (``None``: ``sys.argv[1:]``). ``date``: when
    the figures were measured (default now, UTC); ``source``: where they came from when the command only
    rendered them (``bench --from-json FILE``); ``revision``: the commit the command ran (default: the
    checkout's now); ``program``: what the command line follows (an example script writes
    ``"python examples/<script>.py"``).
    """
    argv = sys.argv[1:] if command_line is None else list(command_line)
    now = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    versions = []
    for pkg in ("vehicle-estimation", "numpy", "numba", "gymnasium", "filterpy"):
        try:
            versions.append(f"{pkg} {metadata.version(pkg)}")
        except metadata.PackageNotFoundError:
            pass
    git = revision or git_revision()
    if git:
        versions[0] += f" ({git})"
    load = f", 1-min load average {os.getloadavg()[0]:.1f}" if hasattr(os, "getloadavg") else ""
    cmd = " ".join([program] + [shlex.quote(a) for a in argv])
    origin = f"Measured {date}" if date else f"Written {now}"
    text = (f"{origin} on {cpu_name()} ({os.cpu_count()} cores{load if not date else ''}), Python "
            f"{platform.python_version()}, {', '.join(versions)}: `{cmd}`.")
    if source:
        text += f" {source}"
    return text


def write_markdown(path: str | Path, body: str, command_line: Sequence[str] | None, *, demote: int = 0,
                   date: str | None = None, source: str | None = None, revision: str | None = None,
                   program: str = "vehicle-estimation") -> Path:
    """Write ``body`` (Markdown) to ``path`` after its :func:`stamp`, for a documentation page to include.

    ``demote``: push every heading down that many levels (a report's ``#`` becomes the page's ``##``); image
    lines are dropped (their files are not next to the page); ``program``: as in :func:`stamp`.
    """
    lines = []
    for line in body.splitlines():
        if line.startswith("![") and line.rstrip().endswith(")"):
            continue
        if demote and line.startswith("#"):
            line = "#" * demote + line
        lines.append(line)
    while lines and not lines[0].strip():
        lines.pop(0)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(stamp(command_line, date=date, source=source, revision=revision, program=program) + "\n\n" + "\n".join(lines).rstrip() + "\n")
    return path
