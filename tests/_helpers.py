"""Helpers several test modules share."""

from __future__ import annotations

import json
from typing import Any, Mapping

import numpy as np

from estimators.analysis import runs
from estimators.filters.latent import input_walk_from
from vehicle_env.simulation import simulate


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def spec_toml(spec: Mapping[str, Any] | None = None, **keys: Any) -> str:
    """A sweep spec (a dict, and/or keywords) as TOML text: its flat keys first, then a table for each dict value
    (``known``, ``vary``, ``vehicle_ranges``, ...) and an array of tables for ``vehicles``."""
    lines, tables = [], []
    for k, v in {**(spec or {}), **keys}.items():
        if isinstance(v, Mapping):
            tables += [f"[{k}]"] + [f"{n} = {_toml_value(x)}" for n, x in v.items()]
        elif k == "vehicles":
            for vehicle in v:
                tables += ["[[vehicles]]"] + [f"{n} = {_toml_value(x)}" for n, x in vehicle.items()]
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines + tables) + "\n"


#: the realistic world's input noise (slips 0.002, steering 0.1 deg), per input channel
INPUT_NOISE = [0.002, 0.002, 0.002, 0.002, float(np.radians(0.1))]


def noisy_input_check(estimator: str):
    """The latent input's recovered-truth check shared by the joint and the dual filters: six 15 s multisine logs
    of a plant with :data:`INPUT_NOISE` (the estimator gets the measured inputs), priors about 30 % off; returns
    ``z(**estimator_keywords) -> (z (6, 3), trace)`` of ``m, Cx, Cy`` and the told run's ``(z, trace)``."""
    sim = simulate("four-wheel", "multisine", seeds=6, seed=21, sensor="imu", duration=15.0, input_noise=INPUT_NOISE,
                   param_ranges={"m": (1300.0, 2000.0), "Cx": (1.2e5, 1.8e5), "Cy": (4e4, 7e4)})
    names = ("m", "Cx", "Cy")
    rng = np.random.default_rng(5)
    init = {n: np.broadcast_to(sim.params[n], (6,)) * np.exp(0.29 * rng.standard_normal(6)) for n in names}
    tv = np.stack([np.broadcast_to(sim.params[n], (6,)) for n in names], axis=1)

    def z(**kw):
        tr = runs.estimate(sim, estimator, init=init, estimate_names=names, **kw)
        return (tr.theta[-1] - tv) / tr.theta_std[-1], tr

    return z, z(input_noise=INPUT_NOISE, input_walk=input_walk_from(sim.u_measured, INPUT_NOISE))
