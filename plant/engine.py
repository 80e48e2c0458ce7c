"""The engine: Table 4.1's constant torque, or the map of a typical 2-litre petrol engine (docs/engine.md).

``EngineParams`` (TOML table ``[engine]``) chooses the engine with ``mode``:

* ``"constant"`` (the default, the thesis): the engine torque is ``PlantParams.T_e``
  in every cycle, nothing controls it; the engine controller reports it and
  denies every torque request (there is nothing to reduce it with).
* ``"map"``: a naturally aspirated 2.0-litre four-stroke petrol engine.  Its brake
  torque at relative air charge u (0 .. 1: the throttle's part-load axis) and
  speed w is ``T_e = u (T_full(w) + T_f(w)) - T_f(w)``: the indicated torque at
  optimal spark is proportional to the air charge, and ``T_full`` is the
  full-load curve (wide-open throttle, a table over speed), ``T_f`` the friction
  torque of a friction-mean-effective-pressure law
  ``fmep = f_0 + f_1 N + f_2 N^2`` (N in 1000 rpm) times ``V_d / (4 pi)``.
  Fuel follows a Willans line: the fuel power is the indicated power over a
  constant efficiency, ``dm_f/dt = T_i w / (e Q_LHV)`` with ``T_i = T_e + T_f``
  (0 with the fuel cut).  Engine speed limits: the idle speed the engine
  controller holds (its idle-speed controller) and the rev limiter's fuel cut.

Bus-free and without numba: the engine controller (:mod:`.ecm`) and the plant
node use these functions once per cycle.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..params import ParameterError, ParameterSet, param

__all__ = ["EngineParams", "ENGINE_MODES", "RPM"]

ENGINE_MODES = ("constant", "map")
RPM = math.pi / 30.0   # rad/s per rpm
# a four-stroke engine fires each cylinder once in two revolutions
_REVOLUTIONS_PER_CYCLE = 2


@dataclasses.dataclass(frozen=True)
class EngineParams(ParameterSet):
    """The engine and its controller's calibration; TOML table ``[engine]`` (docs/engine.md: where each number
    comes from)."""

    TOML_TABLE = "engine"

    mode: str = param("constant", check=None, doc="constant: PlantParams.T_e in every cycle (Table 4.1, no engine "
                      "control); map: the 2-litre petrol engine of docs/engine.md")
    displacement: float = param(2.0e-3, "m^3", "positive", "swept volume V_d of all cylinders", lo=1e-4, hi=0.02)
    cylinders: int = param(4, "-", "count", "cylinders (a four-stroke engine: one firing per cylinder in two "
                           "revolutions)", lo=1, hi=16)
    full_load_speed: tuple = param((1000.0, 2000.0, 3000.0, 4000.0, 4500.0, 5000.0, 6000.0, 6500.0), "rpm",
                                   "positive", "speeds of the full-load curve, increasing", lo=100, hi=20000)
    full_load_torque: tuple = param((135.0, 172.0, 183.0, 193.0, 196.0, 191.0, 177.0, 162.0), "N m", "positive",
                                    "brake torque at wide-open throttle at each full_load_speed (held beyond "
                                    "the ends)", lo=1, hi=2000)
    fmep_0: float = param(97.0, "kPa", "nonnegative", "friction mean effective pressure: constant term", lo=0, hi=500)
    fmep_1: float = param(15.0, "kPa/krpm", "nonnegative", "friction mean effective pressure: term in N/1000 rpm",
                          lo=0, hi=200)
    fmep_2: float = param(5.0, "kPa/krpm^2", "nonnegative", "friction mean effective pressure: term in "
                          "(N/1000 rpm)^2", lo=0, hi=100)
    willans_efficiency: float = param(0.38, "-", "fraction", "Willans line: indicated work per fuel energy",
                                      lo=0.05, hi=0.6)
    fuel_lhv: float = param(43.0e6, "J/kg", "positive", "lower heating value of the fuel (petrol)", lo=1e6, hi=1.5e8)
    idle_speed: float = param(800.0, "rpm", "positive", "idle speed the idle-speed controller holds", lo=300, hi=3000)
    idle_band: float = param(400.0, "rpm", "nonnegative", "with the pedal released the idle-speed controller "
                             "acts below idle_speed + idle_band (above it: overrun fuel cut)", lo=0, hi=3000)
    idle_kp: float = param(1.5, "N m/(rad/s)", "nonnegative", "idle-speed controller: proportional gain", lo=0, hi=100)
    idle_ki: float = param(15.0, "N m/rad", "nonnegative", "idle-speed controller: integral gain", lo=0, hi=1000)
    idle_torque_max: float = param(40.0, "N m", "nonnegative", "idle-speed controller: largest torque it asks for",
                                   lo=0, hi=500)
    speed_max: float = param(6500.0, "rpm", "positive", "rev limiter: above it the fuel is cut", lo=1000, hi=20000)
    tau_air: float = param(0.15, "s", "positive", "air path (throttle and intake manifold filling): time constant of "
                           "the torque of the air charge", lo=0.005, hi=5)
    request_timeout: int = param(3, "cycles", "count", "a torque request whose frames have not come for this many "
                                 "cycles times out (back to the driver's demand)", lo=1, hi=1000)

    def check(self):
        if self.mode not in ENGINE_MODES:
            raise ParameterError(f"EngineParams.mode = {self.mode!r}: choose from {', '.join(ENGINE_MODES)}")
        if len(self.full_load_speed) != len(self.full_load_torque) or len(self.full_load_speed) < 2:
            raise ParameterError(f"EngineParams: full_load_speed and full_load_torque must be lists of the same "
                                 f"length, at least 2 (not {len(self.full_load_speed)} and "
                                 f"{len(self.full_load_torque)})")
        if any(b <= a for a, b in zip(self.full_load_speed, self.full_load_speed[1:])):
            raise ParameterError("EngineParams.full_load_speed must increase")

    @property
    def is_map(self) -> bool:
        return self.mode == "map"

    # --- the engine's physics (w in rad/s, torques in N m) -----------------------------------------
    def full_load(self, w: float) -> float:
        """Brake torque at wide-open throttle at speed ``w`` (linear in the table, held beyond its ends)."""
        return float(np.interp(w / RPM, self.full_load_speed, self.full_load_torque))

    def friction(self, w: float) -> float:
        """Friction torque T_f at speed ``w`` (>= 0): fmep(N) V_d / (4 pi), fmep in Pa."""
        n = max(w, 0.0) / RPM / 1000.0
        fmep = 1e3 * (self.fmep_0 + self.fmep_1 * n + self.fmep_2 * n * n)
        return fmep * self.displacement / (2.0 * math.pi * _REVOLUTIONS_PER_CYCLE)

    def torque(self, charge: float, w: float) -> float:
        """Brake torque at relative air charge ``charge`` (0 .. 1, optimal spark) and speed ``w``."""
        T_f = self.friction(w)
        return charge * (self.full_load(w) + T_f) - T_f

    def fuel_rate(self, T_e: float, w: float) -> float:
        """Fuel mass flow, kg/s, delivering brake torque ``T_e`` at speed ``w`` (Willans line; 0 under fuel cut:
        ``T_e`` at or below -T_f)."""
        return self.fuel_mass(T_e, w, max(w, 0.0))

    def fuel_mass(self, T_e: float, w: float, angle: float) -> float:
        """Fuel mass, kg, of a crank angle ``angle`` (rad) turned at brake torque ``T_e`` and about speed ``w``:
        the indicated work ``T_i angle`` over the Willans efficiency and the heating value."""
        T_i = max(T_e + self.friction(w), 0.0)
        return T_i * angle / (self.willans_efficiency * self.fuel_lhv)

    def combustion_cycle(self, w: float) -> float:
        """Duration of one combustion cycle (two revolutions), s, at speed ``w`` (rad/s; at least idle speed)."""
        return 2.0 * math.pi * _REVOLUTIONS_PER_CYCLE / max(w, self.idle_speed * RPM)

    def firing_interval(self, w: float) -> float:
        """Time between two firings, s: a combustion cycle over the cylinders."""
        return self.combustion_cycle(w) / self.cylinders
