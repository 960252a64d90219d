"""The estimator interface, its containers and the machinery every filter shares.

Every estimator runs ``B`` independent filters in lockstep on ``(B, ...)``
arrays (a single run is ``B = 1``) and exposes::

    est = estimators.make("dukf", model="four-wheel", estimate=("m", "Cx", "Cy"), batch_size=B)
    estimate = est.reset(theta0={"m": 1500, "Cx": 1.8e5, "Cy": 4e4})
    estimate = est.step(u, z)          # u (B, nu) applied input, z (B, nz) observation (NaN = missing)

``step`` first predicts with ``u`` from the previous belief (the state at the
time of the previous observation) and then conditions on ``z``, i.e. it
follows the Gymnasium loop ``z = env.step(u)``.

Parameters are estimated in log space, ``phi = log(theta)``: every estimated
parameter stays positive whatever the filter does, and relative settings
("a random walk of 0.25 % of the parameter per step") become plain standard
deviations of ``phi``. The estimate reports physical values:
``theta = exp(phi_mean)`` and ``cov(theta) = diag(theta) cov(phi) diag(theta)``
(first-order).

Notation: the paper (like Thrun's *Probabilistic Robotics*) writes ``R`` for
process noise and ``Q`` for measurement noise, the opposite of filterpy. This
API names them in words: ``process_noise`` (state random walk, std per step),
``param_noise`` (parameter random walk, relative std per step),
``measurement_noise`` (std per measurement channel).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Mapping, NamedTuple, Sequence

import numpy as np
from scipy.stats import chi2

from vehicle_env.defaults import INITIAL_STATE, measurement_noise as default_measurement_noise
from vehicle_env.defaults import process_noise as default_process_noise
from vehicle_env.models import VehicleModel, make_model
from vehicle_env.params import DEFAULT_PARAMS, VehicleParams

#: an estimate more than this factor away from its initial guess is flagged as diverged
MAX_PARAM_RATIO = 100.0
_LOG_MAX_RATIO = float(np.log(MAX_PARAM_RATIO))
#: which parameters an estimator estimates by default, per model (the paper's split)
DEFAULT_ESTIMATE = {"kinematic": ("lf", "lr"), "four-wheel": ("m", "Cx", "Cy")}


class Health(NamedTuple):
    """Per-filter health of the current estimate; every field is ``(B,)``."""

    nis: np.ndarray             #: normalised innovation squared of this step (0 when nothing observed)
    dof: np.ndarray             #: number of measurement channels observed this step
    nis_mean: np.ndarray        #: moving mean of NIS / dof over about ``window`` steps
    nis_bound: float            #: upper 99.9 % chi-square bound of ``nis_mean``
    inconsistent: np.ndarray    #: bool, ``nis_mean`` above ``nis_bound`` persistently (filter over-confident)
    diverged: np.ndarray        #: bool, sticky: non-finite numbers appeared, the filter stayed inconsistent, or a
                                #: parameter left a factor MAX_PARAM_RATIO (100) around its initial guess
    repairs: np.ndarray         #: int, covariance repairs (symmetry / positive definiteness) so far
    missing: np.ndarray         #: int, missing measurement channels so far
    param_filter_on: np.ndarray  #: bool, False once the parameter filter was switched off
    switch_off_time: np.ndarray  #: float, time the parameter filter was switched off (NaN if not)
    ess: np.ndarray             #: effective sample size of a particle filter (NaN for Gaussian filters)


class Estimate(NamedTuple):
    """Belief after a step. Arrays are batched: ``B`` filters."""

    t: float                    #: time of the estimate (s)
    x: np.ndarray               #: (B, nx) state mean
    P: np.ndarray               #: (B, nx, nx) state covariance
    theta: np.ndarray           #: (B, k) estimated parameters, physical units
    theta_cov: np.ndarray       #: (B, k, k) their covariance
    param_names: tuple          #: names of the k estimated parameters
    state_names: tuple          #: names of the nx states
    health: Health

    @property
    def params(self) -> dict[str, np.ndarray]:
        """Estimated parameters by name, each ``(B,)``."""
        return {n: self.theta[:, i] for i, n in enumerate(self.param_names)}

    @property
    def params_std(self) -> dict[str, np.ndarray]:
        """Standard deviations of the estimated parameters by name, each ``(B,)``."""
        sd = np.sqrt(np.maximum(np.diagonal(self.theta_cov, axis1=-2, axis2=-1), 0.0))
        return {n: sd[:, i] for i, n in enumerate(self.param_names)}

    @property
    def batch_size(self) -> int:
        return self.x.shape[0]


# --------------------------------------------------------------------------- helpers
def as_batch(value, batch: int, size: int, name: str) -> np.ndarray:
    """Broadcast ``value`` (scalar, ``(size,)`` or ``(batch, size)``) to ``(batch, size)`` floats (a new array)."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (batch, size):
        return value.copy()   # the common case in the step loop, without the generic conversion
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full((size,), float(arr))
    if arr.shape == (size,):
        arr = np.broadcast_to(arr, (batch, size))
    if arr.shape != (batch, size):
        raise ValueError(f"{name} must have shape ({size},) or ({batch}, {size}), got {np.shape(value)}")
    return np.array(arr, dtype=float)


def as_batch_cov(value, batch: int, size: int, name: str) -> np.ndarray:
    """Covariance from std (scalar / ``(size,)`` / ``(batch, size)``) or full matrices ``(size, size)`` / ``(batch, size, size)``."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim >= 2 and arr.shape[-2:] == (size, size) and not (arr.ndim == 2 and arr.shape == (batch, size) and batch != size):
        out = np.broadcast_to(arr, (batch, size, size)).copy()
    else:
        std = as_batch(arr, batch, size, name)
        out = std[:, :, None] * np.eye(size) * std[:, None, :]
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return out


def symmetrize(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + np.swapaxes(P, -1, -2))


def repair_covariance(P: np.ndarray, floor: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """Symmetrise ``P (B, n, n)`` and make it positive definite.

    Returns ``(P_repaired, repaired (B,) bool)``; ``repaired`` marks matrices
    that were not positive definite (their eigenvalues are clipped to
    ``floor`` times their largest one). Symmetrising alone is not counted.
    """
    P = symmetrize(P)
    try:
        np.linalg.cholesky(P)
        return P, np.zeros(P.shape[0], dtype=bool)
    except np.linalg.LinAlgError:
        pass
    w, V = np.linalg.eigh(P)
    scale = np.maximum(np.abs(w).max(axis=-1, keepdims=True), 1e-300)
    bad = (w <= floor * scale).any(axis=-1)
    w = np.maximum(w, floor * scale)
    fixed = (V * w[..., None, :]) @ np.swapaxes(V, -1, -2)
    return np.where(bad[:, None, None], symmetrize(fixed), P), bad


def mask_missing(y: np.ndarray, S: np.ndarray, C: np.ndarray, observed: np.ndarray):
    """Condition on the observed channels only.

    ``y (B, nz)`` innovation, ``S (B, nz, nz)`` innovation covariance,
    ``C (B, n, nz)`` cross covariance, ``observed (B, nz)`` bool. Missing channels
    get zero innovation, zero cross covariance and a unit decoupled variance, so
    the gain ``C S^-1`` has exactly zero columns for them and the update equals
    the update on the observed channels alone.
    """
    if observed.all():
        return y, S, C
    obs = observed.astype(float)
    pair = obs[:, :, None] * obs[:, None, :]
    miss_eye = (1.0 - obs)[:, :, None] * np.eye(y.shape[-1])
    return np.where(observed, y, 0.0), S * pair + miss_eye, C * obs[:, None, :]


def gain_and_nis(y: np.ndarray, S: np.ndarray, C: np.ndarray):
    """Kalman gain ``K = C S^-1 (B, n, nz)`` and NIS ``y' S^-1 y (B,)`` through one Cholesky solve."""
    L = np.linalg.cholesky(S)
    # K = C S^-1  <=>  S K^T = C^T
    Kt = np.linalg.solve(np.swapaxes(L, -1, -2), np.linalg.solve(L, np.swapaxes(C, -1, -2)))
    w = np.linalg.solve(L, y[..., None])[..., 0]
    return np.swapaxes(Kt, -1, -2), np.einsum("bi,bi->b", w, w)


def known_theta(known, names: Sequence[str], batch: int) -> np.ndarray:
    """Full theta rows ``(batch, len(names))`` of the known (not estimated) parameters.

    ``known`` is ``None`` (default vehicle), a ``VehicleParams``, or a mapping whose
    values are scalars or ``(batch,)`` arrays (one vehicle per run, e.g. from an
    env with ``param_ranges``); every row is validated as a ``VehicleParams``.
    """
    if known is None or isinstance(known, VehicleParams):
        row = VehicleParams.from_any(known).theta(names)
        return np.broadcast_to(row, (batch, len(names))).copy()
    if not isinstance(known, Mapping):
        raise TypeError(f"known must be a VehicleParams, a mapping or None, got {type(known).__name__}")
    cols = {}
    for k, v in known.items():
        arr = np.asarray(v, dtype=float) if v is not None else None
        if arr is not None and arr.ndim and arr.shape != (batch,):
            raise ValueError(f"known value of {k!r} must be a scalar or have shape ({batch},), got {arr.shape}")
        cols[k] = v if arr is None else np.broadcast_to(arr, (batch,))
    if all(c is None or np.all(c == c[0]) for c in cols.values()):
        row = VehicleParams.from_any({k: (None if c is None else float(c[0])) for k, c in cols.items()})
        return np.broadcast_to(row.theta(names), (batch, len(names))).copy()
    rows = [VehicleParams.from_any({k: (None if c is None else float(c[b])) for k, c in cols.items()})
            for b in range(batch)]
    return np.stack([r.theta(names) for r in rows])


# --------------------------------------------------------------------------- config
@dataclass(frozen=True)
class SwitchOff:
    """Freeze the parameter filter once it has converged (the paper's proposed extension).

    When the relative standard deviation of every estimated parameter stays below
    ``rel_std`` for ``hold`` seconds, the parameter filter of that run is switched
    off and the state filter runs alone with the parameters fixed.
    """

    rel_std: float = 0.005
    hold: float = 5.0


# --------------------------------------------------------------------------- the base class
class Estimator:
    """Base class of all estimators: argument handling, log-parameters, health, switch-off.

    Subclasses set ``name`` and implement :meth:`_init_belief` and :meth:`_step`;
    they hold their belief in attributes of their own and report it through
    :meth:`_belief`.

    Args:
        model: ``"kinematic"``, ``"four-wheel"`` or a :class:`~vehicle_env.models.VehicleModel`
            (the model the filter assumes).
        estimate: names of the parameters to estimate (any subset of the model's
            ``param_names``); default ``lf, lr`` (kinematic) / ``m, Cx, Cy`` (four-wheel).
        known: values of the parameters not estimated (dict or VehicleParams; default vehicle
            for missing names). For the four-wheel model this is how the cascade passes ``lf, lr``.
        sensor, dt, substeps, CA, J: build the model when ``model`` is a name.
        batch_size: number ``B`` of independent filters.
        process_noise: state random-walk std per step ``(nx,)`` or ``(B, nx)``; default the env's.
        measurement_noise: std per channel ``(nz,)`` or ``(B, nz)``; default the env's.
        param_noise: parameter random-walk, relative std per step (log space) ``(k,)`` or scalar;
            default :attr:`param_rate` ``* sqrt(dt)``.
        param_noise_decay: ``gamma``: the parameter random-walk *variance* is multiplied by it each step;
            default ``exp(-dt / decay_time)``.
        switch_off: a :class:`SwitchOff` (or ``True`` for the default one) to freeze converged parameters.
        nis_window: steps of the moving NIS mean used for the consistency flag.
    """

    name: ClassVar[str] = "base"
    #: default parameter random walk when ``param_noise`` is not given: relative std per sqrt(second),
    #: by model (per step ``rate * sqrt(dt)``: 0.2 %/sqrt(s) is 2e-4 per step at 0.01 s, 6.3e-4 at 0.1 s)
    param_rate: ClassVar[Mapping[str, float]] = {"kinematic": 2e-3, "four-wheel": 2e-3}
    #: time constant (s) over which the random-walk variance fades when ``param_noise_decay`` is not
    #: given, ``gamma = exp(-dt / tau)``, by model; ``None`` means no decay
    decay_time: ClassVar[Mapping[str, float] | None] = {"kinematic": 20.0, "four-wheel": 20.0}

    def __init__(
        self,
        model: str | VehicleModel = "four-wheel",
        estimate: Sequence[str] | None = None,
        known: Mapping[str, float] | VehicleParams | None = None,
        *,
        sensor: str = "full-state",
        dt: float | None = None,
        substeps: int = 1,
        CA: float = 0.5,
        J: float | None = None,
        batch_size: int = 1,
        process_noise=None,
        measurement_noise=None,
        param_noise=None,
        param_noise_decay: float | None = None,
        switch_off: SwitchOff | bool | None = None,
        nis_window: int = 100,
    ) -> None:
        self.model = model if isinstance(model, VehicleModel) else make_model(model, dt=dt, sensor=sensor,
                                                                                substeps=substeps, CA=CA, J=J)
        m = self.model
        if int(batch_size) != batch_size or batch_size < 1:
            raise ValueError(f"batch_size must be a positive integer, got {batch_size!r}")
        self.B = B = int(batch_size)
        names = tuple(DEFAULT_ESTIMATE[m.name] if estimate is None else estimate)
        unknown = [n for n in names if n not in m.param_names]
        if unknown or not names or len(set(names)) != len(names):
            raise ValueError(f"cannot estimate {list(names)} with the {m.name} model; choose a non-empty subset "
                             f"of {list(m.param_names)} without repeats")
        self.param_names = names
        self.k = len(names)
        self._est_idx = np.array([m.param_names.index(n) for n in names])
        self._theta_known = known_theta(known, m.param_names, B)

        self.Q = as_batch_cov(default_process_noise(m.name) if process_noise is None else process_noise,
                              B, m.nx, "process_noise")
        self.R = as_batch_cov(default_measurement_noise(m.name, m.sensor) if measurement_noise is None
                              else measurement_noise, B, m.nz, "measurement_noise")
        pn = self.param_rate[m.name] * np.sqrt(m.dt) if param_noise is None else param_noise
        self.param_noise = as_batch(pn, B, self.k, "param_noise")
        if np.any(self.param_noise < 0):
            raise ValueError(f"param_noise must be non-negative, got {param_noise!r}")
        if param_noise_decay is None:
            param_noise_decay = 1.0 if self.decay_time is None else float(np.exp(-m.dt / self.decay_time[m.name]))
        if not (0.0 < param_noise_decay <= 1.0):
            raise ValueError(f"param_noise_decay must be in (0, 1], got {param_noise_decay!r}")
        self.gamma = float(param_noise_decay)
        self.switch_off = SwitchOff() if switch_off is True else (switch_off or None)
        if nis_window < 1:
            raise ValueError(f"nis_window must be >= 1, got {nis_window!r}")
        self.nis_window = int(nis_window)
        self.nis_bound = float(chi2.ppf(0.999, self.nis_window * m.nz) / (self.nis_window * m.nz))
        self._estimate: Estimate | None = None

    # ------------------------------------------------------------------ parameters
    def full_theta(self, phi: np.ndarray) -> np.ndarray:
        """Full model theta ``(B, ..., ntheta)`` from log-parameters ``phi (B, ..., k)`` (known ones filled in)."""
        lead = phi.shape[:-1]
        if not lead or lead[0] != self.B:
            raise ValueError(f"phi must be batch-first (B={self.B}, ..., k), got shape {phi.shape}")
        theta = np.empty(lead + (self.model.ntheta,))
        theta[...] = self._theta_known.reshape((self.B,) + (1,) * (len(lead) - 1) + (self.model.ntheta,))
        theta[..., self._est_idx] = np.exp(phi)
        return theta

    def _prior(self, theta0, theta_std0) -> tuple[np.ndarray, np.ndarray]:
        """Log-space prior mean ``(B, k)`` and covariance ``(B, k, k)``."""
        B, k = self.B, self.k
        if theta0 is None:
            theta0 = DEFAULT_PARAMS.theta(self.param_names)
        if isinstance(theta0, Mapping):
            missing = [n for n in self.param_names if n not in theta0]
            extra = [n for n in theta0 if n not in self.param_names]
            if extra:
                raise ValueError(f"theta0 names {extra} are not estimated; estimated are {list(self.param_names)}")
            theta0 = [theta0.get(n, getattr(DEFAULT_PARAMS, n)) if n in missing else theta0[n] for n in self.param_names]
        th = as_batch(theta0, B, k, "theta0")
        bad = ~(np.isfinite(th) & (th > 0))
        if bad.any():
            b, j = np.argwhere(bad)[0]
            raise ValueError(f"initial value of parameter {self.param_names[j]!r} must be positive and finite, "
                             f"got {th[b, j]!r}")
        rel = as_batch(0.3 if theta_std0 is None else theta_std0, B, k, "theta_std0")
        if np.any(~np.isfinite(rel) | (rel <= 0)):
            raise ValueError(f"theta_std0 (relative prior std) must be positive and finite, got {theta_std0!r}")
        # relative std s -> log-normal with the same relative spread: var(log) = log(1 + s^2)
        var = np.log1p(rel**2)
        return np.log(th), var[:, :, None] * np.eye(k)

    # ------------------------------------------------------------------ public API
    def reset(self, x0=None, P0=None, theta0=None, theta_std0=None, seed: int | None = None) -> Estimate:
        """Start all ``B`` filters afresh.

        Args:
            x0: initial state mean ``(nx,)`` or ``(B, nx)``; default the env's default initial state.
            P0: initial state covariance: std ``(nx,)`` / ``(B, nx)`` or matrices; default
                ``diag(measurement_noise)`` on measured states, 1.0 elsewhere.
            theta0: initial parameter guess: dict by name, ``(k,)`` or ``(B, k)``; default the default vehicle.
            theta_std0: relative prior std of each parameter (default 0.3), scalar, ``(k,)`` or ``(B, k)``.
            seed: seed of the estimator's own random generator (particle filters).
        """
        m = self.model
        x0 = INITIAL_STATE[m.name] if x0 is None else x0
        x = as_batch(x0, self.B, m.nx, "x0")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"x0 must be finite, got {x0!r}")
        P = as_batch_cov(np.ones(m.nx) if P0 is None else P0, self.B, m.nx, "P0")
        phi, Pphi = self._prior(theta0, theta_std0)
        self.rng = np.random.default_rng(seed)
        self.t = 0.0
        self._qp = self.param_noise**2           # current parameter random-walk variance (B, k)
        self._repairs = np.zeros(self.B, dtype=int)
        self._missing = np.zeros(self.B, dtype=int)
        self._nis_mean = np.ones(self.B)
        self._incons_steps = np.zeros(self.B, dtype=int)
        self._diverged = np.zeros(self.B, dtype=bool)
        self._param_on = np.ones(self.B, dtype=bool)
        self._below_since = np.full(self.B, np.nan)
        self._switch_time = np.full(self.B, np.nan)
        self._phi0 = phi.copy()
        self._init_belief(x, P, phi, Pphi)
        zeros = np.zeros(self.B)
        self._estimate = self._make_estimate(zeros, zeros.astype(int), np.full(self.B, np.nan))
        return self._estimate

    def step(self, u, z) -> Estimate:
        """Predict with the applied input ``u (B, nu)`` and condition on ``z (B, nz)``.

        A NaN in ``z`` means that channel is missing this step; the update uses the rest.
        ``(nu,)`` / ``(nz,)`` are accepted when ``B = 1``.
        """
        if self._estimate is None:
            raise RuntimeError(f"{type(self).__name__}.step() called before reset()")
        m = self.model
        u = as_batch(u, self.B, m.nu, "u")
        if not np.isfinite(u.sum()):
            raise ValueError(f"input u must be finite, got {u!r}")
        z = as_batch(z, self.B, m.nz, "z")
        missing = np.isnan(z)
        if missing.any():
            if np.isinf(z).any():
                raise ValueError("observation z contains inf; use NaN for a missing channel")
            self._missing += missing.sum(axis=1)
        elif not np.isfinite(z.sum()):
            raise ValueError("observation z contains inf; use NaN for a missing channel")
        observed = ~missing
        prev = self._snapshot()
        nis, dof, ess = self._step(u, np.where(observed, z, 0.0), observed, self._param_on.copy())
        self.t += m.dt
        self._qp = self._qp * self.gamma
        self._check_health(prev, nis, dof)
        self._update_switch_off()
        self._estimate = self._make_estimate(nis, dof, ess)
        return self._estimate

    @property
    def estimate(self) -> Estimate | None:
        """The current estimate (``None`` before :meth:`reset`)."""
        return self._estimate

    # ------------------------------------------------------------------ subclass hooks
    def _init_belief(self, x, P, phi, Pphi) -> None:  # pragma: no cover - abstract
        """Set the belief: state ``x (B, nx)``, ``P (B, nx, nx)``, log-params ``phi (B, k)``, ``Pphi (B, k, k)``."""
        raise NotImplementedError

    def _step(self, u, z, observed, param_on) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover
        """One predict/update. Returns ``(nis (B,), dof (B,), ess (B,) or NaN)``.

        ``z`` has missing channels replaced by 0 and ``observed (B, nz)`` marks the
        real ones; ``param_on (B,)`` says where the parameter filter still runs
        (elsewhere the parameters must stay as they are). Use ``self._qp`` (B, k) as
        the parameter random-walk variance of this step.
        """
        raise NotImplementedError

    def _belief(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover
        """Current ``(x (B, nx), P (B, nx, nx), phi (B, k), Pphi (B, k, k))`` (log-space parameters)."""
        raise NotImplementedError

    def _set_belief(self, x, P, phi, Pphi, where: np.ndarray) -> None:  # pragma: no cover
        """Overwrite the belief of the runs ``where (B,)`` (used to restore diverged runs)."""
        raise NotImplementedError

    def _snapshot(self):
        return tuple(np.copy(a) for a in self._belief())

    def _count_repairs(self, repaired: np.ndarray) -> None:
        """Subclasses call this with the ``(B,)`` mask returned by :func:`repair_covariance`."""
        self._repairs += repaired.astype(int)

    # ------------------------------------------------------------------ health, switch-off
    def _check_health(self, prev, nis, dof) -> None:
        x, P, phi, Pphi = self._belief()
        with np.errstate(over="ignore", invalid="ignore"):   # a sum is finite iff all its terms are (or it overflows)
            finite = np.isfinite(x.sum(1) + P.sum((1, 2)) + phi.sum(1) + Pphi.sum((1, 2)) + nis)
        if not finite.all():
            bad = ~finite
            self._diverged |= bad
            self._set_belief(*prev, where=bad)   # keep the last finite belief: never a silent NaN
            nis = np.where(bad, np.nan, nis)
        alpha = 1.0 / self.nis_window
        per_dof = np.where(dof > 0, np.nan_to_num(nis, nan=0.0) / np.maximum(dof, 1), 1.0)
        self._nis_mean = (1 - alpha) * self._nis_mean + alpha * per_dof
        over = self._nis_mean > self.nis_bound
        self._incons_steps = np.where(over, self._incons_steps + 1, 0)
        # persistently inconsistent: over the bound for five windows in a row
        # physically implausible: a parameter more than a factor MAX_PARAM_RATIO away from its prior
        self._diverged |= ((self._incons_steps > 5 * self.nis_window)
                           | (np.abs(phi - self._phi0) > _LOG_MAX_RATIO).any(axis=1))

    def _update_switch_off(self) -> None:
        if self.switch_off is None:
            return
        _, _, _, Pphi = self._belief()
        rel = np.sqrt(np.diagonal(Pphi, axis1=1, axis2=2)).max(axis=1)
        below = (rel < self.switch_off.rel_std) & self._param_on
        self._below_since = np.where(below, np.where(np.isnan(self._below_since), self.t, self._below_since), np.nan)
        hit = below & (self.t - self._below_since >= self.switch_off.hold - 1e-12)
        self._switch_time = np.where(hit, self.t, self._switch_time)
        self._param_on &= ~hit

    def _make_estimate(self, nis, dof, ess) -> Estimate:
        x, P, phi, Pphi = self._belief()
        theta = np.exp(phi)
        theta_cov = theta[:, :, None] * Pphi * theta[:, None, :]
        health = Health(
            nis=np.asarray(nis, float).copy(), dof=np.asarray(dof).astype(int), nis_mean=self._nis_mean.copy(),
            nis_bound=self.nis_bound, inconsistent=self._incons_steps > 0, diverged=self._diverged.copy(),
            repairs=self._repairs.copy(), missing=self._missing.copy(), param_filter_on=self._param_on.copy(),
            switch_off_time=self._switch_time.copy(), ess=np.asarray(ess, float).copy(),
        )
        return Estimate(self.t, x.copy(), P.copy(), theta, theta_cov, self.param_names, self.model.state_names, health)
