r"""Conversion of a raw ``[delta, a]`` recording to the inputs of a model: :func:`convert`.

A raw recording is a kinematic :class:`~vehicle_env.profiles.base.Profile` of
the applied steering and acceleration of a recorded vehicle, with its speed as
the signal ``"v"`` (and optionally ``x, y, psi``): a highway-env recording
(:mod:`vehicle_env.profiles.highway`) or a CSV/NPZ file with those columns. The
conversion puts it on the estimation environment's grid ``dt``:

* steering: the recorded vehicle has the wheelbase ``metadata["highway_length"]``
  (default :data:`HIGHWAY_LENGTH`, highway-env's vehicle); the steering given to
  our vehicle is the one that produces the same path curvature with the
  simulated vehicle's ``lf, lr`` (``steering="path"``, default; identity when
  ``lf = lr = 2.5``), or the raw angle (``steering="raw"``);
* kinematic ``[delta, a]``: window averages over ``[t_k, t_k + dt)`` (preserves
  the speed change over every step); initial state the recording's;
* four-wheel ``[s_FL, s_FR, s_RL, s_RR, delta]``: the driver of
  :mod:`vehicle_env.profiles.driver` (inverse longitudinal tyre model, ``Fx = m a +
  CA vx^2`` shared over the driven wheels, ``s = Fx / (n_driven Cx)``, with the
  simulated vehicle's true parameters, corrected for the lateral-force coupling
  and side slip and made dead-beat on an offline noise-free simulation, so the
  environment's speed follows the recorded one); initial state ``[v0, 0, 0]``.
  The four-wheel model needs ``vx >= 1 m/s``: a recording in which the vehicle
  stops is truncated there (``metadata["truncated_reason"]``).

Actions outside the environment's action box are clipped as the environment
would, and reported (``fraction_steering_clipped``, ...). Driving beyond the
linear-tyre range (four-wheel: ``|alpha| > 0.1 rad`` or ``|s| > 0.1`` in the
offline simulation) is reported in the metadata (``max_abs_slip_angle``,
``linear_tyre_range``) and, according to ``nonlinear=``, warned about (default),
raised (:class:`ConversionError`), or the profile is truncated before it.
"""

from __future__ import annotations

import warnings

import numpy as np

from ..defaults import MIN_SPEED
from ..models.spec import model_info
from ..models.tyre import LINEAR_SLIP_ANGLE_LIMIT, LINEAR_SLIP_RATIO_LIMIT
from ..params import VehicleParams
from .base import Profile, action_bounds, check_model, window_average
from .driver import four_wheel_inputs, tyre_report
from ..errors import VehicleEstimationError

__all__ = ["convert", "ConversionError", "HIGHWAY_LENGTH", "STEERING", "NONLINEAR"]

NONLINEAR = ("warn", "raise", "truncate")
STEERING = ("path", "raw")
#: highway-env's Vehicle.LENGTH: its kinematic bicycle has lf = lr = LENGTH / 2; the wheelbase assumed for a
#: raw recording whose metadata does not give ``highway_length``
HIGHWAY_LENGTH = 5.0


class ConversionError(VehicleEstimationError):
    """The recording cannot be converted as asked (``nonlinear="raise"``, a start below the minimum speed...)."""


def _curvature_steering(delta_hw, lf, lr, length=HIGHWAY_LENGTH):
    """Steering of the (lf, lr) kinematic bicycle with the same CG path curvature as highway-env's ego."""
    beta_hw = np.arctan(0.5 * np.tan(delta_hw))
    kappa = np.sin(beta_hw) / (length / 2.0)
    beta = np.arcsin(np.clip(lr * kappa, -1.0, 1.0))
    return np.arctan((lf + lr) / lr * np.tan(beta))


def convert(raw: Profile, model: str, params=None, dt: float | None = None, drive: str = "front",
            conversion: str = "tracking", steering: str = "path", nonlinear: str = "warn") -> Profile:
    """Convert a raw ``[delta, a]`` recording (speed signal ``v``) to ``model`` inputs on the grid ``dt``.

    See the module docstring. ``raw`` may be any kinematic profile with a ``"v"``
    signal (a highway-env recording, or a loaded CSV/NPZ with the raw columns).
    """
    check_model(model)
    if steering not in STEERING:
        raise ValueError(f"unknown steering conversion {steering!r}; valid ones are {list(STEERING)}")
    if nonlinear not in NONLINEAR:
        raise ValueError(f"unknown nonlinear policy {nonlinear!r}; valid ones are {list(NONLINEAR)}")
    if raw.model != "kinematic":
        raise ValueError(f"profile {raw.name!r} is a {raw.model} profile; only [delta, a] recordings can be converted")
    p = VehicleParams.from_any(params)
    dt = model_info(model).dt if dt is None else float(dt)
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive finite number, got {dt!r}")
    length = float(raw.metadata.get("highway_length", HIGHWAY_LENGTH))
    n = int(np.floor(raw.duration / dt + 1e-9))
    if n < 1:
        raise ValueError(f"profile {raw.name!r} ({raw.duration:g} s) is shorter than one step dt={dt:g} s")
    delta_raw = raw.u[:, 0]
    if steering == "path":
        delta_raw = _curvature_steering(delta_raw, p.lf, p.lr, length)
    delta = window_average(delta_raw, raw.dt, dt, n)
    a = window_average(raw.u[:, 1], raw.dt, dt, n)
    # the environment clips actions to its box: apply the same clipping here, and report it
    lo, hi = action_bounds(model)
    d_lo, d_hi = (lo[0], hi[0]) if model == "kinematic" else (lo[4], hi[4])
    clipped_steer = (delta < d_lo) | (delta > d_hi)
    delta = np.clip(delta, d_lo, d_hi)
    clipped_acc = np.zeros(n, dtype=bool)
    if model == "kinematic":
        clipped_acc = (a < lo[1]) | (a > hi[1])
        a = np.clip(a, lo[1], hi[1])
    t = np.arange(n) * dt
    sig_t = raw.t
    md = dict(raw.metadata)
    md.update(raw_recording=False, model=model, dt=dt, steering=steering, params=p.as_dict(), raw_dt=raw.dt,
              max_abs_steering=float(np.abs(delta).max()), fraction_steering_clipped=float(clipped_steer.mean()),
              fraction_acceleration_clipped=float(clipped_acc.mean()))
    if clipped_steer.any() or clipped_acc.any():
        k = int(np.argmax(clipped_steer | clipped_acc))
        msg = (f"profile {raw.name!r}: the {model} environment's action box clips the steering on "
               f"{100 * clipped_steer.mean():.1f}% and the acceleration on {100 * clipped_acc.mean():.1f}% of the "
               f"samples (first at t={k * dt:.2f} s); the clipped values are used")
        if nonlinear == "raise":
            raise ConversionError(msg)
        if nonlinear == "warn":
            warnings.warn(msg, stacklevel=3)
    # the signals hold the state at the start of each raw sample; append the state at the end of the last
    # one (stored by the recorder, else the speed extrapolated with the last acceleration) so that the
    # last raw interval is interpolated, not held
    sig_t = np.append(sig_t, raw.duration)
    x_end = raw.metadata.get("x_end")
    end = dict(zip(("x", "y", "psi", "v"), x_end)) if x_end is not None and len(x_end) == 4 else {}
    signals = {}
    for key in ("x", "y", "psi", "v", "v_ref"):
        if key in raw.signals:
            tr = raw.signals[key]
            last = end.get(key, tr[-1] + raw.u[-1, 1] * raw.dt if key in ("v", "v_ref") else tr[-1])
            signals[key if key.endswith("_ref") else f"{key}_ref"] = np.interp(t, sig_t, np.append(tr, last))
    if model == "kinematic":
        x0 = np.array(raw.initial_state, dtype=float)
        prof = Profile(raw.name, model, np.stack([delta, a], axis=-1), dt, x0, md, signals)
        return prof

    if "v_ref" not in signals:
        raise ValueError(f"profile {raw.name!r} has no speed signal 'v' (or 'v_ref'); a four-wheel conversion "
                         "needs the speed")
    v_ref = signals["v_ref"]
    # the four-wheel model is only valid for vx >= MIN_SPEED: stop the profile before the ego gets that slow
    slow = np.nonzero(v_ref < MIN_SPEED + 0.5)[0]
    reason = None
    if slow.size:
        n_ok = int(slow[0])
        if n_ok < 1:
            raise ConversionError(f"profile {raw.name!r} starts below {MIN_SPEED + 0.5:g} m/s; the four-wheel "
                                      "model needs vx >= 1 m/s")
        reason = (f"ego speed {v_ref[n_ok]:.2f} m/s below {MIN_SPEED + 0.5:g} m/s (four-wheel model valid for "
                  f"vx >= {MIN_SPEED:g} m/s) at t={n_ok * dt:.2f} s")
        delta, a, v_ref = delta[:n_ok], a[:n_ok], v_ref[:n_ok]
        signals = {k: s[:n_ok] for k, s in signals.items()}
    u, x, alpha = four_wheel_inputs(delta, v_ref, a, dt, p, drive=drive, conversion=conversion)
    rep = tyre_report(alpha, u, dt)
    md.update(drive=drive, conversion=conversion, **rep)
    signals.update(vx_sim=x[:-1, 0], vy_sim=x[:-1, 1], r_sim=x[:-1, 2])
    prof = Profile(raw.name, model, u, dt, x[0], md, signals)
    if reason is not None:
        prior = raw.metadata.get("truncated_reason")
        prof = prof.truncated(prof.n_samples, reason if not prior else f"{prior}; {reason}")
    if not rep["linear_tyre_range"]:
        msg = (f"profile {raw.name!r}: slip ratio reaches {rep['max_abs_slip_ratio']:.3f}, slip angle "
               f"{rep['max_abs_slip_angle']:.3f} rad at "
               f"t={rep['max_abs_slip_angle_at']:.2f} s, beyond the linear-tyre range "
               f"(|alpha| < {LINEAR_SLIP_ANGLE_LIMIT} rad) on {100 * rep['fraction_beyond_linear_slip_angle']:.1f}% "
               "of the samples")
        if nonlinear == "raise":
            raise ConversionError(msg)
        if nonlinear == "warn":
            warnings.warn(msg + "; see metadata['linear_tyre_range'] (nonlinear='truncate' cuts it)", stacklevel=3)
        else:
            bad = int(np.nonzero((np.abs(alpha).max(axis=1) > LINEAR_SLIP_ANGLE_LIMIT)
                                 | (np.abs(u[:, :4]).max(axis=1) > LINEAR_SLIP_RATIO_LIMIT))[0][0])
            if bad < 1:
                raise ConversionError(msg + " from the first sample")
            prof = prof.truncated(bad, f"slip angle beyond the linear-tyre range at t={bad * dt:.2f} s")
    return prof
