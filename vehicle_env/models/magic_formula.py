r"""A four-wheel *plant* with Pacejka Magic-Formula tyres (the estimators' model keeps linear tyres).

The estimators assume linear tyres, ``F_x = Cx s`` and ``F_y = Cy alpha`` per
tyre (:mod:`vehicle_env.models.tyre`). A real tyre saturates. This module gives
the environments a plant that does (``tyre="magic-formula"``), with the same
rigid-body equations (:func:`vehicle_env.models.four_wheel.body_derivatives`) and
the same slip angles, so that the only difference between plant and model is
the tyre.

**The formula** (Pacejka's "Magic Formula", pure slip, per tyre)::

    F(x) = D sin(C atan(B x - E (B x - atan(B x))))
    D = friction * F_z                    peak force: the friction coefficient times the wheel load
    B = K / (C D)                         so that dF/dx at x = 0 is B C D = K

with ``x`` the slip ratio ``s`` (longitudinal, ``K = Cx``) or the slip angle
``alpha`` (lateral, ``K = Cy``). The slope at zero slip is therefore exactly the
vehicle's ``Cx`` / ``Cy`` (the linear model is the tangent of this one at zero
slip), and ``|F| <= D`` with equality at the peak ``C atan(...) = pi / 2``
(for ``1 < C < 2``). Beyond the peak the force falls towards ``D sin(C pi / 2)``.

**Constants** (:data:`SHAPE`): shape factor ``C = 1.65`` longitudinal and
``C = 1.3`` lateral, the typical values of Pacejka, *Tire and Vehicle
Dynamics* (3rd ed., 2012, sec. 4.3.2); curvature ``E = 0`` (none), so that the
curves are fixed by the slope, the peak and ``C`` alone. With the default car
(``Cy = 50000 N/rad`` per tyre, front wheel load ``m g lr / (2 L) = 4169 N``,
``friction = 1``) the lateral force peaks at ``alpha = 0.29 rad`` and is 2.0 %
below the linear one at ``alpha = 0.02 rad``, 5.6 % at 0.034 rad (a steady
4 m/s^2 corner), 11 % at 0.05 rad; longitudinally (``Cx = 150000 N``) it peaks
at ``s = 0.064`` and is 3.6 % below linear at ``s = 0.01``.

**Wheel loads** are the static ones from the geometry, ``F_z = m g lr / (2 L)``
per front wheel and ``m g lf / (2 L)`` per rear wheel (``L = lf + lr``,
``g = 9.81 m/s^2``): no load transfer. Combined slip (a friction circle
coupling ``F_x`` and ``F_y`` of one tyre) is not modelled: each direction
saturates on its own. Left and right tyres of an axle share the slip angle (the
track width is neglected, as in the model); the longitudinal force is per wheel,
from its own slip ratio.

All functions take arbitrary leading batch dimensions; ``friction`` broadcasts
with them (one value per row of a vector env).
"""

from __future__ import annotations

import numpy as np

from .four_wheel import body_derivatives, inertia
from .tyre import slip_angles

#: gravitational acceleration (m/s^2) for the static wheel loads
GRAVITY = 9.81
#: Magic-Formula shape factor C and curvature E, by direction (see the module docstring)
SHAPE = {"longitudinal": (1.65, 0.0), "lateral": (1.3, 0.0)}


def magic_formula(x, stiffness, peak, C: float, E: float = 0.0):
    """``D sin(C atan(B x - E (B x - atan(B x))))`` with ``D = peak``, ``B = stiffness / (C D)``."""
    B = stiffness / (C * peak)
    Bx = B * x
    return peak * np.sin(C * np.arctan(Bx - E * (Bx - np.arctan(Bx))))


def static_wheel_loads(lf, lr, m):
    """Static load per wheel ``(F_z front, F_z rear)`` in N: ``m g lr / (2 L)``, ``m g lf / (2 L)``."""
    L = lf + lr
    w = 0.5 * m * GRAVITY / L
    return w * lr, w * lf


def tyre_forces(u, alpha_f, alpha_r, theta, friction):
    """Axle forces ``(F_xF, F_yF, F_xR, F_yR)`` (sums over the two tyres of an axle) for the slips
    ``u[..., :4] = [s_FL, s_FR, s_RL, s_RR]`` and the axle slip angles."""
    lf, lr, m, Cx, Cy = (theta[..., i] for i in range(5))
    zf, zr = static_wheel_loads(lf, lr, m)
    Df, Dr = friction * zf, friction * zr
    Cl, El = SHAPE["longitudinal"]
    Ca, Ea = SHAPE["lateral"]
    fx = magic_formula(u[..., :4], Cx[..., None], np.stack([Df, Df, Dr, Dr], axis=-1), Cl, El)
    FxF = fx[..., 0] + fx[..., 1]
    FxR = fx[..., 2] + fx[..., 3]
    FyF = 2.0 * magic_formula(alpha_f, Cy, Df, Ca, Ea)
    FyR = 2.0 * magic_formula(alpha_r, Cy, Dr, Ca, Ea)
    return FxF, FyF, FxR, FyR


def frozen_ode(u, theta, friction=1.0):
    """The Magic-Formula plant's dynamics with the input and the parameters held fixed: ``x -> x_dot``.

    Returns ``f(x) -> (x_dot (..., 3), Y (...))`` (``Y``: the lateral body force, for the imu's ``ay = Y / m``).
    """
    u = np.asarray(u, dtype=float)
    theta = np.asarray(theta, dtype=float)
    delta = u[..., 4]
    lf, lr, m, CA = theta[..., 0], theta[..., 1], theta[..., 2], theta[..., 5]
    inv_m = 1.0 / m
    inv_J = 1.0 / inertia(lf, lr, m, theta[..., 6])
    c, s = np.cos(delta), np.sin(delta)

    def f(x):
        x = np.asarray(x, dtype=float)
        vx, vy, r = x[..., 0], x[..., 1], x[..., 2]
        aF, aR = slip_angles(vx, vy, r, delta, lf, lr)
        FxF, FyF, FxR, FyR = tyre_forces(u, aF, aR, theta, friction)
        (X, Y, N), xdot = body_derivatives(vx, vy, r, c, s, FxF, FyF, FxR, FyR, lf, lr, CA, inv_m, inv_J)
        return np.stack(np.broadcast_arrays(*xdot), axis=-1), Y

    return f


def measure(x, u, theta, sensor: str = "full-state", friction=1.0):
    """Noise-free measurement of the plant: ``"full-state"`` ``[vx, vy, r]``, ``"imu"`` ``[vx, ay, r]`` with
    ``ay = Y / m`` from the Magic-Formula forces."""
    x = np.asarray(x, dtype=float)
    if sensor == "full-state":
        return x.copy()
    if sensor == "imu":
        _, Y = frozen_ode(u, theta, friction)(x)
        ay = Y / np.asarray(theta, dtype=float)[..., 2]
        return np.stack(np.broadcast_arrays(x[..., 0], ay, x[..., 2]), axis=-1)
    raise ValueError(f"unknown sensor {sensor!r}; valid sensors are ['full-state', 'imu']")
