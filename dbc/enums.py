"""The contract's value tables and reason codes as Python enums (no DBC parsing: cheap to import).

Every enum here mirrors a value table of ``shiftbench.dbc`` (a test checks
they agree); the bus-free algorithms use them without loading cantools.
:class:`RejectReason` is the one vocabulary of why a frame was not used, shared
by the node receivers (:class:`.codec.Receiver`) and the log decoder.
"""
from __future__ import annotations

import enum

__all__ = ["ShiftPhase", "FaultFlag", "QualityKind", "AdaptOutcome", "RejectReason", "SafeState", "FaultKind",
           "FaultHost", "CommandState", "Lever", "TorqueRequestType", "InterventionState",
           "SENSOR_KINDS", "DEFAULT_SENSOR_KIND", "PICKUPS", "SENSOR_SIGNALS",
           "CAPTURE_BITS", "CAPTURE_LSB", "REVERSE_GEAR_CODE", "REVERSE_PAIR_CODE", "gear_code", "pair_code",
           "pair_from_code"]

#: The speed-sensor kinds a plant can put on the bus (DBC message attribute ``SensorKinds``,
#: docs/contract.md "Sensor kinds"): tooth-edge capture times, pulse counts per cycle, or the
#: shaft speeds with additive white noise (thesis Example 5.1).
SENSOR_KINDS = ("edge-time", "pulse-count", "noisy-speed")
DEFAULT_SENSOR_KIND = "edge-time"
#: The three speed pick-ups, in the order (w_1, w_2, w_wf).  Their signals are named after them:
#: ``Pulses<pick-up>`` and ``EdgeTime<pick-up>`` (edge-time), ``Pulses<pick-up>`` (pulse-count),
#: ``Speed<pick-up>`` (noisy-speed); a test checks each kind's frames carry exactly these.
PICKUPS = ("InputShaft", "OutputShaft", "DrivenWheel")
#: the capture register of an edge-time pick-up: 20 bit of 1 us (a test checks the DBC agrees)
CAPTURE_BITS = 20
CAPTURE_LSB = 1e-6   # s
#: sensor kind -> the prefixes of each pick-up's signals
SENSOR_SIGNALS = {"edge-time": ("Pulses", "EdgeTime"), "pulse-count": ("Pulses",), "noisy-speed": ("Speed",)}


class ShiftPhase(enum.IntEnum):
    """``TcuStatus.ShiftPhase`` (value table ``ShiftPhase``): where the shift is (Fig. 3.1)."""

    IDLE = 0      # no shift in progress (in a gear)
    FILL = 1      # on-coming clutch filling (t0 .. t1 in Fig. 3.1)
    TORQUE = 2    # torque phase (t1 .. t4)
    SPEED = 3     # speed phase (t4 .. lock-up)
    DONE = 4      # on-coming clutch locked, shift complete
    FAULT = 5     # shift aborted

    @property
    def active(self) -> bool:
        """True while a shift is under way (fill, torque or speed phase)."""
        return self in (ShiftPhase.FILL, ShiftPhase.TORQUE, ShiftPhase.SPEED)


class FaultFlag(enum.IntFlag):
    """Bits of ``TcuStatus.FaultFlags`` (value table ``FaultFlags``)."""

    PlantFrameTimeout = 1        # a plant frame missed its deadline (this cycle)
    PlantFrameE2E = 2            # a plant frame failed its E2E check (CRC, sequence: this cycle)
    TorqueSensorUnavailable = 4  # torque-based control without a valid torque signal
    ShiftTimeout = 8             # shift did not complete in time
    RequestRejected = 16         # shift request not acceptable (gear, phase)
    SpeedImplausible = 32        # pulse-derived speeds out of range
    PressureImplausible = 64     # pressure sensors disagree with commands
    PlantFrameInvalid = 128      # a plant frame of the wrong length or out of range (this cycle)

    @classmethod
    def plant_frame(cls):
        """The bits that describe the plant frames of the current cycle (recomputed every cycle)."""
        return cls.PlantFrameTimeout | cls.PlantFrameE2E | cls.PlantFrameInvalid


class QualityKind(enum.IntEnum):
    """Multiplexer of ``TcuControl``: which quality indicator the controller uses."""

    OutputAcceleration = 0
    OutputShaftTorque = 1


class AdaptOutcome(enum.IntEnum):
    """``TcuAdaptation.AdaptOutcome`` (value table ``AdaptOutcome``): what the last shift did to the adaptation memory."""

    NONE = 0          # no shift evaluated yet
    LEARNED = 1       # the fill end was detected and the memory updated
    FROZEN = 2        # the fill end was detected; adaptation is off, the memory unchanged
    ABORTED = 3       # the shift aborted (supervisor): not evaluated
    INTERRUPTED = 4   # a test-cell reset ended the shift: not evaluated
    IMPLAUSIBLE = 5   # the detection failed a plausibility check: the memory unchanged
    MISSED = 6        # the plant ran a cycle of the shift without the TCU's command: not evaluated


class RejectReason(str, enum.Enum):
    """Why a received frame was not used: the keys of reject counts in node summaries and log health."""

    UNKNOWN_ID = "unknown_id"
    NOT_DATA = "not_data_frame"           # remote, error or extended-ID frame
    DLC = "wrong_dlc"
    FORMAT = "wrong_format"               # classic CAN where the contract says CAN FD, or the reverse
    DECODE = "decode_error"
    RANGE = "out_of_range"
    WRONGCRC = "e2e_wrongcrc"
    WRONGSEQUENCE = "e2e_wrongsequence"
    REPEATED = "e2e_repeated"
    SECOC_MAC = "secoc_mac"               # the truncated MAC does not verify (forged, corrupted, another session)
    SECOC_FRESHNESS = "secoc_freshness"   # the freshness value is outside the acceptance window (repeated, late)
    SECOC_UNSECURED = "secoc_unsecured"   # the authentic PDU alone where the receiver requires it secured

    def __str__(self):
        return self.value

    @property
    def e2e(self) -> bool:
        """True for the reasons the E2E Profile 1 check gives."""
        return self.value.startswith("e2e_")

    @property
    def secoc(self) -> bool:
        """True for the reasons the SecOC verification gives."""
        return self.value.startswith("secoc_")


class SafeState(enum.IntEnum):
    """``TcuStatus.SafeState`` (value table ``SafeState``): the TCU's reaction to an active fault."""

    NoFault = 0       # no fault active
    RefuseShift = 1   # before a shift: the request is refused
    OldGear = 2       # fill or torque phase: back to the old gear
    ForceLock = 3     # speed phase: the lock completed with the on-coming at full pressure
    HoldGear = 4      # after a shift (or refused): the gear held, no shift while the fault is active


class FaultKind(enum.IntEnum):
    """``FaultInjection.Kind`` (value table ``FaultKind``): what a fault layer injected."""

    Drop = 0
    Delay = 1
    Duplicate = 2
    Flip = 3
    Freeze = 4
    Replay = 5
    Forge = 6
    Babble = 7
    Blocked = 8       # a frame that lost arbitration to a babbling node (held in its transmit mailbox)


class FaultHost(enum.IntEnum):
    """``FaultInjection.Host`` (value table ``FaultHost``): which fault layer injected it."""

    Bench = 0
    Plant = 1
    Tcu = 2
    Intruder = 3


class CommandState(enum.IntEnum):
    """``PlantCommandState.State`` (value table ``CommandState``): the plant's command watchdog."""

    Fresh = 0       # a valid command for this cycle
    Held = 1        # no valid command: the last valid one held (at most PlantParams.command_hold)
    Ramp = 2        # ramping both commands to the fail-safe state
    FailSafe = 3    # in the fail-safe state


class Lever(enum.IntEnum):
    """``BenchDriver.Lever`` (value table ``Lever``): the selector lever."""

    P = 0   # park
    R = 1   # reverse
    N = 2   # neutral
    D = 3   # drive: the shift schedule chooses the gear
    M = 4   # manual: tiptronic +/- chooses it


class TorqueRequestType(enum.IntEnum):
    """``TcuTorqueRequest.RequestType`` (value table ``TorqueRequestType``): what the TCU asks of the engine."""

    None_ = 0          # no request: back to the driver's demand
    Limit = 1          # engine torque at most RequestedTorque
    FastReduction = 2  # down to RequestedTorque by spark retard / fuel cut (about one combustion cycle)
    SlowReduction = 3  # down to RequestedTorque by the air path (a first-order lag)


class InterventionState(enum.IntEnum):
    """``EcmTorqueStatus.InterventionState`` (value table ``InterventionState``): what the ECM does with it."""

    None_ = 0      # torque = driver demand
    Limit = 1
    Fast = 2
    Slow = 3
    Denied = 4     # the request cannot be met (type unknown, or the torque out of reach): driver demand
    TimedOut = 5   # the request's frames stopped coming: back to driver demand


#: the value tables' codes of reverse: ``Gear`` / ``TargetGear`` (value table ``Gear``) and ``ActivePair``
#: (value table ``ActivePair``); the gearbox and the TCU number reverse -1 (``shiftbench.gearbox.REVERSE``)
REVERSE_GEAR_CODE, REVERSE_PAIR_CODE = 7, 15


def gear_code(gear: int) -> int:
    """The ``Gear`` value of gear ``gear`` (0 neutral, 1..N forward, -1 reverse)."""
    return REVERSE_GEAR_CODE if gear == -1 else gear


def pair_code(pair: int) -> int:
    """The ``ActivePair`` value of pair ``pair`` (0 neutral, g the forward pair (g, g+1), -1 the reverse pair)."""
    return REVERSE_PAIR_CODE if pair == -1 else pair


def pair_from_code(code: int) -> int:
    """The pair (0, g, or -1 for reverse) of an ``ActivePair`` value."""
    return -1 if code == REVERSE_PAIR_CODE else code
