"""The project's cache folder, one rule for everything it caches (highway-env recordings, compiled kernels).

``$VEHICLE_ESTIMATION_CACHE`` if set, else ``$XDG_CACHE_HOME/vehicle-estimation`` (an absolute
``XDG_CACHE_HOME``, as the XDG base-directory specification says), else ``~/.cache/vehicle-estimation``.
Each kind of content has its subfolder: ``highway/`` (:func:`vehicle_env.profiles.highway.cache_dir`),
``kernels/`` (:func:`estimators.kernels.cache.kernel_cache_dir`). Everything in it can be deleted at any
time: it is rebuilt on use.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["CACHE_ENV", "cache_root"]

#: environment variable naming the project's cache folder
CACHE_ENV = "VEHICLE_ESTIMATION_CACHE"


def cache_root() -> Path:
    """The project's cache folder (see the module docstring), as an absolute path; nothing is created."""
    given = os.environ.get(CACHE_ENV)
    if given:
        return Path(given).expanduser().absolute()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".cache"
    return (base / "vehicle-estimation").absolute()
