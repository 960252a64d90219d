"""Parts (a), (b), (c) and (f) of ``vehicle-estimation bench``: steps against filterpy and Gymnasium.

(a) ``dukf_step_speedup``: time of one Dual UKF step on the four-wheel model
    (B = 1) of :class:`~estimators.apps.bench.baseline.FilterpyDualUKF` (two
    interlinked filterpy UKFs) divided by ours, ours configured to compute exactly
    the same numbers (:data:`BASELINE_EQUIVALENT`, checked in ``tests/test_baseline.py``);
(b) ``<name>_batch_speedup``: estimator-steps per second at B = 1024 for each
    estimator, divided by the baseline's steps per second (``dukf_batch_speedup``
    for the Dual UKF);
(c) ``vector_env_speedup``: environment steps per second of the native vector env
    against ``gymnasium.vector.SyncVectorEnv`` over the same number of single envs;
(f) ``excitation_vector_speedup``: the same for the RL task ``VehicleExcitation-v0`` (256 envs; the
    native task runs one batched estimator, the baseline one estimator per env);
(g) the realistic-world options' cost (:func:`bench_realistic_step`): the joint UKF's step with Magic-Formula
    tyres (``jukf_mf_step_ratio``, the same estimated ``m, Cx, Cy``), with ``mu`` and the offsets estimated as well
    (``jukf_mf_params_step_ratio``) and with the latent input besides (``jukf_mf_latent_step_ratio``), each against
    the linear-tyre joint UKF of the classic layout at the same batch size (B = 1 and B = 256): CPU seconds per
    step, the median of interleaved repeats.
"""

from __future__ import annotations

import time
from typing import Callable

import gymnasium as gym
import numpy as np

import vehicle_env  # noqa: F401  (registers the envs)
from estimators.apps import rl  # noqa: F401  (registers the RL task ids)
from estimators.core.registry import available, make
from vehicle_env.defaults import INITIAL_STATE
from vehicle_env.models import make_model
from vehicle_env.params import DEFAULT_PARAMS

from ..experiments.paper import PAPER_GUESS
from .baseline import FilterpyDualUKF
from .data import synthetic_four_wheel_data

__all__ = ["BASELINE_EQUIVALENT", "bench_dual_step", "bench_batch", "bench_vector_env", "bench_excitation_vector",
           "bench_realistic_step", "REALISTIC_VARIANTS"]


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
    est = make(name, model="four-wheel", batch_size=batch, **kwargs)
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
    names = list(available() if names is None else names)
    _, us, zs = synthetic_four_wheel_data(steps + 1, batch, seed=1)
    out: dict = {"batch": batch}
    for name in names:
        progress(f"  (b) {name}: B={batch}, {steps} steps")
        est = _make_ours(name, batch)
        est.step(us[0], zs[0])      # untimed: loads a compiled kernel from the cache (start_times measures it)
        sec = _time_per_call(lambda i: est.step(us[i + 1], zs[i + 1]), steps, repeats=1)
        out[f"{name}_steps_per_s"] = batch / sec
        if baseline_step_s:
            out[f"{name}_batch_speedup"] = batch / sec * baseline_step_s
    return out


def _native_and_sync(env_id: str, num_envs: int, steps: int, sync_steps: int, actions) -> tuple[float, float]:
    """Environment steps per second of ``env_id``'s native vector env and of ``SyncVectorEnv`` over ``num_envs``
    single envs, stepping through ``actions(env)`` ``(steps, num_envs, ...)`` (``sync_steps`` of them for the
    slower baseline)."""
    results = {}
    for label, mode in (("native", "vector_entry_point"), ("sync", "sync")):
        env = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode=mode)
        env.reset(seed=0)
        acts = actions(env)
        n = steps if label == "native" else sync_steps
        sec = _time_per_call(lambda i: env.step(acts[i % steps]), n, repeats=1)
        env.close()
        results[label] = num_envs / sec
    return results["native"], results["sync"]


#: (g): the joint UKF's variants against the classic linear-tyre one (``make`` keywords; the model by its tyre)
REALISTIC_VARIANTS = {
    "linear": dict(tyre="linear", estimate=("m", "Cx", "Cy")),
    "mf": dict(tyre="magic-formula", estimate=("m", "Cx", "Cy")),
    "mf_params": dict(tyre="magic-formula", estimate=("m", "Cx", "Cy", "mu", "b_r", "b_delta")),
    "mf_latent": dict(tyre="magic-formula", estimate=("m", "Cx", "Cy", "mu", "b_r", "b_delta"),
                      input_noise=[0.002, 0.002, 0.002, 0.002, 0.0017]),
}


def bench_realistic_step(batches=(1, 256), steps: int = 200, repeats: int = 5, progress=print) -> dict:
    """(g): CPU seconds per joint UKF step of each of :data:`REALISTIC_VARIANTS` at each batch size (the median of
    ``repeats`` interleaved repeats of ``steps // B``-scaled steps, so that a shared machine's load falls on every
    variant alike) and each variant's ratio to the classic linear-tyre step (``jukf_<variant>_step_ratio``; at a
    batch ``B > 1`` ``jukf_<variant>_batch_step_ratio``). The data: the synthetic linear-tyre drive of (a)."""
    out: dict = {}
    for B in batches:
        n = max(steps if B == 1 else steps // 10, 10)
        _, us, zs = synthetic_four_wheel_data(n + 1, B, seed=2)
        ests = {}
        for key, kw in REALISTIC_VARIANTS.items():
            kw = dict(kw)
            model = make_model("four-wheel", tyre=kw.pop("tyre"), layout="full" if key != "linear" else None)
            est = make("jukf", model=model, batch_size=B, **kw)
            est.reset(theta0={k: v for k, v in PAPER_GUESS.items() if k in est.param_names})
            est.step(us[0], zs[0])      # untimed: the kernel's first call (loaded or compiled)
            ests[key] = est
        progress(f"  (g) joint UKF, linear / Magic-Formula tyres, mu and offsets, latent input: B={B}, {n} steps "
                 f"x {repeats} interleaved")
        times: dict = {key: [] for key in ests}
        for _ in range(repeats):
            for key, est in ests.items():
                t0 = time.process_time()
                for i in range(n):
                    est.step(us[i + 1], zs[i + 1])
                times[key].append((time.process_time() - t0) / n)
        med = {key: float(np.median(v)) for key, v in times.items()}
        tag = "" if B == 1 else "batch_"
        out[f"jukf_{tag}step_batch"] = B
        for key, sec in med.items():
            out[f"jukf_{key}_{tag}step_s"] = sec
            if key != "linear":
                out[f"jukf_{key}_{tag}step_ratio"] = sec / med["linear"]
                out[f"jukf_{key}_{tag}step_ratio_spread"] = [min(times[key]) / max(times["linear"]),
                                                              max(times[key]) / min(times["linear"])]
    return out


def bench_vector_env(num_envs: int = 256, steps: int = 200, progress=print) -> dict:
    """(c): native vector env against ``SyncVectorEnv`` of the same number of single envs."""
    progress(f"  (c) vector env: {num_envs} four-wheel vehicles, {steps} steps, native and SyncVectorEnv")
    rng = np.random.default_rng(0)

    def actions(env):
        a = np.zeros((steps,) + env.action_space.shape)
        a[..., :2] = 1e-3
        a[..., 4] = 0.01 * rng.standard_normal((steps, num_envs))
        return a

    native, sync = _native_and_sync("FourWheelVehicle-v0", num_envs, steps, max(steps // 10, 10), actions)
    return {"vector_env_native_steps_per_s": native, "vector_env_sync_steps_per_s": sync,
            "vector_env_speedup": native / sync, "vector_env_num_envs": num_envs}


def bench_excitation_vector(num_envs: int = 256, steps: int = 40, progress=print) -> dict:
    """(f): the native vector excitation task (estimator batched inside) against ``SyncVectorEnv`` of
    ``num_envs`` single task envs (one B = 1 estimator each)."""
    progress(f"  (f) VehicleExcitation-v0: {num_envs} envs, native vector task and SyncVectorEnv")
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (steps, num_envs, 2)).astype(np.float32)
    native, sync = _native_and_sync("VehicleExcitation-v0", num_envs, steps, max(steps // 8, 3), lambda env: acts)
    return {"excitation_native_steps_per_s": native, "excitation_sync_steps_per_s": sync,
            "excitation_vector_speedup": native / sync, "excitation_num_envs": num_envs}
