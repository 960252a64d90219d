"""The estimator interface, its containers and the machinery every filter shares.

Every estimator runs ``B`` independent filters in lockstep on ``(B, ...)``
arrays (a single run is ``B = 1``) and exposes::

    est = estimators.make("dukf", model="four-wheel", estimate=("m", "Cx", "Cy"), batch_size=B)
    estimate = est.reset(theta0={"m": 1500, "Cx": 1.8e5, "Cy": 4e4}, seed=0)
    estimate = est.step(u, z)          # u (B, nu) applied input, z (B, nz) observation (NaN = missing)
    estimate = est.reset(rows=[2], theta0=...)   # restart run 2 only (e.g. after its episode ended)

``step`` first predicts with ``u`` from the previous belief (the state at the
time of the previous observation) and then conditions on ``z``, i.e. it
follows the Gymnasium loop ``z = env.step(u)``.

Parameters are estimated in log space, ``phi = log(theta)``: every estimated
parameter stays positive whatever the filter does, and relative settings
("a random walk of 0.25 % of the parameter per step") become plain standard
deviations of ``phi``. The estimate reports physical values:
``theta = exp(phi_mean)`` and ``cov(theta) = diag(theta) cov(phi) diag(theta)``
(first-order).

Arguments that may differ per run follow one fixed rule
(:mod:`estimators.core.arguments`): per name, a scalar, a ``(k,)`` sequence (one
value per name), a ``(B, k)`` array or a dict ``{name: scalar or (B,)}``;
covariances ``(n, n)`` or ``(B, n, n)``. Standard deviations and covariances
are separate arguments (``process_noise`` / ``process_cov``,
``measurement_noise`` / ``measurement_cov``, ``x_std0`` / ``P0``): nothing is
inferred from a shape.

Notation: the paper (like Thrun's *Probabilistic Robotics*) writes ``R`` for
process noise and ``Q`` for measurement noise, the opposite of filterpy. This
API names them in words; internally ``self.Q`` is the process and ``self.R``
the measurement noise covariance (filterpy's convention).

Randomness (particle filters): run ``i`` of a filter reset with ``seed=s``
draws from its own stream seeded with ``s + i`` (:mod:`vehicle_env.streams`),
so a run's result does not depend on the batch it is part of.
"""

from __future__ import annotations

from typing import Any, ClassVar, Mapping, Sequence

import numpy as np

from vehicle_env.defaults import INITIAL_STATE, measurement_noise as default_measurement_noise
from vehicle_env.defaults import process_noise as default_process_noise
from vehicle_env.models import VehicleModel, make_model
from vehicle_env.params import DEFAULT_PARAMS, VehicleParams, check_real
from vehicle_env.streams import RowStreams, row_seeds

from .arguments import (ArgumentError, backend_arg, covariance, names_arg, noise_variance, per_name,
                        representable_prior, rows_arg)
from .health import ABSURD, Health, HealthMonitor, SwitchOff
from .innovations import step_terms
from .known import known_theta, split_uncertain
from .limits import check, estimator_bytes
from .options import EstimatorOptions
from .types import Estimate, EstimateSequence, Prior, estimate_outputs

__all__ = ["Estimator", "DEFAULT_ESTIMATE", "DEFAULT_THETA_STD0", "default_theta", "noise_settings", "NOISE_SETTINGS"]

#: which parameters an estimator estimates by default, per model (the paper's split)
DEFAULT_ESTIMATE = {"kinematic": ("lf", "lr"), "four-wheel": ("m", "Cx", "Cy")}
#: default relative prior std of every estimated parameter
DEFAULT_THETA_STD0 = 0.3
#: default initial state std (every state channel) when neither ``x_std0`` nor ``P0`` is given
DEFAULT_X_STD0 = 1.0


def default_theta(names: Sequence[str]) -> np.ndarray:
    """The default vehicle's values of ``names`` ``(len(names),)``; ``J`` its inertia (3825 kg m^2), not NaN."""
    d = DEFAULT_PARAMS.as_dict()
    return np.array([d[n] for n in names], dtype=float)


#: the constructor's keyword settings that are per-run noise levels (checked by :func:`noise_settings`)
NOISE_SETTINGS = ("process_noise", "process_cov", "measurement_noise", "measurement_cov", "param_noise")


def noise_covariance(std, cov, std_name: str, cov_name: str, channels: Sequence[str], default, batch: int,
                     definite: bool = False) -> np.ndarray:
    """``(batch, n, n)`` noise covariance from standard deviations ``std`` (per channel: the per-name forms of
    :mod:`estimators.core.arguments`, default ``default``) or a covariance ``cov`` (not both)."""
    if std is not None and cov is not None:
        raise ArgumentError(f"give either {std_name} (standard deviations) or {cov_name} (covariance), not both")
    if cov is not None:
        return covariance(cov, batch, len(channels), cov_name, definite=definite)
    s = per_name(default if std is None else std, batch, channels, std_name, nonnegative=True)
    noise_variance(s, channels, std_name, definite)
    return s[:, :, None] * np.eye(len(channels)) * s[:, None, :]


def noise_settings(model: VehicleModel, batch: int, requested: Sequence[str], process_noise=None, process_cov=None,
                   measurement_noise=None, measurement_cov=None, param_noise=None, param_rate: float = 0.0):
    """The process and measurement noise covariances ``Q (B, nx, nx)``, ``R (B, nz, nz)`` and the parameter random
    walk ``(B, k)`` (default ``param_rate * sqrt(dt)``) of :class:`Estimator`'s noise settings, checked."""
    m = model
    Q = noise_covariance(process_noise, process_cov, "process_noise", "process_cov", m.state_names,
                         default_process_noise(m.name), batch)
    R = noise_covariance(measurement_noise, measurement_cov, "measurement_noise", "measurement_cov",
                         m.measurement_names, default_measurement_noise(m.name, m.sensor), batch, definite=True)
    pn = param_rate * np.sqrt(m.dt) if param_noise is None else param_noise
    return Q, R, per_name(pn, batch, tuple(requested), "param_noise", nonnegative=True)


def log_prior(theta0: np.ndarray, rel_std: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The log-space prior ``phi (B, k)``, ``Pphi (B, k, k)`` of means ``theta0 (B, k)`` and relative stds
    ``(B, k)``: the log-normal with the same relative spread, ``var(log theta) = log(1 + s^2)``."""
    return np.log(theta0), np.log1p(rel_std**2)[:, :, None] * np.eye(theta0.shape[1])


# --------------------------------------------------------------------------- the base class
class Estimator:
    """Base class of all estimators: argument handling, log-parameters, health, switch-off, per-run streams.

    Subclasses set ``name`` and implement :meth:`_init_belief`, :meth:`_step`,
    :meth:`_belief` and :meth:`_set_belief`. **Contract**: ``_step`` replaces its
    belief arrays by new ones (``self.x = ...``), it never writes into them, so that
    an :class:`Estimate` handed out earlier and the snapshot used to restore a
    diverged run stay valid.

    Args:
        model: ``"kinematic"``, ``"four-wheel"`` or a :class:`~vehicle_env.models.VehicleModel`
            (the model the filter assumes).
        estimate: name or names of the parameters to estimate (any subset of the model's
            ``param_names``, four-wheel ``lf, lr, m, Cx, Cy, CA, J``; ``"Cx"`` means ``("Cx",)``); default
            ``lf, lr`` (kinematic) / ``m, Cx, Cy`` (four-wheel). An estimated ``J`` is a parameter of its
            own, independent of ``m, lf, lr``.
        known: values of the parameters not estimated (dict of scalars or ``(B,)`` arrays, or a
            VehicleParams; default vehicle for missing names). This is where the four-wheel constants
            ``CA`` (default 0.5) and ``J`` go; ``J`` absent (or ``None``/NaN) means derived,
            ``((lf + lr) / 2)^2 m`` with the current ``lf, lr, m`` of each run. **Uncertain** known values:
            a tuple ``(mean, std)`` (or :class:`Uncertain`), e.g. ``{"CA": (0.55, 0.055)}``: the parameter
            is then estimated with that prior (log-normal with the same relative spread) and no random
            walk, so its uncertainty enters the reported covariance of the others (where the data say
            nothing about it, e.g. ``CA`` with a derived ``J``, it stays at its prior); it is reported
            with the estimated parameters (``Estimate.param_names`` = ``requested + considered``).
        sensor, dt, substeps: build the model when ``model`` is a name.
        batch_size: number ``B`` of independent filters.
        process_noise: state random-walk std per step (per state name; scalar, ``(nx,)``, ``(B, nx)`` or
            dict); default the env's (:mod:`vehicle_env.defaults`). ``process_cov``: the covariance
            ``(nx, nx)`` / ``(B, nx, nx)`` instead (not both).
        measurement_noise: std per measurement channel (same forms); default the env's.
            ``measurement_cov``: the covariance instead (not both).
        param_noise: parameter random walk, relative std per step (log space), per parameter name;
            default :attr:`param_rate` ``* sqrt(dt)``.
        options: the estimator's options (its family's :attr:`options_class`, or a mapping of them). The
            options every estimator has (:class:`~estimators.core.options.EstimatorOptions`) may also be given
            as flat keywords, as each family's (e.g. ``alpha`` for the sigma points):
            ``param_noise_decay`` (``gamma``: the parameter random-walk *variance* is multiplied by it each
            step; default ``exp(-dt / decay_time)``), ``switch_off`` (a :class:`SwitchOff`, or ``True`` for
            the default one, to freeze converged parameters), ``nis_window``, ``nis_alpha`` (window (steps) and
            two-sided level of the NIS consistency test), ``gate_alpha`` (level of the outlier gate, ``None``:
            no gating; see :mod:`estimators.core.health`).
        backend: ``"numba"`` (compiled kernels, the default for the built-in estimators when numba is
            installed and ``VEHICLE_ESTIMATION_NUMBA`` is not ``0``) or ``"numpy"`` (the readable reference;
            always used by plugins). Both give the same numbers (to rounding, tested to 1e-9).
    """

    name: ClassVar[str] = "base"
    #: default parameter random walk when ``param_noise`` is not given: relative std per sqrt(second),
    #: by model (per step ``rate * sqrt(dt)``). Four-wheel 0.2 %/sqrt(s) (2e-4 per step at 0.01 s). Kinematic
    #: 2 %/sqrt(s) (6.3e-3 per step at 0.1 s), fading over 50 s: with a smaller walk the filters carry the
    #: linearisation error of the first seconds (prior 30 % off, the lf/lr split weakly observed) as if it were
    #: information, and ended over-confident (|error|/std up to 7, +-2 std covering 50-80 % of held-out runs);
    #: with it they cover 96-97 % (``tests/test_calibration.py``, ``vehicle-estimation calibrate``).
    param_rate: ClassVar[Mapping[str, float]] = {"kinematic": 2e-2, "four-wheel": 2e-3}
    #: time constant (s) over which the random-walk variance fades when ``param_noise_decay`` is not
    #: given, ``gamma = exp(-dt / tau)``, by model; ``None`` means no decay
    decay_time: ClassVar[Mapping[str, float] | None] = {"kinematic": 50.0, "four-wheel": 20.0}
    #: the compiled kernels (``"module:function"``) a run of this estimator may call with ``backend="numba"``:
    #: what ``vehicle-estimation compile`` warms (:mod:`estimators.kernels.warm`); none for the numpy-only ones
    compiled_kernels: ClassVar[tuple[str, ...]] = ()
    #: True where a compiled kernel does the steps (set by :class:`estimators.kernels.backend.CompiledMixin`)
    _fast: bool = False
    #: the options of this estimator family (a frozen :class:`~estimators.core.options.Options` class)
    options_class: ClassVar[type[EstimatorOptions]] = EstimatorOptions
    #: this estimator's defaults where they differ from its family's (the paper's variants); ``None``: the family's
    default_options: ClassVar[EstimatorOptions | None] = None

    def __init__(
        self,
        model: str | VehicleModel = "four-wheel",
        estimate: str | Sequence[str] | None = None,
        known: Mapping[str, Any] | VehicleParams | None = None,
        *,
        sensor: str = "full-state",
        dt: float | None = None,
        substeps: int = 1,
        batch_size: int = 1,
        process_noise=None,
        process_cov=None,
        measurement_noise=None,
        measurement_cov=None,
        param_noise=None,
        backend: str | None = None,
        options: EstimatorOptions | Mapping[str, Any] | None = None,
        **settings,
    ) -> None:
        #: the options (:attr:`options_class`): ``options`` on top of this estimator's defaults, the flat keywords
        #: (``nis_window=200``, ``alpha=0.5``, ...) on top of that
        self.options = self._options_of(options, settings)
        o = self.options
        self.model = model if isinstance(model, VehicleModel) else make_model(model, dt=dt, sensor=sensor,
                                                                                substeps=substeps)
        m = self.model
        if isinstance(batch_size, bool) or int(batch_size) != batch_size or batch_size < 1:
            raise ArgumentError(f"batch_size must be a positive integer, got {batch_size!r}")
        self.B = B = int(batch_size)
        names = names_arg(DEFAULT_ESTIMATE[m.name] if estimate is None else estimate, m.param_names,
                          f"estimate: cannot estimate these with the {m.name} model")
        self.check_size(m, B, len(names), o)
        known, uncertain = split_uncertain(known, B, m.param_names)
        both = [n for n in uncertain if n in names]
        if both:
            raise ArgumentError(f"known: {both} given with an uncertainty but also estimated; give either "
                                "estimate=... (with theta0/theta_std0) or known={name: (mean, std)}")
        #: the parameters asked for (``estimate``) and those known with an uncertainty (``known={n: (mean, std)}``)
        self.requested = names
        self.considered = tuple(n for n in m.param_names if n in uncertain)
        self._uncertain = {n: uncertain[n] for n in self.considered}
        names = names + self.considered
        self.param_names = names
        self.k = len(names)
        self._est_idx = np.array([m.param_names.index(n) for n in names])
        self._theta_known = known_theta(known, m.param_names, B)
        self.Q, self.R, pn = noise_settings(m, B, self.requested, process_noise, process_cov, measurement_noise,
                                            measurement_cov, param_noise, self.param_rate[m.name])
        # an uncertain known constant is a constant: no random walk
        self.param_noise = np.concatenate([pn, np.zeros((B, len(self.considered)))], axis=1)
        if o.param_noise_decay is not None:
            self.gamma = float(o.param_noise_decay)
        else:
            self.gamma = 1.0 if self.decay_time is None else float(np.exp(-m.dt / self.decay_time[m.name]))
        self.switch_off = o.switch_off
        self._monitor_args = dict(window=o.nis_window, alpha=o.nis_alpha, gate_alpha=o.gate_alpha,
                                  whiteness_window=self._whiteness_window(o.nis_window))
        self.health_monitor = HealthMonitor(B, m.nz, self.k, **self._monitor_args)
        self.nis_window = self.health_monitor.window
        self._estimate: Estimate | None = None
        self._prior_used: Prior | None = None
        self._u_shape, self._z_shape = (B, m.nu), (B, m.nz)
        self._x_high = m.state_high
        self._x_high_min = float(self._x_high.min())
        self._u_high = m.input_high
        self._u_high_min = float(self._u_high.min())
        self._x_high_list, self._u_high_list = self._x_high.tolist(), self._u_high.tolist()
        self._absurd = np.zeros(B, dtype=bool)      # sticky: runs whose state estimate left the model's range
        self._absurd_any = False
        self._init_backend(backend)

    # ------------------------------------------------------------------ options and settings
    @classmethod
    def defaults(cls) -> EstimatorOptions:
        """This estimator's default options (:attr:`default_options`, else its family's :attr:`options_class`)."""
        return cls.default_options if cls.default_options is not None else cls.options_class()

    @classmethod
    def _options_of(cls, options, flat: Mapping[str, Any]) -> EstimatorOptions:
        if "CA" in flat or "J" in flat:
            raise TypeError(f"{cls.__name__}: CA= and J= are no longer estimator arguments; they are "
                            "parameters: pass known={'CA': ..., 'J': ...} (J absent = derived from lf, lr, m) "
                            "or estimate them (estimate=(..., 'CA'))")
        unknown = sorted(k for k in flat if k not in cls.options_class.keys())
        if unknown:
            raise TypeError(f"{cls.__name__}: unexpected keyword argument(s) {unknown}")
        return cls.options_class.build(options, flat, cls.defaults())

    @classmethod
    def check_settings(cls, settings: Mapping[str, Any], model: VehicleModel,
                       estimate: Sequence[str] | None = None) -> EstimatorOptions:
        """Check keyword settings of this estimator without building one (a sweep spec's ``estimator_options``):
        the options through :attr:`options_class` and the noise settings (``process_noise``, ``measurement_noise``,
        their ``*_cov``, ``param_noise``) and ``backend`` by the rules the constructor applies, for one run of
        ``model``. Returns the options; ``TypeError`` for a key the constructor does not take, ``ValueError``
        (the project's) for a bad value."""
        settings = dict(settings)
        noise = {k: settings.pop(k) for k in NOISE_SETTINGS if k in settings}
        backend_arg(settings.pop("backend", None))
        options = cls._options_of(None, settings)
        names = tuple(DEFAULT_ESTIMATE[model.name] if estimate is None else estimate)
        cls.check_size(model, 1, len(names), options)
        noise_settings(model, 1, names, **noise, param_rate=cls.param_rate[model.name])
        return options

    @classmethod
    def check_size(cls, model: VehicleModel, batch: int, k: int, options: EstimatorOptions) -> None:
        """Refuse a batch whose arrays cannot fit in this machine's memory (:mod:`estimators.core.limits`), before
        anything is allocated: ``ValueError`` naming ``batch_size`` (and ``num_particles``, ``nis_window``), the
        size and the limit."""
        particles, window = int(getattr(options, "num_particles", 0)), options.nis_window
        what = f"batch_size={batch}" + (f" with num_particles={particles}" if particles else "") + \
            (f" and nis_window={window}" if window != 100 else "")
        check(estimator_bytes(model.name, batch, k, particles, window), f"{what}: a {cls.__name__} of "
              f"{batch} runs", "choose a smaller batch_size" + (" or num_particles" if particles else "")
              + (" or nis_window" if window != 100 else ""))

    def _init_backend(self, backend) -> None:
        """A plugin (or an estimator without compiled kernel) runs the numpy reference."""
        if backend_arg(backend) not in (None, "numpy"):
            raise ArgumentError(f"backend={backend!r}: the {self.name!r} estimator has no compiled kernel; "
                             "use backend='numpy' (or None)")
        self.backend = "numpy"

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

    def prior(self, theta0=None, theta_std0=None) -> tuple[np.ndarray, np.ndarray]:
        """Log-space prior mean ``(B, k)`` and covariance ``(B, k, k)`` from a guess and its relative std.

        ``theta0``: per-name forms, default the default vehicle (names a dict leaves out too; ``J``: its
        inertia ``((lf + lr) / 2)^2 m`` = 3825 kg m^2);
        ``theta_std0``: relative std, per-name forms, default :data:`DEFAULT_THETA_STD0`. A relative std
        ``s`` becomes the log-normal with the same relative spread, ``var(log theta) = log(1 + s^2)``.
        """
        return log_prior(*self.prior_values(theta0, theta_std0))

    def prior_values(self, theta0=None, theta_std0=None) -> tuple[np.ndarray, np.ndarray]:
        """The prior means ``(B, k)`` and relative stds ``(B, k)`` in physical units (see :meth:`prior`),
        checked: the one place ``theta0`` and ``theta_std0`` are validated."""
        req = self.requested
        th = per_name(theta0, self.B, req, "theta0", default=default_theta(req), positive=True)
        rel = per_name(theta_std0, self.B, req, "theta_std0 (relative prior std)",
                       default=DEFAULT_THETA_STD0, positive=True)
        representable_prior(th, rel, req)
        if self.considered:             # known with an uncertainty: the prior is the known mean and std
            th_c = np.stack([self._uncertain[n][0] for n in self.considered], axis=1)
            rel_c = np.stack([self._uncertain[n][1] / self._uncertain[n][0] for n in self.considered], axis=1)
            representable_prior(th_c, rel_c, self.considered, "known (mean)", "known (std relative to the mean)")
            th, rel = np.concatenate([th, th_c], axis=1), np.concatenate([rel, rel_c], axis=1)
        return th, rel

    @property
    def prior_used(self) -> Prior | None:
        """The parameter prior of the last :meth:`reset` (per run: a partial reset changes its runs only);
        ``None`` before the first. Reports read the prior here rather than recompute it."""
        return self._prior_used

    # ------------------------------------------------------------------ public API
    def reset(self, x0=None, x_std0=None, P0=None, theta0=None, theta_std0=None, seed=None, rows=None) -> Estimate:
        """Start the ``B`` filters (or only the runs ``rows``) afresh.

        Args:
            x0: initial state mean (per state name: ``(nx,)``, ``(B, nx)`` or a dict); default the env's
                default initial state (:data:`vehicle_env.defaults.INITIAL_STATE`).
            x_std0: initial state std (per state name); default 1.0 on every state.
            P0: the initial state covariance ``(nx, nx)`` / ``(B, nx, nx)`` instead of ``x_std0`` (not both).
            theta0: initial parameter guess (per parameter name); default the default vehicle.
            theta_std0: relative prior std of each parameter (default 0.3).
            seed: seed of the runs' random streams (particle filters): an int ``s`` (run ``i`` uses ``s + i``),
                a sequence of ``B`` ints, or ``None`` (fresh entropy).
            rows: ``None`` (all runs) or the runs to restart (bool mask ``(B,)`` or indices); the others keep
                their belief, health and random streams. Per-run arguments are given for all ``B`` runs and
                used for the selected ones.

        Returns:
            Estimate: the belief of the ``B`` runs after the reset (``x (B, nx)``, ``theta (B, k)``, ...).
        """
        m, B = self.model, self.B
        sel = rows_arg(rows, B)
        full = bool(sel.all()) or self._estimate is None
        if not full and not sel.any():
            return self._estimate
        x = per_name(INITIAL_STATE[m.name] if x0 is None else x0, B, m.state_names, "x0")
        out = np.abs(x) > self._x_high
        if out.any():
            b, j = (int(i) for i in np.argwhere(out)[0])
            where = f", run {b}" if B > 1 else ""
            raise ValueError(f"x0 of {m.state_names[j]!r}{where} is {float(x[b, j])!r}, outside the {m.name} model's "
                             f"physical range [-{self._x_high[j]:g}, {self._x_high[j]:g}]")
        if x_std0 is not None and P0 is not None:
            raise ValueError("give either x_std0 (standard deviations) or P0 (covariance), not both")
        if P0 is not None:
            P = covariance(P0, B, m.nx, "P0")
        else:
            sd = per_name(DEFAULT_X_STD0 if x_std0 is None else x_std0, B, m.state_names, "x_std0", positive=True)
            with np.errstate(over="ignore", under="ignore"):
                P = sd[:, :, None] * np.eye(m.nx) * sd[:, None, :]
            bad = ~(np.isfinite(np.diagonal(P, axis1=1, axis2=2)) & (np.diagonal(P, axis1=1, axis2=2) > 0))
            if bad.any():
                b, j = (int(i) for i in np.argwhere(bad)[0])
                where = f", run {b}" if B > 1 else ""
                raise ValueError(f"x_std0 of {m.state_names[j]!r}{where} is {float(sd[b, j])!r}: its variance "
                                 "cannot be represented in float64")
        th0, rel0 = self.prior_values(theta0, theta_std0)
        phi, Pphi = log_prior(th0, rel0)
        seeds = row_seeds(seed, B, "seed")
        self._absurd = np.zeros(B, dtype=bool) if full else np.where(sel, False, self._absurd)
        self._absurd_any = bool(self._absurd.any())
        if full:
            sel = np.ones(B, dtype=bool)
            self.streams = RowStreams([np.random.default_rng(s) for s in seeds])
            self.t = 0.0
            self._qp = self.param_noise**2           # current parameter random-walk variance (B, k)
            self._t_run = np.zeros(B)
            self.health_monitor = HealthMonitor(B, m.nz, self.k, **self._monitor_args)
        else:
            self.streams.reseed(sel, [np.random.default_rng(seeds[i]) for i in np.flatnonzero(sel)])
            self._qp = np.where(sel[:, None], self.param_noise**2, self._qp)
            self._t_run = np.where(sel, 0.0, self._t_run)
        self.health_monitor.reset(sel, phi, np.diagonal(Pphi, axis1=1, axis2=2))
        self._init_belief(x, P, phi, Pphi, sel)
        ess = self._ess() if hasattr(self, "_ess") else np.full(B, np.nan)
        health = self.health_monitor.initial(ess)
        if not full and self._estimate is not None:
            prev = self._estimate.health
            health = health.where(sel, prev)
            th0 = np.where(sel[:, None], th0, self._prior_used.theta0)
            rel0 = np.where(sel[:, None], rel0, self._prior_used.theta_std0)
        self._prior_used = Prior(self.param_names, th0, rel0)
        self._estimate = self._make_estimate(health)
        return self._estimate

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

    def step(self, u, z) -> Estimate:
        """Predict with the applied input ``u (B, nu)`` and condition on ``z (B, nz)``.

        A NaN in ``z`` means that channel is missing this step; the update uses the rest (all NaN:
        prediction only).

        Args:
            u: ``(B, nu)`` the input applied over the step (``(nu,)`` accepted when ``B = 1``); finite.
            z: ``(B, nz)`` the measurement at the end of the step (``(nz,)`` when ``B = 1``); NaN = missing.

        Returns:
            Estimate: the belief after the step (``x (B, nx)``, ``P (B, nx, nx)``, ``theta (B, k)``,
                ``theta_cov (B, k, k)``, ``health``).

        Raises:
            ValueError: a wrong shape or a non-finite input, naming the run and the channel.
        """
        e = self._fast_step(u, z) if self._fast else self._reference_step(u, z)
        ua = u if type(u) is np.ndarray else np.asarray(u, dtype=float)     # checked by the step already
        if not self._absurd_any and self._within_ranges(e.x, e.P, ua):
            return e
        return self._flag_absurd(e, ua.reshape(self._u_shape))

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

    def _whiteness_window(self, nis_window: int) -> int:
        """Steps of the whiteness test's window: 10 s of data, at least the NIS window (:mod:`estimators.core.health`;
        ``nis_window`` checked by the options)."""
        return max(int(nis_window), int(round(10.0 / self.model.dt)))

    def _reference_step(self, u, z) -> Estimate:
        """:meth:`step` in numpy (the reference; plugins always take it)."""
        if self._estimate is None:
            raise RuntimeError(f"{type(self).__name__}.step() called before reset()")
        m, B = self.model, self.B
        u = self._parse_step_input(u, self._u_shape, "u")
        if not np.isfinite(u).all():
            b, j = np.argwhere(~np.isfinite(u))[0]
            raise ValueError(f"input u must be finite: run {b}, channel {m.input_names[j]!r} is {u[b, j]!r}")
        z = self._parse_step_input(z, self._z_shape, "z")
        missing = np.isnan(z)
        any_missing = missing.any()
        if np.isinf(z).any():
            b, j = np.argwhere(np.isinf(z))[0]
            raise ValueError(f"observation z: run {b}, channel {m.measurement_names[j]!r} is {z[b, j]!r}; "
                             "use NaN for a missing channel")
        observed = ~missing
        if any_missing:
            z = np.where(observed, z, 0.0)
        snap = self._snapshot()
        hm = self.health_monitor
        with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
            out = self._step(u, z, observed, hm.param_on)
            nis, dof, ess = out[0], out[1], out[2]
            accepted = out[3] if len(out) > 3 else np.ones(B, dtype=bool)
            nonfinite = ~self._belief_finite(nis)
        if nonfinite.any():
            self._set_belief(*snap, where=nonfinite)     # keep the last finite belief: never a silent NaN
        self.t += m.dt
        self._t_run = self._t_run + m.dt
        self._qp = self._qp * self.gamma
        rel = None
        if self.switch_off is not None:
            rel = np.sqrt(np.diagonal(self._belief()[3], axis1=1, axis2=2))
            rel = np.where(np.arange(self.k) < len(self.requested), rel, 0.0)   # the considered ones never shrink
        white, ll = step_terms(out[4] if len(out) > 4 else None, observed, accepted, nonfinite, nis)
        health = hm.update(nis, np.asarray(dof), accepted, missing.sum(axis=1) if any_missing else 0, nonfinite,
                           self._belief()[2], self._take_repairs(), self._t_run, rel, self.switch_off, ess, white, ll)
        self._estimate = self._make_estimate(health)
        return self._estimate

    @property
    def estimate(self) -> Estimate | None:
        """The current estimate (``None`` before :meth:`reset`)."""
        return self._estimate

    # ------------------------------------------------------------------ subclass hooks
    def _init_belief(self, x, P, phi, Pphi, rows) -> None:  # pragma: no cover - abstract
        """Set the belief of the runs ``rows (B,)`` bool: state ``x (B, nx)``, ``P (B, nx, nx)``, log-params
        ``phi (B, k)``, ``Pphi (B, k, k)`` (rows outside ``rows`` keep theirs; on the first reset all are set).
        Random draws come from ``self.streams`` (per run)."""
        raise NotImplementedError

    def _step(self, u, z, observed, param_on):  # pragma: no cover - abstract
        """One predict/update. Returns ``(nis (B,), dof (B,), ess (B,) or NaN[, accepted (B,) bool[, innovation]])``;
        ``innovation``: an :class:`estimators.core.innovations.Innovation` (the innovation and the covariance the NIS
        is computed against), from which the log-likelihood and the whiteness test follow (without it both are
        not reported: NaN / never flagged).

        ``z`` has missing channels replaced by 0 and ``observed (B, nz)`` marks the real ones; ``param_on
        (B,)`` says where the parameter filter still runs (elsewhere the parameters must stay as they are).
        Use ``self._qp`` (B, k) as the parameter random-walk variance of this step and :meth:`_gate` to
        reject outliers (``accepted``: the runs whose measurement was used).
        """
        raise NotImplementedError

    def _belief(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover
        """Current ``(x (B, nx), P (B, nx, nx), phi (B, k), Pphi (B, k, k))`` (log-space parameters)."""
        raise NotImplementedError

    def _set_belief(self, *snapshot, where: np.ndarray) -> None:  # pragma: no cover
        """Restore the runs ``where (B,)`` from a :meth:`_snapshot` (used for diverged runs)."""
        raise NotImplementedError

    def _snapshot(self) -> tuple:
        """References to the belief arrays (valid because ``_step`` replaces arrays, never writes into them)."""
        return tuple(self._belief())

    def _belief_finite(self, nis) -> np.ndarray:
        x, P, phi, Pphi = self._belief()[:4]
        # a sum is finite iff all its terms are (or it overflows, which is as bad)
        return np.isfinite(x.sum(1) + P.sum((1, 2)) + phi.sum(1) + Pphi.sum((1, 2)) + nis)

    def _count_repairs(self, repaired: np.ndarray) -> None:
        """Subclasses call this with the ``(B,)`` mask of covariances repaired this step."""
        self._repaired = self._repaired + repaired.astype(np.int64) if hasattr(self, "_repaired") else \
            repaired.astype(np.int64)

    def _take_repairs(self):
        r = getattr(self, "_repaired", 0)
        self._repaired = 0
        return r

    def _gate(self, nis: np.ndarray, dof: np.ndarray) -> np.ndarray:
        """bool ``(B,)``: runs whose measurement passes the outlier gate (see :mod:`estimators.core.health`)."""
        return self.health_monitor.gate(nis, dof)

    def _make_estimate(self, health: Health) -> Estimate:
        x, P, phi, Pphi = self._belief()[:4]
        theta = np.exp(phi)
        theta_cov = theta[:, :, None] * Pphi * theta[:, None, :]
        return Estimate(self.t, x, P, theta, theta_cov, self.param_names, self.model.state_names, health)
