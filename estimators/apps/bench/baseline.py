"""The baseline people write by hand today: a dual UKF from two interlinked filterpy filters.

:class:`FilterpyDualUKF` is the same dual step as ``estimators.make("dukf")`` on
one run (B = 1), written the usual way: one ``filterpy.kalman.UnscentedKalmanFilter``
for the state and one for the log-parameters, calling the model once per sigma
point. It is the reference of ``vehicle-estimation bench`` (speed) and can serve
as an oracle in tests.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from vehicle_env.models import VehicleModel


class FilterpyDualUKF:
    """Two interlinked filterpy UKFs: state ``x`` and log-parameters ``phi``.

    Per step: the parameter filter predicts (random walk), the state filter
    predicts with the parameter mean and updates on ``z``, then the parameter
    filter updates on the same ``z`` with the measurement predicted by pushing
    the previous state mean through the model once per parameter sigma point.
    """

    def __init__(self, model: VehicleModel, estimate: Sequence[str], theta_known: np.ndarray,
                 x0, P0, phi0, Pphi0, Q, R, Qphi, alpha: float = 1.0, beta: float = 2.0, kappa: float = 0.0,
                 alpha_p: float = 1.0, kappa_p: float = 0.0):
        self.model = model
        self.idx = np.array([model.param_names.index(n) for n in estimate])
        self.theta_known = np.asarray(theta_known, float)
        nx, nz, k = model.nx, model.nz, len(self.idx)
        self.sx = UnscentedKalmanFilter(nx, nz, model.dt, hx=self._hx_state, fx=self._fx_state,
                                        points=MerweScaledSigmaPoints(nx, alpha, beta, kappa))
        self.sp = UnscentedKalmanFilter(k, nz, model.dt, hx=self._hx_param, fx=lambda p, dt: p,
                                        points=MerweScaledSigmaPoints(k, alpha_p, beta, kappa_p))
        self.sx.x, self.sx.P, self.sx.Q, self.sx.R = np.array(x0, float), np.array(P0, float), np.array(Q, float), np.array(R, float)
        self.sp.x, self.sp.P, self.sp.Q, self.sp.R = np.array(phi0, float), np.array(Pphi0, float), np.array(Qphi, float), np.array(R, float)

    def theta(self, phi):
        th = self.theta_known.copy()
        th[self.idx] = np.exp(phi)
        return th

    def _fx_state(self, x, dt, u, theta):
        return self.model.step(x, u, theta)

    def _hx_state(self, x, u, theta):
        return self.model.measure(x, u, theta)

    def _hx_param(self, phi, x_prev, u):
        th = self.theta(phi)
        return self.model.measure(self.model.step(x_prev, u, th), u, th)

    def step(self, u, z):
        x_prev = self.sx.x.copy()
        self.sp.predict()
        theta = self.theta(self.sp.x)
        self.sx.predict(u=u, theta=theta)
        self.sx.update(z, u=u, theta=theta)
        self.sp.update(z, x_prev=x_prev, u=u)
        return self.sx.x, self.theta(self.sp.x)
