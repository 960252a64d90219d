"""The checks of what a step or a filtered sequence is given (a mixin of :class:`~estimators.core.base.Estimator`):
the shapes, the dtype, complex and non-finite values, one message per offender."""

from __future__ import annotations

import numpy as np

from vehicle_env.params import check_real

from .types import EstimateSequence, estimate_outputs

__all__ = ["InputChecks"]


class InputChecks:
    """Needs ``self.B``, ``self._u_shape``, ``self._z_shape``, ``self._estimate``, ``step``, ``param_names``,
    ``model``, ``nis_window``."""

    def _parse_step_input(self, value, shape, what: str) -> np.ndarray:
        if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == shape:
            return value
        if value is None:
            raise ValueError(f"{what} is None; pass an array of shape {shape} (NaN marks a missing channel)"
                             if what == "z" else f"{what} is None; pass an array of shape {shape}")
        check_real(value, "input u" if what == "u" else "observation z")
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"{what} must be an array of numbers of shape {shape}, got {value!r}") from None
        if arr.shape == shape[1:] and self.B == 1:
            return arr.reshape(shape)
        if arr.shape != shape:
            hint = f" ({shape[1:]} is accepted only when batch_size == 1)" if arr.shape == shape[1:] else ""
            raise ValueError(f"{what} must have shape {shape}, got shape {arr.shape}{hint}")
        return arr

    def filter(self, u, z) -> EstimateSequence:
        """Filter a whole recorded sequence: the same as ``T`` calls of :meth:`step` (the compiled backend does
        them in one kernel call), continuing from the current belief.

        Args:
            u: ``(T, B, nu)`` applied inputs (``(T, nu)`` when ``B = 1``).
            z: ``(T, B, nz)`` observations (``(T, nz)`` when ``B = 1``); NaN = missing.

        Returns:
            EstimateSequence: every step's belief (``x (T, B, nx)``, ``theta (T, B, k)``, ...).
        """
        u, z = self._parse_sequence(u, z)
        chunks = []
        for i in range(u.shape[0]):
            e = self.step(u[i], z[i])
            chunks.append((np.array([e.t]), estimate_outputs(e)))
        return EstimateSequence.from_chunks(chunks, self.param_names, self.model.state_names, self.nis_window)

    def _parse_sequence(self, u, z):
        if self._estimate is None:
            raise RuntimeError(f"{type(self).__name__}.filter() called before reset()")
        out = []
        for what, value, shape in (("u", u, self._u_shape), ("z", z, self._z_shape)):
            check_real(value, what)
            try:
                arr = np.array(value, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"{what} must be an array of numbers of shape (T,) + {shape}, got {value!r}") from None
            if arr.ndim == 2 and self.B == 1:
                arr = arr[:, None, :]
            if arr.ndim != 3 or arr.shape[1:] != shape or arr.shape[0] < 1:
                raise ValueError(f"{what} must have shape (T,) + {shape} with T >= 1, got shape {arr.shape}")
            out.append(np.ascontiguousarray(arr))
        if out[0].shape[0] != out[1].shape[0]:
            raise ValueError(f"u and z must have the same number of steps, got {out[0].shape[0]} and "
                             f"{out[1].shape[0]}")
        return out

