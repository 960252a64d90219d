"""Parametric excitations of the excitation task, optimised with CMA-ES (the ``cma`` package).

Two parametrisations (``policy=``), both ``policy(obs (N, no), t (N,)) -> actions (N, 2)`` with one
parameter vector for all rows or one per row:

* ``"speed-band"`` (:class:`SpeedBandPolicy`, the default) -- open-loop steering, closed-loop speed::

      steer(t) = clip(sum_j A_j sin(2 pi f_j t + p_j), -1, 1)                     (K = 2 tones)
      v_ref(t) = clip(v_mid + h tanh(c) + h B sin(2 pi g t + q), lo + margin, hi - margin)
      accel    = clip(k (v_ref - v_hat), -1, 1),  k = exp(kappa) per m/s

  with the speed band ``(lo, hi)`` of the task, ``v_mid``/``h`` its middle/half width, ``margin`` 0.3 m/s
  and ``v_hat`` the estimator's filtered speed from the observation. The mass is seen only through the
  air drag, i.e. through speed changes at speed (accelerate/coast cycles), so the longitudinal
  excitation is a speed reference the policy tracks: its cycles are explicit and it stays in the
  speed band by construction. ``3 K + 5`` numbers (11).
* ``"multisine"`` (:class:`MultisinePolicy`) -- open loop, a multisine per channel::

      steer(t) = clip(sum_j A_j sin(2 pi f_j t + p_j), -1, 1)
      accel(t) = clip(c + sum_j B_j sin(2 pi g_j t + q_j), -1, 1)

  ``6 K + 1`` numbers (K = 3: 19). Nothing keeps its speed in the band.

Frequencies are ``f = 0.02 * 100**sigmoid(x)`` Hz (0.02-2 Hz, ``x`` unbounded); every parameter vector
``x = 0`` is a neutral start (0.2 Hz, speed reference at the middle of the band, ``k = 1``), the
steering amplitudes start at 0.5.

:func:`train_cma` runs CMA-ES (``cma.CMAEvolutionStrategy``, ``sigma0 = 0.5``). Every generation evaluates
all ``popsize`` candidates at once in one native vector env of ``popsize * episodes_per_candidate`` rows,
each candidate on the **same** ``episodes_per_candidate`` training vehicles (common random numbers: the
candidates of a generation are ranked on equal terms), fresh vehicles every generation (seeds below
:data:`~estimators.apps.rl.baselines.HELD_OUT_SEED_BASE`, so never a held-out one), over the full episode
(``train_horizon``, default the task's horizon). The objective (higher is better):

* ``"identification-time"`` (default): the evaluation's own criterion. Minus the median over the
  candidate's episodes of the time at which every parameter was identified (an episode that never gets
  there: its length times ``(max rel std / threshold)^2``, the time a std falling as ``1/sqrt(t)``
  would need), minus the mean over its episodes of the safety penalty (the task's, nats) plus the time
  spent outside the limits (s).
* ``"return"``: the mean episode return (information gained minus the penalties).

Training stops after ``generations`` generations or when ``budget_s`` of the process's CPU time
(:func:`time.process_time`: the load of other processes on a shared machine does not change the
result) is used up, whichever comes first. The result is CMA-ES's mean (``xfavorite``), less noisy
than the best single sample. Evaluation is the caller's, on held-out seeds.
"""

from __future__ import annotations

import time
from typing import Any, Callable, NamedTuple

import gymnasium as gym
import numpy as np

from .baselines import HELD_OUT_SEED_BASE

# cma (optional, the rl-bench dependency) is imported in the function that trains.

__all__ = ["MultisinePolicy", "SpeedBandPolicy", "POLICIES", "OBJECTIVES", "CMAResult", "train_cma", "n_params"]

F_MIN, F_RATIO = 0.02, 100.0


def _frequency(x: np.ndarray) -> np.ndarray:
    """``0.02 * 100**sigmoid(x)`` Hz."""
    return F_MIN * F_RATIO ** (1 / (1 + np.exp(-x)))


def _sines(t: np.ndarray, amp: np.ndarray, f: np.ndarray, ph: np.ndarray) -> np.ndarray:
    """``sum_j amp_j sin(2 pi f_j t + ph_j)`` per row: ``t (N,)``, the rest ``(N, K)``."""
    return (amp * np.sin(2 * np.pi * f * t[:, None] + ph)).sum(axis=1)


def n_params(tones: int) -> int:
    """Size of a :class:`MultisinePolicy` of ``tones`` tones per channel."""
    return 6 * tones + 1


def _rows(params, size: int, what: str) -> np.ndarray:
    p = np.atleast_2d(np.asarray(params, dtype=float))
    if p.ndim != 2 or p.shape[1] != size:
        raise ValueError(f"{what} has {size} parameters, got shape {np.shape(params)}")
    if not np.isfinite(p).all():
        raise ValueError(f"{what} parameters must be finite, got {params!r}")
    return p


class MultisinePolicy:
    """The open-loop multisine of the module docstring; ``params (P,)`` for all rows or ``(N, P)`` per row.

    Layout: ``A (K), x_f (K), p (K), B (K), x_g (K), q (K), c``."""

    kind = "multisine"

    def __init__(self, params, tones: int = 3, core: Any = None) -> None:
        K = self.tones = int(tones)
        p = self.params = _rows(params, n_params(K), f"a {K}-tone multisine policy")
        self._steer = (p[:, 0:K], _frequency(p[:, K:2 * K]), p[:, 2 * K:3 * K])
        self._accel = (p[:, 3 * K:4 * K], _frequency(p[:, 4 * K:5 * K]), p[:, 5 * K:6 * K])
        self._offset = p[:, 6 * K]

    @staticmethod
    def size(tones: int = 3) -> int:
        return n_params(tones)

    @staticmethod
    def x0(tones: int = 3) -> np.ndarray:
        x = np.zeros(n_params(tones))
        x[0:tones] = 0.5                          # some steering from the start
        return x

    def __call__(self, obs, t):
        t = np.asarray(t, dtype=float)
        steer = _sines(t, *self._steer)
        accel = self._offset + _sines(t, *self._accel)
        return np.clip(np.stack([steer, accel], axis=1), -1, 1).astype(np.float32)

    def describe(self) -> dict[str, Any]:
        """Amplitudes, frequencies (Hz) and phases of row 0, for reports."""
        a, f, p = (x[0].tolist() for x in self._steer)
        b, g, q = (x[0].tolist() for x in self._accel)
        return {"kind": self.kind, "steer": {"amplitude": a, "frequency_hz": f, "phase": p},
                "accel": {"offset": float(self._offset[0]), "amplitude": b, "frequency_hz": g, "phase": q}}


class SpeedBandPolicy:
    """The closed-loop speed-band excitation of the module docstring (``params (P,)`` or ``(N, P)``).

    Layout: ``A (K), x_f (K), p (K), c, B, x_g, q, kappa``. ``core`` is the task's core
    (``env.unwrapped.core``): its speed band and where the filtered speed is in the observation.
    """

    kind = "speed-band"
    margin = 0.3                                  #: m/s kept from the band's edges by the reference

    def __init__(self, params, tones: int = 2, core: Any = None) -> None:
        if core is None or not hasattr(core, "speed_band"):
            raise ValueError("SpeedBandPolicy needs the excitation task's core (env.unwrapped.core)")
        K = self.tones = int(tones)
        p = self.params = _rows(params, self.size(K), f"a {K}-tone speed-band policy")
        self._steer = (p[:, 0:K], _frequency(p[:, K:2 * K]), p[:, 2 * K:3 * K])
        lo, hi = core.speed_band
        self.v_mid, self.half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        self.v_min, self.v_max = lo + self.margin, hi - self.margin
        c, b, xg, q, kappa = (p[:, 3 * K + i] for i in range(5))
        self._centre = self.v_mid + self.half * np.tanh(c)
        self._speed = (self.half * b[:, None], _frequency(xg)[:, None], q[:, None])
        self._gain = np.exp(kappa)
        self.speed_index = int(core.speed_obs_index)

    @staticmethod
    def size(tones: int = 2) -> int:
        return 3 * tones + 5

    @staticmethod
    def x0(tones: int = 2) -> np.ndarray:
        x = np.zeros(3 * tones + 5)
        x[0:tones] = 0.5                          # some steering from the start
        x[3 * tones + 1] = 0.5                    # a speed cycle of a quarter of the band
        return x

    def speed_reference(self, t) -> np.ndarray:
        """``v_ref (N,)`` at the rows' times ``t (N,)``."""
        t = np.asarray(t, dtype=float)
        return np.clip(self._centre + _sines(t, *self._speed), self.v_min, self.v_max)

    def __call__(self, obs, t):
        t = np.asarray(t, dtype=float)
        v_hat = np.asarray(obs, dtype=float)[:, self.speed_index]
        steer = _sines(t, *self._steer)
        accel = self._gain * (self.speed_reference(t) - v_hat)
        return np.clip(np.stack([steer, accel], axis=1), -1, 1).astype(np.float32)

    def describe(self) -> dict[str, Any]:
        """The parameters of row 0 in physical units, for reports."""
        a, f, p = (x[0].tolist() for x in self._steer)
        b, g, q = (float(x[0, 0]) for x in self._speed)
        return {"kind": self.kind, "steer": {"amplitude": a, "frequency_hz": f, "phase": p},
                "speed_reference": {"centre_mps": float(self._centre[0]), "amplitude_mps": b, "frequency_hz": g,
                                    "phase": q, "range_mps": [self.v_min, self.v_max]},
                "gain_per_mps": float(self._gain[0])}


POLICIES: dict[str, type] = {"speed-band": SpeedBandPolicy, "multisine": MultisinePolicy}
#: default tones per parametrisation
TONES = {"speed-band": 2, "multisine": 3}
OBJECTIVES = ("identification-time", "return")


class CMAResult(NamedTuple):
    params: np.ndarray            #: the optimised parameters (CMA-ES mean)
    kind: str                     #: the parametrisation (a key of POLICIES)
    tones: int
    popsize: int                  #: candidates per generation
    generations: int
    evaluations: int              #: training episodes run
    history: list                 #: per generation: (cpu s, mean fitness, best fitness)
    cpu_s: float                  #: CPU time of the training (process time)
    wall_s: float

    def policy(self, core: Any = None):
        """The optimised policy for the task whose core is ``core`` (``env.unwrapped.core``; the speed-band
        policy reads its speed band and observation layout)."""
        return POLICIES[self.kind](self.params, self.tones, core=core)


def episode_scores(env, policy, seeds) -> dict[str, np.ndarray]:
    """Run ``policy`` for one episode in every row of the native vector task ``env`` reset with ``seeds``.

    Returns per row: ``"return"``, ``"time"`` (``identified_at``, or for an episode that never gets there its
    length times ``(max rel std / threshold)^2``), ``"penalty"`` (nats) and ``"outside_s"`` (time with a
    penalty).
    """
    obs, info = env.reset(seed=[int(s) for s in seeds])
    core = env.unwrapped.core
    N, dt, thr = env.num_envs, core.dt, core.identified_rel_std
    ret, pen, outside, score = np.zeros(N), np.zeros(N), np.zeros(N), np.zeros(N)
    active = np.ones(N, dtype=bool)
    while active.any():
        obs, r, te, tr, info = env.step(policy(obs, info["t"]))
        ret += np.where(active, r, 0.0)
        pen += np.where(active, info["penalty"], 0.0)
        outside += np.where(active & (info["penalty"] > 0), dt, 0.0)
        done = active & (te | tr)
        if done.any():
            ida = info["identified_at"]
            worst = np.max(np.stack(list(info["rel_std"].values()), axis=1), axis=1)
            never = info["t"] * np.maximum(worst / thr, 1.0) ** 2
            score = np.where(done, np.where(np.isnan(ida), never, ida), score)
        active &= ~(te | tr)
    return {"return": ret, "time": score, "penalty": pen, "outside_s": outside}


def _fitness(scores: dict[str, np.ndarray], E: int, objective: str) -> np.ndarray:
    """Fitness per candidate (higher is better) from :func:`episode_scores` of rows ``c*E .. c*E+E-1``."""
    if objective == "return":
        return scores["return"].reshape(-1, E).mean(axis=1)
    t = np.median(scores["time"].reshape(-1, E), axis=1)
    unsafe = (scores["penalty"] + scores["outside_s"]).reshape(-1, E).mean(axis=1)
    return -(t + unsafe)


def train_cma(budget_s: float = 100.0, *, policy: str = "speed-band", tones: int | None = None,
              popsize: int | None = None, episodes_per_candidate: int = 6, train_horizon: float | None = None,
              train_seed: int = 0, sigma0: float = 0.5, objective: str = "identification-time",
              env_id: str = "VehicleExcitation-v0", generations: int | None = None,
              progress: Callable[[str], None] | None = None, **env_kwargs: Any) -> CMAResult:
    """Optimise a parametric excitation with CMA-ES (see the module docstring).

    ``env_kwargs`` go to the task (e.g. its limits); the training episodes are ``train_horizon`` s long
    (default the task's horizon). A generation is started only while ``budget_s`` CPU seconds last, and
    never more than ``generations``.
    """
    import cma

    if not (np.isfinite(budget_s) and budget_s > 0):
        raise ValueError(f"budget_s must be a positive number of seconds, got {budget_s!r}")
    if objective not in OBJECTIVES:
        raise ValueError(f"unknown objective {objective!r}; valid objectives are {list(OBJECTIVES)}")
    if policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r}; valid policies are {list(POLICIES)}")
    E = int(episodes_per_candidate)
    if E < 1:
        raise ValueError(f"episodes_per_candidate must be >= 1, got {episodes_per_candidate!r}")
    if generations is not None and int(generations) < 1:
        raise ValueError(f"generations must be >= 1, got {generations!r}")
    cls = POLICIES[policy]
    K = TONES[policy] if tones is None else int(tones)
    opts = {"seed": int(train_seed) + 1, "verbose": -9, "CMA_diagonal": False}
    if popsize is not None:
        opts["popsize"] = int(popsize)
    es = cma.CMAEvolutionStrategy(cls.x0(K), sigma0, opts)
    lam = es.popsize
    kw = dict(env_kwargs)
    if train_horizon is not None:
        kw["horizon"] = train_horizon
    env = gym.make_vec(env_id, num_envs=lam * E, vectorization_mode="vector_entry_point", **kw)
    core = env.unwrapped.core
    cpu0, wall0 = time.process_time(), time.perf_counter()
    history = []
    gen = 0
    base = (int(train_seed) * 100_003) % HELD_OUT_SEED_BASE
    try:
        while time.process_time() - cpu0 < budget_s and (generations is None or gen < int(generations)):
            X = np.array(es.ask())
            seeds = (base + gen * E + np.arange(E)) % HELD_OUT_SEED_BASE        # the same E vehicles for all
            scores = episode_scores(env, cls(np.repeat(X, E, axis=0), K, core=core), np.tile(seeds, lam))
            fit = _fitness(scores, E, objective)
            es.tell(list(X), list(-fit))
            gen += 1
            history.append((time.process_time() - cpu0, float(fit.mean()), float(fit.max())))
            if progress:
                progress(f"  cma generation {gen}: mean fitness {fit.mean():.3f}, best {fit.max():.3f} "
                         f"({history[-1][0]:.0f} CPU s of {budget_s:.0f} s)")
    finally:
        env.close()
    return CMAResult(np.asarray(es.result.xfavorite, dtype=float), policy, K, lam, gen, gen * lam * E, history,
                     time.process_time() - cpu0, time.perf_counter() - wall0)
