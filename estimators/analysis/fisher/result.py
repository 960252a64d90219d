"""The Fisher-information result and the Cramér-Rao bound of an information matrix (:mod:`estimators.analysis.fisher.model`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["FisherResult", "crlb_from_info", "make_result", "RCOND"]

#: default relative eigenvalue threshold below which a direction of the (scaled) information is unidentifiable
RCOND = 1e-10
#: a parameter whose squared component in the null space exceeds this is unidentifiable
_NULL_COMPONENT = 1e-6


# ----------------------------------------------------------------------------- result
@dataclass(frozen=True, eq=False)
class FisherResult:
    """Fisher information and Cramér-Rao bounds of ``B`` drives (frozen).

    Attributes:
        param_names: the ``k`` estimated parameters (order of every ``k`` axis).
        theta: ``(B, k)`` true values of the estimated parameters.
        info: ``(B, k, k)`` Fisher information about ``theta`` (physical units).
        crlb_cov: ``(B, k, k)`` Cramér-Rao bound on the covariance (``info^-1``; rows/columns of an
            unidentifiable parameter: ``inf`` on the diagonal, 0 elsewhere).
        crlb_std: ``(B, k)`` bound on the standard deviation, physical units (``inf`` if unidentifiable).
        crlb_rel_std: ``(B, k)`` ``crlb_std / |theta|``, i.e. the bound on ``std(log theta)`` to first order
            (``inf`` for a parameter whose true value is 0: an offset's bound is absolute, see ``crlb_space_std``).
        identifiable: ``(B, k)`` bool, ``False`` where the parameter lies in a null direction of ``info``.
        singular: ``(B,)`` bool, the run's information has a null direction (some parameter unidentifiable).
        process_noise: whether process noise was part of the model.
        space: ``(k,)`` each parameter's space in the estimators (:data:`vehicle_env.params.PARAM_SPACE`):
            ``"log"`` (a positive parameter) or ``"identity"`` (a signed offset); empty: all ``"log"``.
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
    space: tuple = ()

    @property
    def _jac(self) -> np.ndarray:
        """``(B, k)`` ``dtheta/dphi`` of the estimators' spaces: ``theta`` (log) or 1 (identity)."""
        if not self.space:
            return self.theta
        log = np.array([s == "log" for s in self.space])
        return np.where(log, self.theta, 1.0)

    @property
    def crlb_space_std(self) -> np.ndarray:
        """(B, k) bound on the std in each parameter's own space, the estimators' ``phi``: ``std(log theta)``
        (relative, ``= crlb_rel_std``) for a positive parameter, ``std(theta)`` (absolute, its unit) for a signed
        offset. Invariant to first order: the bound of the information about ``phi`` (:attr:`phi_info`)."""
        return self.crlb_std / np.abs(self._jac)

    @property
    def phi_info(self) -> np.ndarray:
        """(B, k, k) Fisher information about the estimators' ``phi`` (``J I J`` with the diagonal
        ``J = dtheta/dphi``: ``theta_i theta_j I_ij`` between positive parameters, ``I_ij`` between offsets)."""
        J = self._jac
        return self.info * J[:, :, None] * J[:, None, :]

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


def make_result(names, theta_est, info, rcond, process_noise, space=()) -> FisherResult:
    cov, ident = crlb_from_info(info, rcond)
    var = np.diagonal(cov, axis1=-2, axis2=-1)
    std = np.sqrt(var)                       # inf stays inf; var >= 0 (pseudo-inverse of a PSD matrix)
    mag = np.abs(theta_est)
    rel = np.where(mag > 0, std / np.where(mag > 0, mag, 1.0), np.inf)      # an offset at 0: no relative bound
    info = 0.5 * (info + np.swapaxes(info, -1, -2))
    for a in (theta_est, info, cov, std, rel, ident):
        a.setflags(write=False)
    singular = ~ident.all(axis=-1)
    singular.setflags(write=False)
    return FisherResult(tuple(names), theta_est, info, cov, std, rel, ident, singular, bool(process_noise),
                        tuple(space))
