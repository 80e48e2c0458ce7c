"""shiftbench: a CAN-bus bench for clutch-to-clutch transmission shift control.

This package root holds what every part shares: the error family
(:mod:`shiftbench.errors`), typed parameter sets (:mod:`shiftbench.params`)
and a node's attachment to the bus (:mod:`shiftbench.port`).  The parts are
``shiftbench.plant`` (powertrain model and plant node), ``shiftbench.tcu``
(strategies, estimators and TCU node), ``shiftbench.dbc`` (the CAN contract)
and ``shiftbench.tools`` (command line, log tools, figures).  Importing the
root loads nothing else.
"""


def __getattr__(name):
    if name == "__version__":
        from importlib.metadata import version
        return version("shiftbench")
    raise AttributeError(name)
