"""The synthetic data the speed benchmarks run on (parts (a), (b) and (d) of ``vehicle-estimation bench``)."""

from __future__ import annotations

import numpy as np

from vehicle_env.defaults import INITIAL_STATE, measurement_noise, process_noise
from vehicle_env.models import make_model
from vehicle_env.models.tyre import slips_for_acceleration
from vehicle_env.params import DEFAULT_PARAMS

__all__ = ["synthetic_four_wheel_data"]


def synthetic_four_wheel_data(steps: int, batch: int, seed: int = 0):
    """A speed-varying, steering four-wheel trajectory: ``u (T, B, 5)``, ``z (T, B, 3)``."""
    model = make_model("four-wheel")
    rng = np.random.default_rng(seed)
    p = DEFAULT_PARAMS
    theta = np.broadcast_to(p.theta(model.param_names), (batch, model.ntheta))
    x = np.broadcast_to(np.array(INITIAL_STATE["four-wheel"]), (batch, 3)).copy()
    t = np.arange(steps) * model.dt
    accel = 1.5 * np.sin(2 * np.pi * t / 20.0)
    delta = 0.03 * np.sin(2 * np.pi * 0.3 * t) + 0.02 * np.sin(2 * np.pi * 0.11 * t)
    qn, rn = process_noise("four-wheel"), measurement_noise("four-wheel", "full-state")
    us, zs = np.empty((steps, batch, 5)), np.empty((steps, batch, 3))
    for i in range(steps):
        u = np.concatenate([slips_for_acceleration(accel[i], x[:, 0], p.m, p.Cx, p.CA),
                            np.full((batch, 1), delta[i])], axis=1)
        x = model.step(x, u, theta) + qn * rng.standard_normal((batch, 3))
        us[i], zs[i] = u, model.measure(x, u, theta) + rn * rng.standard_normal((batch, 3))
    return model, us, zs
