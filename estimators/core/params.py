"""The estimated parameters' spaces: the one home of the map ``phi <-> theta`` and of the priors, walks and noise
settings that follow from it.

Every estimated parameter lives in the space :data:`vehicle_env.params.PARAM_SPACE` gives it:

* ``"log"`` (the positive ones: ``m, lf, lr, Cx, Cy, CA, J, mu``): ``phi = log(theta)``. The parameter stays
  positive whatever the filter does and its settings are **relative**: a prior std ``theta_std0 = 0.3`` is the
  log-normal with the same relative spread, ``var(phi) = log(1 + 0.3^2)``; a random walk ``param_noise = 2e-4``
  is 0.02 % of the parameter per step;
* ``"identity"`` (the signed sensor offsets ``b_r, b_ay, b_delta``): ``phi = theta``. Their settings are
  **absolute**, in the parameter's unit: ``theta_std0 = 0.01`` for ``b_r`` is 0.01 rad/s, ``param_noise`` rad/s
  per step.

The estimate reports ``theta = theta(phi_mean)`` and ``cov(theta) = J cov(phi) J`` with the diagonal
``J = dtheta/dphi`` (``theta`` for a log parameter, 1 for an identity one: first order); the EKFs' chain rule
``d/dphi = d/dtheta * J`` uses the same ``J``. A classic-layout estimator (no signed parameter) takes exactly the
arithmetic it always had (``exp``, ``log``, ``theta * Pphi * theta``), so its numbers are bit-identical.

Defaults for the offsets (:data:`SIGNED_STD0`): prior mean 0 and the absolute std of a typical automotive sensor's
residual offset after the usual calibration at the factory: a MEMS yaw-rate gyro 0.01 rad/s (0.57 deg/s), a MEMS
accelerometer 0.1 m/s^2 (10 mg), a steering-angle sensor 0.005 rad (0.29 deg); no random walk (an offset is a
constant over a drive).
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from vehicle_env.defaults import measurement_noise as default_measurement_noise
from vehicle_env.defaults import process_noise as default_process_noise
from vehicle_env.models import VehicleModel
from vehicle_env.params import DEFAULT_PARAMS, PARAM_SPACE, SIGNED_PARAM_NAMES

from .arguments import ArgumentError, covariance, names_arg, noise_variance, per_name, representable_prior

__all__ = ["ParamSpace", "estimate_names", "DEFAULT_ESTIMATE", "DEFAULT_THETA_STD0", "SIGNED_STD0", "RATE_FACTOR",
           "default_theta", "default_std0", "noise_covariance", "noise_settings", "NOISE_SETTINGS", "log_prior",
           "prior_draw"]

#: which parameters an estimator estimates by default, per model (the paper's split)
DEFAULT_ESTIMATE = {"kinematic": ("lf", "lr"), "four-wheel": ("m", "Cx", "Cy")}
#: default relative prior std of every estimated positive parameter
DEFAULT_THETA_STD0 = 0.3
#: default absolute prior std of the signed parameters (the offsets; see the module docstring for the source)
SIGNED_STD0 = {"b_r": 0.01, "b_ay": 0.1, "b_delta": 0.005}
#: the default random walk of a parameter relative to the estimator's ``param_rate`` (1 where not listed): the
#: friction coefficient x10 (it is seen only near the tyres' limit, in short bursts: with the common walk the
#: joint UKF settled early on values it could not leave, chosen on a world of Magic-Formula tyres before any
#: evaluation), the offsets 0 (constants)
RATE_FACTOR = {"mu": 10.0, "b_r": 0.0, "b_ay": 0.0, "b_delta": 0.0}
#: the constructor's keyword settings that are per-run noise levels (checked by :func:`noise_settings`)
NOISE_SETTINGS = ("process_noise", "process_cov", "measurement_noise", "measurement_cov", "param_noise")


def default_theta(names: Sequence[str]) -> np.ndarray:
    """The default vehicle's values of ``names`` ``(len(names),)``; ``J`` its inertia (3825 kg m^2), not NaN; the
    friction coefficient 1 and the offsets 0."""
    d = DEFAULT_PARAMS.as_dict(extras=True)
    return np.array([d[n] for n in names], dtype=float)


def default_std0(names: Sequence[str]) -> np.ndarray:
    """The default prior std of ``names``: relative :data:`DEFAULT_THETA_STD0` for a positive parameter, the
    absolute :data:`SIGNED_STD0` for a signed one."""
    return np.array([SIGNED_STD0.get(n, DEFAULT_THETA_STD0) for n in names], dtype=float)


def prior_draw(truth: Mapping[str, np.ndarray], names: Sequence[str], std0: float = DEFAULT_THETA_STD0,
               seed=0) -> dict[str, np.ndarray]:
    """Prior means drawn from the prior an estimator is told, around the true values ``truth[n]`` (an array, e.g. one
    value per run) of each of ``names``: log-normal around a positive truth, ``truth x exp(s eps)`` with
    ``s = sqrt(log(1 + std0^2))`` (relative std ``std0``), normal around a signed one (its absolute default std,
    :data:`SIGNED_STD0`); ``eps`` standard normal from ``numpy.random.default_rng(seed)`` (a seed or a generator),
    one array of draws per name in the order of ``names``."""
    s = np.sqrt(np.log1p(std0**2))
    rng = np.random.default_rng(seed)
    return {n: truth[n] + SIGNED_STD0[n] * rng.standard_normal(np.shape(truth[n])) if n in SIGNED_STD0 else
            truth[n] * np.exp(s * rng.standard_normal(np.shape(truth[n]))) for n in names}


def log_prior(theta0: np.ndarray, rel_std: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The log-space prior ``phi (B, k)``, ``Pphi (B, k, k)`` of means ``theta0 (B, k)`` and relative stds
    ``(B, k)``: the log-normal with the same relative spread, ``var(log theta) = log(1 + s^2)``."""
    return np.log(theta0), np.log1p(rel_std**2)[:, :, None] * np.eye(theta0.shape[1])


class ParamSpace:
    """The spaces of the parameters ``names`` (in the estimator's order): ``log (k,)`` bool, True for a log one."""

    def __init__(self, names: Sequence[str]) -> None:
        self.names = tuple(names)
        self.log = np.array([PARAM_SPACE.get(n, "log") == "log" for n in self.names], dtype=bool)
        #: the classic case: every parameter in log space (the arithmetic the compiled kernels share)
        self.all_log = bool(self.log.all())
        self.signed = tuple(n for n in self.names if n in SIGNED_PARAM_NAMES)

    def theta(self, phi: np.ndarray) -> np.ndarray:
        """``theta (..., k)`` of ``phi (..., k)``."""
        if self.all_log:
            return np.exp(phi)
        with np.errstate(over="ignore"):
            return np.where(self.log, np.exp(np.where(self.log, phi, 0.0)), phi)

    def phi(self, theta: np.ndarray) -> np.ndarray:
        """``phi (..., k)`` of ``theta (..., k)`` (a log parameter must be positive)."""
        if self.all_log:
            return np.log(theta)
        return np.where(self.log, np.log(np.where(self.log, theta, 1.0)), theta)

    def jac(self, theta: np.ndarray) -> np.ndarray:
        """The diagonal ``dtheta/dphi (..., k)``: ``theta`` (log) or 1 (identity)."""
        return theta if self.all_log else np.where(self.log, theta, 1.0)

    def cov(self, theta: np.ndarray, Pphi: np.ndarray) -> np.ndarray:
        """``cov(theta) = J Pphi J`` (first order) of ``theta (B, k)`` and ``Pphi (B, k, k)``."""
        J = self.jac(theta)
        return J[:, :, None] * Pphi * J[:, None, :]

    def prior(self, theta0: np.ndarray, std0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``phi (B, k)``, ``Pphi (B, k, k)`` of prior means ``theta0`` and stds ``std0`` (``(B, k)``; relative for a
        log parameter, absolute for an identity one)."""
        if self.all_log:
            return log_prior(theta0, std0)
        var = np.where(self.log, np.log1p(std0**2), std0**2)
        return self.phi(theta0), var[:, :, None] * np.eye(theta0.shape[1])

    def prior_values(self, theta0, theta_std0, batch: int) -> tuple[np.ndarray, np.ndarray]:
        """The checked prior means and stds ``(B, k)`` of the arguments ``theta0`` / ``theta_std0`` (the per-name
        forms; defaults :func:`default_theta`, :func:`default_std0`): a log parameter's mean positive and finite,
        a signed one's finite; every std positive and finite (relative for a log parameter, absolute for a signed
        one); the log-normal of a log parameter representable in float64."""
        names = self.names
        th = per_name(theta0, batch, names, "theta0", default=default_theta(names))
        bad = ~(th > 0) & self.log
        if bad.any():
            b, j = (int(i) for i in np.argwhere(bad)[0])
            where = f", run {b}" if batch > 1 else ""
            raise ArgumentError(f"theta0 of {names[j]!r}{where} must be positive and finite, got {th[b, j]!r}")
        what = ("theta_std0 (prior std: relative for " + ", ".join(n for n, g in zip(names, self.log) if g)
                + "; absolute for " + ", ".join(self.signed) + ")") if self.signed else \
            "theta_std0 (relative prior std)"
        std = per_name(theta_std0, batch, names, what, default=default_std0(names), positive=True)
        if self.log.any():
            li = np.flatnonzero(self.log)
            representable_prior(th[:, li], std[:, li], tuple(names[i] for i in li))
        return th, std

    def clip_limits(self, phi0: np.ndarray, Pphi0: np.ndarray, max_ratio: float) -> tuple[np.ndarray, np.ndarray]:
        """The guard around the prior ``phi0 (B, k)`` a filter clips ``phi`` to: ``phi0 +- log(max_ratio)`` for a log
        parameter (a factor ``max_ratio`` either way), ``phi0 +- max_ratio`` prior stds for an identity one."""
        lim = np.log(max_ratio)
        if not self.all_log:
            lim = np.where(self.log, lim, max_ratio * np.sqrt(np.diagonal(Pphi0, axis1=-2, axis2=-1)))
        return phi0 - lim, phi0 + lim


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
    walk ``(B, k)`` (default ``param_rate * sqrt(dt)``, times :data:`RATE_FACTOR` per name: relative for a log
    parameter; the offsets' default 0; an absolute ``param_noise`` for a signed one) of
    :class:`~estimators.core.base.Estimator`'s noise settings, checked."""
    m = model
    Q = noise_covariance(process_noise, process_cov, "process_noise", "process_cov", m.state_names,
                         default_process_noise(m.name), batch)
    R = noise_covariance(measurement_noise, measurement_cov, "measurement_noise", "measurement_cov",
                         m.measurement_names, default_measurement_noise(m.name, m.sensor), batch, definite=True)
    requested = tuple(requested)
    if param_noise is None:
        rate = param_rate * np.sqrt(m.dt)
        pn = rate if not any(n in RATE_FACTOR for n in requested) else \
            np.array([rate * RATE_FACTOR.get(n, 1.0) for n in requested])
    else:
        pn = param_noise
    return Q, R, per_name(pn, batch, requested, "param_noise", nonnegative=True)


def estimate_names(estimate, model: VehicleModel) -> tuple[str, ...]:
    """The estimated names of an estimator of ``model`` (``None``: the model's default): the constructor's rule and
    message, one home for it (the sweep spec checks its ``estimate`` against each estimator's model with it)."""
    return names_arg(DEFAULT_ESTIMATE[model.name] if estimate is None else estimate, model.param_names,
                     f"estimate: cannot estimate these with the {model.name} model"
                     + ("" if model.layout == "classic" else f" (tyre {model.tyre!r}, layout {model.layout!r})"))
