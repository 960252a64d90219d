r"""Pacejka Magic-Formula tyres: the formula, its derivatives, and the four-wheel car that uses them.

One implementation of the tyre law serves the plant (the environments'
``tyre="magic-formula"``) and the estimators' model
(``make_model("four-wheel", tyre="magic-formula")``): the same functions of this
module, with the same rigid-body equations (:mod:`vehicle_env.models.body`) and
the same slip angles as the linear model, so that with the same parameters the
model's step is the plant's step.

**The formula** (Pacejka's "Magic Formula", pure slip, per tyre)::

    F(x) = D sin(C atan(B x - E (B x - atan(B x))))
    D = mu * F_z                          peak force: the friction coefficient times the wheel load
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
``mu = 1``) the lateral force peaks at ``alpha = 0.29 rad`` and is 2.0 %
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

**The car** (:func:`frozen_ode`, :func:`ode_jac`) takes the *full* parameter
layout ``theta = [lf, lr, m, Cx, Cy, CA, J, mu, b_r, b_ay, b_delta]``
(:data:`vehicle_env.params.FULL_PARAM_NAMES`) and the input
``u = [s_FL, s_FR, s_RL, s_RR, delta_measured]``: the steering that acts is
``delta = u[4] - b_delta`` (measured = true + offset). :func:`ode_jac` returns
the exact derivatives with respect to the state, all eleven parameters and the
five inputs (forward-mode: every intermediate carries its gradient).

All functions take arbitrary leading batch dimensions and are pure.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .body import body_derivatives, inertia, sensor_output
from .tyre import slip_angles

#: gravitational acceleration (m/s^2) for the static wheel loads
GRAVITY = 9.81
#: Magic-Formula shape factor C and curvature E, by direction (see the module docstring)
SHAPE = {"longitudinal": (1.65, 0.0), "lateral": (1.3, 0.0)}
#: width of the full theta (:data:`vehicle_env.params.FULL_PARAM_NAMES`) and of the input
N_FULL, N_INPUT = 11, 5
#: column of ``b_delta`` in the full theta
I_BDELTA = 10


def magic_formula(x, stiffness, peak, C: float, E: float = 0.0):
    """``D sin(C atan(B x - E (B x - atan(B x))))`` with ``D = peak``, ``B = stiffness / (C D)``."""
    B = stiffness / (C * peak)
    Bx = B * x
    return peak * np.sin(C * np.arctan(Bx - E * (Bx - np.arctan(Bx))))


def magic_formula_partials(x, stiffness, peak, C: float, E: float = 0.0):
    """``(F, dF/dx, dF/dK, dF/dD)`` of :func:`magic_formula` (``K`` the stiffness, ``D`` the peak), exact.

    With ``w = B x``, ``phi = w - E (w - atan w)``, ``F = D sin(C atan phi)``:
    ``dF/dw = D cos(C atan phi) C phi'(w) / (1 + phi^2)``, ``dF/dx = B dF/dw``,
    ``dF/dK = x / (C D) dF/dw`` and ``dF/dD = sin(C atan phi) - w / D dF/dw`` (``B`` moves with ``D``).
    """
    B = stiffness / (C * peak)
    w = B * x
    phi = w - E * (w - np.arctan(w))
    dphi = 1.0 - E + E / (1.0 + w * w)
    ang = C * np.arctan(phi)
    sa = np.sin(ang)
    F = peak * sa
    dw = peak * np.cos(ang) * C * dphi / (1.0 + phi * phi)
    return F, B * dw, x / (C * peak) * dw, sa - w / peak * dw


def static_wheel_loads(lf, lr, m):
    """Static load per wheel ``(F_z front, F_z rear)`` in N: ``m g lr / (2 L)``, ``m g lf / (2 L)``."""
    L = lf + lr
    w = 0.5 * m * GRAVITY / L
    return w * lr, w * lf


def _longitudinal(u, Cx, Df, Dr):
    """Axle sums ``(F_xF, F_xR)`` of the per-wheel longitudinal forces for the slips ``u[..., :4]``."""
    C, E = SHAPE["longitudinal"]
    fx = magic_formula(u[..., :4], Cx[..., None], np.stack([Df, Df, Dr, Dr], axis=-1), C, E)
    return fx[..., 0] + fx[..., 1], fx[..., 2] + fx[..., 3]


def _lateral(alpha, Cy, D):
    """Axle lateral force (two tyres) at the slip angle ``alpha``."""
    C, E = SHAPE["lateral"]
    return 2.0 * magic_formula(alpha, Cy, D, C, E)


def tyre_forces(u, alpha_f, alpha_r, theta, friction):
    """Axle forces ``(F_xF, F_yF, F_xR, F_yR)`` (sums over the two tyres of an axle) for the slips
    ``u[..., :4] = [s_FL, s_FR, s_RL, s_RR]``, the axle slip angles, ``theta[..., :5] = [lf, lr, m, Cx, Cy]``
    and the friction coefficient ``friction``."""
    lf, lr, m, Cx, Cy = (theta[..., i] for i in range(5))
    zf, zr = static_wheel_loads(lf, lr, m)
    Df, Dr = friction * zf, friction * zr
    FxF, FxR = _longitudinal(u, Cx, Df, Dr)
    return FxF, _lateral(alpha_f, Cy, Df), FxR, _lateral(alpha_r, Cy, Dr)


# --------------------------------------------------------------------------- the car
class CarTerms(NamedTuple):
    """What depends only on the input and the parameters (constant over a step) of the Magic-Formula car."""

    delta: np.ndarray   #: the steering that acts, ``u[4] - b_delta``
    c: np.ndarray       #: cos(delta)
    s: np.ndarray       #: sin(delta)
    lf: np.ndarray
    lr: np.ndarray
    Cy: np.ndarray
    CA: np.ndarray
    Df: np.ndarray      #: peak force per front tyre, mu F_z front
    Dr: np.ndarray      #: peak force per rear tyre
    FxF: np.ndarray     #: front longitudinal axle force (the slips are inputs)
    FxR: np.ndarray     #: rear longitudinal axle force
    inv_m: np.ndarray
    inv_J: np.ndarray


def _check_full(theta: np.ndarray) -> None:
    if theta.shape[-1] != N_FULL:
        raise ValueError(f"the Magic-Formula car needs the full theta layout ({N_FULL} columns: lf, lr, m, Cx, Cy, "
                         f"CA, J, mu, b_r, b_ay, b_delta), got {theta.shape[-1]} columns")


def car_terms(u, theta) -> CarTerms:
    """:class:`CarTerms` of the input ``u (..., 5)`` and the full ``theta (..., 11)``."""
    u = np.asarray(u, dtype=float)
    theta = np.asarray(theta, dtype=float)
    _check_full(theta)
    lf, lr, m, Cx, Cy, CA, J, mu = (theta[..., i] for i in range(8))
    delta = u[..., 4] - theta[..., I_BDELTA]
    zf, zr = static_wheel_loads(lf, lr, m)
    Df, Dr = mu * zf, mu * zr
    FxF, FxR = _longitudinal(u, Cx, Df, Dr)
    return CarTerms(delta, np.cos(delta), np.sin(delta), lf, lr, Cy, CA, Df, Dr, FxF, FxR, 1.0 / m,
                    1.0 / inertia(lf, lr, m, J))


def car_forces(vx, vy, r, k: CarTerms):
    """``((X, Y, N), (vx_dot, vy_dot, r_dot))`` of the Magic-Formula car at the state components."""
    aF, aR = slip_angles(vx, vy, r, k.delta, k.lf, k.lr)
    return body_derivatives(vx, vy, r, k.c, k.s, k.FxF, _lateral(aF, k.Cy, k.Df), k.FxR, _lateral(aR, k.Cy, k.Dr),
                            k.lf, k.lr, k.CA, k.inv_m, k.inv_J)


def car_ode(u, theta):
    """The car's dynamics with the input and the full parameters held fixed: ``x -> (x_dot (..., 3), Y (...))``
    (``Y`` the lateral body force, for the imu's ``ay = Y / m``)."""
    k = car_terms(u, theta)

    def f(x):
        x = np.asarray(x, dtype=float)
        (_, Y, _), xdot = car_forces(x[..., 0], x[..., 1], x[..., 2], k)
        return np.stack(np.broadcast_arrays(*xdot), axis=-1), Y

    return f


def ode_jac(x, u, theta):
    """``(x_dot (..., 3), df/dx (..., 3, 3), df/dtheta (..., 3, 11), df/du (..., 3, 5))`` of the car, exact.

    Forward mode: every intermediate of the module docstring's equations carries its gradient with respect
    to ``q = [vx, vy, r | lf, lr, m, Cx, Cy, CA, J, mu, b_r, b_ay, b_delta | s_FL, s_FR, s_RL, s_RR, delta]``
    (19 columns). The ``J`` column is ``d/dJ`` where ``J`` is given and zero where it is derived (then the
    inertia's dependence on ``lf, lr, m`` is in their columns).
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    theta = np.asarray(theta, dtype=float)
    _check_full(theta)
    shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1], theta.shape[:-1])
    vx, vy, r = (np.broadcast_to(x[..., i], shape) for i in range(3))
    lf, lr, m, Cx, Cy, CA, Jp, mu = (np.broadcast_to(theta[..., i], shape) for i in range(8))
    E = np.eye(3 + N_FULL + N_INPUT)
    dvx, dvy, dr = E[0], E[1], E[2]
    dlf, dlr, dm, dCx, dCy, dCA, dJ, dmu = (E[3 + i] for i in range(8))
    dslip = [E[3 + N_FULL + i] for i in range(4)]
    ddelta = E[3 + N_FULL + 4] - E[3 + I_BDELTA]

    def W(a):
        return np.asarray(a)[..., None]

    delta = np.broadcast_to(u[..., 4] - theta[..., I_BDELTA], shape)
    c, s = np.cos(delta), np.sin(delta)
    dc, ds = -W(s) * ddelta, W(c) * ddelta
    # slip angles: d atan2(n, vx) = (vx dn - n dvx) / (n^2 + vx^2)
    nf, nr = vy + lf * r, vy - lr * r
    qf, qr = 1.0 / (nf * nf + vx * vx), 1.0 / (nr * nr + vx * vx)
    aF, aR = slip_angles(vx, vy, r, delta, lf, lr)
    daF = ddelta - W(qf) * (W(vx) * (dvy + W(r) * dlf + W(lf) * dr) - W(nf) * dvx)
    daR = -W(qr) * (W(vx) * (dvy - W(r) * dlr - W(lr) * dr) - W(nr) * dvx)
    # static loads and peaks
    L = lf + lr
    w = 0.5 * m * GRAVITY / L
    dw = W(0.5 * GRAVITY / L) * dm - W(w / L) * (dlf + dlr)
    zf, zr = w * lr, w * lf
    dzf, dzr = W(lr) * dw + W(w) * dlr, W(lf) * dw + W(w) * dlf
    Df, Dr = mu * zf, mu * zr
    dDf, dDr = W(zf) * dmu + W(mu) * dzf, W(zr) * dmu + W(mu) * dzr
    # tyre forces
    Cl, El = SHAPE["longitudinal"]
    Ca, Ea = SHAPE["lateral"]
    F, Fa, FK, FD = magic_formula_partials(aF, Cy, Df, Ca, Ea)
    FyF, dFyF = 2.0 * F, 2.0 * (W(Fa) * daF + W(FK) * dCy + W(FD) * dDf)
    F, Fa, FK, FD = magic_formula_partials(aR, Cy, Dr, Ca, Ea)
    FyR, dFyR = 2.0 * F, 2.0 * (W(Fa) * daR + W(FK) * dCy + W(FD) * dDr)
    axle = []
    for pair, D, dD in (((0, 1), Df, dDf), ((2, 3), Dr, dDr)):
        Fsum, dFsum = 0.0, 0.0
        for i in pair:
            F, Fs, FK, FD = magic_formula_partials(np.broadcast_to(u[..., i], shape), Cx, D, Cl, El)
            Fsum = Fsum + F
            dFsum = dFsum + W(Fs) * dslip[i] + W(FK) * dCx + W(FD) * dD
        axle.append((Fsum, dFsum))
    (FxF, dFxF), (FxR, dFxR) = axle
    # rigid body
    lat_f = FxF * s + FyF * c
    dlat = dFxF * W(s) + W(FxF) * ds + dFyF * W(c) + W(FyF) * dc
    X = FxF * c - FyF * s + FxR - CA * vx * vx
    dX = dFxF * W(c) + W(FxF) * dc - dFyF * W(s) - W(FyF) * ds + dFxR - W(vx * vx) * dCA - W(2.0 * CA * vx) * dvx
    Y = lat_f + FyR
    dY = dlat + dFyR
    N = lf * lat_f - lr * FyR
    dN = W(lat_f) * dlf + W(lf) * dlat - W(FyR) * dlr - W(lr) * dFyR
    derived = np.isnan(Jp)
    half = 0.5 * L
    Jv = np.where(derived, half * half * m, Jp)
    dJv = np.where(W(derived), W(half * m) * (dlf + dlr) + W(half * half) * dm, dJ)
    inv_m = 1.0 / m
    f = np.stack([vy * r + X * inv_m, Y * inv_m - vx * r, N / Jv], axis=-1)
    d0 = W(r) * dvy + W(vy) * dr + W(inv_m) * dX - W(X * inv_m * inv_m) * dm
    d1 = W(inv_m) * dY - W(Y * inv_m * inv_m) * dm - W(r) * dvx - W(vx) * dr
    d2 = W(1.0 / Jv) * dN - W(N / (Jv * Jv)) * dJv
    D = np.stack([d0, d1, d2], axis=-2)                     # (..., 3, 19)
    return f, D[..., :3], D[..., 3:3 + N_FULL], D[..., 3 + N_FULL:]


# --------------------------------------------------------------------------- the plant's functions of before
def _with_friction(theta, friction):
    """A full theta from a classic one (``friction`` or 1 and zero offsets appended) or a full one (its ``mu``
    replaced by ``friction`` unless that is ``None``)."""
    theta = np.asarray(theta, dtype=float)
    fr = 1.0 if friction is None else np.asarray(friction, dtype=float)
    batch = np.broadcast_shapes(theta.shape[:-1], np.shape(fr))
    if theta.shape[-1] == N_FULL:
        if friction is None:
            return theta
        out = np.array(np.broadcast_to(theta, batch + (N_FULL,)))
        out[..., 7] = fr
        return out
    out = np.zeros(batch + (N_FULL,))
    out[..., :7] = theta[..., :7]
    out[..., 7] = fr
    return out


def frozen_ode(u, theta, friction=None):
    """:func:`car_ode` for a classic (7-column) or full ``theta``; ``friction`` (if given) is the ``mu`` in use.

    Returns ``f(x) -> (x_dot (..., 3), Y (...))``."""
    return car_ode(u, _with_friction(theta, friction))


def measure(x, u, theta, sensor: str = "full-state", friction=None):
    """Noise-free measurement of the Magic-Formula car (classic or full ``theta``; ``friction`` as in
    :func:`frozen_ode`; the sensors of :func:`vehicle_env.models.body.sensor_output`, offsets included)."""
    x = np.asarray(x, dtype=float)
    th = _with_friction(theta, friction)
    ay = None
    if sensor == "imu":
        _, Y = car_ode(u, th)(x)
        ay = Y / th[..., 2]
    return sensor_output(x, ay, th, sensor)
