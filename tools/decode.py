"""Decode CAN frames into per-signal numpy arrays with simulation time rebuilt from the counters.

Frames are grouped by arbitration ID and each group is unpacked at once
(:class:`shiftbench.dbc.vector.Layout`), so decoding costs a few numpy calls
per message, not a cantools call per frame.  Time comes from the frames, not
from the log timestamps (DESIGN.md "Time"): plant and TCU frames from their
cycle counters (t = cycle * loop time), truth frames from their sample index
(t = n * truth sample time).  The log timestamps are kept beside for
wall-clock questions (bus load, latency).

Unknown IDs are counted; frames of a wrong length and protected frames that fail
the E2E Profile 1 check are left out and counted per message and reason;
nothing here raises on bad frames.
"""
from __future__ import annotations

import collections
import dataclasses

import can
import numpy as np

from ..dbc import Receiver, contract as default_contract, unwrap
from ..dbc.e2e import ACCEPTED
from ..dbc.vector import Layout
from ..plant.model import TRUTH_FIELDS

__all__ = ["Decoded", "FrameTable", "decode_frames"]


@dataclasses.dataclass
class Decoded:
    """Everything decoded from one log: signals per message, truth and TCU tables, health."""

    messages: dict                 # message name -> {signal: array, "_timestamp": array}
    truth: np.ndarray | None       # structured array (TRUTH_FIELDS), one row per truth sample, or None
    tcu: dict | None               # TCU status columns with "t" (s, from CycleEcho), or None
    frames: int = 0
    unknown_ids: dict = dataclasses.field(default_factory=dict)   # "0x..." -> count
    rejected: dict = dataclasses.field(default_factory=dict)      # message -> {E2E status or WRONG_LENGTH: count}
    missed_cycles: int = 0         # plant cycles absent from the PlantPulses sequence
    duration_s: float = 0.0        # wall time spanned by the log timestamps
    stopped: str | None = None     # where reading a damaged file stopped, and why

    def health(self):
        return {
            "frames": self.frames,
            "unknown_ids": dict(self.unknown_ids),
            "rejected": {k: dict(v) for k, v in self.rejected.items()},
            "missed_cycles": self.missed_cycles,
            "log_duration_s": self.duration_s,
            "stopped": self.stopped,
        }


class FrameTable(can.Listener):
    """Accumulates raw frames per arbitration ID (cheap per frame; a python-can Listener)."""

    def __init__(self):
        self.data = collections.defaultdict(list)
        self.stamps = collections.defaultdict(list)
        self.count = 0

    def add(self, msg):
        self.count += 1
        key = msg.arbitration_id if not msg.is_extended_id else msg.arbitration_id | 0x8000_0000
        self.data[key].append(bytes(msg.data))
        self.stamps[key].append(msg.timestamp)
        return key

    on_message_received = add


def _truth_table(messages, sample_dt):
    """Join the truth messages on their unwrapped sample index into one structured array."""
    parts = {name: cols for name, cols in messages.items() if name.startswith("Truth") and "SampleIndex" in cols}
    if not parts:
        return None
    index = {name: unwrap(cols["SampleIndex"].astype(np.int64)) for name, cols in parts.items()}
    lo = min(int(ix.min()) for ix in index.values())
    hi = max(int(ix.max()) for ix in index.values())
    n = hi - lo + 1
    truth = np.full(n, np.nan, dtype=[(f, np.float64) for f in TRUTH_FIELDS])
    truth["t"] = (np.arange(lo, hi + 1)) * sample_dt
    for name, cols in parts.items():
        rows = index[name] - lo
        for sig, values in cols.items():
            if sig in TRUTH_FIELDS:
                truth[sig][rows] = values
    return truth


def decode_frames(table: FrameTable, dbc=None, loop_time=0.016, truth_dt=0.004) -> Decoded:
    """Decode a :class:`FrameTable` with the contract (or another cantools-loaded ``dbc`` Contract)."""
    c = dbc or default_contract()
    receiver = Receiver(contract_=c)
    messages, unknown, rejected = {}, {}, {}
    stamps_all = []
    for key, payloads in table.data.items():
        spec = c.by_id.get(key)
        if spec is None:
            unknown[f"0x{key:03X}"] = len(payloads)
            continue
        stamps = np.asarray(table.stamps[key], dtype=float)
        stamps_all.append(stamps)
        good = np.ones(len(payloads), dtype=bool)
        reasons = collections.Counter()
        checker = receiver.checkers.get(spec.name)
        for i, p in enumerate(payloads):
            if len(p) != spec.length:
                reasons["WRONG_LENGTH"] += 1
                good[i] = False
            elif checker is not None:
                status = checker.check(p)
                if status not in ACCEPTED:
                    reasons[status.name] += 1
                    good[i] = False
        if reasons:
            rejected[spec.name] = dict(reasons)
        rows = [p for p, ok in zip(payloads, good) if ok]
        if not rows:
            continue
        data = np.frombuffer(b"".join(rows), dtype=np.uint8).reshape(len(rows), spec.length)
        layout = Layout(spec.message)
        if layout.vectorised:
            cols = layout.unpack(data)
        else:
            decoded = [spec.message.decode(bytes(r), decode_choices=False) for r in data]
            cols = {s.name: np.array([d.get(s.name, np.nan) for d in decoded], dtype=float)
                    for s in spec.message.signals}
        cols["_timestamp"] = stamps[good]
        messages[spec.name] = cols
    truth = _truth_table(messages, truth_dt)
    tcu = None
    if "TcuStatus" in messages:
        st = messages["TcuStatus"]
        tcu = {k: v for k, v in st.items()}
        tcu["t"] = unwrap(st["CycleEcho"].astype(np.int64)) * loop_time
    missed = 0
    if "PlantPulses" in messages:
        cyc = unwrap(messages["PlantPulses"]["PlantCycle"].astype(np.int64))
        steps = np.diff(cyc)
        missed = int(np.sum(steps[steps > 1] - 1))
    span = 0.0
    if stamps_all:
        allst = np.concatenate(stamps_all)
        span = float(allst.max() - allst.min()) if allst.size else 0.0
    return Decoded(messages, truth, tcu, table.count, unknown, rejected, missed, span)
