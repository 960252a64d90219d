"""The estimator interface, its containers and the machinery every filter shares.

Every estimator runs ``B`` independent filters in lockstep on ``(B, ...)``
arrays (a single run is ``B = 1``) and exposes::

    est = estimators.make("dukf", model="four-wheel", estimate=("m", "Cx", "Cy"), batch_size=B)
    estimate = est.reset(theta0={"m": 1500, "Cx": 1.8e5, "Cy": 4e4}, seed=0)
    estimate = est.step(u, z)          # u (B, nu) applied input, z (B, nz) observation (NaN = missing)
    estimate = est.reset(rows=[2], theta0=...)   # restart run 2 only (e.g. after its episode ended)

``step`` first predicts with ``u`` from the previous belief (the state at the time of the previous observation) and
then conditions on ``z``, i.e. it follows the Gymnasium loop ``z = env.step(u)``.

Each parameter is estimated in its own space (:mod:`estimators.core.params`): a positive one in log space, ``phi =
log(theta)`` (it stays positive whatever the filter does, and relative settings, "a random walk of 0.25 % of the
parameter per step", become plain standard deviations of ``phi``), a signed one (the sensor offsets) as it is, with
absolute settings. The estimate reports physical values: ``theta = theta(phi_mean)`` and ``cov(theta) = J cov(phi)
J`` with ``J = dtheta/dphi`` (first-order).

Arguments that may differ per run follow one fixed rule (:mod:`estimators.core.arguments`): per name, a scalar, a
``(k,)`` sequence (one value per name), a ``(B, k)`` array or a dict ``{name: scalar or (B,)}``; covariances ``(n,
n)`` or ``(B, n, n)``. Standard deviations and covariances are separate arguments (``process_noise`` /
``process_cov``, ``measurement_noise`` / ``measurement_cov``, ``x_std0`` / ``P0``): nothing is inferred from a
shape.

Notation: the paper (like Thrun's *Probabilistic Robotics*) writes ``R`` for process noise and ``Q`` for measurement
noise, the opposite of filterpy. This API names them in words; internally ``self.Q`` is the process and ``self.R``
the measurement noise covariance (filterpy's convention).

Randomness (particle filters): run ``i`` of a filter reset with ``seed=s`` draws from its own stream seeded with ``s
+ i`` (:mod:`vehicle_env.streams`), so a run's result does not depend on the batch it is part of."""

from __future__ import annotations

from typing import Any, ClassVar, Mapping, Sequence

import numpy as np

from vehicle_env.defaults import INITIAL_STATE
from vehicle_env.models import VehicleModel, make_model
from vehicle_env.params import VehicleParams
from vehicle_env.streams import RowStreams, row_seeds

from .arguments import ArgumentError, backend_arg, covariance, per_name, representable_prior, rows_arg
from .health import Health, HealthMonitor, SwitchOff  # noqa: F401 (SwitchOff: re-exported)
from .innovations import step_terms
from .inputs import InputChecks
from .known import known_theta, split_uncertain
from .options import EstimatorOptions
from .params import (DEFAULT_ESTIMATE, DEFAULT_THETA_STD0, NOISE_SETTINGS, ParamSpace, default_theta, estimate_names,  # noqa: F401
                     log_prior, noise_covariance, noise_settings)
from .ranges import RangeChecks
from .settings import Settings
from .types import Estimate, Prior

__all__ = ["Estimator", "DEFAULT_ESTIMATE", "DEFAULT_THETA_STD0", "default_theta", "noise_settings", "NOISE_SETTINGS"]

#: default initial state std (every state channel) when neither ``x_std0`` nor ``P0`` is given
DEFAULT_X_STD0 = 1.0


# --------------------------------------------------------------------------- the base class
class Estimator(Settings, InputChecks, RangeChecks):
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
        sensor, dt, substeps, tyre, layout: build the model when ``model`` is a name (``tyre="magic-formula"``:
            the plant's saturating tyres, with the full layout: ``mu`` and the offsets ``b_r, b_ay, b_delta``
            become estimable, see :mod:`estimators.core.params`; such a model runs the numpy reference).
        batch_size: number ``B`` of independent filters.
        process_noise: state random-walk std per step (per state name; scalar, ``(nx,)``, ``(B, nx)`` or
            dict); default the env's (:mod:`vehicle_env.defaults`). ``process_cov``: the covariance
            ``(nx, nx)`` / ``(B, nx, nx)`` instead (not both).
        measurement_noise: std per measurement channel (same forms); default the env's.
            ``measurement_cov``: the covariance instead (not both).
        input_noise: std of the measured input per input channel (per-name forms; default ``None`` = 0, the input
            is exact): the Gaussian filters (dual and joint) model the true input of the noisy channels as a latent state, the
            measured one as its measurement (:mod:`estimators.filters.latent`); ``input_walk``: the latent
            input's integrated random walk (std per step of its rate's increment; default 0.3 x ``input_noise``).
        param_noise: parameter random walk per step and parameter name: a relative std (log space) for a
            positive parameter, an absolute one for a signed offset; default :attr:`param_rate` ``* sqrt(dt)``
            (``mu`` x10, the offsets 0: :data:`~estimators.core.params.RATE_FACTOR`).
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
    #: whether ``input_noise=`` (a latent input, :mod:`estimators.filters.latent`) is supported
    supports_input_noise: ClassVar[bool] = False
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
        tyre: str | None = None,
        layout: str | None = None,
        batch_size: int = 1,
        process_noise=None,
        process_cov=None,
        measurement_noise=None,
        measurement_cov=None,
        param_noise=None,
        input_noise=None,
        input_walk=None,
        backend: str | None = None,
        options: EstimatorOptions | Mapping[str, Any] | None = None,
        **settings,
    ) -> None:
        #: the options (:attr:`options_class`): ``options`` on top of this estimator's defaults, the flat keywords
        #: (``nis_window=200``, ``alpha=0.5``, ...) on top of that
        self.options = self._options_of(options, settings)
        o = self.options
        if isinstance(model, VehicleModel):
            if (tyre is not None and tyre != model.tyre) or (layout is not None and layout != model.layout):
                raise ArgumentError(f"tyre={tyre!r}, layout={layout!r} given with a model of tyre={model.tyre!r}, "
                                    f"layout={model.layout!r}: give the model or its name with tyre=/layout=")
            self.model = model
        else:
            self.model = make_model(model, dt=dt, sensor=sensor, substeps=substeps, tyre=tyre or "linear",
                                    layout=layout)
        m = self.model
        if isinstance(batch_size, bool) or int(batch_size) != batch_size or batch_size < 1:
            raise ArgumentError(f"batch_size must be a positive integer, got {batch_size!r}")
        self.B = B = int(batch_size)
        names = estimate_names(estimate, m)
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
        #: the parameters' spaces (log for the positive ones, identity for the signed offsets)
        self.space = ParamSpace(names)
        self._theta_known = known_theta(known, m.param_names, B)
        if input_noise is not None and np.any(np.asarray(input_noise, dtype=object) != 0) and \
                not self.supports_input_noise:
            raise ArgumentError(f"input_noise={input_noise!r}: the {self.name!r} estimator has no latent input yet; "
                                "use 'dukf', 'dekf', 'jukf' or 'jekf' (or input_noise=None)")
        self._input_noise, self._input_walk = input_noise, input_walk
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
    def _init_backend(self, backend) -> None:
        """A plugin (or an estimator without compiled kernel) runs the numpy reference."""
        if backend_arg(backend) not in (None, "numpy"):
            raise ArgumentError(f"backend={backend!r}: the {self.name!r} estimator has no compiled kernel; "
                             "use backend='numpy' (or None)")
        self.backend = "numpy"
        #: one line when the backend asked for is not the one that runs (e.g. a full-layout model), else None
        self.backend_note = None

    # ------------------------------------------------------------------ parameters
    def full_theta(self, phi: np.ndarray) -> np.ndarray:
        """Full model theta ``(B, ..., ntheta)`` from log-parameters ``phi (B, ..., k)`` (known ones filled in)."""
        lead = phi.shape[:-1]
        if not lead or lead[0] != self.B:
            raise ValueError(f"phi must be batch-first (B={self.B}, ..., k), got shape {phi.shape}")
        theta = np.empty(lead + (self.model.ntheta,))
        theta[...] = self._theta_known.reshape((self.B,) + (1,) * (len(lead) - 1) + (self.model.ntheta,))
        theta[..., self._est_idx] = self.space.theta(phi)
        return theta

    def phi_of(self, theta: np.ndarray) -> np.ndarray:
        """The filter-space parameters ``phi (..., k)`` of physical values ``theta (..., k)`` (inverse of the map in
        :meth:`full_theta`)."""
        return self.space.phi(theta)

    def prior(self, theta0=None, theta_std0=None) -> tuple[np.ndarray, np.ndarray]:
        """Filter-space prior mean ``(B, k)`` and covariance ``(B, k, k)`` from a guess and its std.

        ``theta0``: per-name forms, default the default vehicle (names a dict leaves out too; ``J``: its
        inertia ``((lf + lr) / 2)^2 m`` = 3825 kg m^2; ``mu`` 1, the offsets 0);
        ``theta_std0``: per-name forms, **relative** for a positive parameter (default :data:`DEFAULT_THETA_STD0`:
        a relative std ``s`` becomes the log-normal with the same relative spread, ``var(log theta) = log(1 +
        s^2)``), **absolute** for a signed one (default :data:`~estimators.core.params.SIGNED_STD0`).
        """
        return self.space.prior(*self.prior_values(theta0, theta_std0))

    def prior_values(self, theta0=None, theta_std0=None) -> tuple[np.ndarray, np.ndarray]:
        """The prior means ``(B, k)`` and stds ``(B, k)`` (relative / absolute: see :meth:`prior`) in physical
        units, checked: the one place ``theta0`` and ``theta_std0`` are validated."""
        req = self.requested
        th, rel = ParamSpace(req).prior_values(theta0, theta_std0, self.B)
        if self.considered:             # known with an uncertainty: the prior is the known mean and std
            sp = ParamSpace(self.considered)
            th_c = np.stack([self._uncertain[n][0] for n in self.considered], axis=1)
            rel_c = np.stack([self._uncertain[n][1] / np.where(g, self._uncertain[n][0], 1.0)
                              for n, g in zip(self.considered, sp.log)], axis=1)
            if sp.log.any():
                li = np.flatnonzero(sp.log)
                representable_prior(th_c[:, li], rel_c[:, li], tuple(self.considered[i] for i in li), "known (mean)",
                                    "known (std relative to the mean)")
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
            theta_std0: prior std of each parameter: relative for a positive one (default 0.3), absolute for a
                signed offset (default :data:`~estimators.core.params.SIGNED_STD0`).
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
        phi, Pphi = self.space.prior(th0, rel0)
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
        self.health_monitor.reset(sel, phi, np.diagonal(Pphi, axis1=1, axis2=2), capped=self.space.log)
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
        counted = (np.arange(self.k) < len(self.requested)) & self.space.log
        if self.switch_off is not None and (counted.any() or self.space.all_log):
            rel = np.sqrt(np.diagonal(self._belief()[3], axis1=1, axis2=2))
            # the considered ones never shrink; the signed ones (absolute stds) never count for the switch-off (an
            # estimator of offsets only never switches off)
            rel = np.where(counted, rel, 0.0)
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
        theta = self.space.theta(phi)
        theta_cov = self.space.cov(theta, Pphi)
        return Estimate(self.t, x, P, theta, theta_cov, self.param_names, self.model.state_names, health)
