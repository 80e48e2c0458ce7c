"""The terminal report of analysed logs: one row per shift, then provenance and health per log.

Used by ``analyze`` and ``demo`` (the figures write their own ``index.md``).
"""
from __future__ import annotations

import sys

__all__ = ["print_table", "health_line", "recording_gaps", "provenance_line", "tcu_line", "fault_lines", "COLUMNS"]

# terminal table: (row key, header, format)
COLUMNS = (
    ("shift", "#", "{}"), ("t_cmd", "t_cmd s", "{:.3f}"), ("shift_time_s", "shift s", "{:.3f}"),
    ("speed_phase_s", "speed ph s", "{:.3f}"), ("a_pre", "a_pre", "{:.3f}"), ("a_post", "a_post", "{:.3f}"),
    ("torque_phase_dip_ratio", "dip", "{:.3f}"), ("overshoot_ratio", "overshoot", "{:.3f}"),
    ("peak_jerk", "jerk m/s3", "{:.1f}"), ("clutch_energy_1_j", "E_c1 J", "{:.1f}"),
    ("clutch_energy_2_j", "E_c2 J", "{:.1f}"), ("engine_flare_rpm", "flare rpm", "{:.1f}"),
    ("sync_error_rpm", "sync rpm", "{:.1f}"), ("shift_type", "type", "{}"), ("gears", "gears", "{}"),
)


def _cell(row, key, fmt):
    value = row.get(key)
    return "-" if value is None else fmt.format(value)


def print_table(rows, health, out=None, provenance=None, faults=None):
    """The terminal table of shift rows, then per log its provenance, health and fault lines."""
    out = out or sys.stdout
    header = ["log"] + [h for _, h, _ in COLUMNS]
    body = []
    for r in rows:
        if r["complete"]:
            body.append([r["log"]] + [_cell(r, k, f) for k, _, f in COLUMNS])
        else:
            body.append([r["log"], _cell(r, "shift", "{}"), f"incomplete: {r['reason']}"])
    widths = [max(len(x[i]) for x in [header] + [b for b in body if len(b) > i and len(b) == len(header)])
              for i in range(len(header))]
    print("  ".join(h.rjust(w) if i else h.ljust(w) for i, (h, w) in enumerate(zip(header, widths))), file=out)
    for b in body:
        if len(b) == len(header):
            print("  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(b, widths))), file=out)
        else:
            print(f"{b[0].ljust(widths[0])}  {b[1].rjust(widths[1])}  {b[2]}", file=out)
    for r in rows:
        if r.get("tcu"):
            print(tcu_line(r), file=out)
    for log, h in health.items():
        if provenance is not None:
            print(provenance_line(log, provenance.get(log)), file=out)
        print(health_line(log, h), file=out)
        for line in fault_lines(log, (faults or {}).get(log)):
            print(line, file=out)


def fault_lines(log, f):
    """Injected against detected faults, the TCU's fault memory and safe states, the plant's command watchdog."""
    if not f:
        return []
    lines = []
    for r in f["injected"]:
        how = ", ".join(f"{n} {reason}" for reason, n in r["evidence"].items()) or "nothing in the log"
        end = f", {r['after_end']} after the log's last cycle" if r["after_end"] else ""
        lines.append(f"{log}: injected {r['frames']} {r['kind'].lower()} on {r['message']} ({r['host'].lower()}{end}) "
                     f"-> detected {r['detected']} ({how})")
    for e in f["fault_memory"]:
        lines.append(f"{log}: TCU fault memory {e['code']} {e['what']}: {e['count']}x, cycles {e['first_cycle']}-"
                     f"{e['last_cycle']}, {'active' if e['active'] else 'healed'}")
    if f["safe_states"]:
        lines.append(f"{log}: TCU safe states " + ", ".join(f"{k} from cycle {v}" for k, v in f["safe_states"].items()))
    if f["plant_commands"]:
        from ...plant.failsafe import Outages
        lines.append(f"{log}: plant: {Outages(**f['plant_commands']).text()}")
    key = f.get("secoc_key") or {}
    if key and not key["match"]:
        lines.append(f"{log}: secured with the SecOC key {', '.join(key['log'])} (its provenance), not with "
                     f"--secoc-key's {key['given']}: a wrong key fails every MAC")
    for name, s in f["secoc"].items():
        state = "MACs not verified (no key: analyze --secoc-key)" if s["mac_verified"] is None else \
            f"{s['verified']} verified, {s['failed']} failed (MAC or freshness)"
        lines.append(f"{log}: {s['frames']} {name} frames, {state}")
    return lines


def tcu_line(row):
    """What the TCU status frames show of a shift in a log without truth."""
    s = row["tcu"]
    def at(key):
        return "-" if s.get(key) is None else f"{s[key]:.3f}"
    took = "-" if s["tcu_shift_time_s"] is None else f"{s['tcu_shift_time_s']:.3f} s"
    return (f"{row['log']} shift {row['shift']} (TcuStatus): request {at('t_cmd')} s, triggers "
            f"{at('t_trigger_1')}/{at('t_trigger_2')}/{at('t_trigger_3')} s, speed phase {at('t_speed')} s, "
            f"{s['outcome']} {at('t_done') if s['outcome'] == 'done' else at('t_fault')} s, TCU shift time {took}")


def provenance_line(log, description):
    if description is None:
        return f"{log}: no provenance in the log (an older or foreign log)"
    parts = [f"shiftbench {description['shiftbench']}"]
    sc = description.get("scenario")
    if sc:
        parts.append(f"{sc['strategy']}/{sc['quality']}/{sc['estimator']}")
    if description.get("fill_time_error") is not None:
        parts.append(f"fill-time error {description['fill_time_error']:+.3g} s")
    for node, key in (("plant", "PlantParams"), ("plant", "SensorParams"), ("tcu", "Calibration")):
        doc = description.get(node)
        if doc is not None:
            changed = doc[key]["set"]
            parts.append(f"{key} {doc[key]['sha256'][:10]}" + (f" ({', '.join(f'{k}={v}' for k, v in changed.items())})"
                                                              if changed else " (defaults)"))
    return f"{log}: " + ", ".join(parts)


def health_line(log, h):
    e2e = sum(h["e2e_errors"].values())
    unknown = sum(h["unknown_ids"].values())
    def pct(x):
        return "-" if x is None else f"{100 * x:.1f} %"
    kind = f"{h['sensor_kind']} sensors" if h["sensor_kind"] else "no speed-sensor frames"
    line = (f"{log}: {h['frames']} frames ({kind}), {unknown} unknown-ID frames ({len(h['unknown_ids'])} IDs), "
            f"{e2e} E2E errors, {h['missed_cycles']} missed cycles, bus load {pct(h['bus_load_sim'])} "
            f"of simulated time ({pct(h['bus_load_wall'])} of the {h['log_duration_s']:.2f} s wall time)")
    if h["recording_gaps"]:
        line += "; " + recording_gaps(h["recording_gaps"])
    if h["damage"]:
        line += f"; {h['damage']}"
    return line


def recording_gaps(gaps):
    """The recorder off the bus and back: how often, how long, the plant cycles it did not record."""
    each = ", ".join(f"{g['ms']} ms" for g in gaps)
    return (f"recorder off the bus and back {len(gaps)}x ({each}), "
            f"{sum(g['cycles_not_recorded'] for g in gaps)} plant cycles not recorded")
