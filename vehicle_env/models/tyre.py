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
"""

from __future__ import annotations

import numpy as np

#: Slip angle beyond which the linear tyre model is a poor description (rad).
LINEAR_SLIP_ANGLE_LIMIT = 0.1
#: Slip ratio beyond which the linear tyre model is a poor description.
LINEAR_SLIP_RATIO_LIMIT = 0.1


def longitudinal_force(slip, Cx):
    """``F_x = Cx * s`` (broadcasts)."""
    return Cx * slip


def lateral_force(alpha, Cy):
    """``F_y = Cy * alpha`` (broadcasts)."""
    return Cy * alpha


def slip_angles(vx, vy, r, delta, lf, lr):
    """Front and rear slip angles ``(alpha_F, alpha_R)`` (broadcasts)."""
    alpha_f = delta - np.arctan2(vy + lf * r, vx)
    alpha_r = -np.arctan2(vy - lr * r, vx)
    return alpha_f, alpha_r
