"""Decode CAN frames into per-signal numpy arrays with simulation time rebuilt from the counters.

Frames are grouped by arbitration ID and each group is unpacked at once
(:class:`shiftbench.dbc.vector.Layout`), so decoding costs a few numpy calls
per message, not a cantools call per frame.  Time comes from the frames, not
from the log timestamps (docs/time.md): plant and TCU frames from their
cycle counters (t = cycle * loop time), truth frames from their sample index
(t = n * truth sample time).  The log timestamps are kept beside for
wall-clock questions (bus load, latency).

Every decoded message also gets ``_t`` (s, simulated time) where the contract
lets it be rebuilt: from its own counter (``PlantCycle``/``CycleEcho`` times the
loop time, ``SampleIndex`` times the truth sample time), and for the TCU status
frames without a counter from the ``TcuStatus`` frame logged just before them
(docs/contract.md: they belong to its cycle).

Unknown IDs are counted; frames of a wrong length and protected frames that fail
the E2E Profile 1 check are left out and counted per message and reason; error
and remote frames are counted and skipped.  Nothing here raises on bad frames.

SecOC-secured PDUs (CAN FD) are decoded as their authentic message (its bytes
before the freshness value), with the E2E check in log order among them, and
their freshness values and MACs as the secured message's own columns; a log
that has secured frames of a message rejects its bare authentic frames
(``secoc_unsecured``), as a receiver with SecOC on does.  With the key
(``secoc_key``) the MACs are verified as the receiver verified them: the
session values are in the log (:func:`shiftbench.dbc.secoc.verify_stream`);
without it they are reported unverified.
"""
from __future__ import annotations

import collections
import dataclasses

import can
import numpy as np

from ...dbc.busload import frame_bits
from ...dbc.codec import EXTENDED, Receiver, e2e_reason, id_name
from ...dbc.spec import contract as default_contract
from ...dbc.counters import counter_delta, unwrap
from ...dbc.e2e import ACCEPTED, crc_ok
from ...dbc.enums import RejectReason
from ...dbc.provenance import PROVENANCE_MESSAGES, documents
from ...dbc.vector import Layout
from ...plant.truth import TRUTH_FIELDS

__all__ = ["Decoded", "FrameTable", "decode_frames"]


@dataclasses.dataclass
class Decoded:
    """Everything decoded from one log: signals per message, truth and TCU tables, health."""

    messages: dict                 # message name -> {signal: array, "_timestamp": array}
    truth: np.ndarray | None       # structured array (TRUTH_FIELDS), one row per truth sample, or None
    tcu: dict | None               # TCU status columns with "t" (s, from CycleEcho), or None
    frames: int = 0
    unknown_ids: dict = dataclasses.field(default_factory=dict)   # id_name(key) -> count
    rejected: dict = dataclasses.field(default_factory=dict)      # message -> {RejectReason value: count}
    missed_cycles: int = 0         # plant cycles absent from the PlantPressures sequence
    duration_s: float = 0.0        # wall time spanned by the log timestamps
    stopped: str | None = None     # where reading a damaged file stopped, and why
    sim_duration_s: float = 0.0    # simulated time spanned by the frame counters
    bits: int = 0                  # worst-case bit times of all frames (Davis et al., dbc.busload.frame_bits)
    bitrate: float = 500_000.0     # bit/s the bus load is referred to
    skipped: int = 0               # error and remote frames
    provenance: dict = dataclasses.field(default_factory=dict)    # node -> [document, ...] (dbc.provenance)
    provenance_problems: list = dataclasses.field(default_factory=list)
    loop_time: float = 0.0         # s, the plant cycle the times were rebuilt with
    truth_dt: float = 0.0          # s, the truth sample interval likewise
    bad_lines: int = 0             # text logs: lines skipped (not text, or not a frame the reader could parse)
    # secured PDU -> {"frames", "mac_verified" (None without a key), "verified", "failed"}
    secured: dict = dataclasses.field(default_factory=dict)
    missing: dict = dataclasses.field(default_factory=dict)      # cyclic message -> cycles in its span without a frame
    cycle_span: tuple | None = None   # (first, last) plant cycle of the log's plant frames (unwrapped), None without
    late: dict = dataclasses.field(default_factory=dict)         # cyclic message -> frames whose cycle counter went back
    sensor_kind: str | None = None  # the speed-sensor kind of the plant frames (None: no speed-sensor frames)
    recording_gaps: list = dataclasses.field(default_factory=list)   # the recorder off the bus (BenchRecordingGap)
    key_id: str | None = None       # fingerprint of the SecOC key the MACs were verified with (None: no key)

    @property
    def damage(self) -> str | None:
        """What is wrong with the log as a file (cut off, corrupt, lines skipped), or None: exit code 3 when set."""
        parts = [self.stopped] if self.stopped else []
        if self.bad_lines:
            parts.append(f"{self.bad_lines} unreadable line{'s' if self.bad_lines > 1 else ''} skipped")
        return "; ".join(parts) or None

    def window(self, t0: float, t1: float) -> "Decoded":
        """The log between simulated times ``t0`` and ``t1`` (s, both included): each message's frames whose ``_t``
        lies there, the truth rows and the TCU columns likewise; a message without simulated time (provenance,
        ``BenchDriver``) whole.  The counts of the whole log (frames, rejects, health) stay as they were."""
        def inside(t):
            t = np.asarray(t, dtype=float)
            return (t >= t0 - 1e-9) & (t <= t1 + 1e-9)

        def cut(cols, t):
            keep = inside(t)
            return {k: v[keep] if isinstance(v, np.ndarray) and v.shape[:1] == keep.shape else v
                    for k, v in cols.items()}

        messages = {name: cut(cols, cols["_t"]) if "_t" in cols else cols for name, cols in self.messages.items()}
        truth = self.truth[inside(self.truth["t"])] if self.truth is not None else None
        tcu = cut(self.tcu, self.tcu["t"]) if self.tcu is not None else None
        return dataclasses.replace(self, messages=messages, truth=truth, tcu=tcu)

    def e2e_errors(self):
        """Frames that failed the E2E Profile 1 check, per message (wrong lengths not included)."""
        out = {}
        for name, reasons in self.rejected.items():
            n = sum(c for r, c in reasons.items() if RejectReason(r).e2e)
            if n:
                out[name] = n
        return out

    def health(self):
        """Log health: frames, unknown IDs, E2E errors, missed cycles, bus load (wall and simulated time)."""
        def load(span):
            return self.bits / span / self.bitrate if span > 0 else None
        return {
            "frames": self.frames,
            "unknown_ids": dict(self.unknown_ids),
            "e2e_errors": self.e2e_errors(),
            "rejected": {k: dict(v) for k, v in self.rejected.items()},
            "error_or_remote_frames": self.skipped,
            "missed_cycles": self.missed_cycles,
            "sensor_kind": self.sensor_kind,
            "log_duration_s": self.duration_s,
            "sim_duration_s": self.sim_duration_s,
            # lockstep logs run faster than real time: the wall load is then above what a real bus would carry
            "bus_load_wall": load(self.duration_s),
            "bus_load_sim": load(self.sim_duration_s),
            "stopped": self.stopped,
            "bad_lines": self.bad_lines,
            "damage": self.damage,
            "provenance_problems": list(self.provenance_problems),
            "secured": dict(self.secured),
            "recording_gaps": [dict(g) for g in self.recording_gaps],
        }


class FrameTable(can.Listener):
    """Accumulates raw frames per arbitration ID (a python-can Listener, or whole blocks of frames).

    Per ID: payloads, log timestamps and the frames' positions in the log (to
    attach counter-less frames to the cycle of the frame sent before them).
    Frames come one by one (:meth:`add`, :meth:`extend`: python-can messages)
    or as numpy blocks (:meth:`add_block`: a vectorised file reader);
    :meth:`columns` gives both as arrays.
    """

    def __init__(self):
        self.data = collections.defaultdict(list)
        self.stamps = collections.defaultdict(list)
        self.order = collections.defaultdict(list)
        self.blocks = collections.defaultdict(list)   # key -> [(data (n, 8) uint8, lengths, stamps, order)]
        self.count = 0
        self.skipped = 0

    def add(self, msg):
        if msg.is_error_frame or msg.is_remote_frame:
            self.skipped += 1
            return None
        key = msg.arbitration_id | (EXTENDED if msg.is_extended_id else 0)
        self.data[key].append(msg.data)
        self.stamps[key].append(msg.timestamp)
        self.order[key].append(self.count)
        self.count += 1
        return key

    on_message_received = add

    def extend(self, messages):
        """Add every message of an iterable (a python-can reader); the per-frame loop of log reading."""
        data, stamps, order = self.data, self.stamps, self.order
        n = self.count
        try:
            for msg in messages:
                if msg.is_error_frame or msg.is_remote_frame:
                    self.skipped += 1
                    continue
                key = msg.arbitration_id | (EXTENDED if msg.is_extended_id else 0)
                data[key].append(msg.data)
                stamps[key].append(msg.timestamp)
                order[key].append(n)
                n += 1
        finally:
            self.count = n

    def add_block(self, keys, data, lengths, stamps):
        """Add n frames at once: ``keys`` (IDs, bit 31 for extended), ``data`` (n, 8) uint8, lengths, stamps."""
        n = len(keys)
        order = np.arange(self.count, self.count + n, dtype=np.int64)
        sort = np.argsort(keys, kind="stable")
        ids, starts = np.unique(keys[sort], return_index=True)
        for key, rows in zip(ids.tolist(), np.split(sort, starts[1:])):
            self.blocks[key].append((data[rows], lengths[rows], stamps[rows], order[rows]))
        self.count += n

    def keys(self):
        return list(dict.fromkeys(list(self.data) + list(self.blocks)))

    def columns(self, key):
        """(data (n, 8) uint8 zero-padded, lengths, stamps, order) of one ID, in log order."""
        parts = list(self.blocks.get(key, ()))
        payloads = self.data.get(key)
        if payloads:
            lengths = np.fromiter(map(len, payloads), dtype=np.int64, count=len(payloads))
            width = max(8, int(lengths.max()))   # CAN FD frames: up to 64 bytes
            if (lengths == lengths[0]).all():
                raw = np.frombuffer(b"".join(payloads), dtype=np.uint8).reshape(len(payloads), int(lengths[0]))
            else:
                raw = np.frombuffer(b"".join(bytes(p).ljust(width, b"\0") for p in payloads),
                                    dtype=np.uint8).reshape(len(payloads), width)
            data = np.zeros((len(payloads), width), dtype=np.uint8)
            data[:, :raw.shape[1]] = raw
            parts.append((data, lengths, np.asarray(self.stamps[key], dtype=float),
                          np.asarray(self.order[key], dtype=np.int64)))
        if len(parts) == 1:
            return parts[0]
        width = max(p[0].shape[1] for p in parts)
        parts = [(np.pad(d, ((0, 0), (0, width - d.shape[1]))), *rest) for d, *rest in parts]
        cols = [np.concatenate(c) for c in zip(*parts)]
        sort = np.argsort(cols[3], kind="stable")
        return tuple(c[sort] for c in cols)


def _truth_table(messages, sample_dt):
    """Join the truth messages on their unwrapped sample index into one structured array.

    One row per sample index read, in order, and where indices are missing one
    row of NaN (at the first missing index) so that nothing is interpolated
    across the gap: at most 2 n - 1 rows for n distinct indices, however far
    apart a damaged or crafted log puts them (memory bounded by the frames read).
    """
    parts = {name: cols for name, cols in messages.items() if name.startswith("Truth") and "SampleIndex" in cols}
    if not parts:
        return None
    index = {name: unwrap(cols["SampleIndex"].astype(np.int64)) for name, cols in parts.items()}
    read = np.unique(np.concatenate(list(index.values())))
    gap_after = read[np.flatnonzero(np.diff(read) > 1)] + 1
    samples = np.union1d(read, gap_after)
    truth = np.full(samples.size, np.nan, dtype=[(f, np.float64) for f in TRUTH_FIELDS])
    truth["t"] = samples * sample_dt
    for name, cols in parts.items():
        rows = np.searchsorted(samples, index[name])
        for sig, values in cols.items():
            if sig in TRUTH_FIELDS:
                truth[sig][rows] = values
    return truth


def _message_time(cols, loop_time, truth_dt):
    """Simulated time (s) of each frame from its own counter, or None."""
    if "SampleIndex" in cols:
        return unwrap(cols["SampleIndex"].astype(np.int64)) * truth_dt
    for counter in ("PlantCycle", "CycleEcho"):
        if counter in cols:
            return unwrap(cols[counter].astype(np.int64)) * loop_time
    return None


def _provenance(messages):
    """{node: [documents]} and the problems met, from the provenance messages of a log."""
    found, problems = {}, []
    for node, name in PROVENANCE_MESSAGES.items():
        cols = messages.get(name)
        if cols is None:
            continue
        docs, bad = documents(cols["Segment"].astype(np.int64), [int(p) for p in cols["Payload"]])
        if docs:
            found[node] = docs
        problems += [f"{name}: {b}" for b in bad]
    return found, problems


def _timing(provenance, contract, loop_time, truth_dt):
    """Loop time and truth sample interval: given, else the plant's provenance, else the contract's."""
    run = (provenance.get("plant") or [{}])[-1].get("run", {})
    loop_time = loop_time or run.get("loop_time") or contract.loop_time
    if truth_dt is None:
        per = run.get("truth_per_cycle")
        truth_dt = loop_time / per if per else contract.truth_sample_time
    return loop_time, truth_dt


def _cycle_signal(spec):
    """(start bit, mask, bits) of a message's cycle counter (PlantCycle or CycleEcho), or None."""
    for s in spec.message.signals:
        if s.name in ("PlantCycle", "CycleEcho") and s.byte_order == "little_endian":
            return s.start, (1 << s.length) - 1, s.length
    return None


def _unpack(spec, data):
    """Columns of the frames ``data`` (n, length) of one message: vectorised, or cantools frame by frame."""
    layout = Layout(spec.message)
    if layout.vectorised:
        return layout.unpack(data)
    decoded = [spec.message.decode(bytes(r), decode_choices=False) for r in data]
    return {s.name: np.array([d.get(s.name, np.nan) for d in decoded], dtype=float) for s in spec.message.signals}


def decode_frames(table: FrameTable, dbc=None, loop_time=None, truth_dt=None, bitrate=500_000.0,
                  secoc_key=None) -> Decoded:
    """Decode a :class:`FrameTable` with the contract (or another :class:`shiftbench.dbc.Contract`).

    Simulated time is rebuilt with ``loop_time`` and ``truth_dt`` when given, else
    with the plant's own (its provenance in the log), else with the contract's cycle times.
    ``secoc_key``: verify the MACs of the secured PDUs (else they are decoded unverified).
    """
    from ...dbc.busload import spec_bits
    if secoc_key is not None:
        from ...dbc.secoc import announced_sessions, key_id, verify_stream
    c = dbc or default_contract()
    receiver = Receiver(contract_=c)
    messages, unknown, rejected, orders = {}, {}, {}, {}
    stamps_all = []
    bits = 0
    keys = table.keys()
    # the authentic PDUs that travel secured in this log (their bare frames are unsecured), and their secured PDUs
    secured = {}
    for name, specs in c.secured.items():
        present = tuple(s for s in specs if s.frame_id in keys)
        if present:
            secured[c.by_name[name].frame_id] = present

    missing, late, seen = {}, {}, {}

    def _sequence(spec, frames, good, cycle, order):
        """The unwrapped cycle counters of a cyclic message's frames (of the right length) and where they are."""
        if not good.any() or frames.shape[1] < 8:
            return
        raw = (frames[good, :8].copy().view("<u8").reshape(-1) >> np.uint64(cycle[0])) & np.uint64(cycle[1])
        seen[spec.name] = (unwrap(raw.astype(np.int64), cycle[2]), order[good])

    def accept(spec, frames, lengths, stamps, order, reasons, good):
        """E2E-check (in log order) and decode the frames of ``spec`` still ``good``."""
        checker = receiver.checkers.get(spec.name)
        cycle = _cycle_signal(spec) if spec.cycle_time is not None else None
        if cycle is not None:
            _sequence(spec, frames, good, cycle, order)
        last = None
        if checker is not None:   # the Profile 1 state machine runs frame by frame, as on the receiver
            for i in np.flatnonzero(good):
                data = frames[i, :spec.length].tobytes()
                if cycle is not None and crc_ok(data, spec.data_id):
                    # a receiver checks once per cycle: a cycle without this frame was a NONEWDATA check
                    k = (int.from_bytes(data[:8], "little") >> cycle[0]) & cycle[1]
                    for _ in range(min(counter_delta(k, last, cycle[2]) - 1, 14) if last is not None else 0):
                        checker.check(None)
                    last = k
                status = checker.check(data)
                if status not in ACCEPTED:
                    reasons[e2e_reason(status).value] += 1
                    good[i] = False
        if reasons:
            rejected[spec.name] = dict(reasons)
        data = frames[:, :spec.length] if good.all() else frames[good, :spec.length]
        if not len(data):
            return None
        cols = _unpack(spec, data)
        cols["_timestamp"] = stamps[good]
        messages[spec.name] = cols
        orders[spec.name] = order[good]
        return cols

    for key in keys:
        frames, lengths, stamps, order = table.columns(key)
        stamps_all.append(stamps)
        spec = c.by_id.get(key)
        bits += int(frame_bits(lengths).sum()) if spec is None or not spec.fd else \
            int(np.ceil(spec_bits(spec, bitrate, c))) * len(lengths)
        if spec is None:
            unknown[id_name(key)] = len(lengths)
            continue
        if spec.secoc is not None:
            continue                    # below, with its authentic PDU, once the session values are known
        reasons = collections.Counter()
        if key in secured:
            reasons[RejectReason.SECOC_UNSECURED.value] = len(lengths)
            rejected[spec.name] = dict(reasons)
            continue
        good = lengths == spec.length
        if not good.all():
            reasons[RejectReason.DLC.value] = int((~good).sum())
        accept(spec, frames, lengths, stamps, order, reasons, good)
    secured_frames = {}
    timeline = {}
    if secoc_key is not None and secured:
        logged = {s.name: tuple(table.columns(s.frame_id)[i] for i in (0, 3)) for s in c.announcements.values()
                  if s.frame_id in keys}
        timeline, refused = announced_sessions(secoc_key, c, logged)
        for name, reasons in refused.items():
            rejected[name] = dict(collections.Counter(rejected.get(name, {})) + collections.Counter(reasons))
    window = ((_provenance(messages)[0].get("bench") or [{}])[-1].get("secoc") or {}).get("window", 32)
    for key, specs in secured.items():
        inner = c.spec(specs[0].secoc.authentic)
        reasons = collections.Counter(rejected.pop(inner.name, {}))
        for n, sec in enumerate(specs):
            frames, lengths, stamps, order = table.columns(sec.frame_id)
            # frames of a wrong length are rejected below; the columns of the trailer must exist all the same
            frames = np.pad(frames, ((0, 0), (0, max(0, sec.length - frames.shape[1]))))
            sc = sec.secoc
            good = lengths == sec.length
            if not good.all():
                reasons[RejectReason.DLC.value] += int((~good).sum())
            if secoc_key is not None:
                verifier = c.spec(sc.session).sender
                events = verify_stream(secoc_key, sc, frames[good, :sec.length], order[good],
                                       timeline.get(verifier, ()), window)
                for i, reason in zip(np.flatnonzero(good), events):
                    if reason is not None:
                        reasons[reason.value] += 1
                        good[i] = False
            trailer = frames[good, sc.fv_byte:sc.mac_byte + sc.mac_bits // 8]
            messages[sec.name] = {"FreshnessValue": trailer[:, 0].astype(float),
                                  "MAC": np.array([int.from_bytes(bytes(r[1:]), "big") for r in trailer], dtype=float),
                                  "_timestamp": stamps[good]}
            orders[sec.name] = order[good]
            verified = int(good.sum()) if secoc_key is not None else None
            if n == 0:   # the authentic PDU from its first secured PDU (the others carry the same one)
                accept(inner, frames[:, :sc.authentic_length], lengths, stamps, order, reasons, good)
            secured_frames[sec.name] = {"frames": int(len(lengths)), "mac_verified": None if verified is None else True,
                                        "verified": verified,
                                        "failed": None if verified is None else int(len(lengths)) - verified}
        if reasons:
            rejected[inner.name] = dict(reasons)
    # the plant's cycles span the run: its frames from the first to the last, the TCU's answers up to the one before
    plant = [k for name, (k, _) in seen.items() if c.by_name[name].host == "PLANT"]
    cycle_span = None
    if plant:
        first, end = min(int(k.min()) for k in plant), max(int(k.max()) for k in plant)
        cycle_span = (first, end)
        for name, (k, _) in seen.items():
            last = end if c.by_name[name].host == "PLANT" else end - 1
            gaps = int(np.setdiff1d(np.arange(first, last + 1), k).size)
            if gaps:
                missing[name] = gaps
    # late: a plant frame of cycle k logged after the TCU answered k (echoed k), a TCU answer to k logged after
    # the plant moved past k (showed k + 1); the plant-cycle step is on the threshold's side only
    for name, (k, where) in seen.items():
        mine = c.by_name[name].host
        others = [(kk, ww) for n, (kk, ww) in seen.items() if c.by_name[n].host not in (mine, "BENCH")]
        if not others:
            continue
        ks, ws = (np.concatenate(x) for x in zip(*others))
        sort = np.argsort(ws, kind="stable")
        ahead = np.maximum.accumulate(ks[sort])            # the furthest cycle the other party had shown so far
        before = np.searchsorted(ws[sort], where) - 1
        n = int(np.sum((before >= 0) & (ahead[np.maximum(before, 0)] >= k + (mine == "TCU"))))
        if n:
            late[name] = n
    provenance, problems = _provenance(messages)
    loop_time, truth_dt = _timing(provenance, c, loop_time, truth_dt)
    for cols in messages.values():
        t = _message_time(cols, loop_time, truth_dt)
        if t is not None:
            cols["_t"] = t
    truth = _truth_table(messages, truth_dt)
    tcu = None
    if "TcuStatus" in messages:
        st = messages["TcuStatus"]
        tcu = {k: v for k, v in st.items()}
        tcu["t"] = st["_t"]
        for name, cols in messages.items():   # the counter-less status frames of each TCU cycle
            spec = c.by_name[name]
            if spec.sender == "TCU" and spec.group == "Status" and "_t" not in cols:
                i = np.searchsorted(orders["TcuStatus"], orders[name], side="right") - 1
                cols["_t"] = np.where(i >= 0, st["_t"][np.maximum(i, 0)], np.nan)
    missed = 0
    sim_span = 0.0
    if "PlantPressures" in messages:   # the plant frame of every sensor kind
        cyc = unwrap(messages["PlantPressures"]["PlantCycle"].astype(np.int64))
        steps = np.diff(cyc)
        missed = int(np.sum(steps[steps > 1] - 1))
        sim_span = float(cyc.max() - cyc.min()) * loop_time if cyc.size else 0.0
    elif truth is not None:
        sim_span = float(truth["t"][-1] - truth["t"][0])
    elif tcu is not None:
        sim_span = float(np.ptp(tcu["t"]))
    span = 0.0
    if stamps_all:
        allst = np.concatenate(stamps_all)
        span = float(allst.max() - allst.min()) if allst.size else 0.0
    return Decoded(messages, truth, tcu, table.count, unknown, rejected, missed, span,
                   sim_duration_s=sim_span, bits=bits, bitrate=bitrate, skipped=table.skipped,
                   provenance=provenance, provenance_problems=problems, loop_time=loop_time, truth_dt=truth_dt,
                   secured=secured_frames, missing=missing, late=late, cycle_span=cycle_span,
                   sensor_kind=_sensor_kind(messages, c), recording_gaps=_recording_gaps(messages),
                   key_id=None if secoc_key is None else key_id(secoc_key))


def _recording_gaps(messages):
    """Each time the recorder was off the bus: ms, the plant cycles before and after, those not recorded."""
    cols = messages.get("BenchRecordingGap")
    if cols is None:
        return []
    return [{"ms": int(ms), "last_cycle": int(last), "first_cycle": int(first),
             "cycles_not_recorded": max(0, counter_delta(int(first), int(last)) - 1)}
            for last, first, ms in zip(cols["LastCycle"], cols["FirstCycle"], cols["GapMs"])]


def _sensor_kind(messages, c):
    """The one sensor kind all of the log's kind-specific plant frames belong to (None without such frames).

    Read from the frames, not the provenance: a log from before the sensor kinds has pulse-count
    frames and no kind in its SensorParams.
    """
    kinds = None
    for name in messages:
        own = c.by_name[name].sensor_kinds
        if own:
            kinds = set(own) if kinds is None else kinds & set(own)
    return next(iter(kinds)) if kinds and len(kinds) == 1 else None
