"""The communication contract: ``shiftbench.dbc`` loaded once, described message by message.

Everything the codec needs is read from the DBC itself (it is the single
source of truth): the cycle time (``GenMsgCycleTime``) or, for event-driven
messages, the minimum gap (``GenMsgDelayTime``), the group (``MessageGroup``:
Control / Status / Truth), the E2E protection (``E2EProfile``, ``E2EDataID``),
which counters wrap around instead of saturating (signal attribute
``WrapAround``) and which sensor kinds a plant frame belongs to (``SensorKinds``,
a space-separated list of :data:`~.enums.SENSOR_KINDS`; none: every kind).
"""
from __future__ import annotations

import dataclasses
import functools
from importlib import resources
from pathlib import Path

import cantools

from ..errors import ContractError
from .enums import SENSOR_KINDS

__all__ = ["MessageSpec", "Contract", "contract", "DBC_RESOURCE", "E2E_HEADER"]

DBC_RESOURCE = "shiftbench.dbc"
# Signals of the E2E Profile 1 header: filled by the sender, checked by the receiver.
E2E_HEADER = ("CRC", "AliveCounter")


@dataclasses.dataclass(frozen=True)
class MessageSpec:
    """One message of the contract, with what the codec needs precomputed."""

    name: str
    frame_id: int
    length: int                    # bytes (DLC)
    sender: str
    receivers: tuple
    group: str                     # "Control", "Status", "Truth" or "Diagnostic"
    cycle_time: float | None       # s; None for event-driven and start-up messages
    min_interval: float | None     # s; minimum gap of an event-driven message (None: cyclic or OnStart)
    data_id: int | None            # E2E Profile 1 data ID; None when unprotected
    signals: tuple                 # all signal names
    payload: tuple                 # signal names the sender supplies (all but the E2E header)
    ranges: dict                   # name -> (minimum, maximum), physical
    wrap_bits: dict                # name -> bit length of the counters that wrap
    multiplexer: str | None        # name of the multiplexer signal, if any
    sensor_kinds: tuple            # the sensor kinds whose plant sends this message; () for every kind
    message: cantools.database.Message = dataclasses.field(repr=False, compare=False)

    @property
    def protected(self):
        return self.data_id is not None

    @property
    def period(self):
        """Worst-case repetition time, s: the cycle time, or the minimum gap of an event message.

        None for the ``OnStart`` messages (the provenance): sent once at the start of a run.
        """
        return self.cycle_time if self.cycle_time is not None else self.min_interval


def _attr(obj, name, default=None):
    attrs = obj.dbc.attributes if obj.dbc is not None else {}
    return attrs[name].value if name in attrs else default


def _enum_attr(db, obj, name, default):
    """An ENUM attribute as its string (cantools keeps the index)."""
    value = _attr(obj, name)
    if value is None:
        return default
    choices = db.dbc.attribute_definitions[name].choices
    return choices[value] if isinstance(value, int) else value


def _spec(db, msg):
    if msg.is_extended_frame or msg.length > 8 or msg.frame_id > 0x7FF:
        raise ContractError(f"message {msg.name}: not a classic CAN frame with an 11-bit ID and <= 8 bytes")
    cycle = msg.cycle_time
    delay = _attr(msg, "GenMsgDelayTime", 0)
    send_type = _enum_attr(db, msg, "GenMsgSendType", "Cyclic")
    if send_type == "Cyclic" and not cycle:
        raise ContractError(f"message {msg.name}: cyclic but has no GenMsgCycleTime")
    if send_type == "Event" and not delay:
        raise ContractError(f"message {msg.name}: event-driven but has no GenMsgDelayTime")
    profile = _enum_attr(db, msg, "E2EProfile", "None")
    names = tuple(s.name for s in msg.signals)
    if profile == "Profile1A":
        header = {s.name: (s.start, s.length) for s in msg.signals if s.name in E2E_HEADER}
        if header != {"CRC": (0, 8), "AliveCounter": (8, 4)}:
            raise ContractError(f"message {msg.name}: E2E Profile 1A needs CRC at bit 0 (8 bit) and AliveCounter at bit 8 (4 bit)")
        data_id = int(_attr(msg, "E2EDataID"))
    else:
        data_id = None
    wrap = {s.name: s.length for s in msg.signals if _enum_attr(db, s, "WrapAround", "No") == "Yes"}
    mux = next((s.name for s in msg.signals if s.is_multiplexer), None)
    kinds = tuple(str(_attr(msg, "SensorKinds", "") or "").split())
    unknown = sorted(set(kinds) - set(SENSOR_KINDS))
    if unknown:
        raise ContractError(f"message {msg.name}: unknown sensor kind(s) {', '.join(unknown)} in SensorKinds "
                            f"(known: {', '.join(SENSOR_KINDS)})")
    return MessageSpec(
        name=msg.name, frame_id=msg.frame_id, length=msg.length,
        sender=msg.senders[0] if msg.senders else "", receivers=tuple(sorted({r for s in msg.signals for r in s.receivers})),
        group=_enum_attr(db, msg, "MessageGroup", "Status"),
        cycle_time=cycle / 1000.0 if send_type == "Cyclic" else None,
        min_interval=delay / 1000.0 if send_type == "Event" else None,
        data_id=data_id, signals=names,
        payload=tuple(n for n in names if data_id is None or n not in E2E_HEADER),
        ranges={s.name: (float(s.minimum), float(s.maximum)) for s in msg.signals},
        wrap_bits=wrap, multiplexer=mux, sensor_kinds=kinds, message=msg,
    )


class Contract:
    """The loaded DBC and its :class:`MessageSpec` per message name and frame ID."""

    def __init__(self, db: cantools.database.Database, source="shiftbench.dbc"):
        self.db = db
        self.source = source
        specs = [_spec(db, m) for m in db.messages]
        self.by_name = {s.name: s for s in specs}
        self.by_id = {s.frame_id: s for s in specs}
        ids = [s.data_id for s in specs if s.protected]
        if len(ids) != len(set(ids)):
            raise ContractError(f"{source}: E2E data IDs are not unique per message")

    @classmethod
    def from_file(cls, path):
        """Load a DBC file strictly; any problem is one :class:`ContractError` line."""
        path = Path(path)
        try:
            db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
        except FileNotFoundError:
            raise ContractError(f"{path}: no such DBC file") from None
        except Exception as exc:  # cantools raises several parser error types
            raise ContractError(f"{path}: not a valid DBC file ({type(exc).__name__}: {exc})") from None
        return cls(db, source=str(path))

    @property
    def messages(self):
        return list(self.by_name.values())

    @property
    def loop_time(self) -> float:
        """The plant cycle and TCU loop time, s: ``GenMsgCycleTime`` of ``PlantEngineHydraulics`` (Table 4.1's 16 ms).

        That frame is sent every cycle whatever the sensor kind.
        """
        return self.spec("PlantEngineHydraulics").cycle_time

    def control_set(self, kind: str) -> list:
        """Names of the ``Control`` messages a bench with sensor kind ``kind`` sends: what the closed loop needs."""
        if kind not in SENSOR_KINDS:
            raise ContractError(f"unknown sensor kind {kind!r} (known: {', '.join(SENSOR_KINDS)})")
        return [s.name for s in sorted(self.messages, key=lambda s: s.frame_id)
                if s.group == "Control" and (not s.sensor_kinds or kind in s.sensor_kinds)]

    def sensor_frames(self, kind: str) -> list:
        """Names of the plant's cyclic control frames under sensor kind ``kind``, in frame-ID order.

        The frames every plant cycle k consists of (each stamped ``PlantCycle`` = k): the
        kind's speed-sensor frames and those of every kind (engine torque, pressures).
        """
        return [name for name in self.control_set(kind) if self.by_name[name].sender == "PLANT"]

    @property
    def truth_sample_time(self) -> float:
        """The truth sample interval, s: ``GenMsgCycleTime`` of ``TruthSpeeds1`` (4 ms)."""
        return self.spec("TruthSpeeds1").cycle_time

    def spec(self, name) -> MessageSpec:
        try:
            return self.by_name[name]
        except KeyError:
            raise ContractError(f"{self.source}: no message named {name!r}") from None

    def choices(self, message, signal):
        """Value table of one signal as {value: name}."""
        sig = self.spec(message).message.get_signal_by_name(signal)
        return {int(k): str(v) for k, v in (sig.choices or {}).items()}


@functools.lru_cache(maxsize=None)
def contract() -> Contract:
    """The packaged ``shiftbench.dbc``, loaded once (works from an installed wheel)."""
    ref = resources.files(__package__).joinpath(DBC_RESOURCE)
    with resources.as_file(ref) as path:
        return Contract.from_file(path)
