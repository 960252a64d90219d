"""Pure, batch-first vehicle models: kinematic bicycle and four-wheel planar model."""

from . import four_wheel, kinematic, tyre
from .integrate import rk4_step, rk4_step_jac
from .spec import DEFAULT_DT, MODEL_NAMES, VehicleModel, make_model

__all__ = ["four_wheel", "kinematic", "tyre", "rk4_step", "rk4_step_jac", "VehicleModel", "make_model",
           "MODEL_NAMES", "DEFAULT_DT"]
