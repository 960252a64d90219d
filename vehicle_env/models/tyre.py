"""Linear tyre model and slip angles (paper eq. 9-10).

Forces per tyre, linear in the slips (valid for small slip ratios and slip
angles, roughly |alpha| < 0.1 rad and |s| < 0.1):

    F_x = Cx * s            longitudinal force from the slip ratio ``s``
    F_y = Cy * alpha        lateral force from the slip angle ``alpha``

Slip angles of the front and rear axle (left and right tyres share them in this
planar model, which neglects the track width):

    alpha_F = delta - atan((vy + lf * r) / vx)
    alpha_R =       - atan((vy - lr * r) / vx)

``atan(a / vx)`` is evaluated as ``arctan2(a, vx)``: identical for ``vx > 0``
(the model's domain) and finite elsewhere, so sigma points or particles that
stray below zero speed never produce NaN.

The four-wheel model applies the force laws per axle in
:func:`vehicle_env.models.four_wheel.step_terms` and
:func:`~vehicle_env.models.four_wheel.forces`; :func:`slips_for_acceleration`
inverts the longitudinal one.
"""

from __future__ import annotations

import numpy as np

#: Slip angle beyond which the linear tyre model is a poor description (rad).
LINEAR_SLIP_ANGLE_LIMIT = 0.1
#: Slip ratio beyond which the linear tyre model is a poor description.
LINEAR_SLIP_RATIO_LIMIT = 0.1


def slip_angles(vx, vy, r, delta, lf, lr, atan2=np.arctan2):
    """Front and rear slip angles ``(alpha_F, alpha_R)`` (broadcasts; ``atan2=math.atan2`` for floats)."""
    alpha_f = delta - atan2(vy + lf * r, vx)
    alpha_r = -atan2(vy - lr * r, vx)
    return alpha_f, alpha_r


DRIVES = {"front": (1.0, 1.0, 0.0, 0.0), "rear": (0.0, 0.0, 1.0, 1.0), "all": (1.0, 1.0, 1.0, 1.0)}


def slips_for_acceleration(accel, vx, m, Cx, CA, drive: str = "front"):
    """Inverse longitudinal tyre model: the slips that produce ``accel`` at speed ``vx``.

    The required traction force ``Fx = m * accel + CA * vx**2`` is shared equally
    over the driven wheels, ``s = Fx / (n_driven * Cx)``. Returns slips
    ``(..., 4)`` ordered ``[s_FL, s_FR, s_RL, s_RR]`` (undriven wheels 0). This is
    how a profile "plays the driver" with the simulated vehicle's parameters.
    """
    if drive not in DRIVES:
        raise ValueError(f"unknown drive {drive!r}; valid drives are {sorted(DRIVES)}")
    mask = np.asarray(DRIVES[drive])
    fx = m * np.asarray(accel, dtype=float) + CA * np.asarray(vx, dtype=float) ** 2
    s = fx / (mask.sum() * Cx)
    return s[..., None] * mask
