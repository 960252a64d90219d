"""vehicle_env: vehicle models and Gymnasium environments for dual state and parameter estimation."""

from .params import ALL_PARAM_NAMES, DEFAULT_PARAMS, PARAM_NAMES, VehicleParams
from .models import VehicleModel, make_model

__all__ = ["VehicleParams", "DEFAULT_PARAMS", "PARAM_NAMES", "ALL_PARAM_NAMES", "VehicleModel", "make_model"]
__version__ = "0.1.0"
