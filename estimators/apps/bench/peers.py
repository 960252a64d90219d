"""Part (d) of ``vehicle-estimation bench``: the joint UKF against dynamax (JAX), the library a researcher
would pick for batched nonlinear filtering.

Needs the optional extra ``pip install ".[peers]"`` (jax, dynamax); float64 is switched on. The problem is
this project's ``jukf`` on the four-wheel model, augmented state ``[vx, vy, r, log m, log Cx, log Cy]``,
RK4 at dt = 0.01 s, Merwe sigma points (alpha 1, beta 2, kappa 0), the same noise; the parameter random
walk is kept constant (``param_noise_decay=1``) so that dynamax's fixed ``Q`` is the same filter. One
dynamax step is its own ``_predict`` then ``_condition_on`` (``dynamax.nonlinear_gaussian_ssm.inference_ukf``)
in the order of :meth:`estimators.core.base.Estimator.step` (predict with ``u``, condition on ``z``), jitted;
batched with ``jax.vmap``; a whole sequence with ``jax.lax.scan``. The estimates are checked against ours
(``max |relative difference|``), and the three modes are timed as throughput ratios ours / dynamax:

* ``dynamax_step_ratio``: B = 1, one step per Python call (ours ``est.step``, dynamax its jitted step);
* ``dynamax_batch_ratio``: B = 1024 per step (ours the kernel across runs on chunks of runs in threads, dynamax
  ``jit(vmap)``), all cores; the median of three interleaved repetitions (``_min``, ``_max`` their spread);
* ``dynamax_sequence_ratio``: B = 1, the whole recorded sequence (ours ``est.filter``, dynamax ``lax.scan``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from estimators.core.registry import make

from ..experiments.paper import PAPER_GUESS
from . import dynamax_ukf
from .data import synthetic_four_wheel_data

#: our jukf set up as dynamax can express it (a constant Q)
PEER_OPTIONS = {"param_noise_decay": 1.0}


def peers_available() -> str | None:
    """``None`` when jax and dynamax import, else the reason (one line)."""
    try:
        import jax  # noqa: F401
        import dynamax  # noqa: F401
    except ImportError as exc:
        return f"part (d) skipped: the dynamax comparison needs pip install \".[peers]\" ({exc})"
    return None


def dynamax_problem(est) -> dict:
    """The joint UKF of the jukf ``est`` (B = 1) as plain numbers for :mod:`estimators.apps.bench.dynamax_ukf`: sizes,
    the known parameters (``CA``, ``J`` or ``None`` for the derived inertia), the estimated indices, ``Q`` (with the
    parameter random walk) and ``R``."""
    m = est.model
    nx, k = m.nx, est.k
    n = nx + k
    tk = est._theta_known[0]
    CA = float(tk[5]) if tk.size >= 7 else float(getattr(m, "CA", 0.5))     # CA: a parameter (or model constant)
    J_given = float(tk[6]) if tk.size >= 7 and np.isfinite(tk[6]) else (getattr(m, "J", None) if tk.size < 7 else None)
    Q = np.zeros((n, n))
    Q[:nx, :nx] = est.Q[0]
    Q[nx:, nx:] = np.diag(est._qp[0])
    return {"nx": nx, "k": k, "dt": m.dt, "CA": CA, "J": J_given, "idx": [int(i) for i in est._est_idx],
            "theta_known": est._theta_known[0].tolist(), "Q": Q.tolist(), "R": np.asarray(est.R[0]).tolist()}


def _dynamax_filter(est):
    """jitted ``step(mean, cov, u, z)``, ``vmap`` of it and a ``lax.scan`` over a sequence, for the jukf ``est``."""
    return dynamax_ukf.build(dynamax_problem(est))


def dynamax_cold_start(steps: int = 6000, progress=print) -> dict:
    """``dynamax_cold_start_s``: a fresh process (only numpy, JAX and dynamax: :mod:`.dynamax_ukf` run as a script,
    not this package) to the end of the same joint UKF's first jitted filter over a ``steps``-step sequence (the
    default run's length), JAX's imports and compilation included; wall time measured here, as for our
    ``cold_start_s``. JAX's persistent compilation cache is off (a fresh machine)."""
    _, us, zs = synthetic_four_wheel_data(steps, 1, seed=2)
    est = make("jukf", model="four-wheel", batch_size=1, **PEER_OPTIONS)
    est.reset(theta0=PAPER_GUESS)
    progress(f"  (d) dynamax cold start: a fresh process to its first jitted filter over {steps} steps")
    with tempfile.TemporaryDirectory() as tmp:
        prob, data = Path(tmp) / "problem.json", Path(tmp) / "data.npz"
        prob.write_text(json.dumps(dynamax_problem(est)))
        np.savez(data, a0=np.concatenate([est.x[0], est.phi[0]]), P0=np.array(est.Pa[0]), us=us[:, 0], zs=zs[:, 0])
        env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")}
        env["JAX_ENABLE_COMPILATION_CACHE"] = "false"
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, dynamax_ukf.__file__, str(prob), str(data)], capture_output=True,
                           text=True, check=True, env=env)
        wall = time.perf_counter() - t0
    inner = json.loads(r.stdout.strip().splitlines()[-1])
    return {"dynamax_cold_start_s": wall, "dynamax_cold_start_import_s": inner["import_s"],
            "dynamax_cold_start_first_filter_s": inner["first_filter_s"]}


def _block(x):
    return x.block_until_ready() if hasattr(x, "block_until_ready") else x


def _stepped(step, mean, cov, us, zs) -> float:
    """Seconds per call of a jitted ``step(mean, cov, u, z) -> (mean, cov)`` run over ``us, zs`` from
    ``(mean, cov)``, one Python call per step, blocked on the last result."""
    t0 = time.perf_counter()
    for u, z in zip(us, zs):
        mean, cov = step(mean, cov, u, z)
    _block(mean)
    return (time.perf_counter() - t0) / len(us)


def bench_dynamax(steps: int = 6000, batch: int = 1024, batch_steps: int = 20, online_steps: int = 1000,
                  progress=print, cold_start: bool = True, batch_repeats: int = 3) -> dict:
    """The three modes of part (d), measured in this process, and the agreement of the estimates; first (before JAX
    is imported here) dynamax's cold start in a fresh process (:func:`dynamax_cold_start`) unless ``cold_start`` is
    False. The batched mode is ``batch_repeats`` interleaved repetitions: ``dynamax_batch_ratio`` their median,
    ``dynamax_batch_ratio_min`` / ``_max`` the spread."""
    out: dict = dynamax_cold_start(progress=progress) if cold_start else {}
    import jax.numpy as jnp

    _, us, zs = synthetic_four_wheel_data(steps, 1, seed=2)
    est = make("jukf", model="four-wheel", batch_size=1, **PEER_OPTIONS)
    est.reset(theta0=PAPER_GUESS)
    jstep, jbatch, jscan = _dynamax_filter(est)
    a0 = np.concatenate([est.x[0], est.phi[0]])
    P0 = np.array(est.Pa[0])
    # agreement: the whole sequence, ours stepped against dynamax's scan
    progress(f"  (d) dynamax joint UKF: agreement over {steps} steps, B=1")
    seq = est.filter(us, zs)
    mT, PT, means = jscan(jnp.asarray(a0), jnp.asarray(P0), jnp.asarray(us[:, 0]), jnp.asarray(zs[:, 0]))
    ours_a = np.concatenate([seq.x[:, 0], np.log(seq.theta[:, 0])], axis=1)
    # largest difference of any component at any step, relative to that component's range over the drive
    out["dynamax_max_rel_diff"] = float(np.max(np.abs(np.asarray(means) - ours_a) / np.abs(ours_a).max(axis=0)))
    # (d1) online, B = 1: one Python call per step
    n1 = min(online_steps, steps)
    progress(f"  (d) online B=1: {n1} steps, ours (est.step) and dynamax (jitted step)")
    est.reset(theta0=PAPER_GUESS)

    def ours_online():
        t0 = time.perf_counter()
        for i in range(n1):
            est.step(us[i], zs[i])
        return (time.perf_counter() - t0) / n1

    mean, cov = jnp.asarray(a0), jnp.asarray(P0)
    uj, zj = [jnp.asarray(us[i, 0]) for i in range(n1)], [jnp.asarray(zs[i, 0]) for i in range(n1)]
    _block(jstep(mean, cov, uj[0], zj[0])[0])

    t_ours = min(ours_online() for _ in range(3))
    t_dyn = min(_stepped(jstep, mean, cov, uj, zj) for _ in range(3))
    out.update(ours_jukf_step_s=t_ours, dynamax_step_s=t_dyn, dynamax_step_ratio=t_dyn / t_ours)
    # (d3) offline, B = 1: the whole sequence in one call
    progress(f"  (d) offline B=1: {steps} steps in one call, ours (est.filter) and dynamax (lax.scan)")

    def ours_seq():
        est.reset(theta0=PAPER_GUESS)
        t0 = time.perf_counter()
        est.filter(us, zs)
        return (time.perf_counter() - t0) / steps

    ua, za = jnp.asarray(us[:, 0]), jnp.asarray(zs[:, 0])
    _block(jscan(mean, cov, ua, za)[0])

    def dyn_seq():
        t0 = time.perf_counter()
        _block(jscan(mean, cov, ua, za)[0])
        return (time.perf_counter() - t0) / steps

    t_ours = min(ours_seq() for _ in range(3))
    t_dyn = min(dyn_seq() for _ in range(3))
    out.update(ours_jukf_sequence_step_s=t_ours, dynamax_sequence_step_s=t_dyn, dynamax_sequence_ratio=t_dyn / t_ours)
    # (d2) batched, B = 1024, per step
    progress(f"  (d) batched B={batch}: {batch_steps} steps, ours (parallel kernel) and dynamax (jit + vmap)")
    _, ub, zb = synthetic_four_wheel_data(batch_steps, batch, seed=3)
    estb = make("jukf", model="four-wheel", batch_size=batch, **PEER_OPTIONS)
    estb.reset(theta0=PAPER_GUESS)
    estb.step(ub[0], zb[0])

    def ours_batch():
        t0 = time.perf_counter()
        for i in range(batch_steps):
            estb.step(ub[i], zb[i])
        return (time.perf_counter() - t0) / batch_steps

    mb = jnp.asarray(np.broadcast_to(a0, (batch, a0.size)).copy())
    cb = jnp.asarray(np.broadcast_to(P0, (batch,) + P0.shape).copy())
    ubj, zbj = [jnp.asarray(ub[i]) for i in range(batch_steps)], [jnp.asarray(zb[i]) for i in range(batch_steps)]
    _block(jbatch(mb, cb, ubj[0], zbj[0])[0])

    # interleaved repetitions (ours, dynamax, ours, dynamax, ...): the load of a shared machine moves between them;
    # each repetition's ratio, the median of them and their spread
    reps = [(ours_batch(), _stepped(jbatch, mb, cb, ubj, zbj)) for _ in range(batch_repeats)]
    t_ours, t_dyn = np.array(reps).T
    ratios = t_dyn / t_ours
    out.update(ours_jukf_batch_step_s=float(np.median(t_ours)), dynamax_batch_step_s=float(np.median(t_dyn)),
               dynamax_batch_ratio=float(np.median(ratios)), dynamax_batch_ratio_min=float(ratios.min()),
               dynamax_batch_ratio_max=float(ratios.max()), dynamax_batch_repeats=batch_repeats, dynamax_batch=batch)
    return out
