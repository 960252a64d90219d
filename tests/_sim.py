"""Test data for the Gaussian estimators: batched simulations with the project's default noise.

The truth is simulated with ``model.step`` plus the default process noise and
measured with ``model.measure`` plus the default measurement noise
(``vehicle_env.defaults``), one independent run per seed, all runs batched.

Inputs are simple signals of our own (not the profiles package):

* four-wheel: the speed follows ``22 + 7 sin(2 pi t / 20 + phase)`` m/s (accelerate / coast cycles;
  speed variation is what identifies ``m`` through the air drag); the front slips that produce the
  plan's acceleration come from :func:`vehicle_env.models.tyre.slips_for_acceleration` with the *true*
  parameters and the true current speed (a driver); the steering is a three-tone multisine of about
  0.03 rad amplitude with random phases per seed.
* kinematic: steering ``0.2 sin(2 pi t / 8 + p1) + 0.1 sin(2 pi t / 3.1 + p2)`` rad, acceleration
  ``0.5 sin(2 pi t / 15 + p3)`` m/s^2.

``z[t]`` is the measurement after applying ``u[t]`` for one step from ``x[t]`` (so
``x[t + 1]`` is the state it measures), matching ``Estimator.step(u[t], z[t])``.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np

from vehicle_env.defaults import INITIAL_STATE, measurement_noise, process_noise
from vehicle_env.models import make_model
from vehicle_env.models.tyre import slips_for_acceleration
from vehicle_env.params import VehicleParams


class SimData(NamedTuple):
    u: np.ndarray      # (T, B, nu) inputs
    z: np.ndarray      # (T, B, nz) measurements of x[1:]
    x: np.ndarray      # (T + 1, B, nx) true states, x[0] the initial state
    theta: np.ndarray  # (ntheta,) true full parameter vector


def _four_wheel_input(t, vx, rng_phases, params: VehicleParams, CA: float):
    ph_v, p1, p2, p3 = rng_phases
    w = 2 * np.pi / 20.0
    accel = 7.0 * w * np.cos(w * t + ph_v)                                  # d/dt of the speed plan
    slips = slips_for_acceleration(accel, vx, params.m, params.Cx, CA, drive="front")
    delta = (0.015 * np.sin(2 * np.pi * 0.25 * t + p1) + 0.01 * np.sin(2 * np.pi * 0.6 * t + p2)
             + 0.008 * np.sin(2 * np.pi * 1.3 * t + p3))
    return np.concatenate([slips, delta[..., None]], axis=-1)


def _kinematic_input(t, rng_phases):
    p1, p2, p3, _ = rng_phases
    delta = 0.3 * np.sin(2 * np.pi * t / 8.0 + p1) + 0.15 * np.sin(2 * np.pi * t / 3.1 + p2)
    accel = 0.5 * np.sin(2 * np.pi * t / 15.0 + p3)
    return np.stack([delta, accel], axis=-1)


@lru_cache(maxsize=16)
def simulate(model_name: str = "four-wheel", seeds: tuple = tuple(range(10)), duration: float = 60.0,
             sensor: str = "full-state", lf: float = 1.5, lr: float = 1.5, noise_scale: float = 1.0,
             speed: float | None = None) -> SimData:
    """Simulate ``len(seeds)`` independent runs of ``duration`` seconds (cached; do not modify the arrays)."""
    model = make_model(model_name, sensor=sensor)
    params = VehicleParams.from_any(None, lf=lf, lr=lr)
    theta = model.theta_from(params)
    B = len(seeds)
    T = int(round(duration / model.dt))
    rngs = [np.random.default_rng(s) for s in seeds]
    phases = np.array([r.uniform(0, 2 * np.pi, 4) for r in rngs])            # (B, 4)
    qs = process_noise(model_name) * noise_scale
    rs = measurement_noise(model_name, sensor) * noise_scale
    w = np.stack([r.standard_normal((T, model.nx)) for r in rngs], axis=1) * qs
    v = np.stack([r.standard_normal((T, model.nz)) for r in rngs], axis=1) * rs
    x = np.empty((T + 1, B, model.nx))
    x[0] = INITIAL_STATE[model_name]
    if model_name == "four-wheel":
        # start on the speed plan: 22 + 7 sin(phase)
        x[0, :, 0] = 22.0 + 7.0 * np.sin(phases[:, 0])
    elif speed is not None:
        x[0, :, 3] = speed
    u = np.empty((T, B, model.nu))
    z = np.empty((T, B, model.nz))
    for k in range(T):
        t = k * model.dt
        if model_name == "four-wheel":
            u[k] = _four_wheel_input(t, x[k, :, 0], phases.T, params, params.CA)
        else:
            u[k] = _kinematic_input(t, phases.T)
        x[k + 1] = model.step(x[k], u[k], theta) + w[k]
        z[k] = model.measure(x[k + 1], u[k], theta) + v[k]
    for a in (u, z, x):
        a.setflags(write=False)
    return SimData(u, z, x, theta)


def run(est, data: SimData, start: int = 0, stop: int | None = None, keep=False):
    """Feed ``data`` through ``est`` (already reset); returns the last Estimate, or all of them if ``keep``."""
    out = []
    stop = data.u.shape[0] if stop is None else stop
    e = None
    for k in range(start, stop):
        e = est.step(data.u[k], data.z[k])
        if keep:
            out.append(e)
    return out if keep else e
