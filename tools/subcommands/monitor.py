"""shiftbench monitor: a live terminal view of any python-can bus (a textual app; q quits).

Shows the TCU's gear, shift phase and safe state and the last shift request;
speeds, pressures and the quality indicator as sparklines; per message the
frames, the rate, cycle-time violations (gaps over 1.5 times the DBC's
GenMsgCycleTime), E2E failures and, with the run's SecOC key, SecOC failures
(every secured PDU verified on the session values announced on the bus), each
frame decoded and checked by the contract's codec; and the TCU's fault memory
(TcuFaultMemory).  Attaches to any
bus python-can opens, a running bench's hub too (-i remote -c ws://127.0.0.1:54701/).
"""
from __future__ import annotations

from ..running.canbus import add_bus_arguments, bus_config, close_bus, open_bus


def add_arguments(p):
    add_bus_arguments(p)
    p.add_argument("--interval", type=float, default=0.2, metavar="SECONDS",
                   help="redraw this often (default: %(default)s)")
    p.add_argument("--history", type=int, default=120, metavar="N", help="samples per sparkline (default: %(default)s)")
    p.add_argument("--secoc-key", metavar="FILE", help="SecOC key (32 hex digits in FILE): verify the secured PDUs")
    p.add_argument("--secoc-key-env", metavar="NAME", help="SecOC key: 32 hex digits in environment variable NAME")
    p.add_argument("--secoc-window", type=int, default=32, metavar="N",
                   help="the run's SecOC acceptance window ([secoc] window; default: %(default)s)")
    p.add_argument("--window", type=float, default=1.0, metavar="SECONDS",
                   help="the rates are over this much of the frames' time (default: %(default)s)")


def run(args):
    from ...dbc import contract
    from ...errors import UsageError
    from ..running.monitor import BusView, MonitorApp, SecOCCheck
    from ..running.runargs import secoc_key
    for name in ("interval", "window"):
        if not getattr(args, name) > 0:
            raise UsageError(f"--{name} {getattr(args, name):g}: must be > 0 s")
    if args.history < 2:
        raise UsageError(f"--history {args.history}: at least 2 samples")
    if not 1 <= args.secoc_window <= 255:
        raise UsageError(f"--secoc-window {args.secoc_window}: 1..255 frames")
    key = secoc_key(args, bool(args.secoc_key or args.secoc_key_env))
    c = contract()
    view = BusView(c, args.history, args.window, SecOCCheck(key, c, args.secoc_window) if key else None)
    bus = open_bus(bus_config(args), "monitored bus")
    try:
        MonitorApp(bus, view, args.interval).run()
    finally:
        close_bus(bus)
    print(f"monitor: {view.heard} frames heard on {bus.channel_info}, {view.receiver.reject_count()} rejected")
    return 0
