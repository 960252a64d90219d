"""The one base of every exception this project raises on purpose.

:class:`VehicleEstimationError` subclasses ``ValueError``, so code that catches ``ValueError`` (as it did
before there was a base) keeps working, and ``except VehicleEstimationError`` catches every refusal of
the project, whichever layer raised it: the plants' (:class:`vehicle_env.limits.RequestTooLarge`, the
profiles' conversion and highway-env errors), the library's (:mod:`estimators.core`) and the
applications' (the command line's usage errors, the sweeps' spec, store and worker errors). It lives in
the lowest layer so that all of them can sit under it; ``estimators`` re-exports it.
"""

from __future__ import annotations

__all__ = ["VehicleEstimationError"]


class VehicleEstimationError(ValueError):
    """Base of the project's exceptions (a ``ValueError``: a bad input, a request that cannot be met)."""
