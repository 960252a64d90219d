"""``vehicle-estimation bench``: our batched filters and vector env against the filterpy / Gymnasium baselines.

Everything is measured in the same process on the current machine, and reported
as ratios:

(a) ``dukf_step_speedup``: time of one Dual UKF step on the four-wheel model
    (B = 1) of :class:`~estimators.experiments.baseline.FilterpyDualUKF` (two
    interlinked filterpy UKFs) divided by ours, ours configured to compute exactly
    the same numbers (:data:`BASELINE_EQUIVALENT`, checked in ``tests/test_baseline.py``);
(b) ``<name>_batch_speedup``: estimator-steps per second at B = 1024 for each
    estimator, divided by the baseline's steps per second (``dukf_batch_speedup``
    for the Dual UKF);
(c) ``vector_env_speedup``: environment steps per second of the native vector env
    against ``gymnasium.vector.SyncVectorEnv`` over the same number of single envs.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

import estimators
from vehicle_env.defaults import INITIAL_STATE, measurement_noise, process_noise
from vehicle_env.models import make_model
from vehicle_env.models.tyre import slips_for_acceleration
from vehicle_env.params import DEFAULT_PARAMS

from .baseline import FilterpyDualUKF
from .paper import PAPER_GUESS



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


def _time_per_call(fn: Callable[[int], None], n: int, repeats: int = 3) -> float:
    """Best-of-``repeats`` seconds per call of ``fn(i)`` over ``n`` calls."""
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        for i in range(n):
            fn(i)
        best = min(best, (time.perf_counter() - start) / n)
    return best


#: options under which our dukf computes exactly what FilterpyDualUKF computes (tests/test_baseline.py)
BASELINE_EQUIVALENT = {"recurrent": False, "param_innovation": "measurement", "param_noise_decay": 1.0}


def _make_ours(name: str, batch: int, **kwargs):
    est = estimators.make(name, model="four-wheel", batch_size=batch, **kwargs)
    est.reset(theta0=PAPER_GUESS)
    return est


def bench_dual_step(steps: int = 300, progress=print) -> dict:
    """(a): one dual UKF step (B = 1), ours vs two interlinked filterpy UKFs."""
    model, us, zs = synthetic_four_wheel_data(steps, 1)
    ours = _make_ours("dukf", 1, **BASELINE_EQUIVALENT)
    phi0, Pphi0 = ours.prior(PAPER_GUESS)
    base = FilterpyDualUKF(model, ours.param_names, DEFAULT_PARAMS.theta(model.param_names),
                           x0=INITIAL_STATE["four-wheel"], P0=np.eye(3), phi0=phi0[0], Pphi0=Pphi0[0],
                           Q=ours.Q[0], R=ours.R[0], Qphi=np.diag(ours.param_noise[0] ** 2))
    progress(f"  (a) dual UKF step, B=1: {steps} steps each, ours and filterpy")
    t_ours = _time_per_call(lambda i: ours.step(us[i % steps], zs[i % steps]), steps)
    t_base = _time_per_call(lambda i: base.step(us[i % steps, 0], zs[i % steps, 0]), steps)
    return {"dukf_step_s": t_ours, "filterpy_dual_ukf_step_s": t_base, "dukf_step_speedup": t_base / t_ours}


def bench_batch(batch: int = 1024, steps: int = 50, names=None, baseline_step_s: float | None = None,
                progress=print) -> dict:
    """(b): estimator-steps per second at ``batch`` for every estimator, vs the baseline's."""
    names = list(estimators.available() if names is None else names)
    _, us, zs = synthetic_four_wheel_data(steps, batch, seed=1)
    out: dict = {"batch": batch}
    for name in names:
        progress(f"  (b) {name}: B={batch}, {steps} steps")
        est = _make_ours(name, batch)
        sec = _time_per_call(lambda i: est.step(us[i], zs[i]), steps, repeats=1)
        out[f"{name}_steps_per_s"] = batch / sec
        if baseline_step_s:
            out[f"{name}_batch_speedup"] = batch / sec * baseline_step_s
    return out


def bench_vector_env(num_envs: int = 256, steps: int = 200, progress=print) -> dict:
    """(c): native vector env against ``SyncVectorEnv`` of the same number of single envs."""
    import gymnasium as gym

    import vehicle_env  # noqa: F401  (registers the envs)

    progress(f"  (c) vector env: {num_envs} four-wheel vehicles, {steps} steps, native and SyncVectorEnv")
    rng = np.random.default_rng(0)
    results = {}
    for label, mode in (("native", "vector_entry_point"), ("sync", "sync")):
        env = gym.make_vec("FourWheelVehicle-v0", num_envs=num_envs, vectorization_mode=mode)
        env.reset(seed=0)
        actions = np.zeros((steps,) + env.action_space.shape)
        actions[..., :2] = 1e-3
        actions[..., 4] = 0.01 * rng.standard_normal((steps, num_envs))
        n = steps if label == "native" else max(steps // 10, 10)
        sec = _time_per_call(lambda i: env.step(actions[i % steps]), n, repeats=1)
        env.close()
        results[label] = num_envs / sec
    return {"vector_env_native_steps_per_s": results["native"], "vector_env_sync_steps_per_s": results["sync"],
            "vector_env_speedup": results["native"] / results["sync"], "vector_env_num_envs": num_envs}


def run_bench(batch: int = 1024, quick: bool = False, progress=print) -> dict:
    steps_a, steps_b, steps_c = (60, 10, 40) if quick else (300, 50, 200)
    res = bench_dual_step(steps_a, progress)
    res.update(bench_batch(batch, steps_b, baseline_step_s=res["filterpy_dual_ukf_step_s"], progress=progress))
    res.update(bench_vector_env(256, steps_c, progress))
    return res


TARGETS = {"dukf_step_speedup": 5.0, "dukf_batch_speedup": 100.0, "vector_env_speedup": 50.0}


def format_table(res: dict) -> str:
    lines = ["| measure | ours | baseline | ratio | target |", "|---|---|---|---|---|"]
    lines.append(f"| (a) dual UKF step, B=1 | {res['dukf_step_s'] * 1e6:.0f} µs | "
                 f"{res['filterpy_dual_ukf_step_s'] * 1e6:.0f} µs (2 filterpy UKFs) | "
                 f"{res['dukf_step_speedup']:.1f}x | ≥ {TARGETS['dukf_step_speedup']:.0f}x |")
    base_sps = 1.0 / res["filterpy_dual_ukf_step_s"]
    for key, val in res.items():
        if key.endswith("_steps_per_s") and not key.startswith("vector_env"):
            name = key[: -len("_steps_per_s")]
            target = f"≥ {TARGETS['dukf_batch_speedup']:.0f}x" if name == "dukf" else ""
            lines.append(f"| (b) {name} estimator-steps/s, B={res['batch']} | {val:,.0f} | {base_sps:,.0f} | "
                         f"{res.get(name + '_batch_speedup', float('nan')):.0f}x | {target} |")
    lines.append(f"| (c) env-steps/s, {res['vector_env_num_envs']} vehicles | {res['vector_env_native_steps_per_s']:,.0f} "
                 f"(native) | {res['vector_env_sync_steps_per_s']:,.0f} (SyncVectorEnv) | "
                 f"{res['vector_env_speedup']:.0f}x | ≥ {TARGETS['vector_env_speedup']:.0f}x |")
    return "\n".join(lines)
