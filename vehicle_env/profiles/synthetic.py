"""Built-in synthetic profiles: steering shapes on top of a speed schedule.

Every built-in is a steering shape ``delta(t)`` and a speed plan ``v(t)``:

=======================  ==================================================================
``constant``             constant steering
``step-steer``           steering steps from 0 to the amplitude at ``t_step`` (default 2 s)
``sine-steer``           ``A sin(2 pi f t)``, ``f`` 0.2 Hz
``chirp``                sine sweep from ``f0`` 0.05 Hz to ``f1`` 1 Hz over the duration
``double-lane-change``   ISO 3888-1-like 3.5 m double lane change, repeated every course length;
                         kinematic: a path-following driver simulated offline (true lf, lr);
                         four-wheel: the path-curvature steering feedforward
``multisine``            sum of 8 sines, 0.05-1 Hz, random phases (seeded), peak-normalised
=======================  ==================================================================

Speed plans (documented option ``speed=(v_lo, v_hi)``):

* kinematic model (``u = [delta, a]``): ``v = mid + half sin(2 pi t / speed_period)``,
  default ``speed=(8, 16)`` m/s, ``speed_period=40`` s, ``a = dv/dt`` analytic (mild,
  |a| < 0.7 m/s^2). Default steering amplitude 0.1 rad. Default duration 100 s
  (paper: 1000 iterations at dt 0.1 s).
* four-wheel model (``u = [s_FL, s_FR, s_RL, s_RR, delta]``, front-wheel drive by
  default): the mass is identifiable only through the air drag (all forces are
  divided by ``m``, ``J`` scales with ``m``), so the speed must vary. The schedule
  is a cycle *accelerate* (traction ``+accel``, default 2 m/s^2) up to ``v_hi`` ->
  *coast* (zero traction: pure drag, the most informative phase for ``m``) for
  ``coast`` s (default 4) -> *brake* (``-accel``) down to ``v_lo`` -> *coast*; default
  ``speed=(15, 29)`` m/s (22 +- 7), a cycle of about 22 s, starting at 22 m/s. The plan is
  integrated with the drag ``CA v^2 / m`` of the simulated vehicle, and the slips come
  from the driver of :mod:`vehicle_env.profiles.driver`, so the four-wheel
  environment follows the plan closely. The steering amplitude is scheduled with
  speed so that the steady lateral acceleration stays below ``lateral_accel``
  (default 4 m/s^2): ``A(t) = min(max_steer, L lateral_accel / v(t)^2)`` (about 0.03 rad
  at 20 m/s), keeping the slip angles well inside the linear-tyre range (|alpha| < 0.1 rad).
  Default duration 60 s.

Identifiability (four-wheel): ``Cy`` and ``lf/lr`` from the steering excitation
(lateral and yaw response), ``Cx`` from the slips during accelerate/brake, ``m``
from the drag-only coast phases (speed variation). The kinematic model identifies
the wheelbase from the yaw rate and the ``lf/lr`` split from the side slip, both
needing non-zero steering.
"""

from __future__ import annotations

import numpy as np

from .base import Profile, check_model
from .driver import CONVERSIONS, four_wheel_inputs, tyre_report
from ..models import make_model
from ..models.integrate import rk4_step
from ..models.spec import model_info
from ..models.tyre import DRIVES
from ..params import VehicleParams


DESCRIPTIONS: dict[str, str] = {
    "constant": "constant steering on the default speed schedule",
    "step-steer": "steering step from 0 to the amplitude at t_step (2 s)",
    "sine-steer": "sinusoidal steering, 0.2 Hz",
    "chirp": "sine sweep of the steering, 0.05 -> 1 Hz over the duration",
    "double-lane-change": "ISO 3888-1-like 3.5 m double lane change, repeated",
    "multisine": "random-phase multisine steering, 8 tones in 0.05-1 Hz (seeded)",
}
DEFAULT_SPEED = {"kinematic": (8.0, 16.0), "four-wheel": (15.0, 29.0)}
DEFAULT_STEER = {"kinematic": 0.1, "four-wheel": 0.05}


# --- speed plans ------------------------------------------------------------------------------
def kinematic_speed_plan(t, speed=(8.0, 16.0), period: float = 40.0):
    """``(v (T,), a (T,))`` of the sinusoidal kinematic speed plan."""
    lo, hi = _check_speed(speed)
    mid, half = (lo + hi) / 2.0, (hi - lo) / 2.0
    w = 2.0 * np.pi / float(period)
    return mid + half * np.sin(w * t), half * w * np.cos(w * t)


def four_wheel_speed_plan(T: int, dt: float, params=None, speed=(15.0, 29.0), accel: float = 2.0,
                          coast: float = 4.0, v0: float | None = None, substeps: int = 10):
    """Accelerate / coast / brake / coast speed plan integrated with the air drag.

    Returns ``v (T,)`` (speed at ``t_k``), ``a (T,)`` (mean acceleration over
    ``[t_k, t_k + dt)``, so ``v[k+1] = v[k] + a[k] dt`` exactly) and
    ``phase (T,)`` (0 accelerate, 1 coast, 2 brake, 3 coast). The dynamics are
    ``v_dot = a_traction - CA v^2 / m`` (RK4, ``substeps`` per step).
    """
    p = VehicleParams.from_any(params)
    lo, hi = _check_speed(speed)
    if not accel > 0:
        raise ValueError(f"accel must be positive, got {accel!r}")
    if not coast >= 0:
        raise ValueError(f"coast must be non-negative, got {coast!r}")
    v = np.empty(T + 1)
    v[0] = (lo + hi) / 2.0 if v0 is None else float(v0)
    phase = np.zeros(T, dtype=int)
    mode, t_mode = 0, 0.0
    k_drag = p.CA / p.m
    for k in range(T):
        if mode == 0 and v[k] >= hi:
            mode, t_mode = 1, 0.0
        elif mode == 1 and t_mode >= coast - 1e-9:
            mode, t_mode = 2, 0.0
        elif mode == 2 and v[k] <= lo:
            mode, t_mode = 3, 0.0
        elif mode == 3 and t_mode >= coast - 1e-9:
            mode, t_mode = 0, 0.0
        phase[k] = mode
        a_tr = accel if mode == 0 else (-accel if mode == 2 else 0.0)
        v[k + 1] = rk4_step(lambda s, _u, _p: a_tr - k_drag * s * s, float(v[k]), None, None, dt, substeps)
        t_mode += dt
    return v[:-1], np.diff(v) / dt, phase


def _check_speed(speed):
    try:
        lo, hi = (float(s) for s in speed)
    except (TypeError, ValueError):
        raise ValueError(f"speed must be a pair (v_lo, v_hi) in m/s, got {speed!r}") from None
    if not (0 < lo < hi and np.isfinite(hi)):
        raise ValueError(f"speed must satisfy 0 < v_lo < v_hi, got {speed!r}")
    return lo, hi


# --- steering shapes (unit amplitude) ---------------------------------------------------------
def _shape(name, t, duration, rng, t_step=2.0, frequency=0.2, f0=0.05, f1=1.0, n_tones=8):
    if name == "constant":
        return np.ones_like(t)
    if name == "step-steer":
        return (t >= t_step).astype(float)
    if name == "sine-steer":
        return np.sin(2 * np.pi * frequency * t)
    if name == "chirp":
        return np.sin(2 * np.pi * (f0 * t + (f1 - f0) * t**2 / (2 * duration)))
    if name == "multisine":
        freqs = np.linspace(f0, f1, n_tones)
        phases = rng.uniform(0, 2 * np.pi, n_tones)
        s = np.sin(2 * np.pi * freqs[None, :] * t[:, None] + phases[None, :]).sum(axis=1)
        return s / np.abs(s).max()
    raise ValueError(name)


def dlc_path(X, offset: float = 3.5, transition: float = 30.0, lane: float = 25.0, entry: float = 15.0):
    """ISO 3888-1-like double-lane-change reference ``(y, dy/dX, d2y/dX2)`` at distance ``X`` (m).

    Entry straight ``entry``, a raised-cosine transition of length ``transition``
    to the lateral ``offset``, a straight of length ``lane``, and a transition
    back (ISO 3888-1: 15 m entry, 30 m, 25 m, 25 m, 3.5 m-ish offset).
    """
    X = np.asarray(X, dtype=float)
    y = np.zeros_like(X); dy = np.zeros_like(X); d2y = np.zeros_like(X)  # noqa: E702
    for start, sign in ((entry, 1.0), (entry + transition + lane, -1.0)):
        s = np.clip((X - start) / transition, 0.0, 1.0)
        inside = (X > start) & (X < start + transition)
        w = np.pi / transition
        y += sign * offset / 2 * (1 - np.cos(np.pi * s))
        dy += np.where(inside, sign * offset / 2 * w * np.sin(np.pi * s), 0.0)
        d2y += np.where(inside, sign * offset / 2 * w**2 * np.cos(np.pi * s), 0.0)
    return y, dy, d2y


def _course_length(transition: float) -> float:
    """Length of one double-lane-change course plus a 30 m exit straight (m)."""
    return 15.0 + 2.0 * transition + 25.0 + 30.0


def _steer_for_curvature(kappa, lf, lr):
    """Kinematic-bicycle steering whose CG path curvature ``sin(beta)/lr`` is ``kappa``."""
    beta = np.arcsin(np.clip(lr * kappa, -1, 1))
    return np.arctan((lf + lr) / lr * np.tan(beta))


def _dlc_feedforward(v, dt, lf, lr, transition: float, offset: float = 3.5):
    """Open-loop steering of a repeated double lane change (distance-based repetition).

    The CG path curvature of the reference gives ``delta`` (rate of the side slip
    neglected); for the neutral-steer four-wheel vehicle (``lf Cy = lr Cy``) this is
    the steady-state steering of the path.
    """
    X = np.concatenate([[0.0], np.cumsum(v[:-1] * dt)]) % _course_length(transition)
    _, dy, d2y = dlc_path(X, offset=offset, transition=transition)
    return _steer_for_curvature(d2y / (1 + dy**2) ** 1.5, lf, lr)


def _dlc_kinematic(a, v0, dt, lf, lr, transition: float = 30.0, offset: float = 3.5,
                   k_lat: float = 1.0, tau: float = 0.3):
    """Path-following double lane change for the kinematic bicycle (offline, noise-free).

    The driver (true ``lf, lr``) follows the reference ``y_ref(x)`` with a
    Stanley-like law on the CG: desired course ``chi_d = chi_ref + atan(k_lat e_y / v)``,
    course rate ``v kappa + (chi_d - chi) / tau``, turned into a steering angle by
    the kinematic relation ``chi_dot ~ v sin(beta) / lr``. Returns
    ``(delta (T,), states (T+1, 4))``.
    """
    model = make_model("kinematic", dt=dt)
    theta = np.array([lf, lr])
    T = a.shape[0]
    xs = np.zeros((T + 1, 4))
    xs[0] = [0.0, 0.0, 0.0, v0]
    delta = np.zeros(T)
    Lc = _course_length(transition)
    for k in range(T):
        x, y, psi, v = xs[k]
        y_ref, dy, d2y = dlc_path(x % Lc, offset=offset, transition=transition)
        kappa = d2y / (1 + dy**2) ** 1.5
        chi = psi + np.arctan(lr / (lf + lr) * np.tan(delta[k - 1] if k else 0.0))
        chi_d = np.arctan(dy) + np.arctan(k_lat * (y_ref - y) / max(v, 0.1))
        rate = v * kappa + (chi_d - chi) / tau
        delta[k] = np.clip(_steer_for_curvature(rate / max(v, 0.1), lf, lr), -0.5, 0.5)
        xs[k + 1] = model.step(xs[k], [delta[k], a[k]], theta)
    return delta, xs


# --- factory ----------------------------------------------------------------------------------
def make_synthetic(name: str, model: str, params=None, duration: float | None = None, seed: int = 0,
                   dt: float | None = None, amplitude: float | None = None, speed=None,
                   speed_period: float = 40.0, accel: float = 2.0, coast: float = 4.0,
                   lateral_accel: float = 4.0, drive: str = "front", conversion: str = "tracking",
                   t_step: float = 2.0, frequency: float = 0.2, f0: float = 0.05, f1: float = 1.0) -> Profile:
    """Build the synthetic profile ``name`` for ``model`` (see the module docstring for the options).

    ``amplitude``: steering amplitude (rad; four-wheel: the cap ``max_steer`` of
    the speed-scheduled amplitude). ``params``: the simulated vehicle (used by
    the four-wheel driver, by the drag of the speed plan and by the double lane
    change's feedforward). ``seed`` seeds the multisine phases.
    """
    check_model(model)
    if name not in DESCRIPTIONS:
        raise ValueError(f"unknown synthetic profile {name!r}; valid ones are {list(DESCRIPTIONS)}")
    if drive not in DRIVES:
        raise ValueError(f"unknown drive {drive!r}; valid drives are {sorted(DRIVES)}")
    if conversion not in CONVERSIONS:
        raise ValueError(f"unknown conversion {conversion!r}; valid conversions are {list(CONVERSIONS)}")
    p = VehicleParams.from_any(params)
    info = model_info(model)
    duration = info.duration if duration is None else float(duration)
    dt = info.dt if dt is None else float(dt)
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a positive number of seconds, got {duration!r}")
    if not (np.isfinite(dt) and 0 < dt <= duration):
        raise ValueError(f"dt must be positive and at most the duration, got {dt!r}")
    T = int(round(duration / dt))
    t = np.arange(T) * dt
    rng = np.random.default_rng(seed)
    speed = DEFAULT_SPEED[model] if speed is None else speed
    amp = DEFAULT_STEER[model] if amplitude is None else float(amplitude)
    if not (np.isfinite(amp) and abs(amp) < np.pi / 2):
        raise ValueError(f"amplitude must be a steering angle in rad with |amplitude| < pi/2, got {amplitude!r}")

    if model == "kinematic":
        v, a = kinematic_speed_plan(t, speed, speed_period)
        phase = None
    else:
        v, a, phase = four_wheel_speed_plan(T, dt, p, speed, accel, coast)
    L = p.lf + p.lr

    if name == "double-lane-change":
        # ISO transition 30 m at ~10 m/s; at higher speed lengthen it so that the peak
        # lateral acceleration v^2 kappa_max = v^2 offset/2 (pi/Lt)^2 stays <= lateral_accel (four-wheel)
        transition = 30.0
        if model == "four-wheel":
            transition = max(30.0, np.pi * np.sqrt(3.5 / 2 * np.max(v) ** 2 / lateral_accel))
        if model == "kinematic":
            delta, _ = _dlc_kinematic(a, v[0], dt, p.lf, p.lr, transition)
        else:
            delta = _dlc_feedforward(v, dt, p.lf, p.lr, transition)
        extra = {"dlc_transition_m": transition, "dlc_course_m": _course_length(transition)}
    else:
        shape = _shape(name, t, duration, rng, t_step=t_step, frequency=frequency, f0=f0, f1=f1)
        if model == "four-wheel":
            A = np.minimum(abs(amp), L * lateral_accel / v**2) * np.sign(amp if amp != 0 else 1.0)
        else:
            A = amp
        delta = A * shape
        extra = {}

    md = {"source": "synthetic", "profile": name, "model": model, "seed": int(seed), "dt": dt,
          "duration": T * dt, "speed": list(map(float, speed)), "amplitude": amp, "params": p.as_dict(), **extra}
    if model == "kinematic":
        u = np.stack([delta, a], axis=-1)
        x0 = np.array([0.0, 0.0, 0.0, v[0]])
        md.update(speed_period=speed_period, max_abs_steering=float(np.abs(delta).max()))
        return Profile(name, model, u, dt, x0, md, {"v_ref": v, "a_ref": a})

    u, x, alpha = four_wheel_inputs(delta, v, a, dt, p, drive=drive, conversion=conversion)
    md.update(accel=accel, coast=coast, lateral_accel=lateral_accel, drive=drive, conversion=conversion,
              **tyre_report(alpha, u, dt))
    signals = {"v_ref": v, "a_ref": a, "phase": phase.astype(float), "vx_sim": x[:-1, 0], "vy_sim": x[:-1, 1],
               "r_sim": x[:-1, 2]}
    return Profile(name, model, u, dt, x[0], md, signals)
