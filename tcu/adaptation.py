"""Shift-to-shift adaptation: the TCU learns each element's fill time (and friction) from each shift onto it.

Fill times drift with oil temperature and clutch wear, so production TCUs (and
Glitzenstein and Hedrick's scheme, whose Control Scheme II the thesis takes
"without the adaptive action") correct the next shift from the last one.  The
TCU here does it from what a production TCU has: the speeds of its sensor
frames (as shaft angles, :class:`~.signals.Measurements`), the engine torque the
engine controller reports and the pressure commands it sent itself -- not the
clutch pressure sensors and not truth (the tests compare against both).

**On-coming torque observer** (from the chapter-2 model, eqs. 2, 4, 11, 15, 16; an upshift's, downshifts below).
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

**Missed cycles.**  The fit replays the commands the TCU sent, so it holds only if the
plant ran every cycle of the shift with them.  A cycle is *missed* when the plant ran it
without the TCU's command for that cycle -- the command came late, was lost or rejected,
and the plant's watchdog held the last one or ramped (``PlantCommandState``: not Fresh
at that cycle, or Fresh again after ``StaleCycles`` such cycles) -- or when the TCU ran it
without all of its plant frames (lost or late: their last values stood in) or never saw it
(a gap in the plant's cycles).  Real time with late commands and lockstep
with commands dropped on the bus are the same condition, reported the same way.  A shift
with a missed cycle between its first active cycle and the cycle it ends in (or with the
plant still without a valid command then) is not evaluated: outcome MISSED, the memory
unchanged.  (Three commands lost at the start of a 1-2 shift, the plant holding the
pre-shift one for 48 ms, moved the detected fill time by 29 ms, which the plausibility
checks pass.)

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

**Per element.**  Fill time and friction belong to a shift element, not to a shift: the
memory holds one cell (:class:`Learned`) per element, keyed by its name in the gearbox
(``C1``, ``C2`` for the thesis's two-speed, ``A`` .. ``E`` for the six-speed).  Every shift
that ends is evaluated for its on-coming element (:meth:`Adaptation.oncoming`) on the pair's
calibration (:meth:`.Calibration.for_pair`: its ratios, the on-coming's A, mu and calibrated
fill time) and updates that element's cell; the cell's values go into whichever slot the
element takes in any pair's calibration (slot 2: ``fill_time``, ``mu_2``; slot 1:
``fill_time_1``, ``mu_1``), so each shift onto an element fills for the time learned on it,
whichever shift learned it.

**Downshifts.**  A downshift's on-coming is slot 1, the low gear's element.  The observer
above holds with the slots swapped (eliminate the off-going T_c2 instead):

    T_c1 = [T_e - J_eng dw_1 - R_2 I_2 dw_2 - R_2 R_d (T_s + T_fd)] / (1 - R_2/R_1)

and T_c1 is negative until it locks: its slip ``w_1 - w_2/R_1`` is, the input being below the
low gear's synchronous speed, so the element pulls the input up.  The fit compares
``-T_c1`` with the same onset and model; the model's pressure is the element's own actuator
from the belief gearbox (eq. 21 for the six-speed's elements; the two-speed's C1 eq. 20), not
the first-order lag the TCU's slot-1 laws use, driven by the P_d1 commands.  What each shift
type offers the fit, the fill end in the on-coming's torque:

* power-on upshift: the torque phase -- the on-coming at ``P_fill`` then ramping, the
  off-going locked (the thesis's case);
* coast upshift: the on-coming at ``P_fill`` while the off-going is held, then released;
* power-on downshift: the on-coming at ``P_fill`` from its fill end, against the locked
  off-going (a fill shorter than the TCU's) or during the speed phase while the off-going
  slips (a longer one); either way its torque is ``A mu P_fill`` (23-52 N m on the six-speed,
  above the 20 N m onset) with the slip's sign.  Measured: 0-18 ms late on the 3-2 at pedal 0.8
  (the engine's torque over the rising input speed is the observer's largest model error);
* coast downshift: the torque phase first, the on-coming ramping from ``P_fill`` against the
  off-going's drag hold: the upshift's observable with the sign turned (within 7 ms).

A fill end after the on-coming has locked shows nothing (no slip, no capacity torque): such a
shift has no onset or fails the fit's checks and is IMPLAUSIBLE, the memory unchanged.

The memory is the TCU's non-volatile adaptation block: read from ``--adaptation
FILE`` at start (a corrupt or foreign file is refused with one line and the TCU
starts from its calibration), written back on a clean stop (atomically), shown
on ``TcuAdaptation`` every cycle (the cell of the last shift's on-coming element)
and described in the TCU's provenance.  File format version 2 keys the cells by
element and names the gearbox; version 1 (one cell, the 1-2 shift, key ``"1-2"``) is
read as element C2 of the two-speed and refused for any other gearbox.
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
from ..errors import UsageError
from ..files import check_output, open_input, read_input, write_target
from .calibration import Calibration

__all__ = ["Learned", "FillEstimate", "Adaptation", "torque_observer", "detect_fill_end", "learn",
           "OnComing", "load_memory", "save_memory", "check_memory_file", "TWO_SPEED_PAIR", "LEGACY_SHIFT", "FILE_FORMAT",
           "FILE_VERSION"]

#: the elements of the thesis's two-speed (its gearbox file): C1 in first gear, C2 in second
TWO_SPEED_PAIR = ("C1", "C2")
#: the one key of format version 1: the 1-2 shift, whose on-coming element is the two-speed's C2
LEGACY_SHIFT = "1-2"
FILE_FORMAT = "shiftbench-adaptation"
FILE_VERSION = 2
#: the fit's friction factor lies strictly inside these: at a limit the onset is not the on-coming clutch's
GAIN_LIMITS = (0.5, 2.0)
#: grid of the fill-end fit: substeps per loop time (1 ms at 16 ms)
SUBSTEPS = 16


@dataclasses.dataclass(frozen=True)
class Learned:
    """What the TCU has learned about one shift element."""

    fill_time: float        # s, the fill time it fills for when it comes on next
    friction: float = 1.0   # its friction coefficient over the calibration's (mu of its slot)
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


def torque_observer(cal: Calibration, dt: float, n: int, theta_1, theta_2, theta_wf, T_e, ratios=None):
    """On-coming torque (N m) at each cycle, from shaft angles (rad) and engine torque (N m); NaN at both ends.

    ``T_on = [T_e - J_eng dw_1 - R_off I_2 dw_2 - R_off R_d (K_s2 phi + C_t dphi/dt)] / (1 - R_off/R_on)``,
    ``phi = R_d theta_2 - theta_wf`` (module docstring), derivatives centred over ``n`` cycles of ``dt`` s;
    ``ratios`` (R_off, R_on): the off-going's and the on-coming's gear ratios (default (R_1, R_2), an upshift:
    T_on is T_c2; a downshift's are (R_2, R_1), T_on is T_c1).  The twist's offset is not removed here.
    """
    R_off, R_on = ratios or (cal.R_1, cal.R_2)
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
    out[mid] = ((T_e[mid] - cal.J_engine * accel(th1) - R_off * cal.I_2 * accel(th2) - R_off * cal.R_d * shaft)
                / (1.0 - R_off / R_on))
    return out


@dataclasses.dataclass(frozen=True)
class OnComing:
    """A shift's on-coming element as the fill-end observer and fit see it (:meth:`Adaptation.oncoming`)."""

    name: str
    ratios: tuple        # (R_off, R_on): the off-going's and the on-coming's gear ratios (torque_observer)
    gain: float          # N m/kPa, its calibrated A mu
    fill_time: float     # s, its calibrated fill time: the centre of the learned value's +- adapt_range
    sign: int            # +1: its slip, and so its torque, is positive until it locks (an upshift); -1 a downshift
    actuator: tuple      # its pressure model: ("second-order", omega_n rad/s, zeta) or ("first-order", tau s)

    @classmethod
    def slot_2(cls, cal: Calibration, name: str = TWO_SPEED_PAIR[1]) -> "OnComing":
        """The on-coming of the pair calibration ``cal``'s upshift: slot 2 (R_2, A_2 mu_2, eq. 21 with the
        calibration's omega_n, zeta)."""
        return cls(name, (cal.R_1, cal.R_2), cal.A_2 * cal.mu_2, cal.fill_time, +1,
                   ("second-order", cal.omega_n, cal.zeta))


class _Actuator:
    """An on-coming's actuator model (eq. 20 or 21): responses at the cycle instants to commands over substeps."""

    def __init__(self, model: tuple, dt: float):
        from scipy.linalg import expm
        h = dt / SUBSTEPS
        if model[0] == "second-order":   # eq. (21): ddP = w^2 (P_d - P) - 2 z w dP, state (P, dP)
            w, z = model[1:]
            held = expm(np.array([[0.0, h, 0.0], [-w * w * h, -2.0 * z * w * h, w * w * h], [0.0, 0.0, 0.0]]))
        else:                            # eq. (20): dP = (P_d - P) / tau, state P
            held = expm(np.array([[-h / model[1], h / model[1]], [0.0, 0.0]]))
        # zero-order hold over one substep: the state's step and the input's column
        self._step, self._input = held[:-1, :-1], held[:-1, -1]
        self._pulse = np.zeros(1)

    def pulse(self, count):
        """G[d], d < count: the pressure d substeps after a unit command held over one substep, from rest (G[0] = 0)."""
        if self._pulse.size < count:
            x, out = self._input.copy(), np.zeros(count)
            for d in range(1, count):
                out[d] = x[0]
                x = self._step @ x
            self._pulse = out
        return self._pulse[:count]

    def pressures(self, P_on, i0, cycles):
        """The on-coming's pressure (kPa) at the cycle instants ``cycles`` for each fill end on the substep grid from
        cycle ``i0``.

        ``P_on[i]`` is its command sent at cycle i, applied over [t_i, t_i+1]; column j of the result is
        the fill end j substeps after t_i0.  Superposition of the pulse responses, summed from each fill end.
        """
        L0, L1 = i0 * SUBSTEPS, int(cycles.max()) * SUBSTEPS
        sub = np.arange(L0, L1)
        ahead = cycles[:, None] * SUBSTEPS - sub[None, :]     # substeps from each input substep to each instant
        G = self.pulse(L1 - L0 + 1)
        contrib = np.where(ahead > 0, G[np.clip(ahead, 0, G.size - 1)], 0.0) * np.asarray(P_on)[sub // SUBSTEPS]
        return np.maximum(np.cumsum(contrib[:, ::-1], axis=1)[:, ::-1], 0.0)   # a clutch cannot pull


def detect_fill_end(cal: Calibration, dt: float, record: dict, i0: int, actuator: _Actuator | None = None,
                    on: OnComing | None = None) -> FillEstimate:
    """The fill end of the shift that started at cycle index ``i0`` of ``record`` (module docstring: observer, fit).

    ``record``: per-cycle arrays ``cycle`` (unwrapped plant cycle), ``theta_1``, ``theta_2``, ``theta_wf`` (rad),
    ``T_e`` (N m) and ``P_on`` (kPa, the command sent to the on-coming), from before the shift to its end.
    ``on``: the on-coming (default: slot 2 of ``cal``, an upshift); its torque is observed with its sign, so
    that a downshift's (negative: it pulls the input up) is compared with the same onset and model.
    """
    on = on or OnComing.slot_2(cal)
    n = cal.adapt_window
    pre = max(1, round(cal.q0_window / dt))
    k = np.asarray(record["cycle"])
    if np.any(np.diff(k) != 1):
        return FillEstimate(problem="plant cycles missing during the shift")
    if i0 < pre + n:
        return FillEstimate(problem=f"{i0} cycles in gear before the shift: the observer needs {pre + n}")
    T = torque_observer(cal, dt, n, record["theta_1"], record["theta_2"], record["theta_wf"], record["T_e"], on.ratios)
    T = T - np.mean(T[i0 - pre:i0])
    if on.sign < 0:
        T = -T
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
    act = actuator or _Actuator(on.actuator, dt)
    model = on.gain * act.pressures(record["P_on"], i0, cycles)[:, :(i_on - i0) * SUBSTEPS + 1]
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


def learn(cal: Calibration, memory: Learned, estimate: FillEstimate, nominal: float | None = None) -> Learned:
    """The learning law (module docstring): a bounded step of ``adapt_gain`` times the error, inside the limits
    around the element's calibrated fill time ``nominal`` (s; default ``cal.fill_time``, slot 2's)."""
    nominal = cal.fill_time if nominal is None else nominal
    g = cal.adapt_gain
    step = _clip(g * (estimate.fill_time - memory.fill_time), -cal.adapt_step, cal.adapt_step)
    fill = _clip(memory.fill_time + step, max(0.0, nominal - cal.adapt_range), nominal + cal.adapt_range)
    step = _clip(g * (estimate.friction - memory.friction), -cal.adapt_friction_step, cal.adapt_friction_step)
    friction = _clip(memory.friction + step, 1.0 - cal.adapt_friction_range, 1.0 + cal.adapt_friction_range)
    return Learned(fill, friction, memory.shifts + 1)


def pair_elements(gearbox, g: int) -> tuple:
    """(slot 1, slot 2) element names of the pair (g, g+1): the low gear's and the high gear's (``gearbox``
    None: the two-speed's C1, C2)."""
    return TWO_SPEED_PAIR if gearbox is None else gearbox.pair(g)


def nominal_fill_time(cal: Calibration, gearbox, name: str) -> float | None:
    """The calibrated fill time (s) of element ``name`` (None: the gearbox has none of that name); the two-speed's
    (``gearbox`` None) are the calibration's own ``fill_time_1`` (C1) and ``fill_time`` (C2)."""
    if gearbox is None:
        return dict(zip(TWO_SPEED_PAIR, (cal.fill_time_1, cal.fill_time))).get(name)
    return next((e.fill_time for e in gearbox.elements if e.name == name), None)


def _gearbox_id(gearbox) -> str:
    return "two-speed" if gearbox is None else gearbox.name


# ---------------------------------------------------------------------------------------- the file
def _checksum(body: dict) -> str:
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def check_memory_file(path):
    """Refuse, before the TCU starts, an adaptation file that could not be read or written back at its stop:
    not a regular file or larger than one may be (:func:`shiftbench.files.open_input`), its folder missing
    or not writable (one :class:`~shiftbench.errors.UsageError` line)."""
    check_output(path)
    if os.path.exists(path):
        open_input(path, "adaptation").close()


def save_memory(path, memory: dict, cal: Calibration, gearbox=None):
    """Write ``memory`` ({element name: Learned}) of a TCU on ``gearbox`` (None: the two-speed) to ``path``
    atomically (a crash leaves the old file or the new one); a symbolic link is written through (its target
    replaced, the link kept)."""
    body = {"format": FILE_FORMAT, "version": FILE_VERSION, "calibration_sha256": cal.summary()["sha256"],
            "gearbox": _gearbox_id(gearbox), "elements": {name: dataclasses.asdict(v) for name, v in memory.items()}}
    text = json.dumps({**body, "checksum": _checksum(body)}, indent=2, sort_keys=True) + "\n"
    path = write_target(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".adaptation-", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def load_memory(path, cal: Calibration, gearbox=None) -> tuple[dict | None, str | None, bool]:
    """(memory or None, why it was refused or None, whether ``path`` may be written back) of a TCU on
    ``gearbox`` (None: the two-speed).

    A missing file is no refusal (the memory starts from the calibration and is written on stop).  Refused:
    a file that is not a shiftbench adaptation file (not written back: it is someone else's), or one whose
    checksum or values are wrong (corrupt), or of another format version, learned for another calibration or
    another gearbox, or naming an element the gearbox does not have (foreign; all written back afresh, as a TCU
    resets its adaptation after a new calibration).  Format version 1 (key ``"1-2"``) is read as the
    two-speed's element C2, and is foreign to any other gearbox.
    """
    if not os.path.exists(path):
        return None, None, True
    raw = read_input(path, "adaptation")   # a FIFO, a device, a directory or a huge file: one line, no run
    try:
        doc = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        return None, f"not a shiftbench adaptation file ({type(exc).__name__})", False
    if not isinstance(doc, dict) or doc.get("format") != FILE_FORMAT:
        return None, "not a shiftbench adaptation file", False
    version = doc.get("version")
    if version not in (1, FILE_VERSION):
        return None, f"foreign: format version {version!r}, this TCU reads 1 and {FILE_VERSION}", True
    body = {k: v for k, v in doc.items() if k != "checksum"}
    if doc.get("checksum") != _checksum(body):
        return None, "corrupt: its checksum does not match its contents", True
    if doc.get("calibration_sha256") != cal.summary()["sha256"]:
        return None, "foreign: learned with another calibration", True
    here = _gearbox_id(gearbox)
    if version == 1:
        if pair_elements(gearbox, 1) != TWO_SPEED_PAIR or here != "two-speed":
            return None, f"foreign: format version 1 holds the two-speed's 1-2 shift (its C2), this TCU runs " \
                         f"gearbox {here!r}", True
        cells, key = doc.get("shifts"), LEGACY_SHIFT
    elif doc.get("gearbox") != here:
        return None, f"foreign: learned on gearbox {doc.get('gearbox')!r}, this TCU runs {here!r}", True
    else:
        cells, key = doc.get("elements"), None
    try:
        memory = {name: Learned(float(v["fill_time"]), float(v["friction"]), int(v["shifts"]))
                  for name, v in cells.items()}
        if key is not None:
            memory = {TWO_SPEED_PAIR[1]: memory[key]}
    except (KeyError, TypeError, ValueError, AttributeError, OverflowError):   # "shifts": Infinity, too
        return None, f"corrupt: no valid {key or 'element'} values", True
    for name, item in memory.items():
        nominal = nominal_fill_time(cal, gearbox, name)
        if nominal is None:
            return None, f"foreign: gearbox {here!r} has no element {name!r}", True
        fill_ok = abs(item.fill_time - nominal) <= cal.adapt_range + 1e-12 and item.fill_time >= 0
        if not (fill_ok and abs(item.friction - 1.0) <= cal.adapt_friction_range + 1e-12 and item.shifts >= 0):
            return None, "corrupt: learned values outside the calibration's adaptation limits", True
    return memory, None, True


# ---------------------------------------------------------------------------------------- in the TCU
class Adaptation:
    """The TCU's adaptation: observes every cycle, evaluates each shift that ends, keeps the memory per element.

    ``enabled`` False (the TCU without --adapt): each shift's fill end is still detected and reported
    (outcome FROZEN), the memory never changes and the shifts run on the calibration.  ``gearbox``: the TCU's
    belief (None: the two-speed of ``cal``), whose pairs' calibrations (:meth:`.Calibration.for_pair`) the
    observer and the shifts use.
    """

    def __init__(self, cal: Calibration, loop_time: float, enabled: bool = False, memory: dict | None = None,
                 path=None, note: str | None = None, writable: bool = True, gearbox=None):
        self.cal, self.dt, self.enabled, self.gearbox = cal, float(loop_time), bool(enabled), gearbox
        self.element = pair_elements(gearbox, 1)[1]   # on-coming of the last (or first) shift: what is shown
        self.memory = dict(memory or {self.element: Learned(self.pair_calibration(1).fill_time)})
        self.path, self.note, self.writable = path, note, writable
        self.loaded = {k: dataclasses.asdict(v) for k, v in self.memory.items()}
        pre = round(cal.q0_window / self.dt) + cal.adapt_window
        self._cycles = collections.deque(maxlen=pre + math.ceil(cal.shift_timeout / self.dt) + 4)
        self._start = None          # plant cycle of the shift in progress
        self._shift = (1, +1)       # (low gear of its pair, direction) of the shift in progress
        self._actuators = {}        # an on-coming's actuator model -> its responses (shared by the elements)
        for g in range(1, (2 if gearbox is None else gearbox.top)):
            for direction in (+1, -1):
                model = self.oncoming(g, direction).actuator
                if model not in self._actuators:
                    act = self._actuators[model] = _Actuator(model, self.dt)
                    act.pulse((math.ceil(cal.shift_timeout / self.dt) + cal.adapt_fit_cycles + 2) * SUBSTEPS)
        self.tally = collections.Counter()   # (element, AdaptOutcome) -> shifts that ended so
        self.outcome = AdaptOutcome.NONE
        self.estimate = FillEstimate()   # of the last evaluated shift
        self._missed = False        # a cycle of the shift in progress was missed (module docstring)
        self._outage = False        # the plant's last word: it has no valid command (PlantCommandState)

    @classmethod
    def from_file(cls, cal: Calibration, loop_time: float, enabled: bool, path=None, gearbox=None):
        """The adaptation of a TCU started with ``--adaptation path`` (None: none); ``note`` says a refusal."""
        if path is None:
            return cls(cal, loop_time, enabled, gearbox=gearbox)
        memory, why, writable = load_memory(path, cal, gearbox)
        note = None if why is None else f"adaptation file {path} refused ({why}): starting from the calibration"
        return cls(cal, loop_time, enabled, memory, os.fspath(path), note, writable, gearbox)

    def cell(self, name: str) -> Learned:
        """What the memory holds for element ``name`` (not learned yet: its calibrated fill time)."""
        return self.memory.get(name) or Learned(nominal_fill_time(self.cal, self.gearbox, name))

    @property
    def learned(self) -> Learned:
        """The cell of the on-coming element of the last shift (before any: the 1-2 upshift's)."""
        return self.cell(self.element)

    def reset(self):
        """Forget what was learned: every element back to its calibration."""
        self.memory = {self.element: Learned(nominal_fill_time(self.cal, self.gearbox, self.element))}

    def pair_calibration(self, g: int = 1) -> Calibration:
        """The calibration of the pair (g, g+1) as calibrated (the two-speed's: the calibration itself)."""
        return self.cal if self.gearbox is None else self.cal.for_pair(self.gearbox, g)

    def oncoming(self, g: int, direction: int) -> OnComing:
        """The on-coming element of the shift of the pair (g, g+1) upwards (``direction`` +1: slot 2, the high
        gear's element) or downwards (-1: slot 1, the low gear's), as calibrated: the fit's ratios, A mu, sign and
        fill time from the pair's calibration, its pressure model the element's own in the belief gearbox (the
        two-speed's: eq. 20 for C1, eq. 21 for C2) -- not the first-order lag the TCU's slot 1 is run with."""
        cal = self.pair_calibration(g)
        name = pair_elements(self.gearbox, g)[1 if direction > 0 else 0]
        on = OnComing.slot_2(cal, name) if direction > 0 else \
            OnComing(name, (cal.R_2, cal.R_1), cal.A_1 * cal.mu_1, cal.fill_time_1, -1, ("first-order", cal.tau_c1))
        if self.gearbox is None:
            return on
        el = self.gearbox.element(name)
        return dataclasses.replace(on, actuator=("second-order", el.omega_n, el.zeta) if el.order == 2 else
                                   ("first-order", el.tau))

    def calibration(self, g: int = 1) -> Calibration:
        """The calibration the next shift of the pair (g, g+1) runs with: when enabled, each slot's element's
        learned fill time and friction (slot 1: ``fill_time_1``, ``mu_1``; slot 2: ``fill_time``, ``mu_2``)."""
        cal = self.pair_calibration(g)
        if not self.enabled:
            return cal
        low, high = pair_elements(self.gearbox, g)
        learned = {}
        if low in self.memory:
            m = self.memory[low]
            learned.update(fill_time_1=m.fill_time, mu_1=cal.mu_1 * m.friction)
        if high in self.memory:
            m = self.memory[high]
            learned.update(fill_time=m.fill_time, mu_2=cal.mu_2 * m.friction)
        return cal.replace(**learned) if learned else cal

    def observe(self, meas, commands, status, complete: bool = True, shift=None):
        """One TCU cycle: record what the TCU had and sent; evaluate a shift that has just ended.

        ``complete`` False: the cycle was answered without all of its plant frames (stand-ins for the rest).
        ``shift``: the strategy running the cycle (its ``low`` gear and ``direction`` name the shift that
        starts; None: the two-speed's 1-2 upshift; one that ``adapts`` not, an engagement from neutral, is not
        learned from).
        """
        if self._start is not None and (not complete or self._cycles and meas.cycle != self._cycles[-1][0] + 1):
            self._missed = True   # stand-ins for lost plant frames, or plant cycles the TCU never saw
        self._cycles.append((meas.cycle, meas.theta_1, meas.theta_2, meas.theta_wf, meas.T_e, commands.P_d1,
                             commands.P_d2))
        phase = ShiftPhase(status.phase)
        if phase.active and self._start is None and (shift is None or shift.adapts):
            self._start, self._missed = meas.cycle, not complete
            self._shift = (1, +1) if shift is None else (shift.low, shift.direction)
            low, up = self._shift
            self.element = pair_elements(self.gearbox, low)[1 if up > 0 else 0]
        elif self._start is not None and phase == ShiftPhase.FAULT:
            self._end(AdaptOutcome.ABORTED)
        elif self._start is not None and phase == ShiftPhase.DONE:
            self._evaluate()

    def plant_commands(self, cycle: int, fresh: bool, stale: int):
        """The plant's command watchdog changed at plant cycle ``cycle`` (unwrapped; ``PlantCommandState``):
        ``fresh`` False, it ran ``cycle`` without a valid command; True, it has one again after ``stale`` cycles
        (``cycle - stale`` .. ``cycle - 1``) without."""
        self._outage = not fresh
        last = cycle if not fresh else cycle - 1 if stale > 0 else None
        if self._start is not None and last is not None and last >= self._start:
            self._missed = True

    def interrupt(self):
        """A test-cell reset: the shift in progress (if any) ends without evaluation."""
        if self._start is not None:
            self._end(AdaptOutcome.INTERRUPTED)

    def _end(self, outcome, estimate=FillEstimate()):
        self.outcome, self.estimate, self._start = outcome, estimate, None
        self.tally[self.element, outcome] += 1

    def _evaluate(self):
        if self._missed or self._outage:
            return self._end(AdaptOutcome.MISSED)
        low, up = self._shift
        on = self.oncoming(low, up)
        record = dict(zip(("cycle", "theta_1", "theta_2", "theta_wf", "T_e", "P_d1", "P_d2"),
                          (np.array(c) for c in zip(*self._cycles))))
        record["P_on"] = record["P_d2" if up > 0 else "P_d1"]
        i0 = int(np.searchsorted(record["cycle"], self._start))
        cal = self.pair_calibration(low)
        est = detect_fill_end(cal, self.dt, record, i0, self._actuators[on.actuator], on)
        if est.problem is not None:
            return self._end(AdaptOutcome.IMPLAUSIBLE, est)
        if self.enabled:
            self.memory[self.element] = learn(cal, self.learned, est, on.fill_time)
        self._end(AdaptOutcome.LEARNED if self.enabled else AdaptOutcome.FROZEN, est)

    # ------------------------------------------------------------------ what it says
    def signals(self) -> dict:
        """``TcuAdaptation`` of this cycle: the cell of the last shift's on-coming element."""
        m = self.learned
        fill = m.fill_time if self.enabled else nominal_fill_time(self.cal, self.gearbox, self.element)
        return {"LearnedFillTime": fill, "DetectedFillTime": self.estimate.fill_time or 0.0,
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
        learned = "; ".join(f"{name} fill time {m.fill_time:.4f} s, friction x{m.friction:.3f}, {m.shifts} shifts "
                            f"learned" for name, m in sorted(self.memory.items()))
        try:
            save_memory(self.path, self.memory, self.cal, self.gearbox)
        except OSError as exc:   # its folder went away during the run: the learned values are in the line
            raise UsageError(f"adaptation not written to {self.path} ({exc.strerror or exc}): {learned}") from None
        return f"adaptation written to {self.path}: {learned}"
