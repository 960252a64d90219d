"""estimators: batched dual/joint Kalman and particle filters for vehicle state and parameter estimation.

>>> import estimators
>>> est = estimators.make("dukf", model="four-wheel", batch_size=4)
>>> estimate = est.reset(theta0={"m": 1500, "Cx": 1.8e5, "Cy": 4e4})
"""

from .base import DEFAULT_ESTIMATE, Estimate, Estimator
from .fisher import FisherResult, crlb_for_simulation, fisher_information
from .health import Health, SwitchOff
from .registry import ENTRY_POINT_GROUP, available, get, make, register
from . import rl  # noqa: E402,F401  (registers the RL task ids)

__all__ = ["Estimate", "Estimator", "Health", "SwitchOff", "DEFAULT_ESTIMATE", "make", "get", "register",
           "available", "ENTRY_POINT_GROUP", "FisherResult", "fisher_information", "crlb_for_simulation"]
