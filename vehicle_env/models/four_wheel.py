r"""Four-wheel planar vehicle model (3 DOF), paper eq. (6)-(10), corrected.

State ``x = [vx, vy, r]`` (body-frame longitudinal and lateral speed at the CG in
m/s, yaw rate in rad/s). Input ``u = [s_FL, s_FR, s_RL, s_RR, delta]`` (slip
ratios of the four tyres, front steering angle in rad). Parameters
``theta = [lf, lr, m, Cx, Cy, CA, J]`` (see :mod:`vehicle_env.params`): ``CA`` the
air-drag coefficient (kg/m) and ``J`` the yaw inertia (kg m^2) are parameters like
the others (``theta[..., 5]``, ``theta[..., 6]``), so they may differ per row, be
known to an estimator or be estimated. A **NaN** ``J`` means "derived":
``J = ((lf + lr) / 2)**2 m`` per row, so it moves with ``m, lf, lr``.

Equations implemented (the paper's eq. 6-8 write ``F_xFL`` where ``F_yFL`` is
meant and lose a bracket; this is the physically correct form in which the
front forces are rotated by ``delta`` and drag acts as a force on ``vx``)::

    alpha_F = delta - atan((vy + lf r) / vx)        alpha_R = -atan((vy - lr r) / vx)
    F_x,ij  = Cx s_ij                               F_y,Fj = Cy alpha_F,  F_y,Rj = Cy alpha_R
    F_xF = F_xFL + F_xFR, F_yF = F_yFL + F_yFR, F_xR = F_xRL + F_xRR, F_yR = F_yRL + F_yRR

    X = F_xF cos(delta) - F_yF sin(delta) + F_xR - CA vx^2
    Y = F_xF sin(delta) + F_yF cos(delta) + F_yR
    N = lf (F_xF sin(delta) + F_yF cos(delta)) - lr F_yR

    vx_dot =  vy r + X / m
    vy_dot = -vx r + Y / m
    r_dot  =  N / J

The track width is neglected (as in the paper and in MATLAB's grey-box vehicle
example), so left/right force differences create no yaw moment.

Measurements (:func:`measure`):

* ``"full-state"``: ``z = [vx, vy, r]`` (the paper's);
* ``"imu"``: ``z = [vx, ay, r]`` with the lateral acceleration at the CG
  ``ay = vy_dot + vx r = Y / m`` (the "more general and real-life" sensor the
  paper suggests).

Identifiability note: every force appears divided by ``m`` (and a derived ``J`` scales
with ``m``), so the dynamics fix ``Cx/m``, ``Cy/m`` and ``CA/m``; with ``CA`` known the
mass is identified through the air drag, which needs speed variation (and inherits
``CA``'s error one to one). A ``J`` given independently of ``m`` makes ``m`` visible in
the yaw dynamics too (``r_dot = N / J`` with ``N`` not divided by ``m``).

Jacobians with respect to ``theta`` have seven columns. Where ``J`` is derived its
column is zero and the dependence of the derived inertia on ``lf, lr, m`` is in
their columns; where ``J`` is given its column is ``d/dJ`` and ``lf, lr, m`` do
not act through ``J``.

The equations are written once: :func:`step_terms` (what depends only on the
input and the parameters, computed once per step) and :func:`forces` (slip
angles, forces and the state derivative at a state). :func:`ode`,
:func:`frozen_ode` (the per-step ODE that :func:`step` integrates), the
Jacobians of :func:`ode_jac`, the ``"imu"`` measurement and the scalar offline
driver of :mod:`vehicle_env.profiles.driver` all evaluate them.

**Tyres and layouts.** Every public function takes ``tyre="linear"`` (the
equations above) or ``"magic-formula"`` (Pacejka tyres that saturate at ``mu``
times the static wheel load, slope ``Cx`` / ``Cy`` at zero slip: the plant's law,
:mod:`vehicle_env.models.magic_formula`), and ``theta`` in one of two layouts,
told apart by its width:

* *classic* (7 columns) ``[lf, lr, m, Cx, Cy, CA, J]`` (:data:`PARAM_ORDER`):
  linear tyres, no offsets;
* *full* (11 columns) ``[lf, lr, m, Cx, Cy, CA, J, mu, b_r, b_ay, b_delta]``
  (:data:`PARAM_ORDER_FULL`): the friction coefficient and the sensor offsets
  (:mod:`vehicle_env.params`: measured = true + offset). The input's steering
  is the *measured* one: the steering that acts is ``delta = u[4] - b_delta``;
  the gyro reads ``r + b_r`` (both sensors), the imu's accelerometer
  ``ay + b_ay``. With linear tyres ``mu``'s columns are zero; at ``mu = 1``
  and zero offsets the full linear model is the classic one.

The Magic-Formula tyre needs the full layout. With ``input_jac=True``
:func:`ode_jac`, :func:`step_jac` and :func:`measure_jac` also return the exact
Jacobian with respect to the input ``u`` (``(..., 3, 5)``), the ``G`` of an
EKF's input-noise term ``G Sigma_u G^T``; the RK4 recursion carries it like the
parameter Jacobian (the input is held over the step).

All functions take arbitrary leading batch dimensions and are pure.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..params import FULL_PARAM_NAMES, PARAM_NAMES
from . import magic_formula as mf
from .body import SENSORS, body_derivatives, inertia, sensor_jac, sensor_output
from .integrate import rk4_step, rk4_step_floats, rk4_step_jac
from .tyre import slip_angles

__all__ = ["STATE_NAMES", "INPUT_NAMES", "PARAM_ORDER", "PARAM_ORDER_FULL", "SENSORS", "TYRES", "inertia",
           "StepTerms", "step_terms", "forces", "body_derivatives", "frozen_ode", "ode", "ode_jac", "step",
           "step_jac", "measure", "measure_jac", "param_order"]

STATE_NAMES = ("vx", "vy", "r")
#: the physical range of each state, ``|vx|, |vy| <= 1000 m/s``, ``|r| <= 100 rad/s``: the environment ends an episode
#: whose state leaves it, and an estimator flags a belief beyond it as absurd (``health`` bit ``ABSURD``)
STATE_HIGH = (1000.0, 1000.0, 100.0)
#: the physical range of each input (``|slip| <= 1``, ``|delta| <= pi/2 rad``): an estimator flags a step driven by
#: an input beyond it as absurd (the environment clips its actions to far narrower bounds)
INPUT_HIGH = (1.0, 1.0, 1.0, 1.0, math.pi / 2)
INPUT_NAMES = ("s_FL", "s_FR", "s_RL", "s_RR", "delta")
#: the classic layout (linear tyres, no offsets)
PARAM_ORDER = PARAM_NAMES
#: the full layout: the classic one, the friction coefficient and the sensor offsets
PARAM_ORDER_FULL = FULL_PARAM_NAMES
#: the tyre laws: the linear one of the equations above, Pacejka's Magic Formula
TYRES = ("linear", "magic-formula")
_N_CLASSIC, _N_FULL = len(PARAM_ORDER), len(PARAM_ORDER_FULL)
_I_BDELTA = PARAM_ORDER_FULL.index("b_delta")


def param_order(tyre: str = "linear", layout: str | None = None) -> tuple[str, ...]:
    """The theta names of a tyre and a layout (``None``: classic for linear tyres, full for Magic-Formula ones);
    ``ValueError`` for an unknown tyre or layout, or the Magic-Formula tyre in the classic layout."""
    if tyre not in TYRES:
        raise ValueError(f"unknown tyre {tyre!r}; valid tyres are {list(TYRES)}")
    if layout is None:
        layout = "classic" if tyre == "linear" else "full"
    if layout not in ("classic", "full"):
        raise ValueError(f"unknown layout {layout!r}; valid layouts are ['classic', 'full']")
    if layout == "classic" and tyre != "linear":
        raise ValueError(f"tyre={tyre!r} needs layout='full' (the friction coefficient mu is a parameter)")
    return PARAM_ORDER if layout == "classic" else PARAM_ORDER_FULL


def _full(theta, tyre: str) -> bool:
    """Whether ``theta`` has the full layout (checked against the tyre)."""
    n = np.shape(theta)[-1]
    if n == _N_FULL:
        return True
    if n == _N_CLASSIC and tyre == "linear":
        return False
    if tyre not in TYRES:
        raise ValueError(f"unknown tyre {tyre!r}; valid tyres are {list(TYRES)}")
    need = f"{_N_FULL} (full)" if tyre != "linear" else f"{_N_CLASSIC} (classic) or {_N_FULL} (full)"
    raise ValueError(f"theta must have {need} columns for tyre={tyre!r}, got {n}")


class StepTerms(NamedTuple):
    """The parts of the equations that depend only on the input and the parameters (constant over a step).

    Arrays with the batch shape of ``u`` and ``theta`` broadcast together (or Python floats, see
    :func:`step_terms`).
    """

    delta: object       #: steering angle that acts (``u[4] - b_delta`` in the full layout)
    lf: object
    lr: object
    CA: object
    Cy2: object         #: axle cornering stiffness 2 Cy (two tyres per axle)
    X0: object          #: longitudinal force from traction: F_xF cos(delta) + F_xR
    lat0: object        #: front lateral force from traction: F_xF sin(delta)
    Cy2c: object        #: 2 Cy cos(delta)
    Cy2s: object        #: 2 Cy sin(delta)
    inv_m: object       #: 1 / m
    inv_J: object       #: 1 / J (``J`` derived from ``lf, lr, m`` where it is NaN)


def step_terms(sF, sR, delta, lf, lr, m, Cx, Cy, CA, J, cos=np.cos, sin=np.sin) -> StepTerms:
    """:class:`StepTerms` from the front and rear slip sums ``sF = s_FL + s_FR``, ``sR = s_RL + s_RR``, the
    steering and the parameters (longitudinal tyre forces ``F_x = Cx s``, paper eq. 9).

    Generic over arrays and Python floats: with ``cos=math.cos, sin=math.sin`` it serves the scalar
    offline driver (:mod:`vehicle_env.profiles.driver`) with the same equations. ``J`` NaN (or ``None``
    for a float) means derived (:func:`inertia`).
    """
    c, s = cos(delta), sin(delta)
    FxF = Cx * sF
    Cy2 = 2.0 * Cy
    return StepTerms(delta, lf, lr, CA, Cy2, FxF * c + Cx * sR, FxF * s, Cy2 * c, Cy2 * s, 1.0 / m,
                     1.0 / inertia(lf, lr, m, J))


def _step_terms(u, theta) -> StepTerms:
    u = np.asarray(u, dtype=float)
    theta = np.asarray(theta, dtype=float)
    delta = u[..., 4] - theta[..., _I_BDELTA] if theta.shape[-1] == _N_FULL else u[..., 4]
    return step_terms(u[..., 0] + u[..., 1], u[..., 2] + u[..., 3], delta, theta[..., 0], theta[..., 1],
                      theta[..., 2], theta[..., 3], theta[..., 4], theta[..., 5], theta[..., 6])


def forces(vx, vy, r, k: StepTerms, atan2=np.arctan2):
    """The equations of the module docstring, written once: ``(alpha_F, alpha_R, lat_f, X, Y, N)`` and the
    state derivative ``(vx_dot, vy_dot, r_dot)`` at the state components ``vx, vy, r``.

    ``lat_f = F_xF sin(delta) + F_yF cos(delta)`` is the front axle's lateral force in the body frame.
    Generic over arrays and Python floats (``atan2=math.atan2``), like :func:`step_terms`.
    """
    aF, aR = slip_angles(vx, vy, r, k.delta, k.lf, k.lr, atan2)
    FyR = k.Cy2 * aR
    lat_f = k.lat0 + k.Cy2c * aF
    X = k.X0 - k.Cy2s * aF - k.CA * vx * vx
    Y = lat_f + FyR
    N = k.lf * lat_f - k.lr * FyR
    return (aF, aR, lat_f, X, Y, N), (vy * r + X * k.inv_m, Y * k.inv_m - vx * r, N * k.inv_J)


def frozen_ode(u, theta, tyre: str = "linear"):
    """The dynamics with the input and the parameters held fixed: ``x -> x_dot (..., 3)``.

    The terms that depend only on ``u`` and ``theta`` (:class:`StepTerms`, or the Magic-Formula car's
    :class:`~vehicle_env.models.magic_formula.CarTerms`) are computed once per step instead of once per RK4
    stage; estimators run it four times per step on every sigma point or particle.
    """
    if _full(theta, tyre) and tyre != "linear":
        g = mf.car_ode(u, theta)
        return lambda x: g(x)[0]
    k = _step_terms(u, theta)

    def f(x):
        x = np.asarray(x, dtype=float)
        return np.stack(forces(x[..., 0], x[..., 1], x[..., 2], k)[1], axis=-1)

    return f


def ode(x, u, theta, tyre: str = "linear"):
    """Continuous-time dynamics ``x_dot (..., 3)``."""
    return frozen_ode(u, theta, tyre)(x)


def ode_jac(x, u, theta, tyre: str = "linear", input_jac: bool = False):
    """``(x_dot (..., 3), df/dx (..., 3, 3), df/dtheta (..., 3, ntheta))``, analytic (``J`` column: see the
    module docstring), and with ``input_jac`` ``df/du (..., 3, 5)`` as a fourth element."""
    full = _full(theta, tyre)
    if tyre != "linear":
        out = mf.ode_jac(x, u, theta)
        return out if input_jac else out[:3]
    f, A, B, Bu = _linear_jac(x, u, theta, input_jac or full)
    if full:
        Bf = np.zeros(B.shape[:-1] + (_N_FULL,))
        Bf[..., :_N_CLASSIC] = B
        Bf[..., _I_BDELTA] = -Bu[..., 4]           # delta = u[4] - b_delta; mu and the biases do not act here
        B = Bf
    return (f, A, B, Bu) if input_jac else (f, A, B)


def _linear_jac(x, u, theta, with_input: bool):
    """The linear car's ``(f, A, B (..., 3, 7), Bu (..., 3, 5) or None)`` (classic columns of either layout).

    One vehicle in a batch of one (an EKF's step at B = 1) is computed on Python floats after the array terms
    (:func:`_step_terms`, the sines and cosines): the same operations in the same order as the array path, so the
    same numbers to the bit (``atan2`` through :func:`_atan2_float`), at a quarter of the cost of some hundred
    operations on one-element arrays. Unbatched arguments (shape ``(3,)``) take the array path (numpy computes
    some of their squares with ``pow``)."""
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    theta = np.asarray(theta, dtype=float)
    k = _step_terms(u, theta)
    delta = k.delta
    c, s = np.cos(delta), np.sin(delta)
    shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1], theta.shape[:-1])
    one = shape != () and x.size == 3 and u.size == 5 and theta.size == _N_CLASSIC
    if one:
        k = StepTerms(*(np.asarray(v).item() for v in k))
        vx, vy, r = x.ravel().tolist()
        u0, u1, u2, u3 = u.ravel().tolist()[:4]
        lf, lr, m, Cx, Cy, CA, J = theta.ravel().tolist()
        c, s = c.item(), s.item()
        (aF, aR, lat_f, X, Y, N), xdot = forces(vx, vy, r, k, atan2=_atan2_float)
        derived = math.isnan(J)
        zero = 0.0
        sq = (lambda v: v * v)          # numpy's square of an array: a product (a float's ** 2 is a pow())
    else:
        vx, vy, r = x[..., 0], x[..., 1], x[..., 2]
        u0, u1, u2, u3 = u[..., 0], u[..., 1], u[..., 2], u[..., 3]
        lf, lr, m, Cx, Cy, CA, J = (theta[..., i] for i in range(7))
        (aF, aR, lat_f, X, Y, N), xdot = forces(vx, vy, r, k)
        derived = np.isnan(J)
        zero = np.zeros_like(vx)
        sq = (lambda v: v ** 2)
    sF, sR = u0 + u1, u2 + u3
    FyR = k.Cy2 * aR
    Jv = 1.0 / k.inv_J

    # d arctan2(a, vx): d/da = vx / (a^2 + vx^2), d/dvx = -a / (a^2 + vx^2)
    nf = vy + lf * r
    nr = vy - lr * r
    qf = 1.0 / (sq(nf) + sq(vx))
    qr = 1.0 / (sq(nr) + sq(vx))
    # slip-angle derivatives
    daF = {"vx": nf * qf, "vy": -vx * qf, "r": -lf * vx * qf, "lf": -r * vx * qf}
    daR = {"vx": nr * qr, "vy": -vx * qr, "r": lr * vx * qr, "lr": r * vx * qr}

    def d_forces(name):
        """(dX, dY, dN) with respect to one state/parameter, holding m, J."""
        dFyF = 2.0 * Cy * daF.get(name, zero)
        dFyR = 2.0 * Cy * daR.get(name, zero)
        dX = -dFyF * s
        dY = dFyF * c + dFyR
        dN = lf * dFyF * c - lr * dFyR
        if name == "vx":
            dX = dX - 2.0 * CA * vx
        elif name == "lf":
            dN = dN + lat_f
        elif name == "lr":
            dN = dN - FyR
        elif name == "Cx":
            dX = dX + sF * c + sR
            dY = dY + sF * s
            dN = dN + lf * sF * s
        elif name == "Cy":
            dX = dX - 2.0 * aF * s
            dY = dY + 2.0 * aF * c + 2.0 * aR
            dN = dN + lf * 2.0 * aF * c - lr * 2.0 * aR
        elif name == "CA":
            dX = dX - vx * vx
        return dX, dY, dN

    # dJ/d(name): where J is derived, through lf, lr, m; where it is given, only J itself
    half = (lf + lr) / 2.0
    where = (lambda cond, a, b: a if cond else b) if one else np.where
    dJ = {"lf": where(derived, half * m, 0.0), "lr": where(derived, half * m, 0.0),
          "m": where(derived, sq(half), 0.0), "J": where(derived, 0.0, 1.0)}

    if one:
        f = np.array(xdot).reshape(shape + (3,))
    else:
        f = np.stack(np.broadcast_arrays(*xdot), axis=-1)
        shape = f.shape[:-1]
    A = np.empty(shape + (3, 3))
    B = np.empty(shape + (3, 7))
    for j, name in enumerate(STATE_NAMES):
        dX, dY, dN = d_forces(name)
        A[..., 0, j] = dX / m
        A[..., 1, j] = dY / m
        A[..., 2, j] = dN / Jv
    A[..., 0, 1] += r
    A[..., 0, 2] += vy
    A[..., 1, 0] -= r
    A[..., 1, 2] -= vx
    for j, name in enumerate(PARAM_ORDER):
        if name in ("m", "J"):
            dX = dY = dN = zero
        else:
            dX, dY, dN = d_forces(name)
        B[..., 0, j] = dX / m
        B[..., 1, j] = dY / m
        B[..., 2, j] = dN / Jv - N / sq(Jv) * dJ.get(name, zero)
    B[..., 0, 2] = -X / sq(m)
    B[..., 1, 2] = -Y / sq(m)
    if not with_input:
        return f, A, B, None
    # inputs: the front slips act through F_xF = Cx sF (rotated by delta), the rear ones through F_xR = Cx sR;
    # the steering rotates the front forces and moves alpha_F one to one (F_yF = 2 Cy alpha_F)
    FxF, FyF = Cx * sF, k.Cy2 * aF
    dXd = -FxF * s - k.Cy2 * s - FyF * c
    dlatd = FxF * c + k.Cy2 * c - FyF * s
    Bu = np.empty(shape + (3, 5))
    front = (Cx * c / m, Cx * s / m, lf * Cx * s / Jv)
    rear = (Cx / m, zero, zero)
    for i, col in enumerate((front, front, rear, rear, (dXd / m, dlatd / m, lf * dlatd / Jv))):
        for j in range(3):
            Bu[..., j, i] = col[j]
    return f, A, B, Bu


def step(x, u, theta, dt: float = 0.01, substeps: int = 1, tyre: str = "linear"):
    """One discrete step (RK4, zero-order-hold input) ``x_next (..., 3)``."""
    f = frozen_ode(u, theta, tyre)
    return rk4_step(lambda x_, u_, p_: f(x_), np.asarray(x, float), u, theta, dt, substeps)


def _atan2_float(y: float, x: float) -> float:
    """numpy's ``arctan2`` on two floats (its result differs from ``math.atan2`` in the last bit at times)."""
    return float(np.arctan2(y, x))


def float_step_terms(u, theta) -> list[StepTerms] | None:
    """The :class:`StepTerms` of each row of ``u (n, 5)`` with ``theta (7,)`` (the classic layout, linear tyres) on
    Python floats, computed in one array call: what :func:`forces` needs to step one vehicle on floats with the
    array path's numbers (with :func:`_atan2_float`). ``None`` for another layout (the array path then)."""
    theta = np.asarray(theta, dtype=float)
    if theta.shape != (_N_CLASSIC,):
        return None
    u = np.asarray(u, dtype=float)
    terms = _step_terms(u, theta)
    n = u.shape[0]
    if n == 1:
        return [StepTerms(*(v.item() for v in terms))]
    cols = [v.tolist() if np.ndim(v) else [v.item()] * n for v in terms]
    return [StepTerms(*row) for row in zip(*cols)]


class FloatStepper:
    """:func:`float_step_terms` of one vehicle, step after step: the terms that depend on ``theta (7,)`` alone (the
    classic layout) are computed once, with :func:`_step_terms`'s own operations, and each step computes the
    input's (``cos, sin`` of the steering with numpy, the rest on floats): the same numbers, a fifth of the calls."""

    def __init__(self, theta):
        self.theta = np.array(theta, dtype=float)
        self._key = self.theta.tobytes()
        k = _step_terms(np.zeros((1, 5)), self.theta)
        self._fixed = (k.lf.item(), k.lr.item(), k.CA.item(), k.Cy2.item(), k.inv_m.item(), k.inv_J.item())
        self._Cx = self.theta[3].item()

    def matches(self, theta) -> bool:
        """Whether ``theta (7,)`` is still the vehicle this stepper was made for (to the bit)."""
        return theta.tobytes() == self._key

    def terms(self, u) -> StepTerms:
        """The :class:`StepTerms` of the input ``u (1, 5)`` (what ``float_step_terms(u, theta)[0]`` returns)."""
        lf, lr, CA, Cy2, inv_m, inv_J = self._fixed
        u0, u1, u2, u3, delta = u[0].tolist()
        d = u[:, 4]
        c, s = np.cos(d).item(), np.sin(d).item()
        FxF = self._Cx * (u0 + u1)
        return StepTerms(delta, lf, lr, CA, Cy2, FxF * c + self._Cx * (u2 + u3), FxF * s, Cy2 * c, Cy2 * s, inv_m,
                         inv_J)


def float_ode(k: StepTerms):
    """``(vx, vy, r) -> (vx_dot, vy_dot, r_dot)`` on floats for the terms ``k`` of :func:`float_step_terms`."""
    return lambda vx, vy, r: forces(vx, vy, r, k, _atan2_float)[1]


def rollout(x0, u, theta, dt: float = 0.01, substeps: int = 1):
    """The noise-free trajectory ``(T, 3)`` of ONE vehicle (``x0 (3,)``, ``u (T, 5)``, ``theta (7,)`` classic) on
    Python floats: the numbers of ``T`` calls of :func:`step` (tested equal), several times faster for one vehicle;
    ``None`` where the layout is not the classic one."""
    terms = float_step_terms(u, theta)
    if terms is None:
        return None
    out = np.empty((len(terms), 3))
    x = tuple(float(v) for v in np.asarray(x0, dtype=float))
    for k, kt in enumerate(terms):
        x = out[k] = rk4_step_floats(float_ode(kt), x, dt, substeps)
    return out


def step_jac(x, u, theta, dt: float = 0.01, substeps: int = 1, tyre: str = "linear", input_jac: bool = False):
    """Discrete step with exact Jacobians ``(x_next, F (..., 3, 3), G (..., 3, ntheta))``, and with
    ``input_jac`` ``Gu = dx_next/du (..., 3, 5)`` as a fourth element (the RK4 stages differentiated by the
    chain rule with respect to ``[theta, u]`` together; the input is held over the step)."""
    x = np.asarray(x, float)
    if not input_jac:
        return rk4_step_jac(lambda x_, u_, p_: ode_jac(x_, u_, p_, tyre), x, u, theta, dt, substeps)
    nth = np.shape(theta)[-1]

    def jac(x_, u_, p_):
        f, A, B, Bu = ode_jac(x_, u_, p_, tyre, input_jac=True)
        return f, A, np.concatenate([B, Bu], axis=-1)

    xn, F, GG = rk4_step_jac(jac, x, u, theta, dt, substeps)
    return xn, F, GG[..., :nth], GG[..., nth:]


def measure(x, u, theta, sensor: str = "full-state", tyre: str = "linear"):
    """Noise-free measurement ``z (..., 3)`` for ``sensor`` in :data:`SENSORS`
    (:func:`vehicle_env.models.body.sensor_output`: biases of a full theta included)."""
    x = np.asarray(x, dtype=float)
    if sensor not in SENSORS:
        raise ValueError(f"unknown sensor {sensor!r}; valid sensors are {sorted(SENSORS)}")
    full = _full(theta, tyre)
    ay = None
    if sensor == "imu":
        if tyre != "linear":
            th = np.asarray(theta, dtype=float)
            _, Y = mf.car_ode(u, th)(x)
            ay = Y / th[..., 2]
        else:
            k = _step_terms(u, theta)
            (_, _, _, _, Y, _), _ = forces(x[..., 0], x[..., 1], x[..., 2], k)
            ay = Y * k.inv_m                                    # = vy_dot + vx r
    elif not full:
        return x.copy()
    return sensor_output(x, ay, theta, sensor)


def measure_jac(x, u, theta, sensor: str = "full-state", tyre: str = "linear", input_jac: bool = False):
    """``(z, H_x = dz/dx (..., 3, 3), H_theta = dz/dtheta (..., 3, ntheta))``, and with ``input_jac``
    ``H_u = dz/du (..., 3, 5)`` as a fourth element (the imu's ``ay`` depends on the input)."""
    x = np.asarray(x, dtype=float)
    theta = np.asarray(theta, dtype=float)
    if sensor not in SENSORS:
        raise ValueError(f"unknown sensor {sensor!r}; valid sensors are {sorted(SENSORS)}")
    _full(theta, tyre)
    batch = np.broadcast_shapes(x.shape[:-1], np.shape(u)[:-1], theta.shape[:-1])
    if sensor == "full-state":
        out = sensor_jac(x, None, None, None, None, theta, sensor, batch)
    else:
        f, A, B, *Bu = ode_jac(x, u, theta, tyre, input_jac=input_jac)
        out = sensor_jac(x, f, A, B, Bu[0] if Bu else None, theta, sensor, batch)
    return out if input_jac else out[:3]
