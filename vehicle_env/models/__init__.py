"""Pure, batch-first vehicle models: kinematic bicycle and four-wheel planar model."""

from . import body, four_wheel, kinematic, magic_formula, tyre
from .integrate import rk4_step, rk4_step_jac
from .spec import DEFAULT_DT, ENV_IDS, MODEL_NAMES, MODELS, ModelInfo, VehicleModel, make_model, model_info

__all__ = ["body", "four_wheel", "kinematic", "magic_formula", "tyre", "rk4_step", "rk4_step_jac", "VehicleModel", "make_model",
           "MODEL_NAMES", "MODELS", "ModelInfo", "model_info", "ENV_IDS", "DEFAULT_DT"]
