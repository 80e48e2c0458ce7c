"""Shifts, provenance and health of decoded logs: what ``analyze``, ``figures`` and ``demo`` report.

Exit codes of the log commands (documented in docs/logs.md):
0 at least one complete shift (incomplete ones are reported with their
reason); 1 no complete shift in any log (reported as such, not as numbers);
2 the input is not a log (unreadable, unknown format, usage);
3 a log is truncated or corrupt (what was readable is analysed and reported);
4 (``analyze --secoc-key``) secured frames that fail their MAC or freshness,
or a log secured with another key (its fingerprint), whatever the shifts.

Metrics from truth use the plant's own gear ratios (docs/metrics.md): from
the plant's provenance in the log, else measured in the log's truth (w_2/w_1
while each clutch is locked), else Table 4.1's.  A log is never asked for its
file name.
"""
from __future__ import annotations

import collections
import dataclasses
import math
import sys

import numpy as np

from ...plant.params import PlantParams
from .metrics import METRIC_NAMES, log_shifts, tcu_shifts

__all__ = ["shift_rows", "exit_code", "plant_ratios", "run_description", "resets", "EXIT_OK", "EXIT_NO_SHIFT",
           "EXIT_DAMAGED", "EXIT_SECOC", "ROW_KEYS", "write_output", "fault_summary", "secoc_key_check", "EVIDENCE"]

EXIT_OK, EXIT_NO_SHIFT, EXIT_DAMAGED, EXIT_SECOC = 0, 1, 3, 4
#: columns of one shift row: the log, the shift's number in it, complete/reason, then the metrics
ROW_KEYS = ("log", "shift", "complete", "reason", "shift_type", "gears", "off_element", "on_element") + METRIC_NAMES


def _last(decoded, node):
    docs = decoded.provenance.get(node)
    return docs[-1] if docs else None


def plant_ratios(decoded):
    """(R_1, R_2, where from) of the plant that produced the log: provenance, measured truth, or defaults."""
    doc = _last(decoded, "plant")
    if doc is not None:
        p = PlantParams.from_summary(doc["PlantParams"])
        return p.R_1, p.R_2, "provenance"
    default = PlantParams()
    truth = decoded.truth
    if truth is not None:
        ratio = truth["w_2"] / np.where(truth["w_1"] != 0, truth["w_1"], np.nan)
        measured = []
        for lock, fallback in (("lock_1", default.R_1), ("lock_2", default.R_2)):
            sel = (truth[lock] > 0.5) & np.isfinite(ratio)
            measured.append(float(np.median(ratio[sel])) if sel.sum() >= 10 else fallback)
        if measured != [default.R_1, default.R_2]:
            return measured[0], measured[1], "truth"
    return default.R_1, default.R_2, "Table 4.1"


def resets(decoded):
    """(times s, shift indices) of the test-cell resets of a series in a decoded log (``BenchReset``), in order."""
    cols = decoded.messages.get("BenchReset")
    if cols is None:
        return np.zeros(0), np.zeros(0, dtype=int)
    from ...dbc.counters import unwrap
    at = unwrap(cols["AtCycle"].astype(np.int64)) * decoded.loop_time
    order = np.argsort(at, kind="stable")
    return at[order], cols["ShiftIndex"].astype(int)[order]


def run_description(decoded) -> dict | None:
    """What produced the log, from its provenance: version, scenario, fill-time error, each node's sets."""
    if not decoded.provenance:
        return None
    bench, plant, tcu = (_last(decoded, n) for n in ("bench", "plant", "tcu"))
    out = {"shiftbench": next(d["shiftbench"] for d in (bench, plant, tcu) if d is not None)}
    if bench is not None:
        out["scenario"] = bench.get("scenario")
        out["fill_time_error"] = bench.get("fill_time_error")
    if plant is not None and tcu is not None and out.get("fill_time_error") is None:
        from ...tcu.calibration import Calibration
        true = PlantParams.from_summary(plant["PlantParams"]).dt_c2
        out["fill_time_error"] = round(true - Calibration.from_summary(tcu["Calibration"]).fill_time, 12)
    out.update({node: docs[-1] for node, docs in decoded.provenance.items()})
    return out


def shift_rows(decoded, log_name):
    """One dict per shift found in a decoded log (keys :data:`ROW_KEYS`; metrics absent if incomplete).

    A log without truth frames is reported from its TCU-side frames (the
    request, the phases, the TCU's own shift time) with the reason the metrics
    are missing; a log without any shift start gives one row with ``complete``
    False and the reason, so that every log appears in a comparison.
    """
    if decoded.truth is None:
        if decoded.tcu is not None:
            return [{"log": log_name, "shift": i, "complete": False,
                     "reason": "no truth frames: the metrics need the plant's truth (a_v, lock states, speeds)",
                     "tcu": s} for i, s in enumerate(tcu_shifts(decoded.tcu), 1)] or [
                {"log": log_name, "shift": None, "complete": False,
                 "reason": "no truth frames, and the TCU status shows no shift"}]
        why = "no shift found: the log has no truth frames" if decoded.frames else "no shift found: the log is empty"
        return [{"log": log_name, "shift": None, "complete": False, "reason": why}]
    R_1, R_2, _ = plant_ratios(decoded)
    pairs = shift_pairs(decoded)
    shifts = log_shifts(decoded.truth, R_1, R_2, decoded.tcu, resets(decoded)[0],
                        pair_ratios=None if pairs is None else lambda t_cmd: pairs(t_cmd)[1])
    if not shifts:
        return [{"log": log_name, "shift": None, "complete": False, "reason": "no shift found in the log"}]
    rows = []
    for i, m in enumerate(shifts, 1):
        row = {"log": log_name, "shift": i, "complete": m["complete"], "reason": m.get("reason"),
               "shift_type": m.get("shift_type")}
        if pairs is not None and m["complete"]:
            (low, (off, on)), _ = pairs(m["t_cmd"])
            down = m["shift_type"].endswith("down")
            row.update(gears=f"{low + 1}-{low}" if down else f"{low}-{low + 1}",
                       off_element=on if down else off, on_element=off if down else on)
        row.update({k: _clean(m[k]) for k in METRIC_NAMES if k in m})
        rows.append(row)
    return rows


def plant_gearbox(decoded):
    """The plant's gearbox from its provenance (a gearbox file's run), else None (the two-speed of PlantParams)."""
    doc = _last(decoded, "plant")
    if doc is None or "Gearbox" not in doc:
        return None
    from ...gearbox import Gearbox
    return Gearbox.from_summary(doc["Gearbox"])


def shift_pairs(decoded):
    """``pairs(t_cmd)`` -> ((g, (slot-1 element, slot-2 element)), (R_g, R_g+1)) of the shift requested at
    ``t_cmd``, from ``TruthGearbox``: the pair in the plant's slots at the first frame from t_cmd on with no
    gear engaged (the speed phase), else at t_cmd; None for a log without the frame."""
    cols = decoded.messages.get("TruthGearbox")
    if cols is None or not len(cols["ActivePair"]):
        return None
    gearbox = plant_gearbox(decoded)
    if gearbox is None:
        p = PlantParams.from_summary(doc["PlantParams"]) if (doc := _last(decoded, "plant")) else PlantParams()
        gearbox = p.gearbox()
    pair = np.asarray(cols["ActivePair"]).astype(int)
    # a frame naming no pair of this gearbox (corrupt, forged, another gearbox's) says nothing of the shift
    known = (pair >= 1) & (pair <= gearbox.top - 1)
    if not known.any():
        return None
    t, pair = np.asarray(cols["_t"], dtype=float)[known], pair[known]
    gear = np.asarray(cols["Gear"]).astype(int)[known]
    names = sorted(e.name for e in gearbox.elements)
    slots = (np.asarray(cols["Slot1Element"]).astype(int)[known], np.asarray(cols["Slot2Element"]).astype(int)[known])

    def pairs(t_cmd):
        later = np.flatnonzero((t >= t_cmd - 1e-9) & (gear == 0) & (pair > 0))
        i = later[0] if later.size else max(0, int(np.searchsorted(t, t_cmd + 1e-9)) - 1)
        g = int(pair[i])
        elements = tuple(names[k - 1] if 0 < k <= len(names) else "?" for k in (slots[0][i], slots[1][i]))
        return (g, elements), (gearbox.ratio(g), gearbox.ratio(g + 1))
    return pairs


def _clean(x):
    """JSON has no NaN: a window without samples is None."""
    return None if isinstance(x, float) and math.isnan(x) else x


def write_output(command, log, decoded, write):
    """Run ``write()`` (plot, export: returns what it wrote) for a decoded log; the exit code.

    A damaged log (:attr:`Decoded.damage`) is said so and exits 3 (EXIT_DAMAGED),
    also when ``write`` then finds nothing to draw or export: what is missing is
    what the damage cost, so each class of bad input has one exit code in
    ``analyze``, ``plot`` and ``export``.
    """
    from ...errors import LogError, UsageError
    if decoded.damage:
        print(f"shiftbench {command}: {log}: {decoded.damage}")
    try:
        print(write())
    except (LogError, UsageError) as exc:
        if not decoded.damage:
            raise
        print(f"shiftbench {command}: error: {exc}", file=sys.stderr)
    return EXIT_DAMAGED if decoded.damage else EXIT_OK


def exit_code(rows, decoded_logs):
    if any(d.damage for d in decoded_logs):
        return EXIT_DAMAGED
    if any(s["failed"] for d in decoded_logs for s in d.secured.values()) or \
            any(not secoc_key_check(d).get("match", True) for d in decoded_logs):
        return EXIT_SECOC
    return EXIT_OK if any(r["complete"] for r in rows) else EXIT_NO_SHIFT


def secoc_key_check(decoded) -> dict:
    """The SecOC key of a log against the one it was verified with: ``{"log": [fingerprints in its
    provenance], "given": fingerprint, "match": bool}``; empty without a given key or a fingerprint."""
    logged = sorted({doc["secoc"]["key_id"] for docs in decoded.provenance.values() for doc in docs
                     if isinstance(doc.get("secoc"), dict) and "key_id" in doc["secoc"]})
    if decoded.key_id is None or not logged:
        return {}
    return {"log": logged, "given": decoded.key_id, "match": logged == [decoded.key_id]}


#: what in a log shows each kind of injected fault on the message it hit: frames missing from the
#: message's cycle sequence, frames that came after a later cycle's, or the checks' reject reasons
EVIDENCE = {
    "Drop": ("missing",),
    "Blocked": ("missing",),
    "Delay": ("late",),
    "Duplicate": ("e2e_repeated", "secoc_freshness"),
    "Flip": ("e2e_wrongcrc", "out_of_range", "wrong_dlc", "secoc_mac", "secoc_freshness"),
    "Freeze": ("e2e_repeated", "secoc_mac"),
    "Forge": ("secoc_mac", "secoc_freshness", "secoc_unsecured"),
    "Replay": ("secoc_mac", "secoc_freshness", "secoc_unsecured", "e2e_wrongsequence"),
    "Babble": ("unknown_id",),
}


def fault_summary(decoded, contract=None) -> dict:
    """What a log says of faults: injected (its FaultInjection frames) against detected (what the log shows).

    Returns ``{"injected": [row], "rejects": {message: {reason: n}}, "missing": {..}, "late": {..},
    "fault_memory": [entry], "safe_states": {name: first cycle}, "plant_commands": {...}, "secoc": {...}}``;
    each injected row is (kind, host, message, frames, detected, evidence): ``detected`` the frames of
    that message the log shows with the evidence of that kind (:data:`EVIDENCE`).  Forged and replayed
    frames with a correct E2E CRC are evidence only for SecOC (verified with the key): without it the
    contract cannot tell them from the sender's.
    """
    from ...dbc.counters import counter_delta, unwrap
    from ...dbc.enums import FaultHost, FaultKind, SafeState
    from ...dbc.spec import contract as default_contract
    from ...plant.failsafe import Outages
    from ...tcu.safety import describe_code
    from ..faults.layer import annotations
    c = contract or default_contract()
    names = {s.frame_id: s.name for s in c.messages}
    authentic = {s.frame_id: s.secoc.authentic for specs in c.secured.values() for s in specs}

    def message(fid):
        return authentic.get(fid, names.get(fid, f"0x{fid:03X}"))

    evidence = {}
    for name, reasons in decoded.rejected.items():
        evidence[name] = dict(reasons)
    for key, n in decoded.unknown_ids.items():
        evidence.setdefault(key, {})["unknown_id"] = n
    for name, n in decoded.missing.items():
        evidence.setdefault(name, {})["missing"] = n
    for name, n in decoded.late.items():
        evidence.setdefault(name, {})["late"] = n
    injected, beyond = collections.Counter(), collections.Counter()
    span = decoded.cycle_span
    for kind, host, fid, cycle, count, detail in annotations(decoded):
        key = (FaultKind(kind).name, FaultHost(host).name, fid)
        injected[key] += count
        if span is not None and FaultKind(kind) in (FaultKind.Drop, FaultKind.Blocked, FaultKind.Delay):
            # a frame lost (or held back) at the end of the log: no later frame shows it missing (late)
            k = span[0] + counter_delta(cycle, span[0] % 65536) + (detail if FaultKind(kind) == FaultKind.Delay else 0)
            last = span[1] if c.by_id.get(fid) is None or c.by_id[fid].host == "PLANT" else span[1] - 1
            beyond[key] += count * (k > last)
    rows = []
    for (kind, host, fid), n in sorted(injected.items()):
        name = message(fid) if fid in names else f"0x{fid:03X}"
        shown = {r: v for r, v in evidence.get(name, {}).items() if r in EVIDENCE.get(kind, ())}
        rows.append({"kind": kind, "host": host, "message": name, "frames": n,
                     "after_end": beyond[(kind, host, fid)], "detected": sum(shown.values()), "evidence": shown})
    memory = {}
    cols = decoded.messages.get("TcuFaultMemory")
    if cols is not None:
        for i in range(len(cols["Code"])):
            code = int(cols["Code"][i])
            memory[code] = {"code": f"0x{code:04X}", "what": describe_code(code, names), "count": int(cols["Count"][i]),
                            "first_cycle": int(cols["FirstCycle"][i]), "last_cycle": int(cols["LastCycle"][i]),
                            "active": bool(cols["Active"][i])}
    safe = {}
    if decoded.tcu is not None and "SafeState" in decoded.tcu:
        states, cycles = decoded.tcu["SafeState"].astype(int), decoded.tcu["CycleEcho"].astype(int)
        for value in np.unique(states):
            if value:
                safe[SafeState(int(value)).name] = int(cycles[np.argmax(states == value)])
    watch = {}
    cols = decoded.messages.get("PlantCommandState")
    if cols is not None:   # the plant's own count (failsafe.Outages) of the changes it logged
        cycles = unwrap(cols["PlantCycle"].astype(np.int64))
        end = decoded.cycle_span[1] if decoded.cycle_span is not None else int(cycles[-1]) + 1
        watch = dataclasses.asdict(Outages.from_changes(zip(cycles.tolist(), cols["State"].astype(int)), end))
    return {"injected": rows, "rejects": {k: dict(v) for k, v in decoded.rejected.items()},
            "unknown_ids": dict(decoded.unknown_ids), "missing": dict(decoded.missing), "late": dict(decoded.late),
            "fault_memory": list(memory.values()), "safe_states": safe, "plant_commands": watch,
            "secoc": dict(decoded.secured), "secoc_key": secoc_key_check(decoded)}
