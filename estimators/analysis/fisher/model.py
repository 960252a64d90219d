r"""Fisher information and Cramér-Rao lower bounds on the vehicle parameters, for B drives at once.

For a given drive (inputs ``u (T, B, nu)``, true initial state ``x0``, true
parameters ``theta``, noise levels) :func:`fisher_information` computes the
Fisher information ``I (B, k, k)`` of the ``k`` estimated parameters and the
Cramér-Rao lower bound (CRLB) on the standard deviation of any unbiased
estimator of each one. Batch-first numpy: the ``B`` drives go through the
model together (one call per time step), no Python loop over runs.

Data model (the environments' own, :mod:`vehicle_env.envs.base`)::

    x_{k+1} = step(x_k, u_k, theta) + w_k,     w_k ~ N(0, diag(process_noise**2))
    z_k     = h(x_{k+1}, u_k, theta) + v_k,     v_k ~ N(0, diag(measurement_noise**2)),   k = 0 .. T-1

``z_k`` is the observation returned by the ``k``-th ``env.step`` (what
:func:`estimators.analysis.runs.simulate` records in ``sim.z``); the
observation returned by ``reset`` is not used. The initial state ``x_0`` is
known exactly (``S_0 = 0``: a bound for an estimator told the true initial
state, hence also a valid, slightly optimistic bound for one that is not), or,
with ``x0_unknown=True``, an unknown non-random nuisance: the information is
computed for ``(theta, x_0)`` (``S_0 = [0 | I]``) and reduced to ``theta`` by the
Schur complement. (A *random* initial state ``x_0 ~ N(x0, P0)`` is not offered
for the vehicles: with ``dF/dtheta`` in the model, a wide ``P0`` acts as an
excitation and adds information instead of removing it; the linear core
:func:`fisher_linear_gaussian` takes ``P0`` for models where that is meant.)

**Without process noise** the state trajectory is a deterministic function of
``theta`` and the Fisher information of the Gaussian measurements is exact::

    S_0 = dx_0/dtheta = 0,   (x_{k+1}, F_k, G_k) = model.step_jac(x_k, u_k, theta),   S_{k+1} = F_k S_k + G_k
    H_k = Hx_k S_{k+1} + Hp_k        (Hx, Hp from model.measure_jac(x_{k+1}, u_k, theta))
    I   = sum_k H_k^T R^-1 H_k

**With process noise** the model is linearised along the true trajectory
(noise-free by default, or the one given as ``x``) and :func:`fisher_information`
returns the *exact* expected Fisher information of that linear Gaussian
state-space model, in innovation form (the Kalman filter run with the true
parameters and the true noise covariances gives independent innovations
``nu_k ~ N(0, S_k)``)::

    I_ij = sum_k  E[dnu_k/dtheta_i^T S_k^-1 dnu_k/dtheta_j] + 0.5 tr(S_k^-1 dS_k/dtheta_i S_k^-1 dS_k/dtheta_j)

The innovation sensitivities ``dnu_k/dtheta`` are random (they depend on the
data through the filter); their expectation splits into the mean part (the
filter sensitivity recursion run on noise-free data, which is what a plug-in
evaluation gives) and ``tr(S_k^-1 Cov(dnu_k/dtheta_j, dnu_k/dtheta_i))``, which
this module propagates exactly with the joint covariance of the true state,
the filter's estimate and its sensitivities (Cavanaugh & Shumway 1996, "On
computing the expected Fisher information matrix for state-space model
parameters"). The covariance recursions need the derivatives of the
linearisation with respect to theta, ``dF_k/dtheta`` and ``dHx_k/dtheta``
(total derivatives: the linearisation point ``x_k(theta)`` moves with theta);
they are obtained by central finite differences of ``model.step_jac`` and
``model.measure_jac`` along ``(dx_k, dtheta) = h (S_k e_i, e_i)``, with the
relative step ``fd_step``. ``covariance_terms=False`` drops them (``dF = dHx = 0``:
then ``dS = dK = 0`` and only the mean part remains). On the default drives they
change the bounds by 1e-6 (four-wheel multisine, 60 s) and 4e-4 (kinematic
sine-steer, 100 s) relative (and cost little: the model call per step
dominates either way); they matter when the process noise, not the input, excites the
dynamics (on a straight drive they make ``lf, Cy`` formally identifiable from
the noise-driven lateral motion, with bounds far above 100 %). The linear Gaussian core is
exposed as :func:`fisher_linear_gaussian` and tested against the closed form
``dmu^T Sigma^-1 dmu + 0.5 tr(Sigma^-1 dSigma Sigma^-1 dSigma)`` of the stacked
measurement vector.

**Bounds.** ``crlb_cov = I^-1``; a parameter whose direction is (numerically)
in the null space of ``I`` is unidentifiable: its std is ``inf``, its
covariances with the other parameters are set to 0 (undefined), the
``identifiable`` flag is ``False`` and ``singular`` says the run has such a
direction; the identifiable parameters get the bound of the pseudo-inverse,
which is theirs. Never a ``LinAlgError`` or a NaN. The estimators work with
``log theta``: to first order ``std(log theta) = std(theta) / theta``, which is
``crlb_rel_std`` (also available as ``crlb_log_std``; ``log_info`` is the
information about ``log theta``).

**The full layout** (``make_model("four-wheel", tyre="magic-formula")``, or
``layout="full"`` with linear tyres): any subset of ``m, Cx, Cy, ..., mu, b_r,
b_ay, b_delta`` is estimated with the model's exact parameter columns
(``step_jac``'s ``G``, ``measure_jac``'s ``Hp``: ``mu`` through the Magic-Formula
forces, ``b_delta`` through the steering ``u[4] - b_delta``, ``b_r`` and ``b_ay``
added to the gyro and the accelerometer). Each parameter keeps the space the
estimators give it (:data:`vehicle_env.params.PARAM_SPACE`, ``FisherResult.space``):
a positive one ``log``, a signed offset ``identity`` (any finite value, 0
included; its finite-difference step is absolute, ``fd_step * max(|theta|, 1)``).
``crlb_std`` is in the parameter's unit, the unit of the estimators' reported std
(absolute for an offset); ``crlb_space_std`` is the bound in the estimators' own
space, ``std(phi)`` (relative for a positive parameter, absolute for an offset),
the bound of ``phi_info = J I J`` with ``J = dtheta/dphi``. With linear tyres
``mu`` has no column: it is unidentifiable (``inf``), as is ``b_ay`` without an
accelerometer. Where the drive never nears the tyres' limit the information
about ``mu`` is small and its bound large (above its prior, which the
estimators carry and this classical bound does not: add ``1 / var`` to
``phi_info`` for the Bayesian one, as :func:`estimators.analysis.runs.crlb_std`
does for a parameter known with an uncertainty).

**Measured** (default noise of :mod:`vehicle_env.defaults`, initial state known;
relative CRLB std, sensor noise only / with process noise):

* four-wheel ``multisine`` 60 s, ``m, Cx, Cy`` (``lf, lr`` known):
  0.039 %, 0.033 %, 0.41 % / 0.40 %, 0.40 %, 0.57 %;
* kinematic ``sine-steer`` 100 s, ``lf, lr``: 1.83 %, 1.83 % / 4.34 %, 4.34 %
  (correlation -0.997: the wheelbase is well determined, the split is not).

With the process noise the four-wheel bound on ``m`` is 6.8 kg; the Dual UKF's
final estimates over 128 noise seeds of that drive spread by 8.3 kg (1.1-1.3x
the bound for all three parameters).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from vehicle_env import defaults
from vehicle_env.models import VehicleModel, make_model
from vehicle_env.params import DEFAULT_PARAMS, EXTRA_PARAM_NAMES, PARAM_SPACE, explicit_inertia

from ...core.base import DEFAULT_ESTIMATE
from .kalman import fisher_linear_gaussian
from .linearise import _Linearisation, _deterministic, _diag, _schur, _stochastic
from .result import RCOND, FisherResult, crlb_from_info, make_result


__all__ = ["FisherResult", "fisher_information", "crlb_for_simulation", "crlb_from_info",
           "fisher_linear_gaussian"]

# ----------------------------------------------------------------------------- vehicle models
def _names(model: VehicleModel, estimate_names) -> tuple[str, ...]:
    if isinstance(estimate_names, str):
        estimate_names = (estimate_names,)
    try:
        names = tuple(estimate_names)
    except TypeError:
        raise ValueError(f"estimate_names must be a sequence of parameter names, got {estimate_names!r}") from None
    bad = [n for n in names if n not in model.param_names]
    if not names or bad or len(set(names)) != len(names):
        raise ValueError(f"estimate_names must be a non-empty subset of {list(model.param_names)} without "
                         f"repeats, got {list(names)!r}")
    return names


def _per_run(value, name: str, B: int, n: int, labels: Sequence[str], allow_zero: bool) -> np.ndarray:
    """A per-channel std ``(n,)`` / ``(B, n)`` (or scalar) as ``(B, n)``; ``ValueError`` naming the offender."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numbers {list(labels)}, got {value!r}") from None
    if a.ndim == 0 or a.shape == (n,) or a.shape == (B, n):
        a = np.broadcast_to(a, (B, n))
    else:
        raise ValueError(f"{name} must have shape ({n},) or ({B}, {n}) {list(labels)}, got shape {a.shape}")
    low_ok = a >= 0 if allow_zero else a > 0
    bad = ~(np.isfinite(a) & low_ok)
    if bad.any():
        b, j = np.argwhere(bad)[0]
        need = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{name} must be {need} and finite: run {b}, channel {labels[j]!r} is {a[b, j]!r}")
    return np.array(a)


def fisher_information(model: VehicleModel, u, x0, theta, estimate_names: Sequence[str], measurement_noise,
                       process_noise=None, *, x0_unknown: bool = False, x=None, observed=None,
                       covariance_terms: bool = True, fd_step: float = 1e-5, rcond: float = RCOND) -> FisherResult:
    """Fisher information and Cramér-Rao bounds of the estimated parameters for ``B`` drives.

    Args:
        model: any model, any sensor (``make_model(name, dt, sensor)``).
        u: ``(T, B, nu)`` inputs; ``u[k]`` is applied over step ``k`` and ``z_k`` measures ``x_{k+1}``.
        x0: ``(B, nx)`` or ``(nx,)`` true initial state.
        theta: ``(B, ntheta)`` or ``(ntheta,)`` true full parameter vector in ``model.param_names`` order
            (four-wheel: ``CA``, ``J`` included; NaN ``J`` = derived from ``lf, lr, m``, then ``J`` cannot be
            estimated).
        estimate_names: the ``k`` estimated parameters, a subset of ``model.param_names`` (the others known).
        measurement_noise: ``(nz,)`` or ``(B, nz)`` measurement noise std per channel (> 0).
        process_noise: ``None``, or ``(nx,)`` / ``(B, nx)`` process noise std per state per step (>= 0).
            ``None`` or all zeros: the exact deterministic-trajectory information; otherwise the exact
            information of the model linearised along the trajectory (module docstring).
        x0_unknown: ``False`` (the initial state is known exactly) or ``True``: ``x0`` is an unknown,
            non-random nuisance; the information is computed for ``(theta, x0)`` and ``info`` is the
            effective information of ``theta`` (the Schur complement ``I_tt - I_tx I_xx^+ I_xt``).
        x: ``None`` (noise-free trajectory from ``x0``, the default) or ``(T, B, nx)`` the trajectory to
            linearise along (e.g. the recorded true states ``sim.x``); ``x[k]`` is the state after step ``k``.
        observed: ``None`` (all observed), ``(T, B)`` or ``(T, B, nz)`` bool; ``False`` = missing
            observation/channel (e.g. after a run terminated). A run with nothing observed from some step
            on stops there.
        covariance_terms: with process noise, include ``dF/dtheta`` and ``dHx/dtheta`` (central
            differences with relative step ``fd_step``); ``False`` keeps only the mean part (faster).
        fd_step: relative step of those central differences.
        rcond: relative eigenvalue threshold of an unidentifiable direction (see :func:`crlb_from_info`).

    Returns:
        FisherResult: ``info (B, k, k)``, ``crlb_cov (B, k, k)``, ``crlb_std (B, k)``,
            ``crlb_rel_std (B, k)``, ``identifiable (B, k)``, ``singular (B,)``, ``param_names``.

    Raises:
        ValueError: naming the argument and the value on bad input, or if the trajectory becomes
            non-finite at an observed step (the model has no other notion of its domain: the four-wheel
            model below ``vx ~ 1 m/s``, where the environment terminates, is the caller's care).
    """
    if not isinstance(model, VehicleModel):
        raise ValueError(f"model must be a VehicleModel (vehicle_env.models.make_model), got {model!r}")
    names = _names(model, estimate_names)
    idx = np.array([model.param_names.index(n) for n in names])
    nx, nu, nz, ntheta = model.nx, model.nu, model.nz, model.ntheta
    try:
        u = np.asarray(u, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"u must be an array of numbers (T, B, {nu}), got {u!r}") from None
    if u.ndim != 3 or u.shape[-1] != nu or u.shape[0] < 1 or u.shape[1] < 1:
        raise ValueError(f"u must have shape (T, B, {nu}) {list(model.input_names)}, got shape {u.shape}")
    if not np.isfinite(u).all():
        t_, b_, j_ = np.argwhere(~np.isfinite(u))[0]
        raise ValueError(f"u is not finite: step {t_}, run {b_}, channel {model.input_names[j_]!r} "
                         f"is {u[t_, b_, j_]!r}")
    T, B = u.shape[:2]
    try:
        x0 = np.asarray(x0, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"x0 must be an array of numbers {list(model.state_names)}, got {x0!r}") from None
    if x0.shape not in ((nx,), (B, nx)):
        raise ValueError(f"x0 must have shape ({nx},) or ({B}, {nx}) {list(model.state_names)}, got shape {x0.shape}")
    if not np.isfinite(x0).all():
        raise ValueError(f"x0 must be finite, got {x0!r}")
    x0 = np.array(np.broadcast_to(x0, (B, nx)))
    try:
        theta = np.asarray(theta, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"theta must be an array of numbers {list(model.param_names)}, got {theta!r}") from None
    if theta.shape not in ((ntheta,), (B, ntheta)):
        raise ValueError(f"theta must have shape ({ntheta},) or ({B}, {ntheta}) {list(model.param_names)}, "
                         f"got shape {theta.shape}")
    theta = np.array(np.broadcast_to(theta, (B, ntheta)))
    space = tuple(PARAM_SPACE.get(n, "log") for n in names)
    signed_all = np.array([PARAM_SPACE.get(n, "log") != "log" for n in model.param_names])
    bad = ~(np.isfinite(theta) & ((theta > 0) | signed_all))          # the offsets: any finite value
    if "J" in model.param_names:               # NaN J = derived from lf, lr, m: fine unless J is estimated
        jj = model.param_names.index("J")
        derived = np.isnan(theta[:, jj])
        if "J" in names and derived.any():
            raise ValueError(f"J is estimated but derived (NaN) in run {int(np.argmax(derived))}: a derived J "
                             "has no parameter of its own; give the true J explicitly")
        bad[:, jj] &= ~derived
    if bad.any():
        b_, j_ = np.argwhere(bad)[0]
        need = "finite" if signed_all[j_] else "positive and finite"
        raise ValueError(f"theta must be {need}: run {b_}, parameter {model.param_names[j_]!r} "
                         f"is {theta[b_, j_]!r}")
    sig = _per_run(measurement_noise, "measurement_noise", B, nz, model.measurement_names, allow_zero=False)
    q = None if process_noise is None else _per_run(process_noise, "process_noise", B, nx, model.state_names, True)
    if x0_unknown not in (True, False):
        raise ValueError(f"x0_unknown must be True or False, got {x0_unknown!r}")
    if x is not None:
        try:
            x = np.asarray(x, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"x must be an array of numbers (T, B, {nx}), got {x!r}") from None
        if x.shape != (T, B, nx):
            raise ValueError(f"x must have shape ({T}, {B}, {nx}) {list(model.state_names)}, got shape {x.shape}")
        if not np.isfinite(x).all():
            raise ValueError("x (the trajectory to linearise along) must be finite")
    if observed is None:
        obs = np.ones((T, B, nz), dtype=bool)
    else:
        obs = np.asarray(observed)
        if obs.dtype != bool:
            raise ValueError(f"observed must be a boolean array, got dtype {obs.dtype}")
        if obs.shape == (T, B):
            obs = np.repeat(obs[:, :, None], nz, axis=2)
        if obs.shape != (T, B, nz):
            raise ValueError(f"observed must have shape ({T}, {B}) or ({T}, {B}, {nz}), got shape {obs.shape}")
    if not (np.isfinite(fd_step) and 0 < fd_step < 0.1):
        raise ValueError(f"fd_step must be in (0, 0.1), got {fd_step!r}")
    if not (np.isfinite(rcond) and 0 < rcond < 1):
        raise ValueError(f"rcond must be in (0, 1), got {rcond!r}")
    # a run is active up to its last observed step; afterwards it is held (and contributes nothing)
    any_obs = obs.any(axis=2)                                                   # (T, B)
    last = np.where(any_obs.any(axis=0), T - 1 - np.argmax(any_obs[::-1], axis=0), -1)
    active = np.arange(T)[:, None] <= last[None, :]                             # (T, B)
    T_eff = int(last.max()) + 1
    stochastic = q is not None and bool((q > 0).any())
    lin = _Linearisation(model, u, x0, theta, idx, bool(x0_unknown), x, active, covariance_terms and stochastic,
                         fd_step, signed=np.array([sp != "log" for sp in space]))
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        if stochastic:
            info = _stochastic(lin, sig, _diag(q**2), obs, T_eff)
        else:
            info = _deterministic(lin, sig, obs, T_eff)
    if not np.isfinite(info).all():
        raise ValueError("the Fisher information is not finite: the drive leaves the model's domain")
    if x0_unknown:
        info = _schur(info, idx.size, rcond)
    return make_result(names, theta[:, idx], info, rcond, stochastic, space)


def crlb_for_simulation(sim, estimate_names: Sequence[str] | None = None, process_noise: bool = True, *,
                        measurement_noise=None, process_noise_std=None, x0_unknown: bool = False,
                        trajectory: str = "nominal", model: VehicleModel | None = None, tyre: str = "linear",
                        layout: str | None = None, covariance_terms: bool = True,
                        rcond: float = RCOND) -> FisherResult:
    """Cramér-Rao bounds for the drives of a :func:`estimators.analysis.runs.simulate` result.

    ``sim`` supplies ``u (T, B, nu)``, ``x0 (B, nx)``, ``params`` (true, scalar or ``(B,)`` by name),
    ``model``, ``sensor``, ``dt`` (and ``z``, ``x``, ``terminated``). ``estimate_names`` defaults to
    the estimators' default (:data:`estimators.core.base.DEFAULT_ESTIMATE`). The noise levels default to
    the environment defaults of :mod:`vehicle_env.defaults`; pass ``measurement_noise`` /
    ``process_noise_std`` if the simulation used others (a simulation does not record them).
    ``process_noise=False`` gives the bound from the sensor noise alone. ``trajectory="nominal"``
    linearises along the noise-free trajectory from ``sim.x0``, ``"recorded"`` along ``sim.x``.
    Missing observations (NaN in ``sim.z``) and, for a terminated run, its termination step and
    everything after are left out. ``model`` overrides the one built from ``sim`` (e.g. other
    ``substeps``: a simulation does not record them). The true ``CA`` and ``J`` come from ``sim.params``
    per run; ``J`` is derived from ``m, lf, lr`` (as the estimators assume) where the simulated ``J``
    equals the derived one, and is a parameter of its own (independent of ``m``) elsewhere or when it is
    among ``estimate_names`` (then its true value is the plant's inertia).

    The full layout (``tyre="magic-formula"``, ``layout="full"`` or a ``model`` of that layout: the estimators'
    model, whose bound this is): the true ``mu`` and offsets come from ``sim.extra_params`` (a plant without them:
    the default vehicle's, ``mu = 1`` and no offset), and the model is driven, as the estimators are, with the
    steering its sensor reads (the applied one plus the true ``b_delta``). Input noise and delay are not in the
    data model: the bound is that of inputs measured without noise and aligned.
    """
    if trajectory not in ("nominal", "recorded"):
        raise ValueError(f"trajectory must be 'nominal' or 'recorded', got {trajectory!r}")
    if not isinstance(process_noise, (bool, np.bool_)):
        raise ValueError(f"process_noise must be True or False (the std is process_noise_std), got {process_noise!r}")
    u = np.asarray(sim.u, dtype=float)
    T, B = u.shape[:2]
    params = dict(sim.params)
    if model is None:
        model = make_model(sim.model, dt=sim.dt, sensor=sim.sensor, tyre=tyre, layout=layout)
    elif not isinstance(model, VehicleModel):
        raise ValueError(f"model must be a VehicleModel or None, got {model!r}")
    names = DEFAULT_ESTIMATE[model.name] if estimate_names is None else estimate_names
    if "J" in model.param_names and "J" in params and "J" not in names:
        params["J"] = explicit_inertia(params)          # NaN (derived) where it equals ((lf + lr) / 2)^2 m
    if model.layout == "full":              # mu and the offsets: the plant's, else the default vehicle's
        extras = getattr(sim, "extra_params", {}) or {}
        for n in EXTRA_PARAM_NAMES:
            params.setdefault(n, extras.get(n, getattr(DEFAULT_PARAMS, n)))
    missing = [n for n in model.param_names if n not in params]
    if missing:
        raise ValueError(f"sim.params lacks the true value of {missing}")
    theta = np.stack([np.broadcast_to(np.asarray(params[n], float), (B,)) for n in model.param_names], axis=-1)
    if "b_delta" in model.param_names:      # the model steers with u[4] - b_delta: give it the sensor's reading
        u = u.copy()
        u[..., model.input_names.index("delta")] += theta[:, model.param_names.index("b_delta")]
    sig = defaults.measurement_noise(model.name, model.sensor) if measurement_noise is None else measurement_noise
    q = None
    if process_noise:
        q = defaults.process_noise(model.name) if process_noise_std is None else process_noise_std
    elif process_noise_std is not None:
        raise ValueError("process_noise_std given with process_noise=False; pass process_noise=True to use it")
    z = np.asarray(sim.z, dtype=float)
    observed = np.isfinite(z)
    term = np.asarray(getattr(sim, "terminated", np.zeros(B, bool)), bool)
    for b in np.flatnonzero(term):
        gone = ~observed[:, b].any(axis=-1)
        first = int(np.argmax(gone)) if gone.any() else T
        observed[max(first - 1, 0):, b] = False   # the termination step returns the last valid observation
    x = np.asarray(sim.x, dtype=float) if trajectory == "recorded" else None
    return fisher_information(model, u, sim.x0, theta, names, sig, q, x0_unknown=x0_unknown, x=x,
                              observed=observed, covariance_terms=covariance_terms, rcond=rcond)
