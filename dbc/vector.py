"""Vectorised packing and unpacking of many frames of one message at once.

The plant emits ~2,300 truth frames per simulated second and the log tools
decode millions of frames; cantools' per-frame ``encode``/``decode`` (5-20 us
each) would dominate both (the nodes' few hundred control frames go through
the compiled per-frame codec of :mod:`.codec`).  :class:`Layout` precomputes the bit positions of a
message's signals from its cantools definition and packs or unpacks whole
columns with numpy.  It handles little-endian (Intel) integer signals,
including multiplexed ones; :attr:`Layout.vectorised` is False for anything
else (big-endian or float signals of another vehicle's DBC), and callers then
fall back to cantools frame by frame.  Tests check both against cantools.
"""
from __future__ import annotations

import numpy as np

__all__ = ["Layout", "GroupPacker"]


class Layout:
    """Bit layout of one cantools message, for column-wise pack/unpack."""

    def __init__(self, message):
        self.message = message
        self.length = message.length
        self.signals = list(message.signals)
        # one 64-bit word per frame: classic frames (the CAN FD ones of the contract go through cantools)
        self.vectorised = self.length <= 8 and all(s.byte_order == "little_endian" and not s.is_float
                                                   for s in self.signals)
        mux = [s for s in self.signals if s.is_multiplexer]
        self.multiplexer = mux[0].name if mux else None

    def pack(self, columns: dict, n: int | None = None) -> np.ndarray:
        """An (n, length) uint8 array of frames from physical columns (one per signal).

        Values are rounded to the signal's resolution and saturated to its raw
        range; absent signals are 0.  Multiplexed signals are written only in
        rows whose multiplexer selects them.
        """
        if n is None:
            n = len(next(iter(columns.values())))
        word = np.zeros(n, dtype=np.uint64)
        mux = None
        if self.multiplexer is not None and self.multiplexer in columns:
            mux = np.asarray(columns[self.multiplexer]).astype(np.int64)
        for s in self.signals:
            if s.name not in columns:
                continue
            value = np.broadcast_to(np.asarray(columns[s.name], dtype=np.float64), (n,))
            raw = np.rint((value - s.offset) / s.scale)
            lo, hi = (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed else (0, (1 << s.length) - 1)
            raw = np.clip(raw, lo, hi).astype(np.int64) & ((1 << s.length) - 1)
            if s.multiplexer_ids and mux is not None:
                raw = np.where(np.isin(mux, s.multiplexer_ids), raw, 0)
            word |= raw.astype(np.uint64) << np.uint64(s.start)
        return word.astype("<u8").view(np.uint8).reshape(n, 8)[:, :self.length]

    def unpack(self, data: np.ndarray) -> dict:
        """Physical columns (float64) from an (n, length) uint8 array of frames.

        Multiplexed signals are NaN in rows whose multiplexer does not select them.
        """
        data = np.asarray(data, dtype=np.uint8)
        n = data.shape[0]
        padded = np.zeros((n, 8), dtype=np.uint8)
        padded[:, :data.shape[1]] = data
        word = padded.view("<u8").reshape(n)
        out = {}
        raws = {}
        for s in self.signals:
            raw = ((word >> np.uint64(s.start)) & np.uint64((1 << s.length) - 1)).astype(np.int64)
            if s.is_signed:
                raw = np.where(raw >= (1 << (s.length - 1)), raw - (1 << s.length), raw)
            raws[s.name] = raw
            out[s.name] = raw * s.scale + s.offset
        if self.multiplexer is not None:
            mux = raws[self.multiplexer]
            for s in self.signals:
                if s.multiplexer_ids:
                    out[s.name] = np.where(np.isin(mux, s.multiplexer_ids), out[s.name], np.nan)
        return out


class GroupPacker:
    """Packs several little-endian, non-multiplexed messages from one matrix of values in a single pass.

    The truth frames of a plant cycle (seven 4 ms messages, eight energies) are
    all cut from the same truth rows; doing the arithmetic for every signal of
    every message at once keeps it to a handful of numpy calls per cycle.
    ``sources`` names the columns of the matrices :meth:`pack` takes (each signal
    is read from the column of its name); ``wrap_bits`` maps the signals that are
    wrap-around counters to their width (taken modulo 2^bits, not saturated).
    """

    def __init__(self, messages, sources, wrap_bits=None):
        self.messages = list(messages)
        wrap_bits = wrap_bits or {}
        column = {name: i for i, name in enumerate(sources)}
        fields, starts, lengths, scales, offsets, lows, highs, owner = [], [], [], [], [], [], [], []
        for m, message in enumerate(self.messages):
            for s in message.signals:
                if s.byte_order != "little_endian" or s.is_float or s.is_multiplexer or s.multiplexer_ids:
                    raise ValueError(f"{message.name}.{s.name}: GroupPacker needs plain little-endian integer signals")
                if s.name not in column:
                    raise ValueError(f"{message.name}.{s.name}: no source column of that name")
                fields.append(s.name)
                starts.append(s.start)
                lengths.append(s.length)
                scales.append(s.scale)
                offsets.append(s.offset)
                lo, hi = (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed else (0, (1 << s.length) - 1)
                lows.append(lo)
                highs.append(hi)
                owner.append(m)
        self.fields = fields
        from . import packkernel as k
        table = np.zeros((9, len(fields)))
        table[k.TAKE] = [column[f] for f in fields]
        table[k.MODULUS] = [float(1 << wrap_bits[f]) if f in wrap_bits else 0.0 for f in fields]
        table[k.OFFSET], table[k.SCALE], table[k.LOW], table[k.HIGH] = offsets, scales, lows, highs
        table[k.LENGTH], table[k.START], table[k.OWNER] = lengths, starts, owner
        self._table = table
        self._pack_words = k.pack_words
        self.lengths = [m.length for m in self.messages]

    def pack(self, matrix) -> list:
        """For each message, the payload (bytes) of each row of ``matrix`` ((n, len(sources)), physical values).

        Same rules as :meth:`Layout.pack` (rounded to the resolution, saturated to
        the raw range), counters of ``wrap_bits`` modulo their width.
        """
        n = len(matrix)
        words = self._pack_words(np.ascontiguousarray(matrix, dtype=np.float64), self._table, len(self.messages))
        data = bytearray(words.astype("<u8", copy=False).tobytes())   # can.Message keeps bytearray slices as they are
        return [[data[o:o + length] for o in range(8 * n * m, 8 * n * (m + 1), 8)]
                for m, length in enumerate(self.lengths)]
