"""shiftbench request: send a shift request (BenchShiftRequest) to a TCU on the bus.

Listens for the TCU's status (at most --listen s) to continue its request
numbering and to learn the plant cycle, sends the request for --at-cycle
(default: the next cycle; 31, i.e. 0.5 s, when no plant is running yet) and,
when the TCU is answering cycles, waits for it to accept or reject the request.
Exit codes: 0 accepted (or scheduled before the plant started), 1 rejected,
3 no TCU answered.
"""
from __future__ import annotations

import time

from ..running.canbus import add_bus_arguments, bus_config, close_bus, open_bus

BEFORE_START_CYCLE = 31   # 0.5 s at 16 ms: the default shift time of a scenario


def add_arguments(p):
    add_bus_arguments(p)
    p.add_argument("--gear", type=int, default=2, help="target gear (default: %(default)s)")
    p.add_argument("--at-cycle", type=int, metavar="K", help="plant cycle at which the TCU executes the request")
    p.add_argument("--listen", type=float, default=1.0, metavar="SECONDS",
                   help="how long to listen for the TCU's status first (default: %(default)s)")
    p.add_argument("--timeout", type=float, default=2.0, metavar="SECONDS",
                   help="how long to wait for the TCU to accept (default: %(default)s)")


def _status(port, seconds):
    """The last TcuStatus signals heard within ``seconds``, or None."""
    last = None
    deadline = time.monotonic() + seconds
    while True:
        frame = port.recv(max(0.0, deadline - time.monotonic()))
        if frame is None:
            return last
        last = frame.signals
        if time.monotonic() >= deadline:
            return last


def run(args):
    from ...dbc.counters import counter_delta
    from ...dbc.enums import FaultFlag
    from ...errors import PeerLost, UsageError
    from ...port import Port
    from ..running.simulation import send_shift_request
    if args.at_cycle is not None and not 0 <= args.at_cycle <= 0xFFFF:
        raise UsageError(f"--at-cycle {args.at_cycle}: must be a plant cycle 0..65535")
    bus = open_bus(bus_config(args), "request bus")
    try:
        port = Port(bus, ("TcuStatus",))
        status = _status(port, args.listen)
        counter = (int(status["RequestEcho"]) + 1) % 256 if status else 1
        if args.at_cycle is not None:
            at = args.at_cycle
        elif status is not None:
            at = (int(status["CycleEcho"]) + 2) % 65536
        else:
            at = BEFORE_START_CYCLE
        send_shift_request(port, at, counter, args.gear)
        print(f"request: shift to gear {args.gear} at plant cycle {at} (request {counter}) sent", flush=True)
        if status is None:
            print("request: no TCU status on the bus yet: the TCU executes the request when the plant reaches "
                  f"cycle {at}", flush=True)
            return 0
        deadline = time.monotonic() + args.timeout
        while time.monotonic() < deadline:
            status = _status(port, 0.05)
            if status is None or int(status["RequestEcho"]) != counter:
                continue
            if counter_delta(int(status["CycleEcho"]), at) < 0:
                continue
            if int(status["FaultFlags"]) & FaultFlag.RequestRejected:
                print(f"request: the TCU rejected request {counter} (see its output)", flush=True)
                return 1
            print(f"request: the TCU accepted request {counter} at cycle {int(status['CycleEcho'])}", flush=True)
            return 0
        raise PeerLost(f"request: no TCU answered request {counter} within {args.timeout:g} s")
    finally:
        close_bus(bus)
