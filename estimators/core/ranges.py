"""The physical-range checks of an estimate (the divergence bit ``ABSURD``): a mixin of
:class:`~estimators.core.base.Estimator`, one rule for both backends."""

from __future__ import annotations

import numpy as np

from .health import ABSURD
from .types import Estimate, EstimateSequence

__all__ = ["RangeChecks"]


class RangeChecks:
    """Flag the runs whose state estimate, its std or the input left the model's physical range (sticky).
    Needs ``self._x_high``, ``self._u_high`` (and their minima / lists), ``self._absurd``, ``self._absurd_any``,
    ``self._estimate``."""

    def _within_ranges(self, x: np.ndarray, P: np.ndarray, u: np.ndarray) -> bool:
        """Every state, std and input within the smallest of the model's ranges (for a covariance, ``max(P)`` is
        its largest variance): nothing to flag, the common case, checked cheaply (a few runs: in Python floats,
        whose min/max cost a fraction of numpy's reductions on tiny arrays)."""
        lim, ulim = self._x_high_min, self._u_high_min
        if x.size <= 64:
            xh, uh = self._x_high_list, self._u_high_list
            return (all(-h <= v <= h for row in x.tolist() for v, h in zip(row, xh))
                    and max(P.ravel().tolist()) <= lim * lim
                    and all(-h <= v <= h for row in u.reshape(self._u_shape).tolist() for v, h in zip(row, uh)))
        return bool(-lim <= x.min() and x.max() <= lim and P.max() <= lim * lim and -ulim <= u.min()
                    and u.max() <= ulim)

    def _absurd_rows(self, x: np.ndarray, P: np.ndarray) -> np.ndarray:
        """bool ``x.shape[:-1]``: a state mean or std beyond the model's physical range (or not finite)."""
        var = np.diagonal(P, axis1=-2, axis2=-1)
        with np.errstate(invalid="ignore"):
            ok = (np.abs(x) <= self._x_high) & (var <= self._x_high**2)
        return ~ok.all(axis=-1)

    def _flag_absurd(self, e: Estimate, u: np.ndarray | None = None) -> Estimate:
        """Flag (sticky, divergence bit ``ABSURD``) the runs whose state estimate or its std left the model's physical
        range (``model.state_high``), or whose input was beyond the model's (``model.input_high``), on the step
        that did it, whichever backend did the step."""
        new = self._absurd_rows(e.x, e.P)
        if u is not None:
            new = new | (np.abs(u) > self._u_high).any(axis=1)
        self._absurd = self._absurd | new
        self._absurd_any = bool(self._absurd.any())
        if not self._absurd.any():
            return e
        h = e.health
        code = h.divergence | np.where(self._absurd, ABSURD, 0)
        self._estimate = e._replace(health=h._replace(divergence=code, diverged=code != 0))
        return self._estimate

    def _flag_absurd_sequence(self, seq: EstimateSequence, u: np.ndarray) -> EstimateSequence:
        """:meth:`_flag_absurd` for every step of a filtered sequence (``seq.x (T, B, nx)``, inputs
        ``u (T, B, nu)``)."""
        new = self._absurd_rows(seq.x, seq.P) | (np.abs(u) > self._u_high).any(axis=-1)
        if not (new.any() or self._absurd.any()):
            return seq
        mask = np.logical_or.accumulate(new | self._absurd[None], axis=0)
        self._absurd = mask[-1].copy()
        self._absurd_any = bool(self._absurd.any())
        h = seq.health
        code = h.divergence | np.where(mask, ABSURD, 0)
        self._flag_absurd(self._estimate)
        return seq._replace(health=h._replace(divergence=code, diverged=code != 0))
