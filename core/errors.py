"""The errors shiftbench raises on purpose, under one root (as ``can.exceptions`` or ``cantools.errors``).

Every one of them is a condition for the user to fix or to know about (a bad
parameter, a file that is not a log, a bus that cannot be opened, a peer that
went silent), never a bug: the command line (``tools/cli.py``) turns each into
one line on stderr and an exit code; library code only raises them.
"""

__all__ = [
    "ShiftbenchError", "ParameterError", "ContractError", "LogError", "BusError", "PeerLost",
    "UsageError", "MissingDependency", "Infeasible", "TransportLost", "TimeLimit",
]


class ShiftbenchError(Exception):
    """Root of every error shiftbench raises on purpose."""


class ParameterError(ShiftbenchError, ValueError):
    """A parameter value or parameter file is invalid; the message names the parameter."""


class ContractError(ShiftbenchError, ValueError):
    """A DBC that cannot serve as the contract, or a frame it does not define."""


class LogError(ShiftbenchError):
    """A file or stream that is not a readable CAN log (missing, empty, unknown format, not its format)."""


class BusError(ShiftbenchError):
    """A CAN bus that cannot be opened, or a transport that went away."""


class PeerLost(ShiftbenchError):
    """A node's peer went silent (lockstep: a command or cycle that never came); names the node and cycle."""


class TransportLost(PeerLost, BusError):
    """The transport under a node failed mid-run (a hub stopped, a socket reset): a fault like a lost peer."""


class UsageError(ShiftbenchError):
    """Options that do not go together, or a request the command cannot carry out as asked."""


class MissingDependency(ShiftbenchError):
    """An optional package is needed for what was asked; the message names the extra to install."""


class Infeasible(ShiftbenchError, ValueError):
    """A design that cannot meet what was asked (e.g. an MSSC regulation bound); says what would fix it."""


class TimeLimit(ShiftbenchError):
    """A run exceeded its wall-time limit (a sweep records it as that run's error and goes on)."""
