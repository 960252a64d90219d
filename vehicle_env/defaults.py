"""Default noise levels and initial states, shared by the environments and the estimators.

Sensor noise is that of automotive-grade sensors (standard deviations per channel):
wheel-speed / GNSS-derived speeds about 0.1 m/s, a MEMS gyro about 0.01 rad/s
on yaw rate, an accelerometer about 0.1 m/s^2 on lateral acceleration, GNSS
position about 0.5 m and a heading about 0.01 rad. The process noise (standard
deviation per step, added to the state after each step) is small but not zero:
a real plant is never exactly the model. Estimator results are only meaningful
against these defaults, so they are not lowered to make estimation easy.
"""

from __future__ import annotations

import numpy as np

#: measurement noise std per channel, by model and sensor
MEASUREMENT_NOISE: dict[str, dict[str, tuple[float, ...]]] = {
    "kinematic": {"full-state": (0.5, 0.5, 0.01, 0.1)},       # x m, y m, psi rad, v m/s
    "four-wheel": {
        "full-state": (0.1, 0.1, 0.01),                        # vx m/s, vy m/s, r rad/s
        "imu": (0.1, 0.1, 0.01),                               # vx m/s, ay m/s^2, r rad/s
    },
}
#: process noise std per state per step, by model (at the model's default dt)
PROCESS_NOISE: dict[str, tuple[float, ...]] = {
    "kinematic": (0.01, 0.01, 0.001, 0.01),                    # x, y, psi, v
    "four-wheel": (5e-4, 5e-4, 1e-4),                          # vx, vy, r
}
#: default initial true state, by model
INITIAL_STATE: dict[str, tuple[float, ...]] = {
    "kinematic": (0.0, 0.0, 0.0, 10.0),
    "four-wheel": (20.0, 0.0, 0.0),
}
#: below this longitudinal speed (m/s) the four-wheel model (slip angles over vx) stops being valid
MIN_SPEED = 1.0


def measurement_noise(model: str, sensor: str = "full-state") -> np.ndarray:
    try:
        return np.array(MEASUREMENT_NOISE[model][sensor], dtype=float)
    except KeyError:
        raise ValueError(f"no default measurement noise for model {model!r} with sensor {sensor!r}") from None


def process_noise(model: str) -> np.ndarray:
    try:
        return np.array(PROCESS_NOISE[model], dtype=float)
    except KeyError:
        raise ValueError(f"no default process noise for model {model!r}") from None
