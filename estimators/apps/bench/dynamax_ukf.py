"""The joint UKF of ``bench`` part (d) written for dynamax (JAX): the peer's side of the comparison.

This file imports only numpy, jax and dynamax, never this package, so that a fresh process can run it as a
script (``python dynamax_ukf.py PROBLEM.json DATA.npz``) and time dynamax's cold start honestly: from an
empty interpreter to the first jitted filter over a whole sequence, JAX's imports and compilation included
(:func:`estimators.apps.bench.peers.dynamax_cold_start`). The problem (sizes, the known parameters, the
noise) comes from our estimator (:func:`estimators.apps.bench.peers.dynamax_problem`).
"""

from __future__ import annotations

import time

T_START = time.perf_counter()

import json  # noqa: E402
import sys  # noqa: E402

import numpy as np  # noqa: E402


def build(problem: dict):
    """``(step, vmap(step), scan)`` jitted for the joint UKF ``problem``: ``step(mean, cov, u, z)`` predicts with
    ``u`` and conditions on ``z`` (dynamax's ``_predict`` then ``_condition_on``), ``scan(mean, cov, us, zs)`` runs
    a whole sequence with ``jax.lax.scan``."""
    fns = _functions(problem)
    return fns["step"], fns["vstep"], fns["scan"]


def build_loglik(problem: dict):
    """``loglik(mean, cov, us, zs)`` jitted: dynamax's marginal log-likelihood of a sequence for the joint UKF
    ``problem`` (the sum of the log-likelihoods its ``_condition_on`` returns)."""
    return _functions(problem)["loglik"]


def _functions(problem: dict) -> dict:
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    from dynamax.nonlinear_gaussian_ssm.inference_ukf import _compute_lambda, _compute_weights, _condition_on, _predict

    nx, k, dt = int(problem["nx"]), int(problem["k"]), float(problem["dt"])
    n = nx + k
    CA, J_given = float(problem["CA"]), problem["J"]
    idx = jnp.array(problem["idx"])
    theta_known = jnp.asarray(problem["theta_known"])
    lamb = _compute_lambda(1.0, 0.0, n)
    wm, wc = _compute_weights(n, 1.0, 2.0, lamb)
    Q, R = jnp.asarray(problem["Q"]), jnp.asarray(problem["R"])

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
        th = theta_known.at[idx].set(jnp.exp(a[nx:]))
        x = a[:nx]
        k1 = ode(x, u, th)
        k2 = ode(x + 0.5 * dt * k1, u, th)
        k3 = ode(x + 0.5 * dt * k2, u, th)
        k4 = ode(x + dt * k3, u, th)
        return jnp.concatenate([x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4), a[nx:]])

    def h(a, u):
        return a[:nx]

    def step(mean, cov, u, z):
        mc, Pc, _ = step_ll(mean, cov, u, z)
        return mc, Pc

    def step_ll(mean, cov, u, z):
        mp, Pp, _ = _predict(mean, cov, f, Q, lamb, wm, wc, u)
        ll, mc, Pc = _condition_on(mp, Pp, h, R, lamb, wm, wc, u, z)
        return mc, Pc, ll

    def loglik(mean, cov, us, zs):
        """dynamax's marginal log-likelihood of the sequence (the sum of its ``_condition_on`` log-likelihoods)."""
        def body(carry, uz):
            mc, Pc, ll = step_ll(carry[0], carry[1], uz[0], uz[1])
            return (mc, Pc, carry[2] + ll), None
        (_, _, total), _ = jax.lax.scan(body, (mean, cov, jnp.zeros(())), (us, zs))
        return total

    def scan(mean, cov, us, zs):
        def body(carry, uz):
            mc, Pc = step(carry[0], carry[1], uz[0], uz[1])
            return (mc, Pc), mc
        (mT, PT), means = jax.lax.scan(body, (mean, cov), (us, zs))
        return mT, PT, means

    return {"step": jax.jit(step), "vstep": jax.jit(jax.vmap(step)), "scan": jax.jit(scan), "loglik": jax.jit(loglik)}


def cold_start(problem: dict, data: dict) -> dict:
    """In this (fresh) process: import JAX and dynamax, build the filter, run it once over the sequence ``data``
    (``a0, P0, us (T, nu), zs (T, nz)``); seconds since the interpreter reached this file, in total and for the
    imports."""
    t0 = time.perf_counter()
    import jax  # noqa: F401
    import dynamax  # noqa: F401
    import jax.numpy as jnp

    t_import = time.perf_counter()
    _, _, scan = build(problem)
    mT, _, _ = scan(jnp.asarray(data["a0"]), jnp.asarray(data["P0"]), jnp.asarray(data["us"]),
                    jnp.asarray(data["zs"]))
    mT.block_until_ready()
    t1 = time.perf_counter()
    return {"import_s": t_import - t0, "first_filter_s": t1 - t_import, "total_s": t1 - T_START,
            "final_mean": np.asarray(mT).tolist()}


if __name__ == "__main__":
    with open(sys.argv[1]) as fh:
        problem_ = json.load(fh)
    data_ = dict(np.load(sys.argv[2]))
    print(json.dumps(cold_start(problem_, data_)))
