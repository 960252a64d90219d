"""Gymnasium environments: four-wheel vehicle and kinematic bicycle, single and native vector versions."""

from .base import VehicleEnv, VehicleSim, VehicleVectorEnv, validate_param_ranges
from .four_wheel import FourWheelSim, FourWheelVehicleEnv, FourWheelVehicleVectorEnv
from .kinematic import KinematicBicycleEnv, KinematicBicycleVectorEnv, KinematicSim

__all__ = [
    "VehicleEnv", "VehicleSim", "VehicleVectorEnv", "validate_param_ranges",
    "FourWheelSim", "FourWheelVehicleEnv", "FourWheelVehicleVectorEnv",
    "KinematicSim", "KinematicBicycleEnv", "KinematicBicycleVectorEnv",
]
