"""shiftbench diag: a UDS tester (udsoncan over ISO-TP) for the TCU of a bench, or any UDS server on a bus.

Talks ISO 14229 over ISO 15765-2 on the request/response IDs of the identifier file
(0x7E1 -> 0x7E9; docs/diagnostics.md): read identifiers, write calibration cells, read
and clear the fault memory with its freeze frames, run routines, change the session,
reset.  --extended enters the extended session first, --unlock (extended session and
SecurityAccess) too; writing cells and routines need --unlock.  A running bench is
reached through its hub (--interface remote --channel ws://127.0.0.1:PORT/).  No
response, or a negative one (its NRC named), is one line and exit code 2.
"""
from __future__ import annotations

from ..running.canbus import add_bus_arguments, bus_config, close_bus, open_bus


def _number(text):
    return int(text, 0)


def add_arguments(p):
    add_bus_arguments(p)
    p.add_argument("--identifiers", metavar="FILE", help="identifier file (default: the installed diagnostics.toml)")
    p.add_argument("--secret", help="SecurityAccess secret (default: the identifier file's)")
    p.add_argument("--timeout", type=float, default=2.0, metavar="SECONDS",
                   help="how long to wait for each response (default: %(default)s)")
    p.add_argument("--extended", action="store_true", help="enter the extended diagnostic session first")
    p.add_argument("--unlock", action="store_true", help="extended session and SecurityAccess first")
    service = p.add_subparsers(dest="service", metavar="SERVICE", required=True)
    service.add_parser("list", help="the identifiers and routines (no bus)")
    s = service.add_parser("session", help="DiagnosticSessionControl")
    s.add_argument("session", choices=("default", "extended"))
    service.add_parser("tester-present", help="TesterPresent")
    service.add_parser("unlock", help="SecurityAccess (the extended session first)")
    s = service.add_parser("read", help="ReadDataByIdentifier")
    s.add_argument("dids", nargs="+", metavar="DID", help="identifier names or numbers (0xF188)")
    s = service.add_parser("write", help="WriteDataByIdentifier (a calibration cell; needs --unlock)")
    s.add_argument("did", metavar="DID")
    s.add_argument("value", type=float)
    s = service.add_parser("dtc", help="ReadDTCInformation: the fault memory and its freeze frames")
    s.add_argument("--mask", type=_number, default=0xFF, help="status mask (default: 0xFF, every DTC)")
    s.add_argument("--freeze", action="store_true", help="also each DTC's freeze frame")
    s = service.add_parser("clear", help="ClearDiagnosticInformation")
    s.add_argument("dtc", nargs="?", type=_number, default=0xFFFFFF, help="one DTC (default: 0xFFFFFF, all)")
    s = service.add_parser("routine", help="RoutineControl (needs --unlock)")
    s.add_argument("routine", metavar="ROUTINE", help="routine name or number (ResetAdaptation, TestShift)")
    s.add_argument("--gear", type=int, help="TestShift: the target gear")
    s.add_argument("--results", action="store_true", help="request the routine's results instead of starting it")
    s = service.add_parser("reset", help="ECUReset")
    s.add_argument("kind", choices=("hard", "soft"), nargs="?", default="hard")


def _did(ids, text):
    from ...errors import UsageError
    try:
        did = ids.by_name(text).id if not text[:1].isdigit() else int(text, 0)
    except (KeyError, ValueError):
        raise UsageError(f"unknown identifier {text!r} (shiftbench diag list names them)") from None
    if did not in ids.dids:
        raise UsageError(f"unknown identifier 0x{did:04X} (shiftbench diag list names them)")
    return did


def _show(ids, did, value):
    from ...dbc.enums import ShiftPhase
    d = ids.dids[did]
    shown = f"{value:.6g}" if isinstance(value, float) else value
    if d.name == "ShiftPhase" and value in iter(ShiftPhase):
        shown = f"{value} ({ShiftPhase(value).name})"
    return f"{d.name} (0x{did:04X}) = {shown}" + (f" {d.unit}" if d.unit else "")


def _list(ids):
    for did, d in ids.dids.items():
        print(f"0x{did:04X} {d.name:24s} {d.format:6s} {d.unit:10s} {'writable cell ' + d.cell if d.cell else ''}")
    for rid, r in ids.routines.items():
        print(f"routine 0x{rid:04X} {r.name}")


def _status_words(status):
    bits = (("test_failed", "testFailed"), ("test_failed_this_operation_cycle", "thisCycle"),
            ("pending", "pending"), ("confirmed", "confirmed"), ("test_failed_since_last_clear", "sinceClear"))
    return " ".join(word for attr, word in bits if getattr(status, attr))


def _service(client, ids, args):
    from udsoncan import services

    from ...dbc.spec import contract
    from ...errors import UsageError
    from ...tcu.safety import describe_code
    if args.extended or args.unlock or args.service == "unlock":
        client.change_session(services.DiagnosticSessionControl.Session.extendedDiagnosticSession)
    if args.unlock or args.service == "unlock":
        client.unlock_security_access(ids.security_level)
    if args.service == "session":
        client.change_session({"default": 1, "extended": 3}[args.session])
        print(f"session {args.session}")
    elif args.service == "tester-present":
        client.tester_present()
        print("tester present: answered")
    elif args.service == "unlock":
        print(f"security level {ids.security_level} unlocked")
    elif args.service == "read":
        dids = [_did(ids, text) for text in args.dids]
        values = client.read_data_by_identifier(dids).service_data.values
        for did in dids:
            print(_show(ids, did, values[did]))
    elif args.service == "write":
        did = _did(ids, args.did)
        client.write_data_by_identifier(did, args.value)
        print(_show(ids, did, client.read_data_by_identifier(did).service_data.values[did]))
    elif args.service == "dtc":
        names = {s.frame_id: s.name for s in contract().messages}
        dtcs = client.get_dtc_by_status_mask(args.mask).service_data.dtcs
        print(f"{len(dtcs)} DTCs")
        for dtc in dtcs:
            print(f"0x{dtc.id:06X} {describe_code(dtc.id >> 8, names)}: {_status_words(dtc.status)}")
            if args.freeze:
                snap = client.get_dtc_snapshot_by_dtc_number(dtc.id, ids.freeze_record).service_data.dtcs[0]
                for s in snap.snapshots:
                    print("    " + _show(ids, s.did, s.data))
    elif args.service == "clear":
        client.clear_dtc(args.dtc)
        print("fault memory cleared" if args.dtc == 0xFFFFFF else f"DTC 0x{args.dtc:06X} cleared")
    elif args.service == "routine":
        try:
            rid = ids.routine(args.routine).id if not args.routine[:1].isdigit() else int(args.routine, 0)
        except (StopIteration, ValueError):
            raise UsageError(f"unknown routine {args.routine!r} (shiftbench diag list names them)") from None
        if args.results:
            data = client.get_routine_result(rid).service_data.routine_status_record
            print(f"routine 0x{rid:04X}: {_show(ids, ids.by_name('ShiftPhase').id, data[0])}, "
                  f"{_show(ids, ids.by_name('Gear').id, data[1])}" if len(data) == 2 else data.hex())
        else:
            client.start_routine(rid, bytes([args.gear]) if args.gear is not None else None)
            print(f"routine 0x{rid:04X} started")
    elif args.service == "reset":
        client.ecu_reset({"hard": 1, "soft": 3}[args.kind])
        print(f"ECU reset ({args.kind})")


def run(args):
    import logging

    from ...dbc.diagnostics import identifiers, load
    from ..running.tester import open_tester, tester_errors
    ids = load(args.identifiers) if args.identifiers else identifiers()
    if args.secret is not None:
        ids = ids.with_secret(args.secret)
    if args.service == "list":
        _list(ids)
        return 0
    logging.getLogger("UdsClient").setLevel(logging.CRITICAL)   # its failures are said once, in the error line
    config = bus_config(args)
    if not config.get("can_filters"):   # a hub forwards the tester only the responses
        config["can_filters"] = [{"can_id": ids.response, "can_mask": 0x7FF, "extended": False}]
    bus = open_bus(config, "tester bus")
    try:
        with tester_errors(), open_tester(bus, ids, args.timeout) as client:
            _service(client, ids, args)
    finally:
        close_bus(bus)
    return 0
