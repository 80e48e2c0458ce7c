"""The powertrain plant of chapter 2: model, actuators, sensors and the plant node.

The bus-free API (:class:`PlantParams`, :func:`initial_state`, :func:`step`, ...)
is loaded on first use: importing the package does not compile the kernel.
"""
from .. import lazy_attributes

_WHERE = {
    "PlantParams": "params", "PlantState": "powertrain", "initial_state": "powertrain", "step": "powertrain",
    "energy_residual": "powertrain", "gear_ratio": "powertrain", "TRUTH_FIELDS": "truth", "TRUTH_DTYPE": "truth",
}

__all__ = list(_WHERE)


__getattr__ = lazy_attributes(__name__, _WHERE)
