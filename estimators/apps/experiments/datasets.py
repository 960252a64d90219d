"""The reproduction's data sets (:data:`DATA`: A kinematic, C four-wheel, B0 four-wheel at the paper's assumed
sensor noise), their input profiles (experiment A's steering scheduled for :data:`LATERAL_ACCEL_A`) and the
lateral acceleration of a simulated drive."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from estimators.apps.experiments import paper
from vehicle_env.models import DEFAULT_DT, make_model
from vehicle_env.params import DEFAULT_PARAMS
from vehicle_env.profiles import Profile, make_profile
from vehicle_env.simulation import Simulation

#: the kinematic model's validity limit (lateral acceleration, m/s^2) and the design value of experiment A:
#: the plant's speed is a random walk (0.01 m/s per step, std 0.32 m/s after 1000 steps), so at the lowest
#: planned speed (8 m/s) a 3-sigma faster vehicle turns with (9/8)^2 = 1.27 times the design value: 3.0 m/s^2
#: keeps it below the limit
LATERAL_ACCEL_LIMIT = 4.0
LATERAL_ACCEL_A = 3.0


class DataSet(NamedTuple):
    key: str
    model: str
    title: str
    profile: str
    duration: float
    env: dict            #: what the simulation is given beyond the defaults (its sensor noise)
    schedule: bool = False   #: steering scheduled for LATERAL_ACCEL_A (built-in kinematic profiles only)


DATA = {
    "A": DataSet("A", "kinematic", "Experiment A: kinematic model, lf and lr (Table I)", "sine-steer",
                 paper.ITERATIONS_A * DEFAULT_DT["kinematic"], {"measurement_noise": paper.SIMULATION_NOISE_A}, schedule=True),
    "C": DataSet("C", "four-wheel", "Experiments B/C: four-wheel model, m, Cx, Cy and the states (Tables II, III)",
                 "multisine", 60.0, {}),
    "B0": DataSet("B0", "four-wheel", "Experiment B at the paper's assumed sensor noise (Table II)", "multisine",
                  60.0, {"measurement_noise": paper.SETTINGS["four-wheel"].measurement_noise}),
}



def scheduled_steering(profile, params, lateral_accel: float):
    """The kinematic ``profile`` with its steering shape rescaled at each sample so that the steady lateral
    acceleration ``v^2 sin(beta) / lr`` at the planned speed ``v_ref`` is ``lateral_accel`` where the shape
    peaks (the kinematic bicycle: ``beta = atan(lr / (lf + lr) tan(delta))``)."""
    v = np.asarray(profile.signals["v_ref"], float)
    shape = profile.u[:, 0] / np.max(np.abs(profile.u[:, 0]))
    beta = np.arcsin(np.minimum(1.0, lateral_accel * params.lr / v**2))
    delta_max = np.arctan((params.lf + params.lr) / params.lr * np.tan(beta))
    u = profile.u.copy()
    u[:, 0] = delta_max * shape
    md = dict(profile.metadata, amplitude="scheduled", lateral_accel=lateral_accel,
              max_abs_steering=float(np.abs(u[:, 0]).max()))
    return Profile(f"{profile.name} (steering for {lateral_accel:g} m/s^2)", profile.model, u, profile.dt,
                   profile.initial_state, md, dict(profile.signals))


def build_profile(ds: DataSet, duration: float, override=None):
    """The input profile of data set ``ds`` (``override``: a profile object or name replacing the default)."""
    if override is not None and not isinstance(override, str):
        return override
    name = override or ds.profile
    if ds.schedule and override is None:
        return scheduled_steering(make_profile(name, ds.model, duration=duration, amplitude=1.0), DEFAULT_PARAMS,
                                  LATERAL_ACCEL_A)
    return make_profile(name, ds.model, duration=duration)


def lateral_acceleration(sim: Simulation) -> np.ndarray:
    """``(T, B)`` lateral acceleration ``v psi_dot`` along the simulated (true) trajectory.

    Kinematic: ``v`` the state's speed, ``psi_dot`` the model's yaw rate at the true state and the applied
    input; four-wheel: ``v = hypot(vx, vy)``, ``psi_dot = r``.
    """
    model = make_model(sim.model)
    if sim.model == "kinematic":
        B = sim.u.shape[1]
        theta = np.stack([np.broadcast_to(sim.params[n], (B,)) for n in model.param_names], -1)
        psi_dot = model.ode(sim.x, sim.u, np.broadcast_to(theta, sim.x.shape[:2] + theta.shape[-1:]))[..., 2]
        return sim.x[..., 3] * psi_dot
    return np.hypot(sim.x[..., 0], sim.x[..., 1]) * sim.x[..., 2]

