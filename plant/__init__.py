"""The powertrain plant of chapter 2: model, actuators, sensors and the plant node."""
from .model import TRUTH_DTYPE, TRUTH_FIELDS
from .params import ParameterError, PlantParams
from .powertrain import PlantState, energy_residual, gear_ratio, initial_state, step

__all__ = [
    "PlantParams", "ParameterError", "PlantState", "initial_state", "step",
    "energy_residual", "gear_ratio", "TRUTH_FIELDS", "TRUTH_DTYPE",
]
