"""Shift-to-shift adaptation: the TCU learns its fill time (and the on-coming friction) from each shift.

Fill times drift with oil temperature and clutch wear, so production TCUs (and
Glitzenstein and Hedrick's scheme, whose Control Scheme II the thesis takes
"without the adaptive action") correct the next shift from the last one.  The
TCU here does it from what a production TCU has: the speeds of its sensor
frames (as shaft angles, :class:`~.signals.Measurements`), the engine torque the
engine controller reports and the pressure commands it sent itself -- not the
clutch pressure sensors and not truth (the tests compare against both).

**On-coming torque observer** (from the chapter-2 model, eqs. 2, 4, 11, 15, 16).
With the engine side lumped (w_e = w_1: the input-shaft mode, 28 Hz, is above
what a 16 ms loop resolves) the engine-side and transmission-output balances are
``J_eng dw_1 = T_e - T_c1 - T_c2`` and ``I_2 dw_2 = T_c1/R_1 + T_c2/R_2 - R_d (T_s + T_fd)``.
Eliminating the off-going torque T_c1 -- a reaction torque while C1 is locked,
unknown without its pressure sensor -- leaves the on-coming torque in every mode:

    T_c2 = [T_e - J_eng dw_1 - R_1 I_2 dw_2 - R_1 R_d (T_s + T_fd)] / (1 - R_1/R_2)

with the output-shaft torque from the twist between the output and the wheel
pick-ups, ``T_s + T_fd = K_s2 phi + C_t dphi/dt``, ``phi = R_d theta_2 - theta_wf``
(eqs. 15, 16), and the accelerations as centred second differences of the angles
over ``adapt_window`` cycles.  The twist's offset (the angles count from the
TCU's start) and any constant model error are removed by asking T_c2 = 0 over the
pre-shift window (``q0_window``).  Quasi-static estimates of T_c2 from dw_1 alone
ring with the driveline (its 37 rad/s mode multiplies the onset by about 4); the
twist carries that torque instead, so the observer follows the true T_c2 within a
few N m through the fill end, the off-going release and a flare.

**Fill-end fit.**  The TCU's nominal actuator (eq. 21, ``omega_n``, ``zeta``) from rest
at a fill end t_f, driven by the P_d2 commands it sent, predicts
``T_c2(t; t_f, g) = g A_2 mu_2 P_c2(t; t_f)``.  From the first cycle whose observed
torque exceeds ``adapt_onset`` (the onset, t_on) the fit takes the cycles from the
shift start to ``adapt_fit_cycles`` after it and chooses t_f in [t0, t_on] on a
grid of loop_time/16 (1 ms) by least squares, the friction factor g (true mu_2 over
the calibration's) in closed form for each t_f.  The measured fill time is
m = t_f - t0.

**Plausibility** (a shift that fails one leaves the memory unchanged): the shift
completed (an abort or an interruption is never evaluated); the cycles are
contiguous; the observer's pre-shift RMS is below a third of ``adapt_onset`` (the
noisy-speed sensors' 0.22 (rad/s)^2 integrate to 10-30 N m: refused); an onset
exists; g lies inside (0.5, 2) (at a limit the onset is not the on-coming
clutch's); the fit's RMS residual is below half of ``adapt_onset``.

**Learning law.**  With the memory x_n (learned fill time) and the measurement m_n,

    x_{n+1} = clip(x_n + clip(gamma (m_n - x_n), +-adapt_step), fill_time +- adapt_range)

with gamma = ``adapt_gain``; the friction factor f likewise with
``adapt_friction_step`` inside 1 +- ``adapt_friction_range``.  Why it converges: the
measurement does not depend on x_n (the fit replays the commands actually sent),
so with m_n = t_f + eps_n and |eps_n| <= eps the error e_n = x_n - t_f obeys
``|e_{n+1}| <= (1 - gamma)|e_n| + gamma eps`` while the step is not clipped, and
falls by at least ``adapt_step - gamma eps`` per shift while it is: a monotone
envelope that contracts geometrically to the band |e| <= eps.  A fill time drifting
by d per shift is followed with a lag of at most d (1 - gamma)/gamma + eps.  One bad
measurement moves the memory by at most ``adapt_step``.

The memory is the TCU's non-volatile adaptation block: read from ``--adaptation
FILE`` at start (a corrupt or foreign file is refused with one line and the TCU
starts from its calibration), written back on a clean stop (atomically), shown
on ``TcuAdaptation`` every cycle and described in the TCU's provenance.
"""
from __future__ import annotations

import collections
import dataclasses
import hashlib
import json
import math
import os
import tempfile

import numpy as np

from ..dbc.enums import AdaptOutcome, ShiftPhase
from .calibration import Calibration

__all__ = ["Learned", "FillEstimate", "Adaptation", "torque_observer", "detect_fill_end", "learn",
           "load_memory", "save_memory", "SHIFT_TYPE", "FILE_FORMAT", "FILE_VERSION"]

SHIFT_TYPE = "1-2"
FILE_FORMAT = "shiftbench-adaptation"
FILE_VERSION = 1
#: the fit's friction factor lies strictly inside these: at a limit the onset is not the on-coming clutch's
GAIN_LIMITS = (0.5, 2.0)
#: grid of the fill-end fit: substeps per loop time (1 ms at 16 ms)
SUBSTEPS = 16


@dataclasses.dataclass(frozen=True)
class Learned:
    """What the TCU has learned about one shift type."""

    fill_time: float        # s, the fill time its next shift runs with
    friction: float = 1.0   # on-coming friction coefficient over the calibration's mu_2
    shifts: int = 0         # shifts that updated it


@dataclasses.dataclass(frozen=True)
class FillEstimate:
    """The fill end of one shift as detected from speeds, engine torque and commands (or why not)."""

    fill_time: float | None = None   # s, measured t_f - t0
    friction: float | None = None    # fitted on-coming friction factor g
    onset: float | None = None       # s after t0, first observed T_c2 above adapt_onset
    noise: float | None = None       # N m, RMS of the observer over the pre-shift window
    residual: float | None = None    # N m, RMS residual of the fit
    problem: str | None = None       # why the shift is implausible (None: plausible)


def torque_observer(cal: Calibration, dt: float, n: int, theta_1, theta_2, theta_wf, T_e):
    """On-coming torque T_c2 (N m) at each cycle, from shaft angles (rad) and engine torque (N m); NaN at both ends.

    ``T_c2 = [T_e - J_eng dw_1 - R_1 I_2 dw_2 - R_1 R_d (K_s2 phi + C_t dphi/dt)] / (1 - R_1/R_2)``,
    ``phi = R_d theta_2 - theta_wf`` (module docstring), derivatives centred over ``n`` cycles of ``dt`` s.
    The twist's offset is not removed here.
    """
    th1, th2, thwf, T_e = (np.asarray(x, dtype=float) for x in (theta_1, theta_2, theta_wf, T_e))
    out = np.full(th1.size, np.nan)
    if th1.size <= 2 * n:
        return out
    h = n * dt
    mid = slice(n, th1.size - n)

    def accel(th):
        return (th[2 * n:] - 2.0 * th[mid] + th[:-2 * n]) / h ** 2

    phi = cal.R_d * th2 - thwf
    shaft = cal.K_s2 * phi[mid] + cal.C_t * (phi[2 * n:] - phi[:-2 * n]) / (2.0 * h)
    out[mid] = ((T_e[mid] - cal.J_engine * accel(th1) - cal.R_1 * cal.I_2 * accel(th2) - cal.R_1 * cal.R_d * shaft)
                / (1.0 - cal.R_1 / cal.R_2))
    return out


class _Actuator:
    """The calibration's on-coming actuator (eq. 21): responses at the cycle instants to commands over substeps."""

    def __init__(self, cal: Calibration, dt: float):
        from scipy.linalg import expm
        w, z = cal.omega_n, cal.zeta
        h = dt / SUBSTEPS
        # zero-order hold of ddP = w^2 (P_d - P) - 2 z w dP over one substep: state (P, dP), input P_d
        held = expm(np.array([[0.0, h, 0.0], [-w * w * h, -2.0 * z * w * h, w * w * h], [0.0, 0.0, 0.0]]))
        self._step, self._input = held[:2, :2], held[:2, 2]
        self._pulse = np.zeros(1)

    def pulse(self, count):
        """G[d], d < count: P_c2 d substeps after a unit command held over one substep, from rest (G[0] = 0)."""
        if self._pulse.size < count:
            x, out = self._input.copy(), np.zeros(count)
            for d in range(1, count):
                out[d] = x[0]
                x = self._step @ x
            self._pulse = out
        return self._pulse[:count]

    def pressures(self, P_d2, i0, cycles):
        """P_c2 (kPa) at the cycle instants ``cycles`` for each fill end on the substep grid from cycle ``i0``.

        ``P_d2[i]`` is the command sent at cycle i, applied over [t_i, t_i+1]; column j of the result is
        the fill end j substeps after t_i0.  Superposition of the pulse responses, summed from each fill end.
        """
        L0, L1 = i0 * SUBSTEPS, int(cycles.max()) * SUBSTEPS
        sub = np.arange(L0, L1)
        ahead = cycles[:, None] * SUBSTEPS - sub[None, :]     # substeps from each input substep to each instant
        G = self.pulse(L1 - L0 + 1)
        contrib = np.where(ahead > 0, G[np.clip(ahead, 0, G.size - 1)], 0.0) * np.asarray(P_d2)[sub // SUBSTEPS]
        return np.maximum(np.cumsum(contrib[:, ::-1], axis=1)[:, ::-1], 0.0)   # a clutch cannot pull


def detect_fill_end(cal: Calibration, dt: float, record: dict, i0: int, actuator: _Actuator | None = None
                    ) -> FillEstimate:
    """The fill end of the shift that started at cycle index ``i0`` of ``record`` (module docstring: observer, fit).

    ``record``: per-cycle arrays ``cycle`` (unwrapped plant cycle), ``theta_1``, ``theta_2``, ``theta_wf`` (rad),
    ``T_e`` (N m) and ``P_d2`` (kPa, the command sent), from before the shift to its end.
    """
    n = cal.adapt_window
    pre = max(1, round(cal.q0_window / dt))
    k = np.asarray(record["cycle"])
    if np.any(np.diff(k) != 1):
        return FillEstimate(problem="plant cycles missing during the shift")
    if i0 < pre + n:
        return FillEstimate(problem=f"{i0} cycles in gear before the shift: the observer needs {pre + n}")
    T = torque_observer(cal, dt, n, record["theta_1"], record["theta_2"], record["theta_wf"], record["T_e"])
    T = T - np.mean(T[i0 - pre:i0])
    noise = float(np.sqrt(np.mean(T[i0 - pre:i0] ** 2)))
    if not noise <= cal.adapt_onset / 3:
        return FillEstimate(noise=noise, problem=f"observer noise {noise:.1f} N m before the shift is above a third "
                                                 f"of the onset torque ({cal.adapt_onset:g} N m)")
    valid = k.size - n
    above = np.flatnonzero(T[i0:valid] > cal.adapt_onset)
    if not above.size:
        return FillEstimate(noise=noise, problem="no on-coming torque onset found")
    i_on = i0 + int(above[0])
    cycles = np.arange(i0, min(i_on + cal.adapt_fit_cycles, valid - 1) + 1)
    act = actuator or _Actuator(cal, dt)
    model = cal.A_2 * cal.mu_2 * act.pressures(record["P_d2"], i0, cycles)[:, :(i_on - i0) * SUBSTEPS + 1]
    seen = T[cycles][:, None]
    power = np.sum(model ** 2, axis=0)
    g = np.clip(np.sum(model * seen, axis=0) / np.where(power > 0, power, np.inf), *GAIN_LIMITS)
    cost = np.sum((seen - g * model) ** 2, axis=0)
    j = int(np.argmin(cost))
    est = FillEstimate(fill_time=j * dt / SUBSTEPS, friction=float(g[j]), onset=(i_on - i0) * dt, noise=noise,
                       residual=float(np.sqrt(cost[j] / cycles.size)))
    if not GAIN_LIMITS[0] < est.friction < GAIN_LIMITS[1]:
        return dataclasses.replace(est, problem=f"fitted friction factor {est.friction:.2f} at a limit of "
                                                f"{GAIN_LIMITS}: the onset is not the on-coming clutch's")
    if not est.residual <= cal.adapt_onset / 2:
        return dataclasses.replace(est, problem=f"fit residual {est.residual:.1f} N m is above half of the onset "
                                                f"torque ({cal.adapt_onset:g} N m)")
    return est


def _clip(x, lo, hi):
    return min(max(x, lo), hi)


def learn(cal: Calibration, memory: Learned, estimate: FillEstimate) -> Learned:
    """The learning law (module docstring): a bounded step of ``adapt_gain`` times the error, inside the limits."""
    g = cal.adapt_gain
    step = _clip(g * (estimate.fill_time - memory.fill_time), -cal.adapt_step, cal.adapt_step)
    fill = _clip(memory.fill_time + step, max(0.0, cal.fill_time - cal.adapt_range), cal.fill_time + cal.adapt_range)
    step = _clip(g * (estimate.friction - memory.friction), -cal.adapt_friction_step, cal.adapt_friction_step)
    friction = _clip(memory.friction + step, 1.0 - cal.adapt_friction_range, 1.0 + cal.adapt_friction_range)
    return Learned(fill, friction, memory.shifts + 1)


# ---------------------------------------------------------------------------------------- the file
def _checksum(body: dict) -> str:
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def save_memory(path, memory: dict, cal: Calibration):
    """Write ``memory`` ({shift type: Learned}) to ``path`` atomically (a crash leaves the old file or the new one)."""
    body = {"format": FILE_FORMAT, "version": FILE_VERSION, "calibration_sha256": cal.summary()["sha256"],
            "shifts": {name: dataclasses.asdict(v) for name, v in memory.items()}}
    text = json.dumps({**body, "checksum": _checksum(body)}, indent=2, sort_keys=True) + "\n"
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".adaptation-", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def load_memory(path, cal: Calibration) -> tuple[dict | None, str | None, bool]:
    """(memory or None, why it was refused or None, whether ``path`` may be written back).

    A missing file is no refusal (the memory starts from the calibration and is written on stop).  Refused:
    a file that is not a shiftbench adaptation file (not written back: it is someone else's), or one whose
    checksum or values are wrong (corrupt), or of another format version or learned for another calibration
    (foreign; both written back afresh, as a TCU resets its adaptation after a new calibration).
    """
    try:
        with open(path, encoding="utf-8") as fh:
            doc = json.load(fh)
    except FileNotFoundError:
        return None, None, True
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        return None, f"not a shiftbench adaptation file ({type(exc).__name__})", False
    if not isinstance(doc, dict) or doc.get("format") != FILE_FORMAT:
        return None, "not a shiftbench adaptation file", False
    if doc.get("version") != FILE_VERSION:
        return None, f"foreign: format version {doc.get('version')!r}, this TCU reads {FILE_VERSION}", True
    body = {k: v for k, v in doc.items() if k != "checksum"}
    if doc.get("checksum") != _checksum(body):
        return None, "corrupt: its checksum does not match its contents", True
    if doc.get("calibration_sha256") != cal.summary()["sha256"]:
        return None, "foreign: learned with another calibration", True
    try:
        memory = {name: Learned(float(v["fill_time"]), float(v["friction"]), int(v["shifts"]))
                  for name, v in doc["shifts"].items()}
        item = memory[SHIFT_TYPE]
    except (KeyError, TypeError, ValueError, AttributeError):
        return None, f"corrupt: no valid {SHIFT_TYPE} values", True
    fill_ok = abs(item.fill_time - cal.fill_time) <= cal.adapt_range + 1e-12 and item.fill_time >= 0
    if not (fill_ok and abs(item.friction - 1.0) <= cal.adapt_friction_range + 1e-12 and item.shifts >= 0):
        return None, "corrupt: learned values outside the calibration's adaptation limits", True
    return memory, None, True


# ---------------------------------------------------------------------------------------- in the TCU
class Adaptation:
    """The TCU's adaptation: observes every cycle, evaluates each shift that ends, keeps the memory.

    ``enabled`` False (the TCU without --adapt): each shift's fill end is still detected and reported
    (outcome FROZEN), the memory never changes and the shifts run on the calibration.
    """

    def __init__(self, cal: Calibration, loop_time: float, enabled: bool = False, memory: dict | None = None,
                 path=None, note: str | None = None, writable: bool = True):
        self.cal, self.dt, self.enabled = cal, float(loop_time), bool(enabled)
        self.memory = dict(memory or {SHIFT_TYPE: Learned(cal.fill_time)})
        self.path, self.note, self.writable = path, note, writable
        self.loaded = {k: dataclasses.asdict(v) for k, v in self.memory.items()}
        pre = round(cal.q0_window / self.dt) + cal.adapt_window
        self._cycles = collections.deque(maxlen=pre + math.ceil(cal.shift_timeout / self.dt) + 4)
        self._start = None          # plant cycle of the shift in progress
        self._actuator = _Actuator(cal, self.dt)
        self._actuator.pulse((math.ceil(cal.shift_timeout / self.dt) + cal.adapt_fit_cycles + 2) * SUBSTEPS)
        self.outcome = AdaptOutcome.NONE
        self.estimate = FillEstimate()   # of the last evaluated shift

    @classmethod
    def from_file(cls, cal: Calibration, loop_time: float, enabled: bool, path=None):
        """The adaptation of a TCU started with ``--adaptation path`` (None: none); ``note`` says a refusal."""
        if path is None:
            return cls(cal, loop_time, enabled)
        memory, why, writable = load_memory(path, cal)
        note = None if why is None else f"adaptation file {path} refused ({why}): starting from the calibration"
        return cls(cal, loop_time, enabled, memory, os.fspath(path), note, writable)

    @property
    def learned(self) -> Learned:
        return self.memory[SHIFT_TYPE]

    def calibration(self) -> Calibration:
        """The calibration the next shift runs with: the learned fill time and on-coming friction when enabled."""
        if not self.enabled:
            return self.cal
        m = self.learned
        return self.cal.replace(fill_time=m.fill_time, mu_2=self.cal.mu_2 * m.friction)

    def observe(self, meas, commands, status):
        """One TCU cycle: record what the TCU had and sent; evaluate a shift that has just ended."""
        self._cycles.append((meas.cycle, meas.theta_1, meas.theta_2, meas.theta_wf, meas.T_e, commands.P_d2))
        phase = ShiftPhase(status.phase)
        if phase.active and self._start is None:
            self._start = meas.cycle
        elif self._start is not None and phase == ShiftPhase.FAULT:
            self._end(AdaptOutcome.ABORTED)
        elif self._start is not None and phase == ShiftPhase.DONE:
            self._evaluate()

    def interrupt(self):
        """A test-cell reset: the shift in progress (if any) ends without evaluation."""
        if self._start is not None:
            self._end(AdaptOutcome.INTERRUPTED)

    def _end(self, outcome, estimate=FillEstimate()):
        self.outcome, self.estimate, self._start = outcome, estimate, None

    def _evaluate(self):
        record = dict(zip(("cycle", "theta_1", "theta_2", "theta_wf", "T_e", "P_d2"),
                          (np.array(c) for c in zip(*self._cycles))))
        i0 = int(np.searchsorted(record["cycle"], self._start))
        est = detect_fill_end(self.cal, self.dt, record, i0, self._actuator)
        if est.problem is not None:
            return self._end(AdaptOutcome.IMPLAUSIBLE, est)
        if self.enabled:
            self.memory[SHIFT_TYPE] = learn(self.cal, self.learned, est)
        self._end(AdaptOutcome.LEARNED if self.enabled else AdaptOutcome.FROZEN, est)

    # ------------------------------------------------------------------ what it says
    def signals(self) -> dict:
        """``TcuAdaptation`` of this cycle."""
        m = self.learned
        return {"LearnedFillTime": self.calibration().fill_time, "DetectedFillTime": self.estimate.fill_time or 0.0,
                "LearnedFriction": m.friction, "ShiftsLearned": m.shifts % 4096, "AdaptOutcome": int(self.outcome),
                "AdaptEnabled": int(self.enabled)}

    def describe(self) -> dict:
        """For the TCU's provenance: on or off, the file, the memory as it started, a refusal."""
        return {"enabled": self.enabled, "file": self.path, "memory": self.loaded, "refused": self.note}

    def save(self) -> str | None:
        """Write the memory back to its file (a clean stop); the line to print, or None without a file."""
        if self.path is None:
            return None
        if not self.writable:
            return f"adaptation not written: {self.path} is not a shiftbench adaptation file"
        save_memory(self.path, self.memory, self.cal)
        m = self.learned
        return f"adaptation written to {self.path}: fill time {m.fill_time:.4f} s, friction x{m.friction:.3f}, " \
               f"{m.shifts} shifts learned"
