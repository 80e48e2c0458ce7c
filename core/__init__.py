"""shiftbench: a CAN-bus bench for clutch-to-clutch transmission shift control.

This package root holds what every part shares: the error family
(:mod:`shiftbench.errors`), typed parameter sets (:mod:`shiftbench.params`)
and a node's attachment to the bus (:mod:`shiftbench.port`).  The parts are
``shiftbench.plant`` (powertrain model and plant node), ``shiftbench.tcu``
(strategies, estimators and TCU node), ``shiftbench.dbc`` (the CAN contract)
and ``shiftbench.tools`` (command line, log tools, figures).  Importing the
root loads nothing else.
"""


def lazy_attributes(package, where):
    """A module ``__getattr__`` for ``package`` that imports ``package.where[name]`` on first use of ``name``.

    Lets a package name its public API in ``__init__`` without importing the
    modules behind it (and their dependencies) until they are used.
    """
    import importlib
    import sys

    def __getattr__(name):
        module = where.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{module}"), name)
        setattr(sys.modules[package], name, value)
        return value

    return __getattr__


def __getattr__(name):
    if name == "__version__":
        from importlib.metadata import version
        globals()["__version__"] = value = version("shiftbench")   # read the metadata once (each run cites it)
        return value
    raise AttributeError(name)
