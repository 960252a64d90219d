"""Classic fourth-order Runge-Kutta discretisation with zero-order-hold input.

Both functions are generic over an ODE ``x_dot = f(x, u, theta)`` whose arrays
carry arbitrary leading batch dimensions: ``x (..., nx)``, ``u (..., nu)``,
``theta (..., ntheta)``. The input is held constant over the step (ZOH); the
step of length ``dt`` is split into ``substeps`` equal RK4 steps.

``rk4_step_jac`` also returns the exact Jacobians of the *discrete* map
``x_next = Phi(x, u, theta)`` with respect to ``x`` and ``theta``, obtained by
differentiating the RK4 stages with the chain rule (not by linearising the ODE
once). That is what the extended Kalman filters need.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

Ode = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
#: ``jac(x, u, theta) -> (f (..., nx), A = df/dx (..., nx, nx), B = df/dtheta (..., nx, ntheta))``
OdeJac = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


def rk4_step(f: Ode, x: np.ndarray, u: np.ndarray, theta: np.ndarray, dt: float, substeps: int = 1) -> np.ndarray:
    """Advance ``x`` by ``dt`` with ``substeps`` RK4 steps; returns ``(..., nx)``."""
    h = dt / substeps
    for _ in range(substeps):
        k1 = f(x, u, theta)
        k2 = f(x + 0.5 * h * k1, u, theta)
        k3 = f(x + 0.5 * h * k2, u, theta)
        k4 = f(x + h * k3, u, theta)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def rk4_step_floats(f, x: tuple, dt: float, substeps: int = 1) -> tuple:
    """:func:`rk4_step` of ONE state on Python floats: ``f(*x) -> x_dot`` (tuples). The same operations in the same
    order as the array path, so the same numbers where ``f`` computes what the array ``f`` computes (IEEE
    arithmetic is the same on floats and float64 arrays); a sequential simulation of one vehicle spends most of its
    time in numpy's per-call overhead on the array path."""
    h = dt / substeps
    a, b = 0.5 * h, h / 6.0
    for _ in range(substeps):
        k1 = f(*x)
        k2 = f(*[xi + a * ki for xi, ki in zip(x, k1)])
        k3 = f(*[xi + a * ki for xi, ki in zip(x, k2)])
        k4 = f(*[xi + h * ki for xi, ki in zip(x, k3)])
        x = tuple(xi + b * (q1 + 2.0 * q2 + 2.0 * q3 + q4) for xi, q1, q2, q3, q4 in zip(x, k1, k2, k3, k4))
    return x


def rk4_step_jac(
    jac: OdeJac, x: np.ndarray, u: np.ndarray, theta: np.ndarray, dt: float, substeps: int = 1
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RK4 step and its exact Jacobians.

    Returns ``(x_next (..., nx), F = dx_next/dx (..., nx, nx), G = dx_next/dtheta (..., nx, ntheta))``.
    """
    h = dt / substeps
    nx = x.shape[-1]
    eye = np.eye(nx)
    F = None
    G = None
    for _ in range(substeps):
        k1, A1, B1 = jac(x, u, theta)
        k2, A2, B2 = jac(x + 0.5 * h * k1, u, theta)
        dk1x, dk1p = A1, B1
        dk2x = A2 @ (eye + 0.5 * h * dk1x)
        dk2p = B2 + 0.5 * h * (A2 @ dk1p)
        k3, A3, B3 = jac(x + 0.5 * h * k2, u, theta)
        dk3x = A3 @ (eye + 0.5 * h * dk2x)
        dk3p = B3 + 0.5 * h * (A3 @ dk2p)
        k4, A4, B4 = jac(x + h * k3, u, theta)
        dk4x = A4 @ (eye + h * dk3x)
        dk4p = B4 + h * (A4 @ dk3p)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        Fs = eye + (h / 6.0) * (dk1x + 2.0 * dk2x + 2.0 * dk3x + dk4x)
        Gs = (h / 6.0) * (dk1p + 2.0 * dk2p + 2.0 * dk3p + dk4p)
        if F is None:
            F, G = Fs, Gs
        else:
            G = Fs @ G + Gs
            F = Fs @ F
    return x, F, G
