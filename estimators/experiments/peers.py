"""Part (d) of ``vehicle-estimation bench``: the joint UKF against dynamax (JAX), the library a researcher
would pick for batched nonlinear filtering.

Needs the optional extra ``pip install ".[peers]"`` (jax, dynamax); float64 is switched on. The problem is
this project's ``jukf`` on the four-wheel model, augmented state ``[vx, vy, r, log m, log Cx, log Cy]``,
RK4 at dt = 0.01 s, Merwe sigma points (alpha 1, beta 2, kappa 0), the same noise; the parameter random
walk is kept constant (``param_noise_decay=1``) so that dynamax's fixed ``Q`` is the same filter. One
dynamax step is its own ``_predict`` then ``_condition_on`` (``dynamax.nonlinear_gaussian_ssm.inference_ukf``)
in the order of :meth:`estimators.base.Estimator.step` (predict with ``u``, condition on ``z``), jitted;
batched with ``jax.vmap``; a whole sequence with ``jax.lax.scan``. The estimates are checked against ours
(``max |relative difference|``), and the three modes are timed as throughput ratios ours / dynamax:

* ``dynamax_step_ratio``: B = 1, one step per Python call (ours ``est.step``, dynamax its jitted step);
* ``dynamax_batch_ratio``: B = 1024 per step (ours parallel over the runs, dynamax ``jit(vmap)``), all cores;
* ``dynamax_sequence_ratio``: B = 1, the whole recorded sequence (ours ``est.filter``, dynamax ``lax.scan``).
"""

from __future__ import annotations

import time

import numpy as np

import estimators

from .bench import PAPER_GUESS, synthetic_four_wheel_data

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


def _dynamax_filter(est):
    """jitted ``step(mean, cov, u, z)``, ``vmap`` of it and a ``lax.scan`` over a sequence, for the jukf ``est``."""
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    from dynamax.nonlinear_gaussian_ssm.inference_ukf import _compute_lambda, _compute_weights, _condition_on, _predict

    m = est.model
    nx, k = m.nx, est.k
    n = nx + k
    dt = m.dt
    tk = est._theta_known[0]
    CA = float(tk[5]) if tk.size >= 7 else float(getattr(m, "CA", 0.5))     # CA: a parameter (or model constant)
    J_given = float(tk[6]) if tk.size >= 7 and np.isfinite(tk[6]) else (getattr(m, "J", None) if tk.size < 7 else None)
    idx = tuple(int(i) for i in est._est_idx)
    theta_known = jnp.asarray(est._theta_known[0])
    lamb = _compute_lambda(1.0, 0.0, n)
    wm, wc = _compute_weights(n, 1.0, 2.0, lamb)
    Q = jnp.zeros((n, n)).at[:nx, :nx].set(est.Q[0]).at[nx:, nx:].set(jnp.diag(est._qp[0]))
    R = jnp.asarray(est.R[0])

    def ode(x, u, th):
        lf, lr, mass, Cx, Cy = th[0], th[1], th[2], th[3], th[4]
        vx, vy, r = x[0], x[1], x[2]
        sF, sR, delta = u[0] + u[1], u[2] + u[3], u[4]
        c, s = jnp.cos(delta), jnp.sin(delta)
        FxF = Cx * sF
        aF = delta - jnp.arctan2(vy + lf * r, vx)
        aR = -jnp.arctan2(vy - lr * r, vx)
        FyR = 2.0 * Cy * aR
        lat_f = FxF * s + 2.0 * Cy * c * aF
        X = FxF * c + Cx * sR - 2.0 * Cy * s * aF - CA * vx * vx
        Y = lat_f + FyR
        N = lf * lat_f - lr * FyR
        J = ((lf + lr) / 2.0) ** 2 * mass if J_given is None else J_given
        return jnp.stack([vy * r + X / mass, Y / mass - vx * r, N / J])

    def f(a, u):
        th = theta_known.at[jnp.array(idx)].set(jnp.exp(a[nx:]))
        x = a[:nx]
        k1 = ode(x, u, th)
        k2 = ode(x + 0.5 * dt * k1, u, th)
        k3 = ode(x + 0.5 * dt * k2, u, th)
        k4 = ode(x + dt * k3, u, th)
        return jnp.concatenate([x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4), a[nx:]])

    def h(a, u):
        return a[:nx]

    def step(mean, cov, u, z):
        mp, Pp, _ = _predict(mean, cov, f, Q, lamb, wm, wc, u)
        _, mc, Pc = _condition_on(mp, Pp, h, R, lamb, wm, wc, u, z)
        return mc, Pc

    def scan(mean, cov, us, zs):
        def body(carry, uz):
            mc, Pc = step(carry[0], carry[1], uz[0], uz[1])
            return (mc, Pc), mc
        (mT, PT), means = jax.lax.scan(body, (mean, cov), (us, zs))
        return mT, PT, means

    return jax.jit(step), jax.jit(jax.vmap(step)), jax.jit(scan)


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
                  progress=print) -> dict:
    """The three modes of part (d), measured in this process, and the agreement of the estimates."""
    import jax.numpy as jnp

    out: dict = {}
    _, us, zs = synthetic_four_wheel_data(steps, 1, seed=2)
    est = estimators.make("jukf", model="four-wheel", batch_size=1, **PEER_OPTIONS)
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
    estb = estimators.make("jukf", model="four-wheel", batch_size=batch, **PEER_OPTIONS)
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

    t_ours = min(ours_batch() for _ in range(2))
    t_dyn = min(_stepped(jbatch, mb, cb, ubj, zbj) for _ in range(2))
    out.update(ours_jukf_batch_step_s=t_ours, dynamax_batch_step_s=t_dyn, dynamax_batch_ratio=t_dyn / t_ours,
               dynamax_batch=batch)
    return out
