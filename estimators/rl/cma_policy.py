"""A parametric excitation optimised with CMA-ES (the ``cma`` package) on the excitation task.

The policy is open loop, a multisine per channel::

    steer(t) = clip(sum_j A_j sin(2 pi f_j t + p_j), -1, 1)
    accel(t) = clip(c + sum_j B_j sin(2 pi g_j t + q_j), -1, 1)

with ``K`` tones per channel (default 3): amplitudes ``A, B`` (raw, the clip bounds the action),
frequencies ``f = 0.02 * 100**sigmoid(x)`` Hz (0.02-2 Hz; ``x`` unbounded), phases and the offset ``c``:
``6 K + 1`` numbers. CMA-ES (``cma.CMAEvolutionStrategy``, ``sigma0 = 0.5`` from ``x0 = 0`` but for
amplitudes 0.5) maximises, averaged over ``episodes_per_candidate`` training episodes of ``train_horizon``
seconds (short: the information comes early), either the **task's own return** (``objective="return"``:
information gained minus safety penalties) or minus the **time to identification** plus the safety
penalties (``objective="identification-time"``, see :func:`_fitness`). Every generation evaluates all candidates at once in one native vector env of
``popsize * episodes_per_candidate`` rows, on fresh training vehicles (seeds ``train_seed + generation *
rows + row``); training stops when ``budget_s`` of wall time is used up. The result is CMA-ES's mean
(``xfavorite``), less noisy than the best single sample. Evaluation is the caller's, on other seeds.
"""

from __future__ import annotations

import time
from typing import Any, Callable, NamedTuple

import gymnasium as gym
import numpy as np

__all__ = ["MultisinePolicy", "CMAResult", "train_cma", "n_params"]

F_MIN, F_RATIO = 0.02, 100.0


def n_params(tones: int) -> int:
    return 6 * tones + 1


class MultisinePolicy:
    """The multisine excitation of the module docstring; ``params (P,)`` for all rows or ``(N, P)`` per row."""

    def __init__(self, params, tones: int = 3) -> None:
        p = np.atleast_2d(np.asarray(params, dtype=float))
        if p.shape[1] != n_params(tones):
            raise ValueError(f"a {tones}-tone multisine policy has {n_params(tones)} parameters, got {p.shape[1]}")
        K = tones
        self.tones = K
        self.params = p
        amp, freq, phase = p[:, 0:K], p[:, K:2 * K], p[:, 2 * K:3 * K]
        bmp, gfreq, qphase = p[:, 3 * K:4 * K], p[:, 4 * K:5 * K], p[:, 5 * K:6 * K]
        self._steer = (amp, F_MIN * F_RATIO ** (1 / (1 + np.exp(-freq))), phase)
        self._accel = (bmp, F_MIN * F_RATIO ** (1 / (1 + np.exp(-gfreq))), qphase)
        self._offset = p[:, 6 * K]

    @staticmethod
    def _sines(t, amp, f, ph):
        return (amp * np.sin(2 * np.pi * f * t[:, None] + ph)).sum(axis=1)

    def __call__(self, obs, t):
        t = np.asarray(t, dtype=float)
        steer = self._sines(t, *self._steer)
        accel = self._offset + self._sines(t, *self._accel)
        return np.clip(np.stack([steer, accel], axis=1), -1, 1).astype(np.float32)

    def describe(self) -> dict[str, Any]:
        """Amplitudes, frequencies (Hz) and phases of row 0, for reports."""
        a, f, p = (x[0].tolist() for x in self._steer)
        b, g, q = (x[0].tolist() for x in self._accel)
        return {"steer": {"amplitude": a, "frequency_hz": f, "phase": p},
                "accel": {"offset": float(self._offset[0]), "amplitude": b, "frequency_hz": g, "phase": q}}


class CMAResult(NamedTuple):
    params: np.ndarray            #: the optimised parameters (CMA-ES mean)
    tones: int
    generations: int
    evaluations: int              #: training episodes run
    history: list                 #: per generation: (wall s, mean fitness, best fitness)
    wall_s: float

    def policy(self) -> MultisinePolicy:
        return MultisinePolicy(self.params, self.tones)


OBJECTIVES = ("return", "identification-time")


def _fitness(env, params: np.ndarray, E: int, seed: int, tones: int, objective: str) -> np.ndarray:
    """Fitness per candidate (higher is better): candidate ``c`` drives rows ``c*E .. c*E+E-1`` for one episode.

    ``"return"``: the mean episode return. ``"identification-time"``: minus the mean of the time at which
    the parameters were identified (``identified_at``; not identified within the episode: the episode
    length plus ``log(max rel std / threshold)`` s) minus the episode's safety penalties (nats, one per s).
    """
    policy = MultisinePolicy(np.repeat(params, E, axis=0), tones)
    obs, info = env.reset(seed=seed)
    N = env.num_envs
    ret = np.zeros(N)
    pen = np.zeros(N)
    score = np.zeros(N)
    active = np.ones(N, dtype=bool)
    thr = env.unwrapped.core.identified_rel_std
    while active.any():
        obs, r, te, tr, info = env.step(policy(obs, info["t"]))
        ret += np.where(active, r, 0.0)
        pen += np.where(active, info["penalty"], 0.0)
        done = active & (te | tr)
        if done.any():
            ida = info["identified_at"]
            worst = np.max(np.stack(list(info["rel_std"].values()), axis=1), axis=1)
            late = info["t"] + np.log(np.maximum(worst, thr) / thr)
            score = np.where(done, np.where(np.isnan(ida), late, ida), score)
        active &= ~(te | tr)
    fit = ret if objective == "return" else -(score + pen)
    return fit.reshape(-1, E).mean(axis=1)


def train_cma(budget_s: float = 100.0, *, tones: int = 3, popsize: int | None = None,
              episodes_per_candidate: int = 4, train_horizon: float = 8.0, train_seed: int = 0,
              sigma0: float = 0.5, objective: str = "return", env_id: str = "VehicleExcitation-v0",
              max_generations: int | None = None,
              progress: Callable[[str], None] | None = None, **env_kwargs: Any) -> CMAResult:
    """Optimise :class:`MultisinePolicy` with CMA-ES within ``budget_s`` seconds (see the module docstring).

    ``env_kwargs`` go to the task (e.g. its limits); the training episodes use ``horizon=train_horizon``.
    A generation is started only while the budget lasts, and never more than ``max_generations``.
    """
    import cma

    if not (np.isfinite(budget_s) and budget_s > 0):
        raise ValueError(f"budget_s must be a positive number of seconds, got {budget_s!r}")
    if objective not in OBJECTIVES:
        raise ValueError(f"unknown objective {objective!r}; valid objectives are {list(OBJECTIVES)}")
    P = n_params(tones)
    x0 = np.zeros(P)
    x0[0:tones] = 0.5                       # some steering from the start
    opts = {"seed": int(train_seed) + 1, "verbose": -9, "CMA_diagonal": False}
    if popsize is not None:
        opts["popsize"] = int(popsize)
    es = cma.CMAEvolutionStrategy(x0, sigma0, opts)
    lam, E = es.popsize, int(episodes_per_candidate)
    env = gym.make_vec(env_id, num_envs=lam * E, vectorization_mode="vector_entry_point",
                       **{**env_kwargs, "horizon": train_horizon})
    start = time.perf_counter()
    history = []
    gen = 0
    try:
        while time.perf_counter() - start < budget_s and (max_generations is None or gen < max_generations):
            X = np.array(es.ask())
            fit = _fitness(env, X, E, int(train_seed) + gen * lam * E, tones, objective)
            es.tell(list(X), list(-fit))
            gen += 1
            history.append((time.perf_counter() - start, float(fit.mean()), float(fit.max())))
            if progress:
                progress(f"  cma generation {gen}: mean fitness {fit.mean():.3f}, best {fit.max():.3f} "
                         f"({history[-1][0]:.0f} s of {budget_s:.0f} s)")
    finally:
        env.close()
    return CMAResult(np.asarray(es.result.xfavorite, dtype=float), tones, gen, gen * lam * E, history,
                     time.perf_counter() - start)
