"""Provenance on the bus: a JSON document cut into the segments of ``BenchProvenance``,
``PlantProvenance`` and ``TcuProvenance``.

Each node describes what it runs with once at the start of a run (the bench
its scenario, the plant its physical and sensor parameters, the TCU its
calibration and strategy), so that a log copied alone still says what produced
it.  The document is compact JSON compressed with zlib; segment i carries bytes
6i..6i+5 (the last one zero-padded).  zlib's stream end and Adler-32 checksum
tell a complete, intact document from a cut or corrupted one, so no length or
CRC field is needed, and a segment index of 0 after others starts a new
document (a node restarted, or a log of several runs).

Why not ISO 15765-2 (can-isotp): ISO-TP is point to point, and a sender of a
multi-frame message waits for the receiver's flow-control frame.  Provenance is
a broadcast that must be recoverable from a passive log (a ``candump``, a copy
converted to another format), with nobody on the bus obliged to answer; these
frames carry their own order and need no handshake.
"""
from __future__ import annotations

import json
import zlib

__all__ = ["SEGMENT_BYTES", "PROVENANCE_MESSAGES", "segments", "documents"]

SEGMENT_BYTES = 6
#: provenance message of each node
PROVENANCE_MESSAGES = {"bench": "BenchProvenance", "plant": "PlantProvenance", "tcu": "TcuProvenance"}


def segments(document: dict) -> list[dict]:
    """The signals of each frame carrying ``document`` (JSON-serialisable), in order."""
    data = zlib.compress(json.dumps(document, sort_keys=True, separators=(",", ":")).encode(), 9)
    if len(data) > SEGMENT_BYTES * 65536:
        raise ValueError(f"provenance document of {len(data)} compressed bytes does not fit 65536 segments")
    return [{"Segment": i, "Payload": int.from_bytes(data[o:o + SEGMENT_BYTES].ljust(SEGMENT_BYTES, b"\0"), "little")}
            for i, o in enumerate(range(0, len(data), SEGMENT_BYTES))]


def documents(indices, payloads) -> tuple[list[dict], list[str]]:
    """The documents carried by a sequence of segments (index, 48-bit payload) in log order.

    Returns (documents, problems): a document whose segments are missing, out of
    order or corrupted is left out and described in ``problems``.
    """
    docs, problems = [], []
    run = []

    def close():
        if not run:
            return
        if [i for i, _ in run] != list(range(len(run))):
            problems.append(f"provenance segments out of order or missing ({len(run)} received)")
            return
        data = b"".join(int(p).to_bytes(SEGMENT_BYTES, "little") for _, p in run)
        z = zlib.decompressobj()
        try:
            text = z.decompress(data)
            if not z.eof:
                problems.append(f"provenance document cut off after {len(run)} segments")
                return
            docs.append(json.loads(text))
        except (zlib.error, ValueError) as exc:
            problems.append(f"provenance document corrupt ({exc})")

    for index, payload in zip(indices, payloads):
        index = int(index)
        if index == 0:
            close()
            run = []
        run.append((index, payload))
    close()
    return docs, problems
