"""vehicle_env: vehicle models and Gymnasium environments for dual state and parameter estimation."""

from .params import ALL_PARAM_NAMES, DEFAULT_PARAMS, PARAM_NAMES, VehicleParams
from .models import ENV_IDS, MODELS, ModelInfo, VehicleModel, make_model, model_info
from .envs import (FourWheelVehicleEnv, FourWheelVehicleVectorEnv, KinematicBicycleEnv,
                   KinematicBicycleVectorEnv, SimConfig)
from .registration import register_envs

register_envs()

__all__ = ["VehicleParams", "DEFAULT_PARAMS", "PARAM_NAMES", "ALL_PARAM_NAMES", "VehicleModel", "make_model",
           "MODELS", "ModelInfo", "model_info",
           "FourWheelVehicleEnv", "FourWheelVehicleVectorEnv", "KinematicBicycleEnv", "KinematicBicycleVectorEnv",
           "SimConfig",
           "ENV_IDS", "register_envs"]
__version__ = "0.1.0"
