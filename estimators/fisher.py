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
:func:`estimators.experiments.runs.simulate` records in ``sim.z``); the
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

from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from vehicle_env.models import VehicleModel

__all__ = ["FisherResult", "fisher_information", "crlb_for_simulation", "crlb_from_info",
           "fisher_linear_gaussian"]

#: default relative eigenvalue threshold below which a direction of the (scaled) information is unidentifiable
RCOND = 1e-10
#: a parameter whose squared component in the null space exceeds this is unidentifiable
_NULL_COMPONENT = 1e-6


# ----------------------------------------------------------------------------- result
@dataclass(frozen=True, eq=False)
class FisherResult:
    """Fisher information and Cramér-Rao bounds of ``B`` drives (frozen).

    Attributes
    ----------
    param_names : tuple of str, the ``k`` estimated parameters (order of every ``k`` axis)
    theta : (B, k) true values of the estimated parameters
    info : (B, k, k) Fisher information about ``theta`` (physical units)
    crlb_cov : (B, k, k) Cramér-Rao bound on the covariance (``info^-1``; rows/columns of an
        unidentifiable parameter: ``inf`` on the diagonal, 0 elsewhere)
    crlb_std : (B, k) bound on the standard deviation, physical units (``inf`` if unidentifiable)
    crlb_rel_std : (B, k) ``crlb_std / |theta|``, i.e. the bound on ``std(log theta)`` to first order
    identifiable : (B, k) bool, ``False`` where the parameter lies in a null direction of ``info``
    singular : (B,) bool, the run's information has a null direction (some parameter unidentifiable)
    process_noise : bool, whether process noise was part of the model
    """

    param_names: tuple
    theta: np.ndarray
    info: np.ndarray
    crlb_cov: np.ndarray
    crlb_std: np.ndarray
    crlb_rel_std: np.ndarray
    identifiable: np.ndarray
    singular: np.ndarray
    process_noise: bool

    @property
    def crlb_log_std(self) -> np.ndarray:
        """(B, k) bound on ``std(log theta)`` (first order: ``= crlb_rel_std``)."""
        return self.crlb_rel_std

    @property
    def log_info(self) -> np.ndarray:
        """(B, k, k) Fisher information about ``log theta``: ``theta_i theta_j I_ij``."""
        return self.info * self.theta[:, :, None] * self.theta[:, None, :]

    def _col(self, name: str) -> int:
        if name not in self.param_names:
            raise ValueError(f"unknown parameter name {name!r}; this result holds {list(self.param_names)}")
        return self.param_names.index(name)

    def std(self, name: str) -> np.ndarray:
        """(B,) bound on the std of parameter ``name``, physical units."""
        return self.crlb_std[:, self._col(name)]

    def rel_std(self, name: str) -> np.ndarray:
        """(B,) relative bound on the std of parameter ``name``."""
        return self.crlb_rel_std[:, self._col(name)]


# ----------------------------------------------------------------------------- bounds from information
def crlb_from_info(info, rcond: float = RCOND) -> tuple[np.ndarray, np.ndarray]:
    """Cramér-Rao covariance bound ``(cov (B, k, k), identifiable (B, k))`` from ``info (B, k, k)``.

    The information is scaled to unit diagonal (zero-information parameters
    keep a zero row) and eigen-decomposed; eigenvalues at or below
    ``rcond * max eigenvalue`` are null directions. A parameter with a
    component in a null direction (squared component above 1e-6) is
    unidentifiable: ``inf`` variance, zero covariances with the others. The
    rest get the pseudo-inverse, which for a parameter orthogonal to the null
    space is its bound. Raises ``ValueError`` if ``info`` is not finite, not
    square or has a negative diagonal.
    """
    I = np.asarray(info, dtype=float)
    if I.ndim < 2 or I.shape[-1] != I.shape[-2]:
        raise ValueError(f"info must have shape (..., k, k), got shape {I.shape}")
    if not np.isfinite(I).all():
        raise ValueError("info must be finite, got non-finite entries")
    if not (np.isfinite(rcond) and 0 < rcond < 1):
        raise ValueError(f"rcond must be in (0, 1), got {rcond!r}")
    I = 0.5 * (I + np.swapaxes(I, -1, -2))
    d = np.diagonal(I, axis1=-2, axis2=-1)
    if (d < 0).any():
        raise ValueError(f"info has a negative diagonal entry ({d.min()!r}); it is not an information matrix")
    k = I.shape[-1]
    pos = d > 0
    scale = np.where(pos, 1.0 / np.sqrt(np.where(pos, d, 1.0)), 0.0)           # (..., k)
    N = I * scale[..., :, None] * scale[..., None, :]
    w, V = np.linalg.eigh(N)                                                   # ascending
    wmax = np.max(w, axis=-1, keepdims=True)
    null = w <= rcond * np.maximum(wmax, 1.0)             # N has a unit diagonal: wmax >= 1 if there is any information
    inv_w = np.where(null, 0.0, 1.0 / np.where(null, 1.0, w))
    covn = (V * inv_w[..., None, :]) @ np.swapaxes(V, -1, -2)
    null_component = np.sum(V**2 * null[..., None, :], axis=-1)                # (..., k)
    identifiable = pos & (null_component <= _NULL_COMPONENT)
    cov = covn * scale[..., :, None] * scale[..., None, :]
    both = identifiable[..., :, None] & identifiable[..., None, :]
    cov = np.where(both, cov, 0.0)
    eye = np.eye(k, dtype=bool)
    cov = np.where(eye & ~identifiable[..., None, :], np.inf, cov)
    return cov, identifiable


def _result(names, theta_est, info, rcond, process_noise) -> FisherResult:
    cov, ident = crlb_from_info(info, rcond)
    var = np.diagonal(cov, axis1=-2, axis2=-1)
    std = np.sqrt(var)                       # inf stays inf; var >= 0 (pseudo-inverse of a PSD matrix)
    rel = std / np.abs(theta_est)
    info = 0.5 * (info + np.swapaxes(info, -1, -2))
    for a in (theta_est, info, cov, std, rel, ident):
        a.setflags(write=False)
    singular = ~ident.all(axis=-1)
    singular.setflags(write=False)
    return FisherResult(tuple(names), theta_est, info, cov, std, rel, ident, singular, bool(process_noise))


# ----------------------------------------------------------------------------- linear Gaussian core
class _KFState(NamedTuple):
    """Filter-sensitivity state after the update with ``z_{k-1}`` (or the prior for ``k = 0``)."""
    Pf: np.ndarray     # (B, nx, nx) filtered covariance
    dPf: np.ndarray    # (B, p, nx, nx) its derivatives
    md: np.ndarray     # (B, p, nx) mean of the filtered estimate's sensitivity d xhat_{k|k} / d theta
    Xi: np.ndarray     # (B, n, n) covariance of [e_k, xhat_{k|k}, D_{k|k,1..p}] (deviations, fluctuations)


def _kf_init(P0, dP0, p) -> _KFState:
    B, nx = P0.shape[0], P0.shape[-1]
    n = nx * (2 + p)
    Xi = np.zeros((B, n, n))
    Xi[:, :nx, :nx] = P0
    return _KFState(P0.copy(), dP0.copy(), np.zeros((B, p, nx)), Xi)


def _T(a):
    return a.swapaxes(-1, -2)


def _kf_step(st: _KFState, A, dA, Q, dQ, C, dC, dy, R, dR) -> tuple[_KFState, np.ndarray]:
    """One predict + update of the innovation-form Fisher information; returns ``(state, dI (B, p, p))``.

    ``A (B, nx, nx)`` maps ``x_k`` to ``x_{k+1}``, ``C (B, nz, nx)`` measures ``x_{k+1}`` (``z_k``);
    ``dA (B, p, nx, nx)``, ``dC (B, p, nz, nx)``, ``dQ (B, p, nx, nx)``, ``dR (B, p, nz, nz)`` their
    derivatives; ``dy (B, nz, p)`` the derivative of the mean of ``z_k``.
    """
    Pf, dPf, md, Xi = st
    B, p, nx = md.shape
    nz = C.shape[-2]
    n = Xi.shape[-1]
    AT = _T(A)
    # --- predict
    P = A @ Pf @ AT + Q
    t1 = dA @ (Pf @ AT)[:, None]
    dP = t1 + _T(t1) + A[:, None] @ dPf @ AT[:, None] + dQ
    md_p = np.einsum("bij,bpj->bpi", A, md)
    Phi = np.zeros((B, n, n))
    Phi[:, :nx, :nx] = A
    Phi[:, nx:2 * nx, nx:2 * nx] = A
    for i in range(p):
        r = (2 + i) * nx
        Phi[:, r:r + nx, nx:2 * nx] = dA[:, i]
        Phi[:, r:r + nx, r:r + nx] = A
    Xi = Phi @ Xi @ _T(Phi)
    Xi[:, :nx, :nx] += Q
    # --- innovation
    CT = _T(C)
    PCT = P @ CT
    S = C @ PCT + R
    S = 0.5 * (S + _T(S))
    Sinv = np.linalg.inv(S)
    Sinv = 0.5 * (Sinv + _T(Sinv))
    t2 = dC @ PCT[:, None]
    dS = t2 + _T(t2) + C[:, None] @ dP @ CT[:, None] + dR
    K = PCT @ Sinv
    dK = (dP @ CT[:, None] + P[:, None] @ _T(dC) - K[:, None] @ dS) @ Sinv[:, None]
    mdnu = -np.swapaxes(dy, -1, -2) - np.einsum("bzj,bpj->bpz", C, md_p)             # (B, p, nz)
    mean_term = np.einsum("bpz,bzy,bqy->bpq", mdnu, Sinv, mdnu)
    M = np.zeros((B, p, nz, n))
    for i in range(p):
        r = (2 + i) * nx
        M[:, i, :, nx:2 * nx] = -dC[:, i]
        M[:, i, :, r:r + nx] = -C
    U = Sinv[:, None] @ M @ Xi[:, None]                                              # (B, p, nz, n)
    cov_term = np.einsum("bjam,biam->bij", U, M)
    V = Sinv[:, None] @ dS                                                           # (B, p, nz, nz)
    trace_term = 0.5 * np.einsum("biac,bjca->bij", V, V)
    dI = mean_term + cov_term + trace_term
    dI = 0.5 * (dI + _T(dI))
    # --- update
    KS = K @ S
    Pf = P - KS @ _T(K)
    Pf = 0.5 * (Pf + _T(Pf))
    t3 = dK @ _T(KS)[:, None]
    dPf = dP - t3 - _T(t3) - K[:, None] @ dS @ _T(K)[:, None]
    md = md_p + np.einsum("bxz,bpz->bpx", K, mdnu)
    KC = K @ C
    ImKC = np.eye(nx) - KC
    Phu = np.zeros((B, n, n))
    Phu[:, :nx, :nx] = np.eye(nx)
    Phu[:, nx:2 * nx, :nx] = KC
    Phu[:, nx:2 * nx, nx:2 * nx] = ImKC
    Gam = np.zeros((B, n, nz))
    Gam[:, nx:2 * nx] = K
    for i in range(p):
        r = (2 + i) * nx
        dKC = dK[:, i] @ C
        Phu[:, r:r + nx, :nx] = dKC
        Phu[:, r:r + nx, nx:2 * nx] = -dKC - K @ dC[:, i]
        Phu[:, r:r + nx, r:r + nx] = ImKC
        Gam[:, r:r + nx] = dK[:, i]
    Xi = Phu @ Xi @ _T(Phu) + Gam @ R @ _T(Gam)
    Xi = 0.5 * (Xi + _T(Xi))
    return _KFState(Pf, dPf, md, Xi), dI


def _mask_measurement(C, dC, dy, R, dR, obs):
    """Make the unobserved channels (``obs (B, nz)`` False) independent unit-variance noise with no information."""
    if obs is None or obs.all():
        return C, dC, dy, R, dR
    o = obs.astype(float)
    C = C * o[:, :, None]
    dC = dC * o[:, None, :, None]
    dy = dy * o[:, :, None]
    both = o[:, :, None] * o[:, None, :]
    R = R * both + np.eye(R.shape[-1]) * (1.0 - o)[:, None, :]
    dR = dR * both[:, None]
    return C, dC, dy, R, dR


def fisher_linear_gaussian(A, C, dA, dC, dy, Q, R, *, dQ=None, dR=None, P0=None, dP0=None,
                           observed=None) -> np.ndarray:
    """Exact expected Fisher information ``(B, p, p)`` of a linear Gaussian state-space model.

    Model (time-varying, ``k = 0 .. T-1``; the deterministic parts of the mean are summarised by ``dy``)::

        x_{k+1} = A_k x_k + b_k + w_k,   w_k ~ N(0, Q_k)        x_0 ~ N(m_0, P0)
        z_k     = C_k x_{k+1} + d_k + v_k,   v_k ~ N(0, R_k)

    Arguments with leading ``(T, B)`` axes; an array with one axis fewer is ``(B, ...)`` (constant
    in time) and one with two fewer is shared by every run and step (sizes 1 broadcast):
    ``A (T, B, nx, nx)``, ``C (T, B, nz, nx)``, ``dA (T, B, p, nx, nx)`` and ``dC (T, B, p, nz, nx)``
    the derivatives with respect to the ``p`` parameters, ``dy (T, B, nz, p)`` the derivative of the
    mean ``E[z_k]``, ``Q (T, B, nx, nx)``, ``R (T, B, nz, nz)`` positive definite, optional
    ``dQ (T, B, p, nx, nx)``, ``dR (T, B, p, nz, nz)``, ``P0 (B, nx, nx)`` (default 0: known
    initial state), ``dP0 (B, p, nx, nx)``, ``observed (T, B)`` or ``(T, B, nz)`` bool (a False
    channel is missing). Computes ``sum_k E[dnu_k^T S_k^-1 dnu_k] + 0.5 tr(S_k^-1 dS_k S_k^-1 dS_k)``
    over the Kalman filter's innovations (see the module docstring).
    """
    A = np.asarray(A, float)
    if A.ndim not in (3, 4) or A.shape[-1] != A.shape[-2]:
        raise ValueError(f"A must have shape (T, B, nx, nx) or (B, nx, nx), got shape {A.shape}")
    nx = A.shape[-1]
    C = np.asarray(C, float)
    if C.ndim not in (3, 4) or C.shape[-1] != nx:
        raise ValueError(f"C must have shape (T, B, nz, {nx}) or (B, nz, {nx}), got shape {C.shape}")
    nz = C.shape[-2]
    dy = np.asarray(dy, float)
    if dy.ndim not in (3, 4) or dy.shape[-2] != nz:
        raise ValueError(f"dy must have shape (T, B, {nz}, p) or (B, {nz}, p), got shape {dy.shape}")
    p = dy.shape[-1]
    shapes = {"A": (nx, nx), "C": (nz, nx), "dA": (p, nx, nx), "dC": (p, nz, nx), "dy": (nz, p),
              "Q": (nx, nx), "R": (nz, nz), "dQ": (p, nx, nx), "dR": (p, nz, nz)}
    given = {"A": A, "C": C, "dA": dA, "dC": dC, "dy": dy, "Q": Q, "R": R, "dQ": dQ, "dR": dR}
    raw = {}
    for name, a in given.items():
        if a is None and name in ("dQ", "dR"):
            a = np.zeros(shapes[name])
        try:
            a = np.asarray(a, float)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be an array of numbers, got {a!r}") from None
        if a.ndim > len(shapes[name]) + 2 or a.shape[max(a.ndim - len(shapes[name]), 0):] != shapes[name]:
            raise ValueError(f"{name} must have shape (T, B) + {shapes[name]}, (B,) + {shapes[name]} or "
                             f"{shapes[name]}, got shape {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"{name} must be finite")
        raw[name] = a
    timed = [a.shape[0] for n, a in raw.items() if a.ndim == len(shapes[n]) + 2]
    T = max(timed, default=1)
    B = max([a.shape[-len(shapes[n]) - 1] for n, a in raw.items() if a.ndim > len(shapes[n])], default=1)
    arrs = {}
    for name, a in raw.items():
        shape = shapes[name]
        try:
            if a.ndim == len(shape) + 2:
                if a.shape[0] not in (1, T):
                    raise ValueError
                arrs[name] = np.broadcast_to(a, (a.shape[0], B) + shape)
            else:
                arrs[name] = np.broadcast_to(a, (B,) + shape)[None]
        except ValueError:
            raise ValueError(f"{name} has shape {a.shape}, which does not fit T={T} time steps and B={B} runs") \
                from None
    P0 = np.zeros((B, nx, nx)) if P0 is None else np.broadcast_to(np.asarray(P0, float), (B, nx, nx))
    dP0 = np.zeros((B, p, nx, nx)) if dP0 is None else np.broadcast_to(np.asarray(dP0, float), (B, p, nx, nx))
    obs = None
    if observed is not None:
        obs = np.asarray(observed, bool)
        if obs.shape == (T, B):
            obs = np.repeat(obs[:, :, None], nz, axis=2)
        if obs.shape != (T, B, nz):
            raise ValueError(f"observed must have shape ({T}, {B}) or ({T}, {B}, {nz}), got shape {obs.shape}")

    def at(name, k):
        a = arrs[name]
        a = a[k] if a.shape[0] == T else a[0]
        return np.broadcast_to(a, (B,) + a.shape[1:])

    st = _kf_init(P0, dP0, p)
    info = np.zeros((B, p, p))
    for k in range(T):
        Ck, dCk, dyk, Rk, dRk = _mask_measurement(at("C", k), at("dC", k), at("dy", k), at("R", k), at("dR", k),
                                                  None if obs is None else obs[k])
        st, dI = _kf_step(st, at("A", k), at("dA", k), at("Q", k), at("dQ", k), Ck, dCk, dyk, Rk, dRk)
        info += dI
    return 0.5 * (info + _T(info))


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


def _finite_or_raise(x, k, what):
    ok = np.isfinite(x).reshape(x.shape[0], -1).all(axis=-1)
    if not ok.all():
        b = int(np.flatnonzero(~ok)[0])
        raise ValueError(f"the {what} of run {b} is not finite at step {k}: the drive leaves the model's domain "
                         "(e.g. the four-wheel model at vx <= 0); shorten the drive or mark those steps unobserved")


def fisher_information(model: VehicleModel, u, x0, theta, estimate_names: Sequence[str], measurement_noise,
                       process_noise=None, *, x0_unknown: bool = False, x=None, observed=None,
                       covariance_terms: bool = True, fd_step: float = 1e-5, rcond: float = RCOND) -> FisherResult:
    """Fisher information and Cramér-Rao bounds of the estimated parameters for ``B`` drives.

    Parameters
    ----------
    model : VehicleModel (any model, any sensor; ``make_model(name, dt, sensor)``)
    u : (T, B, nu) inputs; ``u[k]`` is applied over step ``k`` and ``z_k`` measures ``x_{k+1}``
    x0 : (B, nx) or (nx,) true initial state
    theta : (B, ntheta) or (ntheta,) true full parameter vector in ``model.param_names`` order (four-wheel:
        ``CA``, ``J`` included; NaN ``J`` = derived from ``lf, lr, m``, then ``J`` cannot be estimated)
    estimate_names : the ``k`` estimated parameters, a subset of ``model.param_names`` (the others known)
    measurement_noise : (nz,) or (B, nz) measurement noise std per channel (> 0)
    process_noise : None, or (nx,) / (B, nx) process noise std per state per step (>= 0). ``None`` or
        all zeros: the exact deterministic-trajectory information; otherwise the exact information
        of the model linearised along the trajectory (module docstring).
    x0_unknown : False (the initial state is known exactly) or True: ``x0`` is an unknown, non-random
        nuisance; the information is computed for ``(theta, x0)`` and ``info`` is the effective
        information of ``theta`` (the Schur complement ``I_tt - I_tx I_xx^+ I_xt``)
    x : None (noise-free trajectory from ``x0``, the default) or (T, B, nx) the trajectory to linearise
        along (e.g. the recorded true states ``sim.x``); ``x[k]`` is the state after step ``k``
    observed : None (all observed), (T, B) or (T, B, nz) bool; False = missing observation/channel
        (e.g. after a run terminated). A run with nothing observed from some step on stops there.
    covariance_terms : with process noise, include ``dF/dtheta`` and ``dHx/dtheta`` (central
        differences with relative step ``fd_step``); False keeps only the mean part (faster)
    rcond : relative eigenvalue threshold of an unidentifiable direction (see :func:`crlb_from_info`)

    Returns
    -------
    FisherResult with ``info (B, k, k)``, ``crlb_cov (B, k, k)``, ``crlb_std (B, k)``,
    ``crlb_rel_std (B, k)``, ``identifiable (B, k)``, ``singular (B,)``, ``param_names``.

    Raises ``ValueError`` naming the argument and the value on bad input, or if the trajectory
    becomes non-finite at an observed step (the model has no other notion of its domain: the
    four-wheel model below ``vx ~ 1 m/s``, where the environment terminates, is the caller's care).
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
    bad = ~(np.isfinite(theta) & (theta > 0))
    if "J" in model.param_names:               # NaN J = derived from lf, lr, m: fine unless J is estimated
        jj = model.param_names.index("J")
        derived = np.isnan(theta[:, jj])
        if "J" in names and derived.any():
            raise ValueError(f"J is estimated but derived (NaN) in run {int(np.argmax(derived))}: a derived J "
                             "has no parameter of its own; give the true J explicitly")
        bad[:, jj] &= ~derived
    if bad.any():
        b_, j_ = np.argwhere(bad)[0]
        raise ValueError(f"theta must be positive and finite: run {b_}, parameter {model.param_names[j_]!r} "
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
                         fd_step)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        if stochastic:
            info = _stochastic(lin, sig, _diag(q**2), obs, T_eff)
        else:
            info = _deterministic(lin, sig, obs, T_eff)
    if not np.isfinite(info).all():
        raise ValueError("the Fisher information is not finite: the drive leaves the model's domain")
    if x0_unknown:
        info = _schur(info, idx.size, rcond)
    return _result(names, theta[:, idx], info, rcond, stochastic)


def _schur(info, k, rcond):
    """Effective information ``I_tt - I_tx I_xx^+ I_xt`` of the first ``k`` of ``(B, k + n, k + n)``."""
    Itt, Itx, Ixx = info[:, :k, :k], info[:, :k, k:], info[:, k:, k:]
    d = np.diagonal(Ixx, axis1=-2, axis2=-1)
    pos = d > 0
    s = np.where(pos, 1.0 / np.sqrt(np.where(pos, d, 1.0)), 0.0)
    w, V = np.linalg.eigh(Ixx * s[:, :, None] * s[:, None, :])
    null = w <= rcond * np.maximum(w.max(axis=-1, keepdims=True), 1.0)
    inv_w = np.where(null, 0.0, 1.0 / np.where(null, 1.0, w))
    pinv = (V * inv_w[:, None, :]) @ _T(V) * s[:, :, None] * s[:, None, :]
    out = Itt - Itx @ pinv @ _T(Itx)
    return 0.5 * (out + _T(out))


def _diag(v):
    out = np.zeros(v.shape + (v.shape[-1],))
    i = np.arange(v.shape[-1])
    out[..., i, i] = v
    return out


def _hold(active_k, new, old):
    return new if active_k.all() else np.where(active_k.reshape((-1,) + (1,) * (new.ndim - 1)), new, old)


class _StepLinearisation:
    """Walks the trajectory one step at a time (the reference of :class:`_Linearisation`, which computes the
    same in blocks of steps): sensitivities ``S_k = dx_k/dphi`` of ``phi = (theta[idx], [x0])`` and,
    if ``derivatives``, the total derivatives of ``F_k`` and ``Hx_k`` along ``phi`` by central
    differences at the ``1 + 2p`` points ``(x_k +- h_i S_k e_i, phi +- h_i e_i)``, in one model call."""

    def __init__(self, model, u, x0, theta, idx, x0_unknown, x_given, active, derivatives, fd_step):
        B, nx = x0.shape
        self.model, self.u, self.theta, self.idx = model, u, theta, idx
        self.x_given, self.active, self.derivatives = x_given, active, derivatives
        k = idx.size
        self.p = p = k + (nx if x0_unknown else 0)
        self.nx, self.B = nx, B
        self.x = x0
        self.S = np.zeros((B, nx, p))
        if x0_unknown:
            self.S[:, :, k:] = np.eye(nx)
        self.eye = np.eye(nx)
        self.npts = 1 + 2 * p if derivatives else 1
        h = np.empty((B, p))
        h[:, :k] = fd_step * theta[:, idx]
        if x0_unknown:
            h[:, k:] = fd_step * np.maximum(np.abs(x0), 1.0)
        self.h = h
        dth = np.zeros((self.npts, B, theta.shape[1]))
        if derivatives:
            for i in range(k):
                dth[1 + 2 * i, :, idx[i]] = h[:, i]
                dth[2 + 2 * i, :, idx[i]] = -h[:, i]
        self.TH = theta[None] + dth if derivatives else theta
        self.zG = np.zeros((B, nx, p - k))
        self.zH = np.zeros((B, model.nz, p - k))

    def _points(self, xc, S):
        if not self.derivatives:
            return xc
        X = np.empty((self.npts, self.B, self.nx))
        X[0] = xc
        dx = np.moveaxis(S * self.h[:, None, :], -1, 0)                          # (p, B, nx)
        X[1::2] = xc[None] + dx
        X[2::2] = xc[None] - dx
        return X

    def _central(self, J):                                                       # (npts, B, a, b) -> (B, p, a, b)
        d = (J[1::2] - J[2::2]) / (2.0 * self.h.T[:, :, None, None])
        return np.moveaxis(d, 0, 1)

    def step(self, k):
        """Advance over step ``k``: returns ``(F, dF or None, Hx, dHx or None, dy (B, nz, p))``."""
        a = self.active[k]
        u = self.u[k] if not self.derivatives else np.broadcast_to(self.u[k], (self.npts,) + self.u[k].shape)
        x_all, F_all, G_all = self.model.step_jac(self._points(self.x, self.S), u, self.TH)
        c = (lambda arr: arr[0]) if self.derivatives else (lambda arr: arr)
        x_next = c(x_all) if self.x_given is None else self.x_given[k]
        x_next = _hold(a, x_next, self.x)
        _finite_or_raise(x_next, k, "state")
        F = _hold(a, c(F_all), self.eye)
        G = np.concatenate([c(G_all)[..., self.idx], self.zG], axis=-1)
        G = _hold(a, G, 0.0)
        S_next = F @ self.S + G
        _, Hx_all, Hp_all = self.model.measure_jac(self._points(x_next, S_next), u, self.TH)
        Hx = c(Hx_all)
        dy = Hx @ S_next + np.concatenate([c(Hp_all)[..., self.idx], self.zH], axis=-1)
        dF = dHx = None
        if self.derivatives:
            dF = _hold(a, self._central(F_all), 0.0)
            dHx = self._central(Hx_all)
            _finite_or_raise(dF, k, "linearisation")
        self.x, self.S = x_next, S_next
        return F, dF, Hx, dHx, dy


#: model points (steps x runs x finite-difference points) per block of :class:`_Linearisation` (a few MB of work arrays)
_BLOCK_POINTS = 8192


class _Linearisation(_StepLinearisation):
    """:class:`_StepLinearisation` batched along the trajectory: the states of a block of steps are known first
    (the given trajectory, or the noise-free one from ``model.rollout``), so the model Jacobians of the whole
    block go through ``step_jac`` and ``measure_jac`` in one call each, with the steps as a leading batch axis
    (one call of 6000 steps instead of 6000 calls of one: numpy's per-call cost dominates at few runs); only the
    sensitivity recursion ``S_{k+1} = F_k S_k + G_k`` runs step by step. The finite-difference points of the
    derivatives need ``S_k``, so they are a second call per block. ``step(k)`` returns what
    :meth:`_StepLinearisation.step` returns (tested equal to rounding), for ``k = 0, 1, 2, ...`` in order."""

    def __init__(self, model, u, x0, theta, idx, x0_unknown, x_given, active, derivatives, fd_step):
        super().__init__(model, u, x0, theta, idx, x0_unknown, x_given, active, derivatives, fd_step)
        self.T = u.shape[0]
        self.block = int(max(1, min(self.T, _BLOCK_POINTS // (self.B * self.npts))))
        self._k0 = self._k1 = 0
        self._out = None

    def step(self, k):
        if k == self._k1:
            self._advance(k)
        elif not self._k0 <= k < self._k1:
            raise RuntimeError(f"_Linearisation.step({k}): steps are taken in order (next {self._k1})")
        j = k - self._k0
        F, dF, Hx, dHx, dy = self._out
        return F[j], None if dF is None else dF[j], Hx[j], None if dHx is None else dHx[j], dy[j]

    def _trajectory(self, k0, k1):
        """``(n + 1, B, nx)``: the state before step ``k0`` and after each step ``k0 .. k1 - 1`` (held after a
        run's last active step, as :meth:`_StepLinearisation.step` holds it)."""
        n = k1 - k0
        X = np.empty((n + 1, self.B, self.nx))
        X[0] = self.x
        if self.x_given is not None:
            X[1:] = self.x_given[k0:k1]
        else:
            X[1:] = self.model.rollout(self.x, self.u[k0:k1], self.theta)
        act = self.active[k0:k1]
        if not act.all():      # a run's states after its last active step are that step's (active is a prefix)
            pos = np.cumsum(act, axis=0)                                       # (n, B) in 0 .. n
            X[1:] = np.take_along_axis(X, pos[:, :, None], axis=0)
        return X

    def _advance(self, k0):
        k1 = min(self.T, k0 + self.block)
        n, B, nx, p, k = k1 - k0, self.B, self.nx, self.p, self.idx.size
        X = self._trajectory(k0, k1)
        act = self.active[k0:k1]
        U = self.u[k0:k1]
        TH = np.broadcast_to(self.theta, (n,) + self.theta.shape)
        _, F, G_all = self.model.step_jac(X[:-1], U, TH)
        G = np.zeros((n, B, nx, p))
        G[..., :k] = G_all[..., self.idx]
        if not act.all():
            F = np.where(act[:, :, None, None], F, self.eye)
            G = np.where(act[:, :, None, None], G, 0.0)
        S = np.empty((n + 1, B, nx, p))
        S[0] = self.S
        for j in range(n):
            S[j + 1] = F[j] @ S[j] + G[j]
        Xn, Sn = X[1:], S[1:]
        dF = dHx = None
        if self.derivatives:
            d = self.npts
            Ud = np.broadcast_to(U, (d,) + U.shape)
            THd = np.broadcast_to(self.TH[:, None], (d, n) + self.theta.shape)
            _, F_pts, _ = self.model.step_jac(self._block_points(X[:-1], S[:-1]), Ud, THd)
            _, Hx_pts, Hp_pts = self.model.measure_jac(self._block_points(Xn, Sn), Ud, THd)
            Hx, Hp = Hx_pts[0], Hp_pts[0]
            dF = self._block_central(F_pts)
            if not act.all():
                dF = np.where(act[:, :, None, None, None], dF, 0.0)
            dHx = self._block_central(Hx_pts)
        else:
            _, Hx, Hp = self.model.measure_jac(Xn, U, TH)
        dy = Hx @ Sn
        dy[..., :k] += Hp[..., self.idx]
        bad_x = _first_nonfinite(Xn)
        bad_f = _first_nonfinite(dF) if dF is not None else None
        if bad_x is not None and (bad_f is None or bad_x[0] <= bad_f[0]):
            _finite_or_raise(Xn[bad_x[0]], k0 + bad_x[0], "state")
        if bad_f is not None:
            _finite_or_raise(dF[bad_f[0]], k0 + bad_f[0], "linearisation")
        self.x, self.S = X[-1], S[-1]
        self._k0, self._k1 = k0, k1
        self._out = (F, dF, Hx, dHx, dy)

    def _block_points(self, xc, S):                     # (n, B, nx), (n, B, nx, p) -> (npts, n, B, nx)
        X = np.empty((self.npts,) + xc.shape)
        X[0] = xc
        dx = np.moveaxis(S * self.h[:, None, :], -1, 0)                          # (p, n, B, nx)
        X[1::2] = xc[None] + dx
        X[2::2] = xc[None] - dx
        return X

    def _block_central(self, J):                        # (npts, n, B, a, b) -> (n, B, p, a, b)
        d = (J[1::2] - J[2::2]) / (2.0 * self.h.T[:, None, :, None, None])
        return np.moveaxis(d, 0, 2)


def _first_nonfinite(a):
    """``(step,)`` of the first step of ``a (n, ...)`` with a non-finite entry, or ``None``."""
    ok = np.isfinite(a).reshape(a.shape[0], -1).all(axis=-1)
    return None if ok.all() else (int(np.argmin(ok)),)


def _deterministic(lin, sig, obs, T_eff):
    """Sensitivity propagation ``S_{k+1} = F_k S_k + G_k``, ``I = sum H_k^T R^-1 H_k`` (B, p, p)."""
    w = 1.0 / sig**2                                                            # (B, nz)
    info = np.zeros((lin.B, lin.p, lin.p))
    for k in range(T_eff):
        _, _, _, _, H = lin.step(k)
        H = H * obs[k][:, :, None]                                              # (B, nz, p)
        info += np.einsum("bzi,bz,bzj->bij", H, w, H)
    return info


def _stochastic(lin, sig, Q, obs, T_eff):
    """Innovation-form information of the model linearised along the trajectory (B, p, p)."""
    B, nx, p = lin.B, lin.nx, lin.p
    nz = sig.shape[1]
    R = _diag(sig**2)
    zQ = np.zeros((B, p, nx, nx))
    zR = np.zeros((B, p, nz, nz))
    zA = np.zeros((B, p, nx, nx))
    zC = np.zeros((B, p, nz, nx))
    st = _kf_init(np.zeros((B, nx, nx)), zQ, p)
    info = np.zeros((B, p, p))
    Pf, md = st.Pf, st.md
    for k in range(T_eff):
        F, dF, C, dC, dy = lin.step(k)
        o = obs[k] & lin.active[k][:, None]
        C, dC, dy, Rk, dRk = _mask_measurement(C, zC if dC is None else dC, dy, R, zR, o)
        if lin.derivatives:
            st, dI = _kf_step(st, F, zA if dF is None else dF, Q, zQ, C, dC, dy, Rk, dRk)
        else:
            Pf, md, dI = _kf_step_mean(Pf, md, F, Q, C, dy, Rk)
        info += dI
    return info


def _kf_step_mean(Pf, md, A, Q, C, dy, R):
    """:func:`_kf_step` when every derivative of the linearisation is zero (``covariance_terms=False``): then
    ``dP = dS = dK = 0``, the sensitivity blocks of ``Xi`` stay zero and the information is the mean term alone, so
    only ``P`` and the mean sensitivity ``md`` are propagated, with :func:`_kf_step`'s operations (the same numbers
    to the bit, a quarter of the work). Returns ``(Pf, md, dI)``."""
    AT = _T(A)
    P = A @ Pf @ AT + Q
    md_p = np.einsum("bij,bpj->bpi", A, md)
    CT = _T(C)
    PCT = P @ CT
    S = C @ PCT + R
    S = 0.5 * (S + _T(S))
    Sinv = np.linalg.inv(S)
    Sinv = 0.5 * (Sinv + _T(Sinv))
    K = PCT @ Sinv
    mdnu = -np.swapaxes(dy, -1, -2) - np.einsum("bzj,bpj->bpz", C, md_p)             # (B, p, nz)
    dI = np.einsum("bpz,bzy,bqy->bpq", mdnu, Sinv, mdnu)
    dI = 0.5 * (dI + _T(dI))
    KS = K @ S
    Pf = P - KS @ _T(K)
    Pf = 0.5 * (Pf + _T(Pf))
    md = md_p + np.einsum("bxz,bpz->bpx", K, mdnu)
    return Pf, md, dI


# ----------------------------------------------------------------------------- simulations
def crlb_for_simulation(sim, estimate_names: Sequence[str] | None = None, process_noise: bool = True, *,
                        measurement_noise=None, process_noise_std=None, x0_unknown: bool = False,
                        trajectory: str = "nominal", model: VehicleModel | None = None,
                        covariance_terms: bool = True, rcond: float = RCOND) -> FisherResult:
    """Cramér-Rao bounds for the drives of a :func:`estimators.experiments.runs.simulate` result.

    ``sim`` supplies ``u (T, B, nu)``, ``x0 (B, nx)``, ``params`` (true, scalar or ``(B,)`` by name),
    ``model``, ``sensor``, ``dt`` (and ``z``, ``x``, ``terminated``). ``estimate_names`` defaults to
    the estimators' default (:data:`estimators.base.DEFAULT_ESTIMATE`). The noise levels default to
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
    """
    from vehicle_env import defaults
    from vehicle_env.models import make_model
    from vehicle_env.params import explicit_inertia

    from .base import DEFAULT_ESTIMATE

    if trajectory not in ("nominal", "recorded"):
        raise ValueError(f"trajectory must be 'nominal' or 'recorded', got {trajectory!r}")
    if not isinstance(process_noise, (bool, np.bool_)):
        raise ValueError(f"process_noise must be True or False (the std is process_noise_std), got {process_noise!r}")
    u = np.asarray(sim.u, dtype=float)
    T, B = u.shape[:2]
    params = dict(sim.params)
    if model is None:
        model = make_model(sim.model, dt=sim.dt, sensor=sim.sensor)
    elif not isinstance(model, VehicleModel):
        raise ValueError(f"model must be a VehicleModel or None, got {model!r}")
    names = DEFAULT_ESTIMATE[model.name] if estimate_names is None else estimate_names
    if "J" in model.param_names and "J" in params and "J" not in names:
        params["J"] = explicit_inertia(params)          # NaN (derived) where it equals ((lf + lr) / 2)^2 m
    missing = [n for n in model.param_names if n not in params]
    if missing:
        raise ValueError(f"sim.params lacks the true value of {missing}")
    theta = np.stack([np.broadcast_to(np.asarray(params[n], float), (B,)) for n in model.param_names], axis=-1)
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
