r"""Kinematic bicycle model, paper eq. (1)-(5), corrected.

State ``x = [x, y, psi, v]`` (position of the CG in the inertial frame in m,
heading in rad, speed in m/s). Input ``u = [delta, a]`` (front steering angle in
rad, longitudinal acceleration in m/s^2). Parameters ``theta = [lf, lr]``.

Equations implemented (eq. 1 in the paper puts the ``tan`` outside the
``atan``; the intended, standard form is)::

    beta    = atan(lr / (lf + lr) * tan(delta))
    x_dot   = v cos(psi + beta)
    y_dot   = v sin(psi + beta)
    psi_dot = v / lr * sin(beta)
    v_dot   = a

For small angles ``psi_dot ~ v delta / (lf + lr)`` and ``beta ~ lr / (lf + lr) delta``:
the yaw rate carries the wheelbase, the side-slip (direction of travel against
heading) the split between ``lf`` and ``lr``.

Measurement: the full state ``z = [x, y, psi, v]`` (sensor ``"full-state"``).
All functions take arbitrary leading batch dimensions and are pure.
"""

from __future__ import annotations

import math

import numpy as np

from .integrate import rk4_step, rk4_step_jac

STATE_NAMES = ("x", "y", "psi", "v")
#: the physical range of each state (``|x|, |y| <= 1e7 m``, ``|psi| <= 1e6 rad``, ``|v| <= 1000 m/s``): the environment
#: ends an episode whose state leaves it, and an estimator flags a belief beyond it as absurd
STATE_HIGH = (1e7, 1e7, 1e6, 1000.0)
#: the physical range of each input (``|delta| <= pi/2 rad``, ``|a| <= 100 m/s^2``): an estimator flags a step
#: driven by an input beyond it as absurd
INPUT_HIGH = (math.pi / 2, 100.0)
INPUT_NAMES = ("delta", "a")
PARAM_ORDER = ("lf", "lr")
SENSORS = {"full-state": ("x", "y", "psi", "v")}


def slip_angle(delta, lf, lr):
    """Side-slip angle at the CG ``beta = atan(lr / (lf + lr) tan(delta))``."""
    return np.arctan(lr / (lf + lr) * np.tan(delta))


def _terms(x, u, theta):
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    theta = np.asarray(theta, dtype=float)
    psi, v = x[..., 2], x[..., 3]
    delta, a = u[..., 0], u[..., 1]
    lf, lr = theta[..., 0], theta[..., 1]
    return psi, v, delta, a, lf, lr


def ode(x, u, theta):
    """Continuous-time dynamics ``x_dot (..., 4)``."""
    psi, v, delta, a, lf, lr = _terms(x, u, theta)
    beta = slip_angle(delta, lf, lr)
    heading = psi + beta
    out = np.stack(
        [v * np.cos(heading), v * np.sin(heading), v / lr * np.sin(beta), np.broadcast_to(a, heading.shape)],
        axis=-1,
    )
    return out


def ode_jac(x, u, theta, input_jac: bool = False):
    """``(x_dot (..., 4), df/dx (..., 4, 4), df/dtheta (..., 4, 2))``, analytic; with ``input_jac``
    ``df/du (..., 4, 2)`` as a fourth element."""
    psi, v, delta, a, lf, lr = _terms(x, u, theta)
    L = lf + lr
    t = np.tan(delta)
    rho = lr / L
    beta = np.arctan(rho * t)
    heading = psi + beta
    ch, sh = np.cos(heading), np.sin(heading)
    cb, sb = np.cos(beta), np.sin(beta)
    shape = heading.shape
    f = np.stack([v * ch, v * sh, v / lr * sb, np.broadcast_to(a, shape)], axis=-1)

    A = np.zeros(shape + (4, 4))
    A[..., 0, 2] = -v * sh
    A[..., 0, 3] = ch
    A[..., 1, 2] = v * ch
    A[..., 1, 3] = sh
    A[..., 2, 3] = sb / lr

    dbeta_drho = t / (1.0 + (rho * t) ** 2)
    dbeta = (dbeta_drho * (-lr / L**2), dbeta_drho * (lf / L**2))  # d beta / d lf, d lr
    B = np.zeros(shape + (4, 2))
    for j in range(2):
        B[..., 0, j] = -v * sh * dbeta[j]
        B[..., 1, j] = v * ch * dbeta[j]
        B[..., 2, j] = v / lr * cb * dbeta[j]
    B[..., 2, 1] -= v * sb / lr**2
    if not input_jac:
        return f, A, B
    # d beta / d delta = rho sec^2(delta) / (1 + (rho tan(delta))^2); v_dot = a
    db = rho * (1.0 + t * t) / (1.0 + (rho * t) ** 2)
    Bu = np.zeros(shape + (4, 2))
    Bu[..., 0, 0] = -v * sh * db
    Bu[..., 1, 0] = v * ch * db
    Bu[..., 2, 0] = v / lr * cb * db
    Bu[..., 3, 1] = 1.0
    return f, A, B, Bu


def step(x, u, theta, dt: float = 0.1, substeps: int = 1):
    """One discrete step (RK4, zero-order-hold input) ``x_next (..., 4)``."""
    return rk4_step(ode, np.asarray(x, float), u, theta, dt, substeps)


def step_jac(x, u, theta, dt: float = 0.1, substeps: int = 1, input_jac: bool = False):
    """Discrete step with exact Jacobians ``(x_next, F (..., 4, 4), G (..., 4, 2))``; with ``input_jac``
    ``Gu = dx_next/du (..., 4, 2)`` as a fourth element (see :func:`vehicle_env.models.four_wheel.step_jac`)."""
    x = np.asarray(x, float)
    if not input_jac:
        return rk4_step_jac(ode_jac, x, u, theta, dt, substeps)

    def jac(x_, u_, p_):
        f, A, B, Bu = ode_jac(x_, u_, p_, input_jac=True)
        return f, A, np.concatenate([B, Bu], axis=-1)

    xn, F, GG = rk4_step_jac(jac, x, u, theta, dt, substeps)
    return xn, F, GG[..., :2], GG[..., 2:]


def measure(x, u=None, theta=None, sensor: str = "full-state"):
    """Noise-free measurement ``z = x (..., 4)``."""
    if sensor != "full-state":
        raise ValueError(f"unknown sensor {sensor!r} for the kinematic model; valid sensors are ['full-state']")
    return np.array(x, dtype=float, copy=True)


def measure_jac(x, u=None, theta=None, sensor: str = "full-state", input_jac: bool = False):
    """``(z, H_x = I (..., 4, 4), H_theta = 0 (..., 4, 2))``; with ``input_jac`` ``H_u = 0 (..., 4, 2)``."""
    z = measure(x, sensor=sensor)
    batch = z.shape[:-1]
    out = z, np.broadcast_to(np.eye(4), batch + (4, 4)).copy(), np.zeros(batch + (4, 2))
    return out + (np.zeros(batch + (4, 2)),) if input_jac else out
