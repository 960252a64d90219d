"""What the subcommands share: the usage error, and checks that run before any work starts.

The contract of every subcommand: an invalid argument exits with status 2 and ONE
line on stderr naming the option (or file) and the value, nothing is written and
no traceback or warning is shown; and everything that can be checked is checked
before a long run starts (output locations included).
"""

from __future__ import annotations

import os
import tempfile
import warnings
import zipfile
from pathlib import Path
from typing import Callable, Sequence


class UsageError(Exception):
    """An invalid argument: exit status 2, one line on stderr."""


def fail(command: str, exc: Exception | str) -> int:
    """Print the one-line error of ``command`` and return the exit status 2."""
    import sys

    text = " ".join(str(exc).split())   # one line, whatever the message held
    print(f"vehicle-estimation {command}: error: {text}", file=sys.stderr)
    return 2


def names_list(text: str | None, option: str, valid: Sequence[str], what: str = "name") -> tuple[str, ...] | None:
    """``"a,b"`` -> ``("a", "b")``: every name valid, none twice, not empty; ``None`` stays ``None`` (default)."""
    if text is None:
        return None
    names = tuple(s.strip() for s in text.split(","))
    if not text.strip() or not all(names):
        raise UsageError(f"{option} {text!r}: expected comma-separated {what}s, e.g. {','.join(valid[:2])}")
    bad = [n for n in names if n not in valid]
    if bad:
        raise UsageError(f"{option}: unknown {what} {', '.join(map(repr, bad))}; valid: {', '.join(valid)}")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise UsageError(f"{option}: {', '.join(map(repr, dup))} given more than once in {text!r}")
    return names


def _probe(folder: Path, option: str, value: str) -> None:
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".vehicle-estimation-probe-"):
            pass
    except OSError as exc:
        raise UsageError(f"{option} {value!r}: cannot write in {str(folder)!r} ({exc.strerror or exc})") from None


def writable_file(path: str, option: str, suffixes: Sequence[str] = ()) -> Path:
    """Check that ``path`` can be written (its folder exists and takes a file); nothing is left behind."""
    p = Path(path)
    if suffixes and p.suffix.lower() not in suffixes:
        raise UsageError(f"{option}: expected a {' or '.join(suffixes)} path, got {path!r}")
    if p.is_dir():
        raise UsageError(f"{option} {path!r} is a folder, not a file")
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.is_dir():
        raise UsageError(f"{option} {path!r}: folder {str(folder)!r} does not exist")
    if p.exists() and not os.access(p, os.W_OK):
        raise UsageError(f"{option} {path!r}: the file is not writable")
    _probe(folder, option, path)
    return p


def writable_dir(path: str, option: str) -> Path:
    """Check that the folder ``path`` exists and takes files, or can be created; nothing is created."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{option} {path!r} exists and is not a folder")
    existing = p
    while not existing.exists():
        if existing.parent == existing:
            break
        existing = existing.parent
    if not existing.is_dir():
        raise UsageError(f"{option} {path!r}: {str(existing)!r} is not a folder")
    _probe(existing, option, path)
    return p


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


def memory_bytes() -> int | None:
    """Physical memory of this machine in bytes (``None`` where the OS does not say)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def check_fits(n_bytes: float, option: str, value, what: str) -> None:
    """Refuse a run whose arrays (``n_bytes``, a generous estimate) cannot fit in this machine's memory."""
    mem = memory_bytes()
    if mem is not None and n_bytes > mem:
        raise UsageError(f"{option} {value}: {what} needs about {n_bytes / 1e9:.3g} GB of memory, more than this "
                         f"machine's {mem / 1e9:.3g} GB; choose a smaller {option}")
