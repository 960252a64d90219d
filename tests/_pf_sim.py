"""Small batched simulator for the estimator tests (independent of the env / profile packages).

Truth is simulated with ``model.step`` plus the project's default process and
measurement noise (:mod:`vehicle_env.defaults`); the four-wheel "driver" turns a
desired acceleration into slips with the inverse tyre model of the TRUE vehicle.
Every run ``b`` of the batch gets its own noise realisation.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from vehicle_env.defaults import INITIAL_STATE, measurement_noise, process_noise
from vehicle_env.models import make_model
from vehicle_env.models.tyre import slips_for_acceleration
from vehicle_env.params import VehicleParams


class SimData(NamedTuple):
    t: np.ndarray   #: (T,) time of each observation
    u: np.ndarray   #: (T, B, nu) applied input
    z: np.ndarray   #: (T, B, nz) observation after applying u
    x: np.ndarray   #: (T, B, nx) true state at the observation time
    x0: np.ndarray  #: (B, nx) true initial state


def four_wheel_excitation(t):
    """Speed reference 22 +- 7 m/s (period 20 s) and a multi-sine steering of ~0.04 rad.

    Returns ``(v_ref, dv_ref, delta)``. Mass is identified only through the
    air drag (every force is divided by m), so the speed has to vary; the
    steering excites the lateral dynamics (Cy).
    """
    w = 2 * np.pi / 20.0
    v_ref = 22.0 + 7.0 * np.sin(w * t)
    dv_ref = 7.0 * w * np.cos(w * t)
    delta = 0.025 * np.sin(2 * np.pi * 0.31 * t) + 0.015 * np.sin(2 * np.pi * 0.83 * t + 1.0) \
        + 0.01 * np.sin(2 * np.pi * 1.7 * t + 2.0)
    return v_ref, dv_ref, delta


def simulate_four_wheel(params=None, steps: int = 6000, batch: int = 10, seed: int = 0, sensor: str = "full-state"):
    model = make_model("four-wheel", sensor=sensor)
    p = VehicleParams.from_any(params)
    theta = model.theta_from(p)
    rng = np.random.default_rng(seed)
    qs, rs = process_noise("four-wheel"), measurement_noise("four-wheel", sensor)
    x = np.broadcast_to(np.asarray(INITIAL_STATE["four-wheel"], float), (batch, 3)).copy()
    x[:, 0] = 22.0
    x0 = x.copy()
    T = steps
    ts = np.arange(1, T + 1) * model.dt
    us, zs, xs = np.empty((T, batch, 5)), np.empty((T, batch, 3)), np.empty((T, batch, 3))
    for i in range(T):
        v_ref, dv_ref, delta = four_wheel_excitation(i * model.dt)
        acc = dv_ref + 0.5 * (v_ref - x[:, 0])            # the driver: feed-forward + P on speed
        u = np.empty((batch, 5))
        u[:, :4] = slips_for_acceleration(acc, x[:, 0], p.m, p.Cx, p.CA, drive="front")
        u[:, 4] = delta
        x = model.step(x, u, theta) + qs * rng.standard_normal((batch, 3))
        us[i], xs[i] = u, x
        zs[i] = model.measure(x, u, theta) + rs * rng.standard_normal((batch, 3))
    return SimData(ts, us, zs, xs, x0)


def simulate_kinematic(params=None, steps: int = 1500, batch: int = 10, seed: int = 0):
    """Kinematic bicycle at ~10 m/s with a two-tone sine steering (up to 0.3 rad) and gentle speed changes."""
    model = make_model("kinematic")
    p = VehicleParams.from_any(params)
    theta = model.theta_from(p)
    rng = np.random.default_rng(seed)
    qs, rs = process_noise("kinematic"), measurement_noise("kinematic")
    x = np.broadcast_to(np.asarray(INITIAL_STATE["kinematic"], float), (batch, 4)).copy()
    x0 = x.copy()
    T = steps
    ts = np.arange(1, T + 1) * model.dt
    us, zs, xs = np.empty((T, batch, 2)), np.empty((T, batch, 4)), np.empty((T, batch, 4))
    for i in range(T):
        t = i * model.dt
        delta = 0.2 * np.sin(2 * np.pi * 0.1 * t) + 0.1 * np.sin(2 * np.pi * 0.37 * t + 0.5)
        acc = 0.5 * np.sin(2 * np.pi * 0.05 * t)
        u = np.broadcast_to(np.array([delta, acc]), (batch, 2)).copy()
        x = model.step(x, u, theta) + qs * rng.standard_normal((batch, 4))
        us[i], xs[i] = u, x
        zs[i] = model.measure(x, u, theta) + rs * rng.standard_normal((batch, 4))
    return SimData(ts, us, zs, xs, x0)
