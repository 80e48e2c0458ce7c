"""The communication contract: ``shiftbench.dbc`` loaded once, described message by message.

Everything the codec needs is read from the DBC itself (it is the single
source of truth): the cycle time (``GenMsgCycleTime``) or, for event-driven
messages, the minimum gap (``GenMsgDelayTime``), the group (``MessageGroup``:
Control / Status / Truth / Diagnostic), the E2E protection (``E2EProfile``,
``E2EDataID``), which counters wrap around instead of saturating (signal
attribute ``WrapAround``), which sensor kinds a plant frame belongs to
(``SensorKinds``, a space-separated list of :data:`~.enums.SENSOR_KINDS`; none:
every kind), which bench process sends a node's frames (node attribute ``SimulatedBy``:
the plant sends the engine controller's, ``ECM``, until it is a node of its own), the
CAN FD frames (``VFrameFormat``, ``CANFD_BRS``) and the SecOC-secured PDUs (``SecOCAuthenticPdu``, ``SecOCDataID``, ``SecOCSession``,
``SecOCOnBus``: :class:`SecOCSpec`) and the SecOC session announcements
(``SecOCDataID`` without ``SecOCAuthenticPdu``: :class:`AnnouncementSpec`).
"""
from __future__ import annotations

import dataclasses
import functools
from importlib import resources
from pathlib import Path

import cantools

from ..errors import ContractError
from ..files import read_input
from .enums import SENSOR_KINDS

__all__ = ["MessageSpec", "SecOCSpec", "AnnouncementSpec", "Contract", "contract", "DBC_RESOURCE", "E2E_HEADER",
           "FD_LENGTHS"]

DBC_RESOURCE = "shiftbench.dbc"
# Signals of the E2E Profile 1 header: filled by the sender, checked by the receiver.
E2E_HEADER = ("CRC", "AliveCounter")
# Signals a secured PDU adds after its authentic PDU (AUTOSAR SecOC: truncated freshness value, authenticator).
SECOC_TRAILER = ("FreshnessValue", "MAC")
#: the data lengths a CAN FD frame can have (ISO 11898-1:2015)
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


@dataclasses.dataclass(frozen=True)
class SecOCSpec:
    """How a secured PDU is built from its authentic PDU (docs/contract.md, SecOC).

    Bytes ``0 .. authentic_length - 1`` are the authentic PDU (an E2E-protected frame
    of message ``authentic``), byte ``fv_byte`` the truncated freshness value
    (``fv_bits``), then the truncated MAC (``mac_bits``, big-endian) from
    ``mac_byte``; the verifier announces its session value on message ``session``.
    """

    authentic: str
    authentic_length: int
    data_id: int
    session: str
    fv_byte: int
    fv_bits: int
    mac_byte: int
    mac_bits: int


@dataclasses.dataclass(frozen=True)
class AnnouncementSpec:
    """A SecOC session announcement (docs/contract.md, SecOC): the sender's session value, the value it heard
    from each other node, a truncated MAC over them (all in whole bytes, the values little-endian).

    Signal ``Session`` (from byte ``value_byte``, ``value_bits``), one signal ``<Node>Session`` per other node
    (``slots``: node -> first byte), then ``MAC`` (``mac_bits``, big-endian, from ``mac_byte``) over
    SecOCDataID (``data_id``) and every byte before it.
    """

    data_id: int
    value_byte: int
    value_bits: int
    slots: dict
    mac_byte: int
    mac_bits: int


@dataclasses.dataclass(frozen=True)
class MessageSpec:
    """One message of the contract, with what the codec needs precomputed."""

    name: str
    frame_id: int
    length: int                    # bytes (DLC)
    sender: str
    receivers: tuple
    host: str                      # the bench process that sends it: the sender, or the node that simulates it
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
    send_type: str = "Cyclic"      # GenMsgSendType: Cyclic, Event, OnStart or Sporadic
    fd: bool = False               # a CAN FD frame (VFrameFormat StandardCAN_FD)
    brs: bool = False              # CAN FD with bit-rate switch (data phase at the contract's data bit rate)
    secoc: SecOCSpec | None = None   # set for a secured PDU
    announcement: AnnouncementSpec | None = None   # set for a SecOC session announcement
    on_bus: str = "Always"         # SecOCOnBus: on the bus always, only with SecOC off, or only with SecOC on

    @property
    def protected(self):
        return self.data_id is not None

    @property
    def period(self):
        """Worst-case repetition time, s: the cycle time, or the minimum gap of an event message.

        None for the ``OnStart`` messages (the provenance), sent once at the start of a run, and for
        the ``Sporadic`` diagnostic ones (annotations, fault-memory changes): not a cyclic load.
        """
        return self.cycle_time if self.cycle_time is not None else self.min_interval

    def on_bus_with(self, secoc: bool) -> bool:
        """True if the message is sent in a run with SecOC on (``secoc``) or off."""
        return self.on_bus == "Always" or self.on_bus == ("SecOCOn" if secoc else "SecOCOff")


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


def _host(db, node):
    """The bench process that sends ``node``'s frames: the node itself, or its ``SimulatedBy`` node."""
    if not node:
        return node
    other = _attr(db.get_node_by_name(node), "SimulatedBy", "") or node
    if other not in {n.name for n in db.nodes}:
        raise ContractError(f"node {node}: SimulatedBy {other!r} is no node")
    return other


def _spec(db, msg):
    fd = _enum_attr(db, msg, "VFrameFormat", "StandardCAN") == "StandardCAN_FD"
    if msg.is_extended_frame or msg.frame_id > 0x7FF or (msg.length > 8 and not fd) or msg.length not in FD_LENGTHS:
        raise ContractError(f"message {msg.name}: not a classic CAN frame with an 11-bit ID and <= 8 bytes "
                            f"(nor a CAN FD frame, VFrameFormat StandardCAN_FD, of a CAN FD length)")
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
    sender = msg.senders[0] if msg.senders else ""
    return MessageSpec(
        name=msg.name, frame_id=msg.frame_id, length=msg.length, sender=sender, host=_host(db, sender),
        receivers=tuple(sorted({r for s in msg.signals for r in s.receivers})),
        group=_enum_attr(db, msg, "MessageGroup", "Status"),
        cycle_time=cycle / 1000.0 if send_type == "Cyclic" else None,
        min_interval=delay / 1000.0 if send_type == "Event" else None,
        data_id=data_id, signals=names,
        payload=tuple(n for n in names if data_id is None or n not in E2E_HEADER),
        ranges={s.name: (float(s.minimum), float(s.maximum)) for s in msg.signals},
        wrap_bits=wrap, multiplexer=mux, sensor_kinds=kinds, message=msg, send_type=send_type, fd=fd,
        brs=fd and _enum_attr(db, msg, "CANFD_BRS", "0") == "1", secoc=_secoc(db, msg),
        announcement=_announcement(db, msg), on_bus=_enum_attr(db, msg, "SecOCOnBus", "Always"),
    )


ANNOUNCED = "Session"   # the signal of an announcement with the sender's own session value


def _announcement(db, msg):
    """The :class:`AnnouncementSpec` of a session announcement (SecOCDataID, no SecOCAuthenticPdu), else None."""
    if _attr(msg, "SecOCAuthenticPdu", "") or _attr(msg, "SecOCDataID") is None:
        return None
    layout = {s.name: s for s in msg.signals}
    # a slot for every other node that announces (the nodes that take part in SecOC)
    announcers = {m.senders[0] for m in db.messages if m.senders and _attr(m, "SecOCDataID") is not None
                  and not _attr(m, "SecOCAuthenticPdu", "")}
    others = sorted(n for n in announcers if msg.senders and n != msg.senders[0])
    slots = {node: f"{node.capitalize()}{ANNOUNCED}" for node in others}
    if set(layout) != {ANNOUNCED, "MAC", *slots.values()}:
        raise ContractError(f"message {msg.name}: a session announcement has the signals {ANNOUNCED}, "
                            f"{', '.join(slots.values())} and MAC")
    values = [layout[ANNOUNCED]] + [layout[n] for n in slots.values()]
    mac = layout["MAC"]
    if any(v.start % 8 or v.length != values[0].length or v.byte_order != "little_endian" or v.is_signed
           for v in values) or mac.start % 8 or mac.length % 8 or mac.start < max(v.start + v.length for v in values) \
            or mac.start + mac.length > 8 * msg.length:
        raise ContractError(f"message {msg.name}: the session values (equal, unsigned, little-endian) and then the "
                            f"MAC must lie in whole bytes")
    return AnnouncementSpec(data_id=int(_attr(msg, "SecOCDataID")), value_byte=values[0].start // 8,
                            value_bits=values[0].length, slots={node: layout[n].start // 8 for node, n in slots.items()},
                            mac_byte=mac.start // 8, mac_bits=mac.length)


def _secoc(db, msg):
    """The :class:`SecOCSpec` of a secured PDU (attribute SecOCAuthenticPdu), else None."""
    authentic = _attr(msg, "SecOCAuthenticPdu", "")
    if not authentic:
        return None
    try:
        inner = db.get_message_by_name(authentic)
    except KeyError:
        raise ContractError(f"message {msg.name}: SecOCAuthenticPdu {authentic!r} is no message") from None
    layout = {s.name: (s.start, s.length, s.scale, s.offset, s.is_signed) for s in msg.signals}
    for s in inner.signals:
        if layout.pop(s.name, None) != (s.start, s.length, s.scale, s.offset, s.is_signed):
            raise ContractError(f"message {msg.name}: signal {s.name} is not laid out as in its authentic PDU {authentic}")
    if set(layout) != set(SECOC_TRAILER):
        raise ContractError(f"message {msg.name}: a secured PDU has its authentic PDU's signals and "
                            f"{' and '.join(SECOC_TRAILER)} only")
    (fv_start, fv_bits, *_), (mac_start, mac_bits, *_) = (layout[n] for n in SECOC_TRAILER)
    if fv_start != 8 * inner.length or mac_start != fv_start + fv_bits or fv_bits % 8 or mac_bits % 8 \
            or mac_start + mac_bits > 8 * msg.length:
        raise ContractError(f"message {msg.name}: FreshnessValue and MAC must follow the authentic PDU "
                            f"({inner.length} bytes) in whole bytes")
    session = _attr(msg, "SecOCSession", "")
    try:
        db.get_message_by_name(session)
    except KeyError:
        raise ContractError(f"message {msg.name}: SecOCSession {session!r} is no message") from None
    return SecOCSpec(authentic=authentic, authentic_length=inner.length, data_id=int(_attr(msg, "SecOCDataID", 0)),
                     session=session, fv_byte=fv_start // 8, fv_bits=fv_bits, mac_byte=mac_start // 8,
                     mac_bits=mac_bits)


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
        secured = [s.secoc.data_id for s in specs if s.secoc is not None] + \
            [s.announcement.data_id for s in specs if s.announcement is not None]
        if len(secured) != len(set(secured)):
            raise ContractError(f"{source}: SecOC data IDs are not unique per secured PDU and announcement")
        #: authentic PDU name -> its secured PDUs' specs (one per verifier), in frame-ID order
        self.secured = {}
        for s in sorted(specs, key=lambda s: s.frame_id):
            if s.secoc is not None:
                self.secured[s.secoc.authentic] = self.secured.get(s.secoc.authentic, ()) + (s,)
        #: node -> the spec of its SecOC session announcement
        self.announcements = {}
        for s in specs:
            if s.announcement is not None:
                if s.sender in self.announcements:
                    raise ContractError(f"{source}: node {s.sender} has two session announcements")
                self.announcements[s.sender] = s
        for s in specs:
            if s.secoc is not None and self.by_name[s.secoc.session].announcement is None:
                raise ContractError(f"message {s.name}: SecOCSession {s.secoc.session} is no session announcement")

    @classmethod
    def from_file(cls, path):
        """Load a DBC file strictly; any problem is one :class:`ContractError` line."""
        path = Path(path)
        # read within bounds (a regular file, at most 16 MiB), then parsed as cantools' load_file would
        text = read_input(path, "dbc", ContractError).decode("cp1252", errors="replace")
        try:
            db = cantools.database.load_string(text, database_format="dbc", strict=True)
        except Exception as exc:  # cantools raises several parser error types
            raise ContractError(f"{path}: not a valid DBC file ({type(exc).__name__}: {exc})") from None
        return cls(db, source=str(path))

    @property
    def messages(self):
        return list(self.by_name.values())

    @property
    def loop_time(self) -> float:
        """The plant cycle and TCU loop time, s: ``GenMsgCycleTime`` of ``PlantPressures`` (Table 4.1's 16 ms).

        That frame is sent every cycle whatever the sensor kind.
        """
        return self.spec("PlantPressures").cycle_time

    def control_set(self, kind: str, secoc: bool = False) -> list:
        """Names of the ``Control`` messages a bench with sensor kind ``kind`` sends: what the closed loop needs.

        ``secoc``: a run with SecOC on (the secured commands and the session values instead of the
        classic commands) or off.
        """
        if kind not in SENSOR_KINDS:
            raise ContractError(f"unknown sensor kind {kind!r} (known: {', '.join(SENSOR_KINDS)})")
        return [s.name for s in sorted(self.messages, key=lambda s: s.frame_id)
                if s.group == "Control" and (not s.sensor_kinds or kind in s.sensor_kinds) and s.on_bus_with(secoc)]

    def sensor_frames(self, kind: str) -> list:
        """Names of the plant's cyclic control frames under sensor kind ``kind``, in frame-ID order.

        The frames every plant cycle k consists of (each stamped ``PlantCycle`` = k): the
        kind's speed-sensor frames and those of every kind (pressures, and the engine
        controller's engine speed and torque, which the plant sends for it).
        """
        return [name for name in self.control_set(kind)
                if self.by_name[name].host == "PLANT" and self.by_name[name].cycle_time is not None]

    @property
    def data_bitrate(self) -> float:
        """Bit rate of the data phase of CAN FD frames with bit-rate switch, bit/s (attribute DataBaudrate)."""
        attrs = self.db.dbc.attributes if self.db.dbc is not None else {}
        return float(attrs["DataBaudrate"].value) if "DataBaudrate" in attrs else 2_000_000.0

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
