"""The powertrain plant of chapter 2: model, actuators, sensors and the plant node.

The bus-free API (:class:`PlantParams`, :func:`initial_state`, :func:`step`, ...)
is loaded on first use: importing the package does not compile the kernel.
"""
import importlib

_WHERE = {
    "PlantParams": "params", "PlantState": "powertrain", "initial_state": "powertrain", "step": "powertrain",
    "energy_residual": "powertrain", "gear_ratio": "powertrain", "TRUTH_FIELDS": "truth", "TRUTH_DTYPE": "truth",
}

__all__ = list(_WHERE)


def __getattr__(name):
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value
