"""The live view of a bus: what the TCU is doing, the signals as sparklines, each message's health, the fault memory.

:class:`BusView` takes the frames of any python-can bus and keeps what the
monitor shows; every frame is decoded and checked by the contract's
:class:`~shiftbench.dbc.codec.Receiver` (E2E Profile 1 failures are its reject
counts).  Times are the frames' timestamps (the transport's receive stamps, or
the sender's on a bus that keeps them), so rates and cycle-time violations say
what the bus carried, not when the monitor got round to reading it: a message's
rate is its frames per second over the last ``window`` s of its timestamps; a
cycle-time violation is a gap between two frames of a cyclic message longer
than :data:`VIOLATION` times its ``GenMsgCycleTime``.  With the SecOC key,
:class:`SecOCCheck` verifies every secured PDU as its verifier does, on the
session values announced on the bus (without it the SecOC column is empty: no
MAC can be checked).  :class:`MonitorApp` is the
``textual`` app over a :class:`BusView`, draining the bus every ``interval`` s.
"""
from __future__ import annotations

import collections

import numpy as np
from textual.app import App, ComposeResult
from textual.containers import Horizontal, Vertical
from textual.widgets import DataTable, Footer, Header, Sparkline, Static

from ...dbc.codec import Receiver
from ...dbc.enums import RejectReason

__all__ = ["BusView", "SecOCCheck", "MonitorApp", "SPARKLINES", "VIOLATION"]

#: a gap between two frames of a cyclic message longer than this many cycle times is a violation
VIOLATION = 1.5
#: the live signals: (label, message, signal, unit); a line shows once its message is heard
SPARKLINES = (
    ("engine speed", "EcmEngineStatus", "EngineSpeed", "rad/s"),
    ("input shaft w_1 (truth)", "TruthSpeeds1", "w_1", "rad/s"),
    ("output shaft w_2 (truth)", "TruthSpeeds1", "w_2", "rad/s"),
    ("input shaft (sensor)", "PlantSpeeds", "SpeedInputShaft", "rad/s"),
    ("output shaft (sensor)", "PlantSpeeds", "SpeedOutputShaft", "rad/s"),
    ("desired w_2d", "TcuStatus", "w_2d", "rad/s"),
    ("command P_d1", "TcuPressureCmd", "P_d1", "kPa"),
    ("command P_d2", "TcuPressureCmd", "P_d2", "kPa"),
    ("pressure P_c1", "PlantPressures", "PressureC1", "kPa"),
    ("pressure P_c2", "PlantPressures", "PressureC2", "kPa"),
    ("quality (acceleration)", "TcuControl", "QualityAccel", "rad/s^2"),
    ("quality (torque)", "TcuControl", "QualityTorque", "N m"),
)


class SecOCCheck:
    """A passive SecOC verifier of every secured PDU on the bus (``key``: the run's; ``window``: its acceptance
    window, ``SecOCParams.window``).

    The session value of each verifier is the one it announced last as :func:`~shiftbench.dbc.secoc.
    announced_sessions` takes a log's announcements (recomputed on each new announcement: a few a run); each
    secured frame is checked with :func:`~shiftbench.dbc.secoc.verify` at the PDU's last accepted counter, which
    a new session value restarts at 0, as on the verifier.  Failures are counted per secured PDU.
    """

    def __init__(self, key: bytes, contract, window: int = 32):
        from cryptography.hazmat.primitives.ciphers import algorithms
        from cryptography.hazmat.primitives.cmac import CMAC
        self.key, self.contract, self.window = key, contract, window
        self.template = CMAC(algorithms.AES(key))
        self.secured = {s.frame_id: s for specs in contract.secured.values() for s in specs}
        self.announcing = {s.frame_id: s for s in contract.announcements.values()}
        self._announced = {}    # announcement name -> ([frame bytes], [positions])
        self._sessions = {}     # node -> its session value now (None: none verified yet)
        self._state = {}        # secured PDU name -> (session value, last accepted counter)
        self._position = 0
        self.failures = collections.Counter()   # secured PDU name -> frames that did not verify

    def add(self, msg):
        """Take one frame of the bus (all of them: the positions order announcements and secured frames)."""
        from ...dbc.secoc import announced_sessions, verify
        self._position += 1
        if msg.is_extended_id:
            return
        announcement = self.announcing.get(msg.arbitration_id)
        if announcement is not None and len(msg.data) == announcement.length:
            rows, order = self._announced.setdefault(announcement.name, ([], []))
            rows.append(bytes(msg.data))
            order.append(self._position)
            logged = {name: (np.frombuffer(b"".join(r), np.uint8).reshape(len(r), -1), o)
                      for name, (r, o) in self._announced.items()}
            timeline = announced_sessions(self.key, self.contract, logged)[0]
            self._sessions = {node: values[-1][1] for node, values in timeline.items()}
            return
        spec = self.secured.get(msg.arbitration_id)
        if spec is None:
            return
        if len(msg.data) != spec.length:
            self.failures[spec.name] += 1
            return
        session = self._sessions.get(self.contract.spec(spec.secoc.session).sender)
        held, last = self._state.get(spec.name, (None, 0))
        if session != held:
            last = 0
        reason, candidate = verify(self.template, spec.secoc, bytes(msg.data), session, last, self.window)
        if reason is None:
            last = candidate
        else:
            self.failures[spec.name] += 1
        self._state[spec.name] = (session, last)


class BusView:
    """What the monitor shows, from the frames it is given (:meth:`add`); ``history``: samples per sparkline;
    ``secoc``: a :class:`SecOCCheck` (None: no key, no SecOC verdicts)."""

    def __init__(self, contract, history: int = 120, window: float = 1.0, secoc: SecOCCheck | None = None):
        self.contract = contract
        self.secoc = secoc
        self.receiver = Receiver(None, contract)
        self.window = window
        self.frames = collections.Counter()                 # message name (or ID) -> frames heard
        self.violations = collections.Counter()             # message name -> cycle-time violations
        self._stamps = collections.defaultdict(collections.deque)   # message name -> timestamps in the window
        self._last = {}                                     # message name -> timestamp of its last frame
        self.series = {(m, s): collections.deque(maxlen=history) for _, m, s, _ in SPARKLINES}
        self.status = None                                  # the last TcuStatus signals
        self.request = None                                 # the last BenchShiftRequest signals
        self.faults = {}                                    # fault code -> the last TcuFaultMemory signals
        self.heard = 0

    def add(self, msg):
        """Take one frame of the bus."""
        self.heard += 1
        spec = None if msg.is_extended_id else self.contract.by_id.get(msg.arbitration_id)
        name = spec.name if spec is not None else f"0x{msg.arbitration_id:03X}"
        self.frames[name] += 1
        last = self._last.get(name)
        if spec is not None and spec.cycle_time is not None and last is not None \
                and msg.timestamp - last > VIOLATION * spec.cycle_time:
            self.violations[name] += 1
        self._last[name] = msg.timestamp
        if self.secoc is not None:
            self.secoc.add(msg)
        stamps = self._stamps[name]
        stamps.append(msg.timestamp)
        while stamps[0] < msg.timestamp - self.window:
            stamps.popleft()
        frame = self.receiver.receive(msg)
        if frame is None:
            return
        for (message, signal), values in self.series.items():
            if message == frame.name and signal in frame.signals:
                values.append(float(frame.signals[signal]))
        if frame.name == "TcuStatus":
            self.status = frame.signals
        elif frame.name == "BenchShiftRequest":
            self.request = frame.signals
        elif frame.name == "TcuFaultMemory":
            self.faults[int(frame.signals["Code"])] = frame.signals

    def rate(self, name) -> float | None:
        """Frames per second of message ``name`` over the last ``window`` s of its timestamps (None: too few)."""
        stamps = self._stamps.get(name)
        if not stamps or len(stamps) < 2 or stamps[-1] <= stamps[0]:
            return None
        return (len(stamps) - 1) / (stamps[-1] - stamps[0])

    def e2e_failures(self, name) -> int:
        """Frames of ``name`` its E2E check refused (wrong CRC, sequence, repeated)."""
        return sum(n for reason, n in self.receiver.rejects.get(name, {}).items() if RejectReason(reason).e2e)

    def state_line(self) -> str:
        """Gear, shift phase and the shift request, in words."""
        c = self.contract
        if self.status is None:
            text = "TCU: not heard yet"
        else:
            s = self.status
            phase = c.choices("TcuStatus", "ShiftPhase").get(int(s["ShiftPhase"]), str(int(s["ShiftPhase"])))
            safe = c.choices("TcuStatus", "SafeState").get(int(s["SafeState"]), str(int(s["SafeState"])))
            text = (f"gear {int(s['Gear'])} -> {int(s['TargetGear'])}, phase {phase}, safe state {safe}, "
                    f"cycle {int(s['CycleEcho'])}")
        if self.request is not None:
            r = self.request
            text += (f" | request {int(r['RequestCounter'])}: gear {int(r['TargetGear'])} at cycle "
                     f"{int(r['AtCycle'])}")
        return text

    def message_rows(self):
        """(message, ID, frames, rate Hz, cycle-time violations, E2E failures, SecOC failures or "-" without the
        key or for a PDU not secured) per message heard, by ID."""
        rows = []
        for name, count in self.frames.items():
            spec = self.contract.by_name.get(name)
            rate = self.rate(name)
            rows.append((name, f"0x{spec.frame_id:03X}" if spec else name, count,
                         "-" if rate is None else f"{rate:.1f}", self.violations[name], self.e2e_failures(name),
                         self.secoc.failures[name] if self.secoc is not None and spec is not None and
                         spec.secoc is not None else "-"))
        return sorted(rows, key=lambda row: row[1])

    def fault_rows(self):
        """(code, what, count, first cycle, last cycle, active) per fault-memory entry heard."""
        from ...tcu.safety import describe_code
        names = {s.frame_id: s.name for s in self.contract.messages}
        return [(f"0x{code:04X}", describe_code(code, names), int(s["Count"]), int(s["FirstCycle"]),
                 int(s["LastCycle"]), "active" if s["Active"] else "healed")
                for code, s in sorted(self.faults.items())]


class MonitorApp(App):
    """The monitor: ``bus`` drained every ``interval`` s (None: only when :meth:`poll` is called) into a BusView."""

    TITLE = "shiftbench monitor"
    BINDINGS = [("q", "quit", "quit")]
    CSS = """
    #state { height: 1; margin: 0 1; }
    #signals { width: 2fr; }
    .label { height: 1; margin: 0 1; }
    Sparkline { height: 1; margin: 0 1; }
    #tables { width: 3fr; }
    DataTable { height: auto; max-height: 50%; }
    """

    def __init__(self, bus, view: BusView, interval: float | None = 0.2, batch: int = 20000):
        super().__init__()
        self.bus, self.view, self.interval, self.batch = bus, view, interval, batch

    def compose(self) -> ComposeResult:
        yield Header()
        yield Static(self.view.state_line(), id="state")
        with Horizontal():
            with Vertical(id="signals"):
                for i, (label, *_rest) in enumerate(SPARKLINES):
                    yield Static(label, id=f"label-{i}", classes="label")
                    yield Sparkline([], id=f"spark-{i}")
            with Vertical(id="tables"):
                yield DataTable(id="messages")
                yield DataTable(id="faults")
        yield Footer()

    def on_mount(self):
        self.query_one("#messages", DataTable).add_columns("message", "ID", "frames", "Hz", "cycle-time viol.",
                                                          "E2E fail", "SecOC fail")
        self.query_one("#faults", DataTable).add_columns("fault", "what", "count", "first cycle", "last cycle",
                                                        "state")
        if self.interval is not None:
            self.set_interval(self.interval, self.poll)
        self.show()

    def poll(self) -> int:
        """Drain what the bus has queued (at most ``batch`` frames), then redraw; the frames taken."""
        taken = 0
        while taken < self.batch:
            msg = self.bus.recv(0)
            if msg is None:
                break
            self.view.add(msg)
            taken += 1
        self.show()
        return taken

    def show(self):
        """Redraw every widget from the view."""
        view = self.view
        self.query_one("#state", Static).update(view.state_line())
        for i, (label, message, signal, unit) in enumerate(SPARKLINES):
            values = view.series[(message, signal)]
            heard = bool(values)
            self.query_one(f"#label-{i}", Static).update(f"{label}: {values[-1]:.2f} {unit}" if heard else label)
            self.query_one(f"#label-{i}").display = heard
            spark = self.query_one(f"#spark-{i}", Sparkline)
            spark.display = heard
            spark.data = list(values)
        for table, rows in ((self.query_one("#messages", DataTable), view.message_rows()),
                            (self.query_one("#faults", DataTable), view.fault_rows())):
            table.clear()
            for row in rows:
                table.add_row(*row, key=row[0])
