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
  ``F_yF sin(delta)``, and the body-frame term ``vy r`` adds to ``vx_dot``; the
  required force is ``Fx = m (a - vy r) + F_yF sin(delta) + CA vx^2`` and the
  front share is divided by ``cos(delta)`` (``conversion="tracking"``, default);
* a proportional speed feedback ``a_cmd = a_ref + gain (v_ref - v)`` (1/s)
  removes the slow drift of an open-loop integration.

Both use the state of an offline simulation of the noise-free four-wheel model
with the true parameters (same RK4 step as the environment), so the profile is
still open loop: the environment's own state never enters. With
``conversion="simple"`` the exact formula of the issue is used with
``vx = v_ref`` and no feedback.
"""

from __future__ import annotations

import numpy as np

from ..models import make_model
from ..models.tyre import DRIVES, LINEAR_SLIP_ANGLE_LIMIT, slip_angles, slips_for_acceleration
from ..params import VehicleParams

CONVERSIONS = ("tracking", "simple")


def four_wheel_inputs(delta, v_ref, a_ref, dt: float, params=None, drive: str = "front",
                      conversion: str = "tracking", gain: float = 1.0, x0=None):
    """Slips for a speed plan, and the resulting noise-free four-wheel trajectory.

    Parameters
    ----------
    delta, v_ref, a_ref : array (T,)
        steering (rad), reference speed at ``t_k`` (m/s) and reference acceleration
        over ``[t_k, t_k + dt)`` (m/s^2), on the grid ``t_k = k dt``
    dt : float
        step (s) of the grid and of the simulation
    params : VehicleParams | dict | None
        the simulated vehicle's true parameters (default vehicle if None)
    drive : "front" | "rear" | "all"
    conversion : "tracking" | "simple" (see the module docstring)
    gain : float
        speed feedback gain (1/s) of the tracking conversion
    x0 : array (3,), optional
        initial ``[vx, vy, r]``; default ``[v_ref[0], 0, 0]``

    Returns
    -------
    u : ndarray (T, 5)
        ``[s_FL, s_FR, s_RL, s_RR, delta]``
    x : ndarray (T + 1, 3)
        simulated states at ``t_0 .. t_T`` (``x[0] = x0``)
    alpha : ndarray (T, 2)
        front and rear slip angles at each ``t_k`` (rad)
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
    model = make_model("four-wheel", dt=dt, CA=p.CA, J=p.J)
    theta = model.theta_from(p)
    x = np.zeros((T + 1, 3))
    x[0] = [v_ref[0], 0.0, 0.0] if x0 is None else np.asarray(x0, dtype=float).reshape(3)
    u = np.zeros((T, 5))
    u[:, 4] = delta
    alpha = np.zeros((T, 2))
    mask = np.asarray(DRIVES[drive])
    n_front, n_rear = mask[:2].sum(), mask[2:].sum()
    if conversion == "simple":
        u[:, :4] = slips_for_acceleration(a_ref, v_ref, p.m, p.Cx, p.CA, drive)
    for k in range(T):
        vx, vy, r = x[k]
        aF, aR = slip_angles(vx, vy, r, delta[k], p.lf, p.lr)
        alpha[k] = aF, aR
        if conversion == "tracking":
            speed = np.hypot(vx, vy)
            a_cmd = a_ref[k] + gain * (v_ref[k] - speed)
            fyf = 2.0 * p.Cy * aF
            fx = p.m * (a_cmd - vy * r) + fyf * np.sin(delta[k]) + p.CA * vx * vx
            s = fx / (p.Cx * (n_front * np.cos(delta[k]) + n_rear))
            u[k, :4] = s * mask
        x[k + 1] = model.step(x[k], u[k], theta)
    return u, x, alpha


def tyre_report(alpha: np.ndarray, u: np.ndarray, dt: float) -> dict:
    """Metadata entries describing how far a four-wheel profile goes into the tyres' nonlinear range."""
    a = np.abs(np.asarray(alpha))
    k = int(np.argmax(a.max(axis=1)))
    s = np.abs(u[:, :4]).max()
    return {
        "max_abs_slip_angle": float(a.max()),
        "max_abs_slip_angle_at": k * dt,
        "max_abs_slip_ratio": float(s),
        "max_abs_steering": float(np.abs(u[:, 4]).max()),
        "fraction_beyond_linear_slip_angle": float(np.mean(a.max(axis=1) > LINEAR_SLIP_ANGLE_LIMIT)),
        "linear_tyre_range": bool(a.max() <= LINEAR_SLIP_ANGLE_LIMIT),
    }
