"""An N-speed clutch-to-clutch gearbox as data: gears, speed ratios, shift elements, engagement matrix.

One file format serves the plant (its truth) and the TCU (its belief); neither reads the other's
instance.  A gearbox is a TOML file with one table ``[gearbox]`` (docs/gearbox.md shows both shipped
files, ``two-speed`` and ``six-speed``, package data of :mod:`shiftbench.plant`)::

    [gearbox]
    name = "six-speed"
    gears = ["1", "2", "3", "4", "5", "6"]
    gear_ratios = [4.171, 2.340, 1.521, 1.143, 0.867, 0.691]   # w_in / w_out, or speed_ratios = [...]
    final_drive_ratio = 3.20                                    # or final_drive = its speed ratio
    I_1 = 0.06    # kg m^2 reflected to the input     I_2 = ... to the output
    line_pressure = 1200.0
    [gearbox.engaged]
    1 = ["A", "D"]
    ...
    [gearbox.elements.A]
    kind = "clutch"
    area = 0.0095            # m^2, with radius (m) and plates: A = area radius 2 plates 1000 (N m/kPa)
    ...

Ratios are the thesis's speed ratios R_g = w_out / w_in (w_2 = R_g w_1 while gear g is engaged),
``final_drive`` the speed ratio R_d of the final drive; a file may give either the speed ratios
or the usual gear ratios (their inverses), never both.  The checks on load (one line naming the key,
:class:`ParameterError`): names unique, speed ratios strictly increasing from first to top gear,
every gear's elements known, and every single-step shift (g, g+1) swapping exactly one element for
one other (:meth:`Gearbox.pair`), the condition of the reduction to the chapter-2 model.
"""
from __future__ import annotations

import dataclasses
import importlib.resources
import pathlib

from .errors import ParameterError
from .params import ParameterSet, check_tables, param, read_toml

__all__ = ["Element", "Gearbox", "load_gearbox", "shipped_gearboxes", "ACTUATORS", "KINDS", "EXHAUSTED_PRESSURE",
           "EXHAUSTED_RATE", "NEUTRAL", "REVERSE"]

#: kinds of shift element: a clutch couples two rotating members, a brake holds one to the case
KINDS = ("clutch", "brake")
#: actuator models (thesis eqs. 20, 21): first order with tau, second order with omega_n and zeta
ACTUATORS = ("first-order", "second-order")
#: an element without command below this pressure (kPa) and rate (kPa/s) is exhausted: in a gearbox with
#: ``refill`` it must fill again (the plant's kernel and the TCU's pressure model alike)
EXHAUSTED_PRESSURE, EXHAUSTED_RATE = 0.5, 5.0
#: gear numbers besides the forward gears 1..N: neutral, and reverse (also the number of the reverse pair,
#: :meth:`Gearbox.pair_gears`)
NEUTRAL, REVERSE = 0, -1
#: N m per (kPa m^3): pressure in kPa times area (m^2) times radius (m) is 1000 N m
_KPA = 1000.0


@dataclasses.dataclass(frozen=True)
class Element(ParameterSet):
    """One shift element (a multi-plate clutch or brake) and its actuator; a table ``[gearbox.elements.NAME]``.

    Its torque capacity at pressure P (kPa) and slip s (rad/s) is
    ``P * A * (mu_static + mu_slope |s|)`` (the thesis's T_ci = P_ci A_i mu_i): :attr:`A` is
    ``capacity`` if given, else from the geometry ``area * radius * 2 plates * 1000``.
    """

    name: str = param("", check=None, doc="element name, unique in the gearbox")
    kind: str = param("clutch", check=None, doc="clutch (two rotating members) or brake (one member to the case)")
    capacity: float = param(None, "N m/kPa", "positive", "A_i: piston area x mean friction radius x friction "
                            "surfaces, per kPa (Table 4.1's A_i); from the geometry when not given", kind=float,
                            lo=0.01, hi=1000)
    area: float = param(None, "m^2", "positive", "piston area", kind=float, lo=1e-5, hi=1)
    radius: float = param(None, "m", "positive", "mean friction radius", kind=float, lo=0.01, hi=1)
    plates: int = param(None, "-", "count", "friction plates (two friction surfaces each)", kind=int, hi=32)
    mu_static: float = param(0.13, "-", "positive", "friction coefficient at zero slip", lo=0.01, hi=1)
    mu_slope: float = param(1e-5, "1/(rad/s)", "finite", "friction slope with |slip|", lo=0, hi=0.001)
    actuator: str = param("second-order", check=None, doc="first-order (tau) or second-order (omega_n, zeta)")
    tau: float = param(None, "s", "positive", "first-order actuator time constant (eq. 20)", kind=float,
                       lo=0.001, hi=1)
    omega_n: float = param(None, "rad/s", "positive", "second-order actuator natural frequency (eq. 21)",
                           kind=float, lo=1, hi=1000)
    zeta: float = param(None, "-", "positive", "second-order actuator damping ratio (eq. 21)", kind=float,
                        lo=0.05, hi=5)
    fill_time: float = param(0.0, "s", "nonnegative", "hydraulic fill time of an exhausted element (eq. 21)",
                             lo=0, hi=10)

    def check(self):
        where = f"element {self.name!r}"
        if self.kind not in KINDS:
            raise ParameterError(f"{where}: kind = {self.kind!r} must be one of {', '.join(KINDS)}")
        if self.actuator not in ACTUATORS:
            raise ParameterError(f"{where}: actuator = {self.actuator!r} must be one of {', '.join(ACTUATORS)}")
        needs = ("tau",) if self.actuator == "first-order" else ("omega_n", "zeta")
        wrong = ("omega_n", "zeta") if self.actuator == "first-order" else ("tau",)
        for key in needs:
            if getattr(self, key) is None:
                raise ParameterError(f"{where}: a {self.actuator} actuator needs {key}")
        for key in wrong:
            if getattr(self, key) is not None:
                raise ParameterError(f"{where}: {key} belongs to the other actuator model, not {self.actuator}")
        geometry = [getattr(self, key) for key in ("area", "radius", "plates")]
        if self.capacity is None and None in geometry:
            raise ParameterError(f"{where}: give capacity, or area, radius and plates")
        if self.capacity is not None and any(v is not None for v in geometry):
            raise ParameterError(f"{where}: give capacity or the geometry (area, radius, plates), not both")

    @property
    def A(self) -> float:
        """The thesis's A_i, N m/kPa: ``capacity``, or ``area * radius * 2 plates * 1000``."""
        if self.capacity is not None:
            return self.capacity
        return self.area * self.radius * 2 * self.plates * _KPA

    @property
    def order(self) -> int:
        """1 for a first-order actuator, 2 for a second-order one."""
        return 1 + ACTUATORS.index(self.actuator)


@dataclasses.dataclass(frozen=True)
class Gearbox(ParameterSet):
    """A gearbox: forward gears, their speed ratios and engaged elements, the elements, the inertias."""

    TOML_TABLE = "gearbox"

    name: str = param("", check=None, doc="name of the gearbox")
    source: str = param("", check=None, doc="where the numbers come from")
    gears: tuple = param(None, check=None, doc="forward gear names, first to top")
    ratios: tuple = param((), "-", "positive", "speed ratio R_g = w_out/w_in of each gear", lo=0.01, hi=10)
    final_drive: float = param(0.288, "-", "positive", "final drive speed ratio R_d", lo=0.05, hi=5)
    elements: tuple = param(None, check=None, doc="the shift elements (Element)")
    engaged: dict = param(None, check=None, doc="gear name -> names of the elements engaged in it")
    reverse_ratio: float = param(None, "-", "positive", "speed ratio of reverse (magnitude; the output turns "
                                 "backwards)", kind=float, lo=0.01, hi=10)
    I_1: float = param(0.05623, "kg m^2", "positive", "inertia reflected to the input (upstream of the "
                       "elements)", lo=0.001, hi=10)
    I_2: float = param(0.03668, "kg m^2", "positive", "inertia reflected to the output (downstream)",
                       lo=0.001, hi=10)
    refill: bool = param(True, check=None, doc="an element exhausted in a slot (no command, pressure gone) fills "
                         "again before it carries torque; false: its fill time counts once, from its first "
                         "command (eq. 21 as the thesis states it)")
    line_pressure: float = param(250.0, "kPa", "positive", "pressure of an element engaged in both gears of "
                                 "the active pair (held, not modelled)", lo=1, hi=5000)

    def check(self):
        n = len(self.gears or ())
        if n < 2:
            raise ParameterError(f"gearbox {self.name!r}: gears must name at least two forward gears")
        if len(set(self.gears)) != n:
            raise ParameterError(f"gearbox {self.name!r}: gears {list(self.gears)} has a name twice")
        if len(self.ratios) != n:
            raise ParameterError(f"gearbox {self.name!r}: {len(self.ratios)} ratios for {n} gears")
        for g in range(n - 1):
            if not self.ratios[g] < self.ratios[g + 1]:
                raise ParameterError(f"gearbox {self.name!r}: speed ratios must increase from gear to gear: "
                                     f"gear {self.gears[g]} {self.ratios[g]:g}, gear {self.gears[g + 1]} "
                                     f"{self.ratios[g + 1]:g}")
        names = [e.name for e in self.elements or ()]
        if len(set(names)) != len(names):
            raise ParameterError(f"gearbox {self.name!r}: elements {names} has a name twice")
        engaged = dict(self.engaged or {})
        missing = [g for g in self.gears if g not in engaged]
        if missing:
            raise ParameterError(f"gearbox {self.name!r}: engaged has no entry for gear(s) {', '.join(missing)}")
        extra = sorted(set(engaged) - set(self.gears) - {"R"})
        if extra:
            raise ParameterError(f"gearbox {self.name!r}: engaged names unknown gear(s) {', '.join(extra)} "
                                 f"(gears: {', '.join(self.gears)}, R)")
        if ("R" in engaged) != (self.reverse_ratio is not None):
            raise ParameterError(f"gearbox {self.name!r}: reverse needs both engaged.R and reverse_ratio")
        for gear, members in engaged.items():
            if len(set(members)) != len(members):
                raise ParameterError(f"gearbox {self.name!r}: engaged.{gear} names an element twice")
            unknown = [e for e in members if e not in names]
            if unknown:
                raise ParameterError(f"gearbox {self.name!r}: engaged.{gear} names unknown element(s) "
                                     f"{', '.join(unknown)} (elements: {', '.join(names)})")
        object.__setattr__(self, "engaged", {g: tuple(engaged[g]) for g in engaged})
        seen = {}
        for gear in engaged:
            other = seen.setdefault(frozenset(engaged[gear]), gear)
            if other != gear:
                raise ParameterError(f"gearbox {self.name!r}: gears {other} and {gear} engage the same elements")
        for g in range(1, n):
            off = set(engaged[self.gears[g - 1]]) - set(engaged[self.gears[g]])
            on = set(engaged[self.gears[g]]) - set(engaged[self.gears[g - 1]])
            if len(off) != 1 or len(on) != 1:
                raise ParameterError(f"gearbox {self.name!r}: the shift {self.gears[g - 1]}-{self.gears[g]} must "
                                     f"swap exactly one element (engaged.{self.gears[g - 1]} = "
                                     f"{list(engaged[self.gears[g - 1]])}, engaged.{self.gears[g]} = "
                                     f"{list(engaged[self.gears[g]])})")

    # --- what the plant and the TCU ask --------------------------------------------------------------
    @property
    def top(self) -> int:
        """Number of forward gears (the top gear's position, 1-based)."""
        return len(self.gears)

    def element(self, name: str) -> Element:
        """The element called ``name``."""
        for e in self.elements:
            if e.name == name:
                return e
        raise ParameterError(f"gearbox {self.name!r} has no element {name!r}")

    def ratio(self, g: int) -> float:
        """Speed ratio R_g of forward gear ``g`` (1-based position); of :data:`REVERSE` negative, -``reverse_ratio``
        (the output turns backwards)."""
        if g == REVERSE:
            self.reverse_partner   # a ParameterError for a gearbox without a reverse it can run
            return -self.reverse_ratio
        self._check_gear(g)
        return self.ratios[g - 1]

    def pair_gears(self, pair: int) -> tuple:
        """The two gears (slot 1's, slot 2's) of pair ``pair``: (g, g+1) for a forward pair named by its lower gear
        g, (:data:`REVERSE`, :attr:`reverse_partner`) for the reverse pair."""
        if pair == REVERSE:
            return REVERSE, self.reverse_partner
        self._check_gear(pair)
        if pair >= self.top:
            raise ParameterError(f"gearbox {self.name!r}: gear {pair} is the top gear, no pair ({pair}, {pair + 1})")
        return pair, pair + 1

    def pair(self, g: int) -> tuple:
        """(off_element, on_element) names of the single-step pair (g, g+1), ``g`` the lower gear (1-based), or of
        the reverse pair (``g`` = :data:`REVERSE`).

        The element engaged in the pair's first gear only (slot 1, off-going in the upshift g -> g+1) and the one
        engaged in its second gear only (slot 2).
        """
        low, high = (self._engaged(gear) for gear in self.pair_gears(g))
        off, = set(low) - set(high)
        on, = set(high) - set(low)
        return off, on

    def held(self, g: int) -> tuple:
        """Names of the elements engaged in both gears of pair ``g`` (forward or :data:`REVERSE`): held at line
        pressure."""
        low, high = (self._engaged(gear) for gear in self.pair_gears(g))
        return tuple(e for e in low if e in high)

    def slot_sources(self, old: int, new: int, neutral: bool = False) -> tuple:
        """Where each slot element of pair ``new`` takes its pressure state from as pair ``old`` is switched to it
        (docs/gearbox.md, "Pair switching"): ``0`` or ``1``, the slot of ``old`` it was in (its state as it was);
        ``"held"``, held in ``old`` (line pressure, filled); ``"exhausted"`` (it must fill).  ``neutral``: the switch
        with no gear engaged, in which a held element enters exhausted (it lets go as the new pair's is applied)."""
        slots, held = self.pair(old), self.held(old)
        return tuple(slots.index(e) if e in slots else "held" if e in held and not neutral else "exhausted"
                     for e in self.pair(new))

    @property
    def reverse_partner(self) -> int:
        """The forward gear of the reverse pair: one that swaps exactly one element with R, preferring those in
        which R's own element is first gear's launch element (slot 1 of the pair (1, 2)), so that N -> R and N -> D
        engage the same element; the lowest of them.  A :class:`ParameterError` without reverse, or for a reverse
        that shares no element but one with any forward gear."""
        if self.reverse_ratio is None:
            raise ParameterError(f"gearbox {self.name!r} has no reverse (engaged.R and reverse_ratio)")
        rev = set(self.engaged["R"])
        one_swap = [g for g in range(1, self.top + 1)
                    if len(rev - set(self._engaged(g))) == 1 and len(set(self._engaged(g)) - rev) == 1]
        if not one_swap:
            raise ParameterError(f"gearbox {self.name!r}: reverse {sorted(rev)} swaps more than one element with "
                                 f"every forward gear (the plant runs single-swap pairs only)")
        launch = self.pair(1)[0]
        return next((g for g in one_swap if rev - set(self._engaged(g)) == {launch}), one_swap[0])

    def _engaged(self, gear: int) -> tuple:
        return self.engaged["R" if gear == REVERSE else self.gears[gear - 1]]

    def _check_gear(self, g):
        if not (isinstance(g, int) and 1 <= g <= self.top):
            raise ParameterError(f"gearbox {self.name!r}: gear {g!r} is not one of 1..{self.top}")

    # --- files ---------------------------------------------------------------------------------------
    @classmethod
    def from_mapping(cls, mapping, where=None):
        """From the ``[gearbox]`` table (see the module docstring for its keys)."""
        where = where or "gearbox"
        if not isinstance(mapping, dict):
            raise ParameterError(f"{where} must be a table")
        data = dict(mapping)
        for speed, usual, key in (("speed_ratios", "gear_ratios", "ratios"),
                                  ("final_drive", "final_drive_ratio", "final_drive"),
                                  ("reverse_speed_ratio", "reverse_gear_ratio", "reverse_ratio")):
            if speed in data and usual in data:
                raise ParameterError(f"{where}: give {speed} or {usual}, not both")
            if usual in data:
                value = data.pop(usual)
                try:
                    data[key] = tuple(1.0 / v for v in value) if key == "ratios" else 1.0 / value
                except (TypeError, ZeroDivisionError):
                    raise ParameterError(f"{where}: {usual} = {value!r} must be {'a list of ' if key == 'ratios' else ''}"
                                         f"positive number{'s' if key == 'ratios' else ''}") from None
            elif speed in data and speed != key:
                data[key] = data.pop(speed)
        elements = data.pop("elements", {})
        if not isinstance(elements, dict) or not all(isinstance(v, dict) for v in elements.values()):
            raise ParameterError(f"{where}: elements must be tables [gearbox.elements.NAME]")
        data["elements"] = tuple(Element.from_mapping({"name": name, **table}, where=f"{where} elements.{name}")
                                 for name, table in elements.items())
        gears = data.get("gears", ())
        if not isinstance(gears, (list, tuple)) or not all(isinstance(g, str) for g in gears):
            raise ParameterError(f"{where}: gears = {gears!r} must be a list of names (text)")
        data["gears"] = tuple(gears)
        engaged = data.get("engaged", {})
        if not isinstance(engaged, dict) or not all(
                isinstance(v, list) and all(isinstance(e, str) for e in v) for v in engaged.values()):
            raise ParameterError(f"{where}: engaged must be a table of gear = [element names]")
        return super().from_mapping(data, where=where)

    def values(self) -> dict:
        """Every field as the ``[gearbox]`` table writes it (elements as tables by name): the provenance's."""
        out = super().values()
        out["elements"] = {e.name: {k: v for k, v in e.values().items() if k != "name"} for e in self.elements}
        out["engaged"] = {g: list(v) for g, v in self.engaged.items()}
        out["gears"] = list(self.gears)
        out["ratios"] = list(self.ratios)
        return out

    def non_default(self) -> dict:
        """The whole gearbox: a gearbox has no meaningful default to differ from."""
        return self.values()


def shipped_gearboxes() -> dict:
    """Name -> path of the gearbox files shipped with shiftbench."""
    folder = importlib.resources.files("shiftbench.plant") / "gearboxes"
    return {pathlib.Path(str(p)).stem: pathlib.Path(str(p)) for p in folder.iterdir() if p.name.endswith(".toml")}


def load_gearbox(name_or_path) -> Gearbox:
    """The gearbox of a shipped name ("two-speed", "six-speed") or of a TOML file's ``[gearbox]`` table."""
    shipped = shipped_gearboxes()
    path = shipped.get(str(name_or_path))
    if path is None:
        path = pathlib.Path(name_or_path)
        if path.suffix != ".toml":
            raise ParameterError(f"gearbox {str(name_or_path)!r}: neither a shipped gearbox "
                                 f"({', '.join(sorted(shipped))}) nor a .toml file")
    data = read_toml(path)
    check_tables(data, path, ("gearbox",))
    if "gearbox" not in data:
        raise ParameterError(f"{path}: no [gearbox] table")
    return Gearbox.from_mapping(data["gearbox"], where=f"{path} [gearbox]")
