"""The profile "driver" of the four-wheel model: slips that realise a speed plan.

A four-wheel profile must tell the vehicle *slips*, but a driver (synthetic
speed schedule or highway-env ego) thinks in speed and acceleration. The
conversion is the inverse longitudinal tyre model of
:func:`vehicle_env.models.tyre.slips_for_acceleration` -- traction force
``Fx = m a + CA vx^2`` shared over the driven wheels, ``s = Fx / (n_driven Cx)``
-- evaluated with the *simulated vehicle's true parameters* (the profile plays
the driver, who knows the car), plus two corrections that make the open-loop
inputs actually reproduce the plan in the four-wheel model:

* the front lateral tyre forces, rotated by ``delta``, brake the car by
  ``F_yF sin(delta)``, and with side slip the speed is ``|v| = hypot(vx, vy)``, not
  ``vx``: the common slip ``s`` of the driven wheels is solved from
  ``d|v|/dt = (vx X + vy Y) / (m |v|) = a`` with the body forces ``X, Y`` of the
  model, both linear in ``s`` (``conversion="tracking"``, default; without steering
  and side slip this is exactly ``s = (m a + CA vx^2) / (n_driven Cx)``);
* the slip so obtained (from the derivative at the start of the step) is refined
  by one secant iteration on the RK4 step itself so that the simulated speed at
  the end of the step is the planned ``v_ref[k] + a_ref[k] dt`` (dead-beat: no
  drift of the open-loop integration, exact through fast lateral transients).

Both use the state of an offline simulation of the noise-free four-wheel model
with the true parameters (same RK4 step as the environment), so the profile is
still open loop: the environment's own state never enters. With
``conversion="simple"`` the exact formula of the issue is used with
``vx = v_ref`` and no feedback.
"""

from __future__ import annotations

import math

import numpy as np

from ..models import four_wheel
from ..models.tyre import (DRIVES, LINEAR_SLIP_ANGLE_LIMIT, LINEAR_SLIP_RATIO_LIMIT, slips_for_acceleration)
from ..params import VehicleParams
from .base import action_bounds

CONVERSIONS = ("tracking", "simple")


def four_wheel_inputs(delta, v_ref, a_ref, dt: float, params=None, drive: str = "front",
                      conversion: str = "tracking", x0=None):
    """Slips for a speed plan, and the resulting noise-free four-wheel trajectory.

    Args:
        delta: ``(T,)`` steering (rad) on the grid ``t_k = k dt``.
        v_ref: ``(T,)`` reference speed at ``t_k`` (m/s).
        a_ref: ``(T,)`` reference acceleration over ``[t_k, t_k + dt)`` (m/s^2).
        dt: step (s) of the grid and of the simulation.
        params: the simulated vehicle's true parameters (``VehicleParams``, a dict; default vehicle if None).
        drive: ``"front"``, ``"rear"`` or ``"all"``.
        conversion: ``"tracking"`` or ``"simple"`` (see the module docstring).
        x0: ``(3,)`` initial ``[vx, vy, r]``; default ``[v_ref[0], 0, 0]``.

    Returns:
        tuple: ``u (T, 5)`` the inputs ``[s_FL, s_FR, s_RL, s_RR, delta]``; ``x (T + 1, 3)`` the simulated
            states at ``t_0 .. t_T`` (``x[0] = x0``); ``alpha (T, 2)`` the front and rear slip angles at each
            ``t_k`` (rad).
    """
    if drive not in DRIVES:
        raise ValueError(f"unknown drive {drive!r}; valid drives are {sorted(DRIVES)}")
    if conversion not in CONVERSIONS:
        raise ValueError(f"unknown conversion {conversion!r}; valid conversions are {list(CONVERSIONS)}")
    p = VehicleParams.from_any(params)
    delta = np.asarray(delta, dtype=float).reshape(-1)
    v_ref = np.asarray(v_ref, dtype=float).reshape(-1)
    a_ref = np.asarray(a_ref, dtype=float).reshape(-1)
    T = delta.shape[0]
    if v_ref.shape != (T,) or a_ref.shape != (T,):
        raise ValueError(f"delta, v_ref, a_ref must have the same length, got {delta.shape}, {v_ref.shape}, "
                         f"{a_ref.shape}")
    consts = (p.lf, p.lr, p.m, p.Cx, p.Cy, p.CA, p.J)
    x = np.zeros((T + 1, 3))
    x[0] = [v_ref[0], 0.0, 0.0] if x0 is None else np.asarray(x0, dtype=float).reshape(3)
    u = np.zeros((T, 5))
    u[:, 4] = delta
    alpha = np.zeros((T, 2))
    mask = np.asarray(DRIVES[drive])
    n_front, n_rear = float(mask[:2].sum()), float(mask[2:].sum())
    lo, hi = action_bounds("four-wheel")
    s_lo, s_hi = float(lo[0]), float(hi[0])
    if conversion == "simple":
        u[:, :4] = np.clip(slips_for_acceleration(a_ref, v_ref, p.m, p.Cx, p.CA, drive), s_lo, s_hi)
    lf, lr, m, Cx, Cy, CA = p.lf, p.lr, p.m, p.Cx, p.Cy, p.CA
    xs = (float(x[0, 0]), float(x[0, 1]), float(x[0, 2]))
    for k in range(T):
        vx, vy, r = xs
        d = float(delta[k])
        aF = d - math.atan2(vy + lf * r, vx)
        aR = -math.atan2(vy - lr * r, vx)
        alpha[k] = aF, aR
        if conversion == "tracking":
            # make the *speed* |v| follow the plan: d|v|/dt = (vx X + vy Y) / (m |v|) (the r terms cancel),
            # with X = s c1 + X0, Y = s c2 + Y0 linear in the common slip s of the driven wheels
            speed = math.hypot(vx, vy)
            target = float(v_ref[k] + a_ref[k] * dt)
            a_cmd = (target - speed) / dt
            c, sn = math.cos(d), math.sin(d)
            fyf, fyr = 2.0 * Cy * aF, 2.0 * Cy * aR
            X0 = -fyf * sn - CA * vx * vx
            Y0 = fyf * c + fyr
            c1 = Cx * (n_front * c + n_rear)
            c2 = Cx * n_front * sn
            s = (m * speed * a_cmd - vx * X0 - vy * Y0) / (vx * c1 + vy * c2)
            # secant refinement on the RK4 step itself: end-of-step speed = target
            eps = 1e-4
            g0 = math.hypot(*_rk4(xs, n_front * s, n_rear * s, d, dt, consts)[:2]) - target
            g1 = math.hypot(*_rk4(xs, n_front * (s + eps), n_rear * (s + eps), d, dt, consts)[:2]) - target
            if g1 != g0:
                s = s - g0 * eps / (g1 - g0)
            # the environment clips the slips to its action box: simulate what it applies
            u[k, :4] = min(max(s, s_lo), s_hi) * mask
        xs = _rk4(xs, float(u[k, 0] + u[k, 1]), float(u[k, 2] + u[k, 3]), d, dt, consts)
        x[k + 1] = xs
    return u, x, alpha


def _rk4(x, sF, sR, d, dt, consts):
    """One RK4 step (zero-order-hold input) of the four-wheel model on Python floats.

    The equations are the model's own (:func:`~vehicle_env.models.four_wheel.step_terms` and
    :func:`~vehicle_env.models.four_wheel.forces` with the ``math`` functions); only the RK4 stages are
    written out here, because the driver simulates one vehicle sample by sample (sequential: each slip
    depends on the state it produced) and numpy's per-call overhead makes the array path
    (:func:`vehicle_env.models.four_wheel.step`) about 20x slower on one vehicle. Tested equal to that
    path to round-off.
    """
    k = four_wheel.step_terms(sF, sR, d, *consts, cos=math.cos, sin=math.sin)

    def f(vx, vy, r):
        return four_wheel.forces(vx, vy, r, k, math.atan2)[1]

    vx, vy, r = x
    h = 0.5 * dt
    k1 = f(vx, vy, r)
    k2 = f(vx + h * k1[0], vy + h * k1[1], r + h * k1[2])
    k3 = f(vx + h * k2[0], vy + h * k2[1], r + h * k2[2])
    k4 = f(vx + dt * k3[0], vy + dt * k3[1], r + dt * k3[2])
    w = dt / 6.0
    return (vx + w * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
            vy + w * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
            r + w * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]))


def tyre_report(alpha: np.ndarray, u: np.ndarray, dt: float) -> dict:
    """Metadata entries describing how far a four-wheel profile goes into the tyres' nonlinear range.

    ``linear_tyre_range`` is False when a slip angle or a slip ratio exceeds 0.1;
    ``fraction_slip_at_limit``: samples where the slips hit the environment's
    action box (the driver clips them there, as the environment would).
    """
    a = np.abs(np.asarray(alpha))
    k = int(np.argmax(a.max(axis=1)))
    s = np.abs(u[:, :4]).max()
    return {
        "max_abs_slip_angle": float(a.max()),
        "max_abs_slip_angle_at": k * dt,
        "max_abs_slip_ratio": float(s),
        "fraction_slip_at_limit": float(np.mean(np.abs(u[:, :4]).max(axis=1) >= action_bounds("four-wheel")[1][0]
                                                - 1e-12)),
        "fraction_slip_beyond_linear": float(np.mean(np.abs(u[:, :4]).max(axis=1) > LINEAR_SLIP_RATIO_LIMIT)),
        "max_abs_steering": float(np.abs(u[:, 4]).max()),
        "fraction_beyond_linear_slip_angle": float(np.mean(a.max(axis=1) > LINEAR_SLIP_ANGLE_LIMIT)),
        "linear_tyre_range": bool(a.max() <= LINEAR_SLIP_ANGLE_LIMIT and s <= LINEAR_SLIP_RATIO_LIMIT),
    }
