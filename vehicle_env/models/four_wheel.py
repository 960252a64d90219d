r"""Four-wheel planar vehicle model (3 DOF), paper eq. (6)-(10), corrected.

State ``x = [vx, vy, r]`` (body-frame longitudinal and lateral speed at the CG in
m/s, yaw rate in rad/s). Input ``u = [s_FL, s_FR, s_RL, s_RR, delta]`` (slip
ratios of the four tyres, front steering angle in rad). Parameters
``theta = [lf, lr, m, Cx, Cy, CA, J]`` (see :mod:`vehicle_env.params`): ``CA`` the
air-drag coefficient (kg/m) and ``J`` the yaw inertia (kg m^2) are parameters like
the others (``theta[..., 5]``, ``theta[..., 6]``), so they may differ per row, be
known to an estimator or be estimated. A **NaN** ``J`` means "derived":
``J = ((lf + lr) / 2)**2 m`` per row, so it moves with ``m, lf, lr``.

Equations implemented (the paper's eq. 6-8 write ``F_xFL`` where ``F_yFL`` is
meant and lose a bracket; this is the physically correct form in which the
front forces are rotated by ``delta`` and drag acts as a force on ``vx``)::

    alpha_F = delta - atan((vy + lf r) / vx)        alpha_R = -atan((vy - lr r) / vx)
    F_x,ij  = Cx s_ij                               F_y,Fj = Cy alpha_F,  F_y,Rj = Cy alpha_R
    F_xF = F_xFL + F_xFR, F_yF = F_yFL + F_yFR, F_xR = F_xRL + F_xRR, F_yR = F_yRL + F_yRR

    X = F_xF cos(delta) - F_yF sin(delta) + F_xR - CA vx^2
    Y = F_xF sin(delta) + F_yF cos(delta) + F_yR
    N = lf (F_xF sin(delta) + F_yF cos(delta)) - lr F_yR

    vx_dot =  vy r + X / m
    vy_dot = -vx r + Y / m
    r_dot  =  N / J

The track width is neglected (as in the paper and in MATLAB's grey-box vehicle
example), so left/right force differences create no yaw moment.

Measurements (:func:`measure`):

* ``"full-state"``: ``z = [vx, vy, r]`` (the paper's);
* ``"imu"``: ``z = [vx, ay, r]`` with the lateral acceleration at the CG
  ``ay = vy_dot + vx r = Y / m`` (the "more general and real-life" sensor the
  paper suggests).

Identifiability note: every force appears divided by ``m`` (and a derived ``J`` scales
with ``m``), so the dynamics fix ``Cx/m``, ``Cy/m`` and ``CA/m``; with ``CA`` known the
mass is identified through the air drag, which needs speed variation (and inherits
``CA``'s error one to one). A ``J`` given independently of ``m`` makes ``m`` visible in
the yaw dynamics too (``r_dot = N / J`` with ``N`` not divided by ``m``).

Jacobians with respect to ``theta`` have seven columns. Where ``J`` is derived its
column is zero and the dependence of the derived inertia on ``lf, lr, m`` is in
their columns; where ``J`` is given its column is ``d/dJ`` and ``lf, lr, m`` do
not act through ``J``.

The equations are written once: :func:`step_terms` (what depends only on the
input and the parameters, computed once per step) and :func:`forces` (slip
angles, forces and the state derivative at a state). :func:`ode`,
:func:`frozen_ode` (the per-step ODE that :func:`step` integrates), the
Jacobians of :func:`ode_jac`, the ``"imu"`` measurement and the scalar offline
driver of :mod:`vehicle_env.profiles.driver` all evaluate them.

All functions take arbitrary leading batch dimensions and are pure.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..params import derived_inertia
from .integrate import rk4_step, rk4_step_jac
from .tyre import slip_angles

STATE_NAMES = ("vx", "vy", "r")
#: the physical range of each state, ``|vx|, |vy| <= 1000 m/s``, ``|r| <= 100 rad/s``: the environment ends an episode
#: whose state leaves it, and an estimator flags a belief beyond it as absurd (``health`` bit ``ABSURD``)
STATE_HIGH = (1000.0, 1000.0, 100.0)
#: the physical range of each input (``|slip| <= 1``, ``|delta| <= pi/2 rad``): an estimator flags a step driven by
#: an input beyond it as absurd (the environment clips its actions to far narrower bounds)
INPUT_HIGH = (1.0, 1.0, 1.0, 1.0, math.pi / 2)
INPUT_NAMES = ("s_FL", "s_FR", "s_RL", "s_RR", "delta")
PARAM_ORDER = ("lf", "lr", "m", "Cx", "Cy", "CA", "J")
SENSORS = {
    "full-state": ("vx", "vy", "r"),
    "imu": ("vx", "ay", "r"),
}


def inertia(lf, lr, m, J):
    """Yaw inertia in use: ``J``, or ``((lf + lr) / 2)**2 m`` where ``J`` is NaN (arrays, per element) or
    ``None``/NaN (Python floats)."""
    if J is None or isinstance(J, float):
        return derived_inertia(lf, lr, m) if J is None or math.isnan(J) else J
    return np.where(np.isnan(J), derived_inertia(lf, lr, m), J)


class StepTerms(NamedTuple):
    """The parts of the equations that depend only on the input and the parameters (constant over a step).

    Arrays with the batch shape of ``u`` and ``theta`` broadcast together (or Python floats, see
    :func:`step_terms`).
    """

    delta: object       #: steering angle
    lf: object
    lr: object
    CA: object
    Cy2: object         #: axle cornering stiffness 2 Cy (two tyres per axle)
    X0: object          #: longitudinal force from traction: F_xF cos(delta) + F_xR
    lat0: object        #: front lateral force from traction: F_xF sin(delta)
    Cy2c: object        #: 2 Cy cos(delta)
    Cy2s: object        #: 2 Cy sin(delta)
    inv_m: object       #: 1 / m
    inv_J: object       #: 1 / J (``J`` derived from ``lf, lr, m`` where it is NaN)


def step_terms(sF, sR, delta, lf, lr, m, Cx, Cy, CA, J, cos=np.cos, sin=np.sin) -> StepTerms:
    """:class:`StepTerms` from the front and rear slip sums ``sF = s_FL + s_FR``, ``sR = s_RL + s_RR``, the
    steering and the parameters (longitudinal tyre forces ``F_x = Cx s``, paper eq. 9).

    Generic over arrays and Python floats: with ``cos=math.cos, sin=math.sin`` it serves the scalar
    offline driver (:mod:`vehicle_env.profiles.driver`) with the same equations. ``J`` NaN (or ``None``
    for a float) means derived (:func:`inertia`).
    """
    c, s = cos(delta), sin(delta)
    FxF = Cx * sF
    Cy2 = 2.0 * Cy
    return StepTerms(delta, lf, lr, CA, Cy2, FxF * c + Cx * sR, FxF * s, Cy2 * c, Cy2 * s, 1.0 / m,
                     1.0 / inertia(lf, lr, m, J))


def _step_terms(u, theta) -> StepTerms:
    u = np.asarray(u, dtype=float)
    theta = np.asarray(theta, dtype=float)
    return step_terms(u[..., 0] + u[..., 1], u[..., 2] + u[..., 3], u[..., 4], theta[..., 0], theta[..., 1],
                      theta[..., 2], theta[..., 3], theta[..., 4], theta[..., 5], theta[..., 6])


def forces(vx, vy, r, k: StepTerms, atan2=np.arctan2):
    """The equations of the module docstring, written once: ``(alpha_F, alpha_R, lat_f, X, Y, N)`` and the
    state derivative ``(vx_dot, vy_dot, r_dot)`` at the state components ``vx, vy, r``.

    ``lat_f = F_xF sin(delta) + F_yF cos(delta)`` is the front axle's lateral force in the body frame.
    Generic over arrays and Python floats (``atan2=math.atan2``), like :func:`step_terms`.
    """
    aF, aR = slip_angles(vx, vy, r, k.delta, k.lf, k.lr, atan2)
    FyR = k.Cy2 * aR
    lat_f = k.lat0 + k.Cy2c * aF
    X = k.X0 - k.Cy2s * aF - k.CA * vx * vx
    Y = lat_f + FyR
    N = k.lf * lat_f - k.lr * FyR
    return (aF, aR, lat_f, X, Y, N), (vy * r + X * k.inv_m, Y * k.inv_m - vx * r, N * k.inv_J)


def body_derivatives(vx, vy, r, cos_delta, sin_delta, FxF, FyF, FxR, FyR, lf, lr, CA, inv_m, inv_J):
    """The rigid-body equations of the module docstring for given axle forces (any tyre law):
    ``((X, Y, N), (vx_dot, vy_dot, r_dot))``.

    :func:`forces` is this with the linear tyre forces substituted and the input-only terms precomputed
    (the hot path of the estimators); the Magic-Formula plant (:mod:`vehicle_env.models.magic_formula`)
    calls it with its own forces. Tested equal to :func:`forces` for linear forces.
    """
    lat_f = FxF * sin_delta + FyF * cos_delta
    X = FxF * cos_delta - FyF * sin_delta + FxR - CA * vx * vx
    Y = lat_f + FyR
    N = lf * lat_f - lr * FyR
    return (X, Y, N), (vy * r + X * inv_m, Y * inv_m - vx * r, N * inv_J)


def frozen_ode(u, theta):
    """The dynamics with the input and the parameters held fixed: ``x -> x_dot (..., 3)``.

    The terms that depend only on ``u`` and ``theta`` (:class:`StepTerms`) are computed once per step
    instead of once per RK4 stage; estimators run it four times per step on every sigma point or particle.
    """
    k = _step_terms(u, theta)

    def f(x):
        x = np.asarray(x, dtype=float)
        return np.stack(forces(x[..., 0], x[..., 1], x[..., 2], k)[1], axis=-1)

    return f


def ode(x, u, theta):
    """Continuous-time dynamics ``x_dot (..., 3)``."""
    return frozen_ode(u, theta)(x)


def ode_jac(x, u, theta):
    """``(x_dot (..., 3), df/dx (..., 3, 3), df/dtheta (..., 3, 7))``, analytic (``J`` column: see the module
    docstring)."""
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    theta = np.asarray(theta, dtype=float)
    k = _step_terms(u, theta)
    vx, vy, r = x[..., 0], x[..., 1], x[..., 2]
    (aF, aR, lat_f, X, Y, N), xdot = forces(vx, vy, r, k)
    sF, sR, delta = u[..., 0] + u[..., 1], u[..., 2] + u[..., 3], u[..., 4]
    lf, lr, m, Cx, Cy, CA, J = (theta[..., i] for i in range(7))
    c, s = np.cos(delta), np.sin(delta)
    FyR = k.Cy2 * aR
    derived = np.isnan(J)
    Jv = 1.0 / k.inv_J

    # d arctan2(a, vx): d/da = vx / (a^2 + vx^2), d/dvx = -a / (a^2 + vx^2)
    nf = vy + lf * r
    nr = vy - lr * r
    qf = 1.0 / (nf**2 + vx**2)
    qr = 1.0 / (nr**2 + vx**2)
    # slip-angle derivatives
    daF = {"vx": nf * qf, "vy": -vx * qf, "r": -lf * vx * qf, "lf": -r * vx * qf}
    daR = {"vx": nr * qr, "vy": -vx * qr, "r": lr * vx * qr, "lr": r * vx * qr}
    zero = np.zeros_like(vx)

    def d_forces(name):
        """(dX, dY, dN) with respect to one state/parameter, holding m, J."""
        dFyF = 2.0 * Cy * daF.get(name, zero)
        dFyR = 2.0 * Cy * daR.get(name, zero)
        dX = -dFyF * s
        dY = dFyF * c + dFyR
        dN = lf * dFyF * c - lr * dFyR
        if name == "vx":
            dX = dX - 2.0 * CA * vx
        elif name == "lf":
            dN = dN + lat_f
        elif name == "lr":
            dN = dN - FyR
        elif name == "Cx":
            dX = dX + sF * c + sR
            dY = dY + sF * s
            dN = dN + lf * sF * s
        elif name == "Cy":
            dX = dX - 2.0 * aF * s
            dY = dY + 2.0 * aF * c + 2.0 * aR
            dN = dN + lf * 2.0 * aF * c - lr * 2.0 * aR
        elif name == "CA":
            dX = dX - vx * vx
        return dX, dY, dN

    # dJ/d(name): where J is derived, through lf, lr, m; where it is given, only J itself
    half = (lf + lr) / 2.0
    dJ = {"lf": np.where(derived, half * m, 0.0), "lr": np.where(derived, half * m, 0.0),
          "m": np.where(derived, half**2, 0.0), "J": np.where(derived, 0.0, 1.0)}

    f = np.stack(np.broadcast_arrays(*xdot), axis=-1)
    shape = f.shape[:-1]
    A = np.empty(shape + (3, 3))
    B = np.empty(shape + (3, 7))
    for j, name in enumerate(STATE_NAMES):
        dX, dY, dN = d_forces(name)
        A[..., 0, j] = dX / m
        A[..., 1, j] = dY / m
        A[..., 2, j] = dN / Jv
    A[..., 0, 1] += r
    A[..., 0, 2] += vy
    A[..., 1, 0] -= r
    A[..., 1, 2] -= vx
    for j, name in enumerate(PARAM_ORDER):
        if name in ("m", "J"):
            dX = dY = dN = zero
        else:
            dX, dY, dN = d_forces(name)
        B[..., 0, j] = dX / m
        B[..., 1, j] = dY / m
        B[..., 2, j] = dN / Jv - N / Jv**2 * dJ.get(name, zero)
    B[..., 0, 2] = -X / m**2
    B[..., 1, 2] = -Y / m**2
    return f, A, B


def step(x, u, theta, dt: float = 0.01, substeps: int = 1):
    """One discrete step (RK4, zero-order-hold input) ``x_next (..., 3)``."""
    f = frozen_ode(u, theta)
    return rk4_step(lambda x_, u_, p_: f(x_), np.asarray(x, float), u, theta, dt, substeps)


def step_jac(x, u, theta, dt: float = 0.01, substeps: int = 1):
    """Discrete step with exact Jacobians ``(x_next, F (..., 3, 3), G (..., 3, 7))``."""
    return rk4_step_jac(ode_jac, np.asarray(x, float), u, theta, dt, substeps)


def measure(x, u, theta, sensor: str = "full-state"):
    """Noise-free measurement ``z (..., 3)`` for ``sensor`` in :data:`SENSORS`."""
    x = np.asarray(x, dtype=float)
    if sensor == "full-state":
        return x.copy()
    if sensor == "imu":
        k = _step_terms(u, theta)
        (_, _, _, _, Y, _), _ = forces(x[..., 0], x[..., 1], x[..., 2], k)
        ay = Y * k.inv_m                                    # = vy_dot + vx r
        return np.stack(np.broadcast_arrays(x[..., 0], ay, x[..., 2]), axis=-1)
    raise ValueError(f"unknown sensor {sensor!r}; valid sensors are {sorted(SENSORS)}")


def measure_jac(x, u, theta, sensor: str = "full-state"):
    """``(z, H_x = dz/dx (..., 3, 3), H_theta = dz/dtheta (..., 3, 7))``."""
    x = np.asarray(x, dtype=float)
    theta = np.asarray(theta, dtype=float)
    batch = np.broadcast_shapes(x.shape[:-1], np.shape(u)[:-1], theta.shape[:-1])
    if sensor == "full-state":
        Hx = np.broadcast_to(np.eye(3), batch + (3, 3)).copy()
        Hp = np.zeros(batch + (3, 7))
        return np.broadcast_to(x, batch + (3,)).copy(), Hx, Hp
    if sensor == "imu":
        f, A, B = ode_jac(x, u, theta)
        vx, r = x[..., 0], x[..., 2]
        ay = f[..., 1] + vx * r
        z = np.stack([np.broadcast_to(vx, batch), ay, np.broadcast_to(r, batch)], axis=-1)
        Hx = np.zeros(batch + (3, 3))
        Hx[..., 0, 0] = 1.0
        Hx[..., 2, 2] = 1.0
        Hx[..., 1, :] = A[..., 1, :]
        Hx[..., 1, 0] += r
        Hx[..., 1, 2] += vx
        Hp = np.zeros(batch + (3, 7))
        Hp[..., 1, :] = B[..., 1, :]
        return z, Hx, Hp
    raise ValueError(f"unknown sensor {sensor!r}; valid sensors are {sorted(SENSORS)}")
