"""The shift schedule and the gear selector: which gear the TCU wants, from pedal, brake, lever and output speed.

A :class:`ShiftSchedule` is calibration data (``tcu/schedules/<name>.toml``, table
``[schedule]``): for each gear pair (g, g+1) an upshift line and a downshift line of the
output speed ``w_2`` (rad/s) over the accelerator pedal (0-1), the kick-down pedal, the
brake pedal that counts as braking hard, and the input-speed limits that protect the
engine.  It is checked on load (one line naming the key otherwise): pedal breakpoints
rising within [0, 1], every line rising with the pedal (more pedal, later shifts), the
upshift lines rising from pair to pair, and hysteresis: every downshift line below the
upshift line of its pair at every pedal.  Its :meth:`~ShiftSchedule.summary` (a sha256 of
its values) goes into the TCU's provenance.

The :class:`GearSelector` turns one cycle's driver inputs (``BenchDriver``: pedal, brake,
lever P/R/N/D/M, the tiptronic event counters) and the measured output speed into the gear
the TCU should be in next, one single step at a time (every shift a single-step
clutch-to-clutch shift).  Gears are numbers: 1..N forward, :data:`NEUTRAL` (0) and
:data:`REVERSE` (-1).  Input speed in gear g is ``w_1 = w_2 / R_g`` with the TCU's speed
ratios ``R_g`` (its gearbox belief).  Bus-free: the TCU node feeds it.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np

from ..dbc.enums import Lever
from ..errors import ParameterError
from ..gearbox import NEUTRAL, REVERSE
from ..params import check_tables, read_toml

__all__ = ["ShiftSchedule", "load_schedule", "GearSelector", "Lever", "NEUTRAL", "REVERSE", "SCHEDULE_DIR"]

SCHEDULE_DIR = Path(__file__).with_name("schedules")
#: the tiptronic counters TipUp/TipDown are 4 bits wide
TIP_BITS = 4


_SCALARS = {   # key -> (meaning, unit) of the scalars of [schedule]
    "kickdown_pedal": ("pedal at or above which the driver asks for kick-down", "0-1"),
    "brake_hard": ("brake pedal at or above which no shift starts (but one the engine needs)", "0-1"),
    "min_input_after_upshift": ("no upshift that would take the input speed below", "rad/s"),
    "max_input_after_downshift": ("no downshift that would take the input speed above", "rad/s"),
    "min_input_speed": ("input speed in the current gear below which a downshift is made even while braking",
                        "rad/s"),
    "overspeed": ("input speed (engine red line) above which a gear is never engaged", "rad/s"),
    "reverse_speed": ("reverse is engaged only with |w_2| below", "rad/s"),
}


@dataclasses.dataclass(frozen=True)
class ShiftSchedule:
    """Shift lines and limits of an N-speed gearbox (speeds in rad/s, pedals 0-1); see the module docstring."""

    gears: int                      # forward gears N
    pedal: tuple                    # accelerator pedal breakpoints, rising
    up: tuple                       # up[g-1]: w_2 of the upshift g -> g+1 at each breakpoint, rad/s
    down: tuple                     # down[g-1]: w_2 of the downshift g+1 -> g at each breakpoint, rad/s
    kickdown_pedal: float
    brake_hard: float
    min_input_after_upshift: float
    max_input_after_downshift: float
    min_input_speed: float
    overspeed: float
    reverse_speed: float
    limp_home: tuple                # candidate limp-home gears, in order of preference
    source: str = ""                # where it was read from (not part of the digest)

    def up_speed(self, g: int, pedal: float) -> float:
        """Output speed (rad/s) above which the upshift g -> g+1 is due at this pedal."""
        return float(np.interp(pedal, self.pedal, self.up[g - 1]))

    def down_speed(self, g: int, pedal: float) -> float:
        """Output speed (rad/s) below which the downshift g+1 -> g is due at this pedal."""
        return float(np.interp(pedal, self.pedal, self.down[g - 1]))

    def values(self) -> dict:
        """Every value that decides a shift (the digest's input)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "source"}

    def scaled(self, line_scale: float = 1.0, down_scale: float = 1.0) -> "ShiftSchedule":
        """This schedule with every shift line's output speed times ``line_scale`` (above 1: every shift later, at
        a higher engine speed; below 1: earlier) and the downshift lines times ``down_scale`` on top of that (below
        1: wider hysteresis), checked as a schedule file is (a downshift line that reaches its upshift line, say,
        is refused in one line); the pedal breakpoints and the input-speed limits stay as they are."""
        table = {**{k: v for k, v in self.values().items() if k not in ("up", "down")}, "pedal": list(self.pedal),
                 "limp_home": list(self.limp_home),
                 "up": {str(g): [w * line_scale for w in line] for g, line in enumerate(self.up, 1)},
                 "down": {str(g): [w * line_scale * down_scale for w in line] for g, line in enumerate(self.down, 1)}}
        return schedule_from_mapping(table, f"{self.source} x {line_scale:g} (down lines x {down_scale:g} more)")

    def summary(self) -> dict:
        """``{"sha256": digest of the values, "source": file}``: the schedule in a run's provenance."""
        text = json.dumps(self.values(), sort_keys=True, separators=(",", ":"))
        return {"sha256": hashlib.sha256(text.encode()).hexdigest(), "source": self.source}


def load_schedule(name_or_path) -> ShiftSchedule:
    """The schedule shipped as ``name`` (e.g. ``"six-speed"``) or read from a TOML path; checked (ParameterError)."""
    path = Path(name_or_path)
    if path.suffix != ".toml" and not path.exists():
        path = SCHEDULE_DIR / f"{name_or_path}.toml"
        if not path.exists():
            shipped = ", ".join(sorted(p.stem for p in SCHEDULE_DIR.glob("*.toml")))
            raise ParameterError(f"no shift schedule {name_or_path!r} (shipped: {shipped}; or a TOML path)")
    data = read_toml(path)
    check_tables(data, path, ("schedule",))
    return schedule_from_mapping(data.get("schedule", {}), str(path))


def schedule_from_mapping(table: dict, where: str = "schedule") -> ShiftSchedule:
    """A checked :class:`ShiftSchedule` from the ``[schedule]`` table ``table``."""
    def fail(key, what):
        raise ParameterError(f"{where}: schedule.{key} {what}")

    known = {"gears", "pedal", "up", "down", "limp_home", *_SCALARS}
    for key in table:
        if key not in known:
            fail(key, f"is not a schedule key (known: {', '.join(sorted(known))})")
    for key in ("gears", "pedal", "up", "down", "limp_home", *_SCALARS):
        if key not in table:
            fail(key, "is missing")
    n = table["gears"]
    if not isinstance(n, int) or isinstance(n, bool) or not 2 <= n <= 15:
        fail("gears", f"= {n!r}: give the number of forward gears, 2-15")
    pedal = _numbers(table["pedal"], "pedal", fail)
    if len(pedal) < 2 or pedal[0] != 0.0 or pedal[-1] != 1.0 or any(b <= a for a, b in zip(pedal, pedal[1:])):
        fail("pedal", "must rise strictly from 0 to 1 (at least two breakpoints)")
    scalars = {}
    for key, (meaning, unit) in _SCALARS.items():
        value = table[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0 or value == float("inf"):
            fail(key, f"= {value!r}: must be a finite number >= 0 ({unit}, {meaning})")
        scalars[key] = float(value)
    for key in ("kickdown_pedal", "brake_hard"):
        if not 0 < scalars[key] <= 1:
            fail(key, f"= {scalars[key]!r}: must be in (0, 1]")
    if not scalars["min_input_after_upshift"] < scalars["max_input_after_downshift"] <= scalars["overspeed"]:
        fail("max_input_after_downshift", "must lie above min_input_after_upshift and at most overspeed")
    lines = {}
    for kind in ("up", "down"):
        tab = table[kind]
        if not isinstance(tab, dict) or sorted(tab) != [str(g) for g in range(1, n)]:
            fail(kind, f"must have one line per gear pair, keys 1..{n - 1} (the lower gear)")
        lines[kind] = tuple(_numbers(tab[str(g)], f"{kind}.{g}", fail) for g in range(1, n))
        for g, line in enumerate(lines[kind], 1):
            if len(line) != len(pedal):
                fail(f"{kind}.{g}", f"has {len(line)} values for {len(pedal)} pedal breakpoints")
            if any(b < a for a, b in zip(line, line[1:])):
                fail(f"{kind}.{g}", "must not fall as the pedal rises (lines monotonic)")
    for g in range(1, n):
        up, down = lines["up"][g - 1], lines["down"][g - 1]
        for p, u, d in zip(pedal, up, down):
            if not d < u:
                fail(f"down.{g}", f"= {d} at pedal {p} is not below up.{g} = {u}: no hysteresis")
        if g > 1 and any(b <= a for a, b in zip(lines["up"][g - 2], up)):
            fail(f"up.{g}", f"must lie above up.{g - 1} at every pedal (lines monotonic over the gears)")
        if g > 1 and any(b <= a for a, b in zip(lines["down"][g - 2], down)):
            fail(f"down.{g}", f"must lie above down.{g - 1} at every pedal (lines monotonic over the gears)")
    limp = table["limp_home"]
    if not isinstance(limp, list) or not limp or any(not isinstance(g, int) or isinstance(g, bool)
                                                     or not 1 <= g <= n for g in limp):
        fail("limp_home", f"= {limp!r}: give a list of forward gears 1..{n}")
    return ShiftSchedule(n, tuple(pedal), lines["up"], lines["down"], limp_home=tuple(limp), source=where,
                         **scalars)


def _numbers(value, key, fail):
    if not isinstance(value, list) or any(isinstance(v, bool) or not isinstance(v, (int, float))
                                          or not np.isfinite(v) for v in value):
        fail(key, f"= {value!r}: must be a list of finite numbers")
    return tuple(float(v) for v in value)


class GearSelector:
    """The gear the TCU wants next, one single step at a time, from the driver's inputs and the output speed.

    ``ratios``: the TCU's speed ratios R_g = w_2/w_1 of gears 1..N (its gearbox belief).
    Call :meth:`select` once per cycle; it answers the current gear while no shift is due.
    Rules, in order: the lever (P, N: neutral; R: reverse at standstill only, else neutral;
    from neutral to D or M the scheduled gear of the speed); a gear the output speed forbids
    (``w_2/R_g`` above ``overspeed``) is never answered; in the current gear above overspeed,
    an upshift; below ``min_input_speed``, a downshift (also while braking); braking hard, no
    other shift; M: a tip +/- is one step up/down when the input speed after it stays within
    ``min_input_after_upshift`` .. ``max_input_after_downshift`` (else the tip is ignored);
    D: kick-down steps down towards the lowest gear within ``max_input_after_downshift`` and below
    that gear's up line at this pedal (so that it does not shift straight back), otherwise the lines: upshift above the up line (if the input after it stays above
    ``min_input_after_upshift``), downshift below the down line (if it stays below
    ``max_input_after_downshift``).
    """

    def __init__(self, schedule: ShiftSchedule, ratios):
        if len(ratios) != schedule.gears:
            raise ParameterError(f"{schedule.source}: a schedule for {schedule.gears} gears, "
                                 f"a gearbox of {len(ratios)}")
        self.schedule = schedule
        self.ratios = tuple(float(r) for r in ratios)
        self._tips = None   # (TipUp, TipDown) counters last seen

    def input_speed(self, gear: int, w_2: float) -> float:
        """Input speed w_1 = w_2/R_g (rad/s) in forward gear ``gear``."""
        return w_2 / self.ratios[gear - 1]

    def allowed(self, gear: int, w_2: float) -> bool:
        """Whether the output speed allows gear ``gear`` (neutral always; reverse at standstill; a forward gear
        below overspeed; no gear the gearbox does not have)."""
        if gear == NEUTRAL:
            return True
        if gear == REVERSE:
            return abs(w_2) <= self.schedule.reverse_speed
        return 1 <= gear <= len(self.ratios) and self.input_speed(gear, w_2) <= self.schedule.overspeed

    def limp_home_gear(self, w_2: float) -> int:
        """The gear of the hydraulic default state: the first of ``limp_home`` the output speed allows (else the top)."""
        return next((g for g in self.schedule.limp_home if self.allowed(g, w_2)), self.schedule.gears)

    def scheduled_gear(self, w_2: float, pedal: float) -> int:
        """The gear of the lines at this speed and pedal, taken up from first (engaging from neutral)."""
        g = 1
        while g < self.schedule.gears and (w_2 > self.schedule.up_speed(g, pedal) or not self.allowed(g, w_2)):
            g += 1
        return g

    def select(self, gear: int, w_2: float, pedal: float = 0.0, brake: float = 0.0, lever: int = Lever.D,
               tip_up: int = 0, tip_down: int = 0) -> int:
        """The gear to be in next (``gear`` itself, or one step from it) for this cycle's inputs."""
        s = self.schedule
        ups, downs = self._tip_events(tip_up, tip_down)
        lever = Lever(lever)
        if lever in (Lever.P, Lever.N):
            return NEUTRAL
        if lever == Lever.R:
            return REVERSE if gear == REVERSE or self.allowed(REVERSE, w_2) else NEUTRAL
        if gear in (NEUTRAL, REVERSE):
            return self.scheduled_gear(w_2, pedal)
        up, down = gear + 1 if gear < s.gears else None, gear - 1 if gear > 1 else None
        w_1 = self.input_speed(gear, w_2)
        if up and w_1 > s.overspeed:
            return up
        if down and w_1 < s.min_input_speed and self.allowed(down, w_2):
            return down
        if brake >= s.brake_hard:
            return gear
        if lever == Lever.M:
            if up and ups > downs and self.input_speed(up, w_2) >= s.min_input_after_upshift:
                return up
            if down and downs > ups and self._downshift_ok(down, w_2):
                return down
            return gear
        if down and pedal >= s.kickdown_pedal and self._downshift_ok(down, w_2, pedal):
            return down
        if up and w_2 > s.up_speed(gear, pedal) and self.input_speed(up, w_2) >= s.min_input_after_upshift:
            return up
        if down and w_2 < s.down_speed(down, pedal) and self._downshift_ok(down, w_2, pedal):
            return down
        return gear

    def _downshift_ok(self, down, w_2, pedal=None):
        """A downshift to ``down`` keeps the input within its limit, and (at ``pedal``) below the up line that
        would take it straight back (a kick-down would shift to and fro)."""
        return (self.input_speed(down, w_2) <= self.schedule.max_input_after_downshift and self.allowed(down, w_2)
                and (pedal is None or w_2 <= self.schedule.up_speed(down, pedal)))

    def _tip_events(self, tip_up, tip_down):
        """Presses of + and - since the last cycle (each counter's change, modulo its 4 bits)."""
        now = (int(tip_up), int(tip_down))
        last, self._tips = self._tips, now
        if last is None:
            return 0, 0
        m = 1 << TIP_BITS
        return (now[0] - last[0]) % m, (now[1] - last[1]) % m
