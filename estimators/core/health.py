"""Health of a batch of filters: consistency (windowed NIS), divergence, outlier gating, switch-off.

A filter's standard deviations are a promise; :class:`HealthMonitor` checks the
promise the data can check, per run, every step:

* **Consistency.** The normalised innovation squared ``NIS = y' S^-1 y`` of a
  consistent filter is chi-square with ``dof`` = observed channels. Over the
  last ``window`` steps the sum of the NIS is chi-square with the summed dof
  (innovations of a consistent filter are white), so the window mean per dof
  ``nis_mean`` must lie in ``[nis_low, nis_high]``, the two-sided ``1 - alpha``
  chi-square interval (``alpha = 1e-3`` by default). Above it the filter is
  *over-confident* (its covariance too small, or the noise under-estimated);
  below it *under-confident* (noise over-estimated). ``inconsistent`` is either,
  judged only once the window is full; it is the current state, not sticky.
* **Outlier gating.** A measurement whose NIS exceeds the ``1 - gate_alpha``
  chi-square quantile (``gate_alpha = 1e-9``: about 6 sigma, a value a
  consistent filter essentially never sees) is *rejected*: the filter only
  predicts that step, the rejection is counted, and the step does not enter
  the window. One absurd reading cannot move the state.
* **Divergence** (sticky, with the reason as a bit mask ``divergence``):
  ``NONFINITE`` non-finite numbers appeared (the last finite belief is kept);
  ``INCONSISTENT`` over the upper NIS bound for ``diverge_windows`` whole windows
  in a row; ``IMPLAUSIBLE`` a parameter moved more than ``implausible_sigma``
  prior standard deviations (in log space) or more than ``max_ratio`` times away
  from its initial guess (with the default 30 % prior: a factor ~3.2);
  ``LOST`` more than ``max_rejections`` measurements rejected in a row (the
  filter no longer explains the data); ``ABSURD`` the state estimate or its std left the
  model's physical range (``VehicleModel.state_high``, e.g. ``|vx| > 1000 m/s``),
  or an input was beyond it (``VehicleModel.input_high``, e.g. a slip beyond 1);
  set by :meth:`estimators.core.base.Estimator.step` on the step that did it,
  whichever backend ran the step.
* **Whiteness** (:mod:`estimators.core.innovations`): the Ljung-Box statistic of each channel's whitened
  innovations over the last ``whiteness_window`` steps (default: 10 s of data, at least the NIS window: 1000
  steps of the four-wheel model; ``whiteness_lags = 10`` lags, Bonferroni over the channels at
  ``whiteness_alpha = 1e-3``); ``correlated`` when the largest exceeds its bound, judged once the window is full,
  the current state like ``inconsistent``. It sees a wrong model whose NIS looks fine (a 30 ms input delay, a
  gyro offset). The window is long because a model error is slow beside the measurement noise: over 1 s
  windows the statistic flagged a third of 60 s drives whose inputs were logged 30 ms late, over 10 s windows
  all of them (false alarms at the end of healthy drives: see ``docs/realistic.md``).
* **Log-likelihood**: the cumulative marginal log-likelihood of the data per run (``Health.log_likelihood``,
  also :attr:`Estimate.log_likelihood <estimators.core.types.Estimate.log_likelihood>`).
* **Switch-off** (:class:`SwitchOff`): freeze a run's parameter filter once every
  relative parameter std stayed below ``rel_std`` for ``hold`` seconds.

All state is held in small ``(B,)`` arrays that are replaced, never mutated, so
a :class:`Health` handed out earlier never changes.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple, Sequence

import numpy as np

from .arguments import ArgumentError, gate_level_arg, nis_level_arg, nis_window_arg
from .chi2 import chi2_isf, chi2_ppf
from .innovations import EMPTY_ENERGY


__all__ = ["Health", "HealthMonitor", "SwitchOff", "NONFINITE", "INCONSISTENT", "IMPLAUSIBLE", "LOST", "ABSURD",
           "divergence_reasons"]

#: bits of ``Health.divergence``
NONFINITE, INCONSISTENT, IMPLAUSIBLE, LOST, ABSURD = 1, 2, 4, 8, 16
_REASONS = {NONFINITE: "non-finite numbers", INCONSISTENT: "persistently inconsistent (NIS above its bound)",
            IMPLAUSIBLE: "a parameter implausibly far from its prior", LOST: "measurements rejected in a row",
            ABSURD: "the state estimate or an input left the model's physical range"}


def divergence_reasons(code: int) -> list[str]:
    """The reasons encoded in one run's ``Health.divergence`` bit mask, in words."""
    return [text for bit, text in _REASONS.items() if int(code) & bit]


@dataclass(frozen=True)
class SwitchOff:
    """Freeze the parameter filter once it has converged (the paper's proposed extension).

    When the relative standard deviation of every estimated parameter stays below
    ``rel_std`` for ``hold`` seconds, the parameter filter of that run is switched
    off and the state filter runs alone with the parameters fixed.
    """

    rel_std: float = 0.005
    hold: float = 5.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.rel_std) and self.rel_std > 0):
            raise ArgumentError(f"SwitchOff.rel_std must be positive, got {self.rel_std!r}")
        if not (np.isfinite(self.hold) and self.hold >= 0):
            raise ArgumentError(f"SwitchOff.hold must be >= 0 seconds, got {self.hold!r}")


class Health(NamedTuple):
    """Per-filter health of the current estimate; every array field is ``(B,)``."""

    nis: np.ndarray             #: NIS of this step's measurement (0 when nothing was observed)
    dof: np.ndarray             #: measurement channels used this step (0 if all missing or rejected)
    nis_mean: np.ndarray        #: mean NIS per dof over the last ``window`` steps (NaN before any)
    nis_low: np.ndarray         #: lower bound of ``nis_mean`` (two-sided chi-square, this window's dof)
    nis_high: np.ndarray        #: upper bound of ``nis_mean``
    inconsistent: np.ndarray    #: bool, window full and ``nis_mean`` outside ``[nis_low, nis_high]`` now
    overconfident: np.ndarray   #: bool, ``nis_mean > nis_high`` now (covariance too small / noise under-estimated)
    underconfident: np.ndarray  #: bool, ``nis_mean < nis_low`` now (noise over-estimated)
    diverged: np.ndarray        #: bool, sticky: see ``divergence`` for why
    divergence: np.ndarray      #: int bit mask: 1 non-finite, 2 inconsistent, 4 implausible, 8 lost, 16 absurd
    repairs: np.ndarray         #: int, covariance repairs (symmetry / positive definiteness) so far
    missing: np.ndarray         #: int, missing measurement channels so far
    rejected: np.ndarray        #: int, measurements rejected by the outlier gate so far
    param_filter_on: np.ndarray  #: bool, False once the parameter filter was switched off
    switch_off_time: np.ndarray  #: float, time the parameter filter was switched off (NaN if not)
    ess: np.ndarray             #: effective sample size of a particle filter (NaN for Gaussian filters)
    whiteness: np.ndarray       #: largest Ljung-Box Q over the channels in the window (NaN until the window is full)
    whiteness_high: np.ndarray  #: its bound: the chi-square (lags) 1 - alpha / nz quantile (Bonferroni)
    correlated: np.ndarray      #: bool, window full and ``whiteness > whiteness_high`` now (innovations not white)
    log_likelihood: np.ndarray  #: cumulative marginal log-likelihood of the data so far (NaN: not reported)
    window: int = 100           #: steps of the NIS window

    @classmethod
    def from_rows(cls, names: Sequence[str], rows: Sequence, window: int) -> "Health":
        """The health whose field ``names[i]`` is ``rows[i]`` (every field but ``window``, in any order: the rows
        of a compiled kernel's health outputs, named by its layout table)."""
        return cls._make([rows[j] for j in _field_order(tuple(names))] + [window])

    def where(self, rows: np.ndarray, other: "Health") -> "Health":
        """This health for the runs ``rows`` (bool ``(B,)``), ``other``'s for the others."""
        B = rows.shape[0]
        return Health._make([np.where(rows, a, b) if isinstance(a, np.ndarray) and a.shape == (B,) else a
                             for a, b in zip(self, other)])

    @property
    def ok(self) -> np.ndarray:
        """bool ``(B,)``: neither diverged nor currently inconsistent nor correlated."""
        return ~(self.diverged | self.inconsistent | self.correlated)

    def reasons(self, run: int = 0) -> list[str]:
        """Why run ``run`` is flagged, in words (empty when healthy)."""
        out = divergence_reasons(int(self.divergence[run]))
        if self.overconfident[run]:
            out.append("over-confident now (NIS above its bound)")
        if self.underconfident[run]:
            out.append("under-confident now (NIS below its bound)")
        if self.correlated[run]:
            out.append("innovations not white now (Ljung-Box above its bound): the model is not the plant")
        return out


@lru_cache(maxsize=8)
def _field_order(names: tuple[str, ...]) -> tuple[int, ...]:
    fields = Health._fields[:-1]
    if sorted(names) != sorted(fields):
        raise ValueError(f"health rows {list(names)} are not the fields of Health {list(fields)}")
    return tuple(names.index(f) for f in fields)


class HealthMonitor:
    """Per-run health bookkeeping of ``B`` filters with ``nz`` measurement channels (see the module docstring).

    Its per-run state travels as two arrays by name (:meth:`state_arrays` / :meth:`load_state_arrays`, in the
    order of :attr:`FLOAT_STATE` and :attr:`INT_STATE`): the compiled kernels keep it packed between steps.
    """

    #: the float state per run: three ``(B,)`` columns, then the blocks ``phi0 (B, k)``, ``phi_tol (B, k)``,
    #: ``nis_buf (B, window)``, three ``(B,)`` columns (the cumulative log-likelihood, the whiteness window's slot,
    #: the same for every run, and its fill), then the blocks ``white_c (B, (lags + 1) nz)`` (the running lag sums,
    #: lag-major) and ``white_buf (B, white_window nz)`` (the ring of whitened innovations, slot-major)
    FLOAT_STATE = ("nis_sum", "switch_time", "below_since", "phi0", "phi_tol", "nis_buf", "log_likelihood",
                   "white_pos", "white_filled", "white_c", "white_buf")
    #: the int state per run: nine ``(B,)`` columns (``param_on`` as 0/1), then the block ``dof_buf (B, window)``
    INT_STATE = ("filled", "dof_sum", "over_steps", "reject_run", "divergence", "repairs", "missing", "rejected",
                 "param_on", "dof_buf")

    def __init__(self, B: int, nz: int, k: int, window: int = 100, alpha: float = 1e-3, gate_alpha: float | None = 1e-9,
                 diverge_windows: int = 5, implausible_sigma: float = 4.0, max_ratio: float = 100.0,
                 max_rejections: int = 50, whiteness_lags: int = 10, whiteness_alpha: float = 1e-3,
                 whiteness_window: int | None = None) -> None:
        window, alpha, gate_alpha = nis_window_arg(window), nis_level_arg(alpha), gate_level_arg(gate_alpha)
        if not (implausible_sigma > 0 and max_ratio > 1):
            raise ArgumentError(f"implausible_sigma must be > 0 and max_ratio > 1, got {implausible_sigma!r}, "
                             f"{max_ratio!r}")
        self.B, self.nz, self.k, self.window = int(B), int(nz), int(k), int(window)
        self.alpha, self.gate_alpha = float(alpha), gate_alpha
        self.diverge_windows, self.max_rejections = int(diverge_windows), int(max_rejections)
        self.implausible_sigma, self.log_max_ratio = float(implausible_sigma), float(np.log(max_ratio))
        d = np.arange(self.window * self.nz + 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            # bounds of the window mean per dof for every possible summed dof (index 0 unused)
            self._low = np.where(d > 0, chi2_ppf(alpha / 2, np.maximum(d, 1)) / np.maximum(d, 1), 0.0)
            self._high = np.where(d > 0, chi2_ppf(1 - alpha / 2, np.maximum(d, 1)) / np.maximum(d, 1), np.inf)
        if isinstance(whiteness_lags, bool) or int(whiteness_lags) != whiteness_lags or whiteness_lags < 1:
            raise ArgumentError(f"whiteness_lags must be a positive integer, got {whiteness_lags!r}")
        if not (0 < whiteness_alpha < 1):
            raise ArgumentError(f"whiteness_alpha must be in (0, 1), got {whiteness_alpha!r}")
        ww = self.window if whiteness_window is None else whiteness_window
        if isinstance(ww, bool) or int(ww) != ww or ww < 2:
            raise ArgumentError(f"whiteness_window must be an integer >= 2, got {whiteness_window!r}")
        self.white_window = int(ww)
        self.lags = min(int(whiteness_lags), self.white_window - 1)
        self.white_high = float(chi2_isf(float(whiteness_alpha) / self.nz, self.lags))
        self._gate = (np.full(self.nz + 1, np.inf) if gate_alpha is None else
                      np.concatenate([[np.inf], chi2_isf(gate_alpha, np.arange(1, self.nz + 1))]))
        B, W, k = self.B, self.window, self.k
        self._nis_buf = np.zeros((B, W))
        self._dof_buf = np.zeros((B, W), dtype=np.int64)
        self._pos = 0
        self._filled = np.zeros(B, dtype=np.int64)
        self._nis_sum = np.zeros(B)
        self._dof_sum = np.zeros(B, dtype=np.int64)
        self._over_steps = np.zeros(B, dtype=np.int64)
        self._reject_run = np.zeros(B, dtype=np.int64)
        self.divergence = np.zeros(B, dtype=np.int64)
        self.repairs = np.zeros(B, dtype=np.int64)
        self.missing = np.zeros(B, dtype=np.int64)
        self.rejected = np.zeros(B, dtype=np.int64)
        self.param_on = np.ones(B, dtype=bool)
        self.switch_time = np.full(B, np.nan)
        self._below_since = np.full(B, np.nan)
        self.phi0 = np.zeros((B, k))
        self.phi_tol = np.full((B, k), np.inf)
        # the whiteness window: a ring of whitened innovations, its slot and fill, and the running lag sums
        # c_k = sum_t e_t e_{t-k} (k = 0..lags) over it (updated by the entering and the leaving sample)
        self._white_buf = np.zeros((B, self.white_window, self.nz))
        self._white_pos = 0
        self._white_filled = np.zeros(B, dtype=np.int64)
        self._white_c = np.zeros((B, self.lags + 1, self.nz))
        self.log_likelihood = np.zeros(B)

    # ------------------------------------------------------------------ state
    @property
    def position(self) -> int:
        """The slot of the NIS window the next step writes (the same for every run)."""
        return self._pos

    @property
    def tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The monitor's lookup tables: the lower and upper bounds of the window's mean NIS per summed dof
        ``(window nz + 1,)`` and the outlier gate per dof ``(nz + 1,)`` (``inf``: no gating)."""
        return self._low, self._high, self._gate

    def state_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """The per-run state: float ``(B, 6 + 2 k + window + (lags + 1 + white_window) nz)`` and int
        ``(B, 9 + window)`` arrays, the fields of :attr:`FLOAT_STATE` and :attr:`INT_STATE` side by side."""
        B = self.B
        f = np.concatenate([self._nis_sum[:, None], self.switch_time[:, None], self._below_since[:, None],
                            self.phi0, self.phi_tol, self._nis_buf, self.log_likelihood[:, None],
                            np.full((B, 1), float(self._white_pos)), self._white_filled[:, None].astype(float),
                            self._white_c.reshape(B, -1), self._white_buf.reshape(B, -1)], axis=1)
        i = np.concatenate([np.stack([self._filled, self._dof_sum, self._over_steps, self._reject_run,
                                      self.divergence, self.repairs, self.missing, self.rejected,
                                      self.param_on.astype(np.int64)], axis=1), self._dof_buf], axis=1)
        return f, i.astype(np.int64)

    def load_state_arrays(self, floats: np.ndarray, ints: np.ndarray, position: int) -> None:
        """Take the state of :meth:`state_arrays`' layout (copied) and the window's ``position``."""
        k = self.k
        self._nis_sum, self.switch_time, self._below_since = (floats[:, j].copy() for j in range(3))
        self.phi0, self.phi_tol = floats[:, 3:3 + k].copy(), floats[:, 3 + k:3 + 2 * k].copy()
        W, nz, B = self.window, self.nz, self.B
        o = 3 + 2 * k
        self._nis_buf = floats[:, o:o + W].copy()
        o += W
        self.log_likelihood = floats[:, o].copy()
        self._white_pos = int(floats[0, o + 1])
        self._white_filled = floats[:, o + 2].astype(np.int64)
        o += 3
        nc = (self.lags + 1) * nz
        self._white_c = floats[:, o:o + nc].reshape(B, self.lags + 1, nz).copy()
        self._white_buf = floats[:, o + nc:o + nc + self.white_window * nz].reshape(B, self.white_window, nz).copy()
        (self._filled, self._dof_sum, self._over_steps, self._reject_run, self.divergence, self.repairs,
         self.missing, self.rejected) = (ints[:, j].copy() for j in range(8))
        self.param_on = ints[:, 8] != 0
        self._dof_buf = ints[:, 9:].copy()
        self._pos = int(position)

    def reset(self, rows: np.ndarray, phi0: np.ndarray, prior_var: np.ndarray, capped=True) -> None:
        """(Re)start the runs ``rows`` (bool ``(B,)``) with the prior mean ``phi0 (B, k)`` and variances ``(B, k)`` of
        the filter-space parameters. ``capped`` (bool or ``(k,)``): where the implausible distance is also capped
        at ``log(max_ratio)`` (a log parameter; a signed one, in its own units, only in prior sigmas)."""
        r = rows
        self._nis_buf = np.where(r[:, None], 0.0, self._nis_buf)
        self._dof_buf = np.where(r[:, None], 0, self._dof_buf)
        self._white_buf = np.where(r[:, None, None], 0.0, self._white_buf)
        self._white_c = np.where(r[:, None, None], 0.0, self._white_c)
        self._white_filled = np.where(r, 0, self._white_filled)
        self.log_likelihood = np.where(r, 0.0, self.log_likelihood)
        for name in ("_filled", "_nis_sum", "_dof_sum", "_over_steps", "_reject_run", "divergence", "repairs",
                     "missing", "rejected"):
            setattr(self, name, np.where(r, 0, getattr(self, name)))
        self.param_on = np.where(r, True, self.param_on)
        self.switch_time = np.where(r, np.nan, self.switch_time)
        self._below_since = np.where(r, np.nan, self._below_since)
        self.phi0 = np.where(r[:, None], phi0, self.phi0)
        tol = self.implausible_sigma * np.sqrt(prior_var)
        tol = np.where(capped, np.minimum(tol, self.log_max_ratio), tol)
        self.phi_tol = np.where(r[:, None], tol, self.phi_tol)

    def gate(self, nis: np.ndarray, dof: np.ndarray) -> np.ndarray:
        """bool ``(B,)``: the runs whose measurement passes the outlier gate (NIS below the gate for its dof)."""
        return ~(nis > self._gate[dof])

    # ------------------------------------------------------------------ per step
    def update(self, nis: np.ndarray, dof: np.ndarray, accepted: np.ndarray, missing: np.ndarray,
               nonfinite: np.ndarray, phi: np.ndarray, repaired: np.ndarray, t: float,
               param_rel_std: np.ndarray | None, switch_off: SwitchOff | None, ess: np.ndarray,
               white: np.ndarray | None = None, log_likelihood: np.ndarray | None = None) -> Health:
        """Account one step and return the :class:`Health` after it.

        ``nis (B,)`` of this step's measurement, ``dof (B,)`` observed channels, ``accepted (B,)`` bool (passed
        the gate), ``missing (B,)`` missing channels this step, ``nonfinite (B,)`` runs whose belief had to be
        restored, ``phi (B, k)`` log-parameters now, ``repaired (B,)`` repairs this step, ``param_rel_std (B, k)``
        (for the switch-off; ``None`` when off), ``ess (B,)``; ``white (B, nz)`` the whitened innovations of the
        used channels (0 elsewhere; ``None``: none reported) and ``log_likelihood (B,)`` this step's increment
        (``None``: not reported, the cumulative value becomes NaN), see :mod:`estimators.core.innovations`.
        """
        W = self.window
        nis = np.where(nonfinite, np.nan, nis)
        used = accepted & (dof > 0) & ~nonfinite
        dof_used = np.where(used, dof, 0)
        nis_used = np.where(used, np.nan_to_num(nis, nan=0.0, posinf=0.0), 0.0)
        pos = self._pos
        self._nis_sum = self._nis_sum - self._nis_buf[:, pos] + nis_used
        self._dof_sum = self._dof_sum - self._dof_buf[:, pos] + dof_used
        self._nis_buf[:, pos] = nis_used
        self._dof_buf[:, pos] = dof_used
        white_full = self._white_step(None if white is None else np.where(used[:, None] & np.isfinite(white), white,
                                                                          0.0))
        self.log_likelihood = self.log_likelihood + (np.nan if log_likelihood is None else
                                                     np.where(used, log_likelihood, 0.0))
        self._pos = (pos + 1) % W
        self._filled = np.minimum(self._filled + 1, W)
        full = self._filled >= W
        dsum = np.minimum(self._dof_sum, W * self.nz)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(dsum > 0, self._nis_sum / np.maximum(dsum, 1), np.nan)
        low, high = self._low[dsum], self._high[dsum]
        judge = full & (dsum > 0)
        over = judge & (mean > high)
        under = judge & (mean < low)
        q = self._white_q()
        whiteness = np.where(white_full, q, np.nan)
        correlated = white_full & (q > self.white_high)
        self._over_steps = np.where(over, self._over_steps + 1, 0)
        rejected_now = (dof > 0) & ~accepted & ~nonfinite
        self._reject_run = np.where(rejected_now, self._reject_run + 1, np.where(used, 0, self._reject_run))
        code = self.divergence
        code = code | np.where(nonfinite, NONFINITE, 0)
        code = code | np.where(self._over_steps > self.diverge_windows * W, INCONSISTENT, 0)
        code = code | np.where((np.abs(phi - self.phi0) > self.phi_tol).any(axis=1), IMPLAUSIBLE, 0)
        code = code | np.where(self._reject_run > self.max_rejections, LOST, 0)
        self.divergence = code
        self.repairs = self.repairs + repaired
        self.missing = self.missing + missing
        self.rejected = self.rejected + rejected_now
        if switch_off is not None and param_rel_std is not None:
            below = (param_rel_std.max(axis=1) < switch_off.rel_std) & self.param_on
            self._below_since = np.where(below, np.where(np.isnan(self._below_since), t, self._below_since), np.nan)
            hit = below & (t - self._below_since >= switch_off.hold - 1e-12)
            self.switch_time = np.where(hit, t, self.switch_time)
            self.param_on = self.param_on & ~hit
        return Health(nis=nis, dof=dof_used, nis_mean=mean, nis_low=low, nis_high=high, inconsistent=over | under,
                      overconfident=over, underconfident=under, diverged=code != 0, divergence=code,
                      repairs=self.repairs, missing=self.missing, rejected=self.rejected,
                      param_filter_on=self.param_on, switch_off_time=self.switch_time, ess=np.asarray(ess, float),
                      whiteness=whiteness, whiteness_high=np.full(self.B, self.white_high), correlated=correlated,
                      log_likelihood=self.log_likelihood, window=W)

    def _white_step(self, e: np.ndarray | None) -> np.ndarray:
        """Enter this step's whitened innovations ``e (B, nz)`` (``None``: zeros) into the whiteness window: the lag
        sums lose the products of the leaving sample and gain those of the new one. Returns bool ``(B,)``: window
        full."""
        Ww, pos, buf, c = self.white_window, self._white_pos, self._white_buf, self._white_c
        lags = np.arange(self.lags + 1)
        old = buf[:, pos]
        c = c - old[:, None, :] * buf[:, (pos + lags) % Ww]
        buf[:, pos] = 0.0 if e is None else e
        c = c + buf[:, pos][:, None, :] * buf[:, (pos - lags) % Ww]
        self._white_c = c
        self._white_pos = (pos + 1) % Ww
        self._white_filled = np.minimum(self._white_filled + 1, Ww)
        return self._white_filled >= Ww

    def _white_q(self) -> np.ndarray:
        """``(B,)`` the largest Ljung-Box statistic over the channels of the whiteness window (from the lag sums; the
        same as :func:`estimators.core.innovations.ljung_box` of the window in time order, to rounding)."""
        n, c = self.white_window, self._white_c
        c0 = c[:, 0]
        k = np.arange(1, self.lags + 1)
        acc = np.zeros(c0.shape)
        for j in range(self.lags):          # in order, as the kernel sums
            acc = acc + c[:, j + 1] * c[:, j + 1] / (n - k[j])
        some = c0 > EMPTY_ENERGY * n        # not the running sums' rounding residue of a window of zeros
        with np.errstate(invalid="ignore", divide="ignore"):
            q = np.where(some, n * (n + 2.0) * acc / np.where(some, c0 * c0, 1.0), 0.0)
        return q.max(axis=1)

    def initial(self, ess: np.ndarray) -> Health:
        """The :class:`Health` right after a reset (no measurement yet)."""
        B = self.B
        z = np.zeros(B)
        f = np.zeros(B, dtype=bool)
        dsum = np.zeros(B, dtype=np.int64)
        return Health(nis=z, dof=dsum, nis_mean=np.full(B, np.nan), nis_low=self._low[dsum], nis_high=self._high[dsum],
                      inconsistent=f, overconfident=f, underconfident=f, diverged=self.divergence != 0,
                      divergence=self.divergence, repairs=self.repairs, missing=self.missing, rejected=self.rejected,
                      param_filter_on=self.param_on, switch_off_time=self.switch_time, ess=np.asarray(ess, float),
                      whiteness=np.full(B, np.nan), whiteness_high=np.full(B, self.white_high), correlated=f,
                      log_likelihood=self.log_likelihood, window=self.window)
