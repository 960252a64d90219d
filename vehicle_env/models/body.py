"""The rigid body of the four-wheel planar model (3 DOF), for any tyre law.

Written once for both tyre laws of :mod:`vehicle_env.models.four_wheel` (linear)
and :mod:`vehicle_env.models.magic_formula` (Pacejka)::

    lat_f = F_xF sin(delta) + F_yF cos(delta)
    X = F_xF cos(delta) - F_yF sin(delta) + F_xR - CA vx^2
    Y = lat_f + F_yR
    N = lf lat_f - lr F_yR

    vx_dot =  vy r + X / m
    vy_dot = -vx r + Y / m
    r_dot  =  N / J

with ``J = ((lf + lr) / 2)**2 m`` where it is NaN ("derived"). Batch-first and pure.
"""

from __future__ import annotations

import math

import numpy as np

from ..params import derived_inertia


def inertia(lf, lr, m, J):
    """Yaw inertia in use: ``J``, or ``((lf + lr) / 2)**2 m`` where ``J`` is NaN (arrays, per element) or
    ``None``/NaN (Python floats)."""
    if J is None or isinstance(J, float):
        return derived_inertia(lf, lr, m) if J is None or math.isnan(J) else J
    return np.where(np.isnan(J), derived_inertia(lf, lr, m), J)


def body_derivatives(vx, vy, r, cos_delta, sin_delta, FxF, FyF, FxR, FyR, lf, lr, CA, inv_m, inv_J):
    """The rigid-body equations of the module docstring for given axle forces (any tyre law):
    ``((X, Y, N), (vx_dot, vy_dot, r_dot))``.

    :func:`vehicle_env.models.four_wheel.forces` is this with the linear tyre forces substituted and the
    input-only terms precomputed (the hot path of the estimators); the Magic-Formula car
    (:mod:`vehicle_env.models.magic_formula`) calls it with its own forces. Tested equal to
    :func:`~vehicle_env.models.four_wheel.forces` for linear forces.
    """
    lat_f = FxF * sin_delta + FyF * cos_delta
    X = FxF * cos_delta - FyF * sin_delta + FxR - CA * vx * vx
    Y = lat_f + FyR
    N = lf * lat_f - lr * FyR
    return (X, Y, N), (vy * r + X * inv_m, Y * inv_m - vx * r, N * inv_J)


# --------------------------------------------------------------------------- sensors
#: the four-wheel sensors and their channels
SENSORS = {
    "full-state": ("vx", "vy", "r"),
    "imu": ("vx", "ay", "r"),
}
#: width of the full theta layout and the columns of the sensor biases in it
N_FULL, I_BR, I_BAY = 11, 8, 9


def _check_sensor(sensor: str) -> None:
    if sensor not in SENSORS:
        raise ValueError(f"unknown sensor {sensor!r}; valid sensors are {sorted(SENSORS)}")


def sensor_output(x, ay, theta, sensor: str):
    """Noise-free reading ``z (..., 3)`` of ``sensor`` from the state ``x``, the lateral acceleration at the CG
    ``ay = vy_dot + vx r`` (``imu`` only; ``None`` for ``full-state``) and ``theta``.

    ``"full-state"``: ``[vx, vy, r + b_r]``; ``"imu"``: ``[vx, ay + b_ay, r + b_r]``: measured = true + bias
    (the biases ``b_r, b_ay`` are ``theta[..., 8], theta[..., 9]`` of a full theta; a classic one has none).
    """
    _check_sensor(sensor)
    x = np.asarray(x, dtype=float)
    theta = np.asarray(theta, dtype=float)
    full = theta.shape[-1] == N_FULL
    if sensor == "full-state":
        if not full:
            return x.copy()
        z = np.array(np.broadcast_to(x, np.broadcast_shapes(x.shape, theta.shape[:-1] + (3,))))
        z[..., 2] += theta[..., I_BR]
        return z
    if full:
        return np.stack(np.broadcast_arrays(x[..., 0], ay + theta[..., I_BAY], x[..., 2] + theta[..., I_BR]), axis=-1)
    return np.stack(np.broadcast_arrays(x[..., 0], ay, x[..., 2]), axis=-1)


def sensor_jac(x, f, A, B, Bu, theta, sensor: str, batch: tuple):
    """``(z, Hx (..., 3, 3), Htheta (..., 3, ntheta), Hu (..., 3, nu))`` of :func:`sensor_output`, from the
    ODE's ``f = x_dot``, ``A = df/dx``, ``B = df/dtheta`` and ``Bu = df/du`` at ``(x, u, theta)`` (``imu``:
    ``ay = f[1] + vx r``; the full-state sensor does not need them: ``None``). ``Hu`` is ``None`` when ``Bu``
    is ``None`` and the sensor is the imu."""
    _check_sensor(sensor)
    x = np.asarray(x, dtype=float)
    theta = np.asarray(theta, dtype=float)
    nth = theta.shape[-1]
    full = nth == N_FULL
    Hp = np.zeros(batch + (3, nth))
    if sensor == "full-state":
        z = np.broadcast_to(x, batch + (3,)).copy()
        if full:
            z[..., 2] += theta[..., I_BR]
            Hp[..., 2, I_BR] = 1.0
        Hx = np.broadcast_to(np.eye(3), batch + (3, 3)).copy()
        return z, Hx, Hp, np.zeros(batch + (3, 5))
    vx, r = x[..., 0], x[..., 2]
    z = sensor_output(x, f[..., 1] + vx * r, theta, sensor)
    z = np.broadcast_to(z, batch + (3,)).copy()
    Hx = np.zeros(batch + (3, 3))
    Hx[..., 0, 0] = 1.0
    Hx[..., 2, 2] = 1.0
    Hx[..., 1, :] = A[..., 1, :]
    Hx[..., 1, 0] += r
    Hx[..., 1, 2] += vx
    Hp[..., 1, :] = B[..., 1, :]
    if full:
        Hp[..., 1, I_BAY] += 1.0
        Hp[..., 2, I_BR] = 1.0
    Hu = None
    if Bu is not None:
        Hu = np.zeros(batch + (3, Bu.shape[-1]))
        Hu[..., 1, :] = Bu[..., 1, :]
    return z, Hx, Hp, Hu
