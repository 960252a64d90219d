"""Gymnasium environments: four-wheel vehicle and kinematic bicycle, single and native vector versions."""

from .base import VehicleEnv, VehicleVectorEnv
from .config import MODEL_DEFAULT, SimConfig, validate_param_ranges
from .sim import VehicleSim
from .four_wheel import FourWheelSim, FourWheelVehicleEnv, FourWheelVehicleVectorEnv
from .kinematic import KinematicBicycleEnv, KinematicBicycleVectorEnv, KinematicSim

__all__ = [
    "VehicleEnv", "VehicleSim", "VehicleVectorEnv", "SimConfig", "MODEL_DEFAULT", "validate_param_ranges",
    "FourWheelSim", "FourWheelVehicleEnv", "FourWheelVehicleVectorEnv",
    "KinematicSim", "KinematicBicycleEnv", "KinematicBicycleVectorEnv",
]
