"""The TCU calibration: its own copy of the nominal powertrain model and every shift-control constant.

A real TCU carries its calibration, not the plant: the model constants below are the
TCU's *nominal* values (Table 4.1 defaults), independent of what the plant simulates,
so a plant with different parameters is a model error the controllers must tolerate.
One calibration per sensor kind serves every fill-time case (no per-case tuning).
Pressures in kPa, torques in N m, speeds in rad/s; ``A_i`` in N m/kPa as in the plant
(T = P A mu).

The shipped defaults are the calibration of the default sensor kind, ``edge-time``:
``calibration.toml`` beside this module (table ``[tcu]``; equal to the dataclass
defaults).  Each other kind has an override file ``calibration-<kind>.toml`` (table
``[tcu]``) holding only what differs, and :meth:`Calibration.for_kind` lays a run's own
calibration keys over the shipped calibration of its kind.  What differs is the trigger
filter, for the noise each kind leaves on the acceleration estimate:

* ``edge-time``: edge periods resolve the speed to 0.003 rad/s; the acceleration
  estimators smooth what is left, so the triggers see the estimate through a 20 ms
  filter (``quality_tau``; about one cycle) and trigger #2 fires at 60 % of the drop.
  Each cycle an estimate's triggers lag the ideal run's costs ~0.07 in the under-filled
  (+0.1 s) case's dip (measured: trigger #2 one cycle after the ideal run's: dip 0.04
  lower; two cycles: 0.11), so the trigger filter must not add cycles to an estimator
  that already lags by one.
* ``pulse-count``, ``noisy-speed``: one count of a 69-tooth wheel in 16 ms is
  356 rad/s^2, and 0.22 (rad/s)^2 of speed noise is 41 rad/s^2 RMS on a direct
  difference; the 80 ms filter and trigger #2 at 80 % keep the noise that gets through
  the estimators off the triggers (measured on noisy speed with the edge-time filter:
  Scheme A's dip 0.12-0.14 above the ideal run's at fill errors -0.1 and 0 s, the
  triggers fired by noise).

Two profiles (``profile``; docs/thesis-profile.md): ``shipped``, the calibration above and
the default, and ``thesis``, the controllers as the thesis prints them.  Every departure of
``shipped`` from the printed text is one field of this set (a *switch*); :data:`PROFILES`
gives the printed value of each, and :meth:`Calibration.for_kind` lays the profile's values
over the kind's calibration and a run's own keys over both, so that one departure can be
turned on or off alone (e.g. ``profile = "thesis"`` with ``quality_tau = 0.08``, or the
shipped profile with ``release_at_trigger_2 = true``).
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from ..dbc.enums import DEFAULT_SENSOR_KIND, SENSOR_KINDS
from ..params import ParameterError, ParameterSet, param

__all__ = ["Calibration", "DEFAULT_TOML", "KIND_TOML", "PROFILES", "DEFAULT_PROFILE", "SWITCH_CHOICES",
           "ParameterError"]

DEFAULT_TOML = Path(__file__).with_name("calibration.toml")
#: sensor kind -> the file of what its calibration changes in the default kind's (table [tcu])
KIND_TOML = {kind: DEFAULT_TOML.with_name(f"calibration-{kind}.toml") for kind in SENSOR_KINDS
             if kind != DEFAULT_SENSOR_KIND}
DEFAULT_PROFILE = "shipped"
#: the text switches and their values: the shipped choice first, then the printed one
SWITCH_CHOICES = {
    "accel_law": ("quasi-static", "eq-27"),
    "torque_law": ("desired-speed", "eq-25"),
    "mssc_gains": ("discrete", "continuous"),
    "scheme_start": ("fill-end", "shift-start"),
    "speed_target": ("slip-plan", "levels"),
}


@dataclasses.dataclass(frozen=True)
class Calibration(ParameterSet):
    """Calibration of the TCU shift strategies (§3.2, §6.2, appendix B)."""

    # --- nominal model (Table 4.1): the TCU's own copy
    I_e: float = param(0.1995, "kg m^2", "positive", "engine + pump inertia", lo=0.01, hi=10)
    I_1: float = param(0.05623, "kg m^2", "positive", "transmission upstream inertia", lo=0.001, hi=10)
    I_2: float = param(0.03668, "kg m^2", "positive", "transmission downstream inertia", lo=0.001, hi=10)
    I_wf: float = param(0.8822, "kg m^2", "positive", "driven wheel inertia", lo=0.05, hi=50)
    I_wr: float = param(0.8822, "kg m^2", "positive", "undriven wheel inertia", lo=0.05, hi=50)
    K_s2: float = param(6221.0, "N m/rad", "positive", "output shaft stiffness", lo=10, hi=1000000.0)
    C_t: float = param(186.63, "N m s/rad", "nonnegative", "downstream damping", lo=0, hi=10000.0)
    M_h: float = param(1644.0, "kg", "positive", "vehicle mass", lo=100, hi=100000.0)
    h_f: float = param(0.31, "m", "positive", "driven wheel radius", lo=0.1, hi=1.5)
    h_r: float = param(0.315, "m", "positive", "undriven wheel radius", lo=0.1, hi=1.5)
    R_1: float = param(0.3609, "-", "positive", "first gear speed ratio", lo=0.05, hi=5)
    R_2: float = param(0.6481, "-", "positive", "second gear speed ratio", lo=0.05, hi=5)
    R_d: float = param(0.288, "-", "positive", "final drive speed ratio", lo=0.05, hi=5)
    A_1: float = param(6.045, "N m/kPa", "positive", "off-going clutch area x radius", lo=0.1, hi=100)
    A_2: float = param(6.045, "N m/kPa", "positive", "on-coming clutch area x radius", lo=0.1, hi=100)
    mu_1: float = param(0.17, "-", "positive", "off-going friction coefficient (nominal)", lo=0.01, hi=1)
    mu_2: float = param(0.17, "-", "positive", "on-coming friction coefficient (nominal)", lo=0.01, hi=1)
    tau_c1: float = param(0.025, "s", "positive", "off-going actuator time constant (eq. 20)", lo=0.001, hi=1)
    omega_n: float = param(2 * math.pi * 8.0, "rad/s", "positive", "on-coming actuator natural frequency (eq. 21)", lo=1, hi=1000)
    zeta: float = param(0.7, "-", "positive", "on-coming actuator damping ratio (eq. 21)", lo=0.05, hi=5)

    # --- speed sensors (the plant's SensorParams must agree: kind and teeth are not sent on the bus)
    sensor_kind: str = param(DEFAULT_SENSOR_KIND, check=None,
                             doc=f"sensor kind the TCU expects on the bus: {', '.join(SENSOR_KINDS)}")
    teeth_input: int = param(69, "1/rev", "count", "teeth of the input-shaft speed sensor wheel", lo=1, hi=10000)
    teeth_output: int = param(69, "1/rev", "count", "teeth of the output-shaft speed sensor wheel", lo=1, hi=10000)
    teeth_wheel: int = param(69, "1/rev", "count", "teeth of the driven-wheel tone ring", lo=1, hi=10000)

    # --- gear hold and fill (§3.2.1 a, b)
    P_hold: float = param(250.0, "kPa", "positive", "off-going pressure holding first gear (of Table 4.1's clutch; a "
                          "gearbox element gets the pressure of the same capacity, for_pair)", lo=1, hi=2000)
    P_full: float = param(250.0, "kPa", "positive", "on-coming pressure after lock-up (holds second gear; per element "
                          "as P_hold)", lo=1, hi=2000)
    fill_time: float = param(0.3, "s", "nonnegative", "estimated on-coming fill time (t1 - t0)", lo=0, hi=10)
    P_fill: float = param(40.0, "kPa", "nonnegative", "on-coming fill pressure command", lo=0, hi=2000)

    # --- rule-based torque phase (§3.2.1 b-e)
    off_rate: float = param(250.0, "kPa/s", "positive", "off-going ramp-down rate from t0", lo=1, hi=100000.0)
    off_rate_fast: float = param(1500.0, "kPa/s", "positive", "intensified off-going ramp-down after trigger #1", lo=1, hi=100000.0)
    hold_margin: float = param(1.15, "-", "positive", "off-going floor = margin x pressure that keeps its slip at zero", lo=0.5, hi=10)
    on_rate: float = param(500.0, "kPa/s", "positive", "on-coming ramp-up rate from t1", lo=1, hi=100000.0)
    P_lock_bound: float = param(110.0, "kPa", "positive", "on-coming upper bound: estimated lock-up pressure", lo=1, hi=2000)
    lock_margin: float = param(1.05, "-", "positive", "the on-coming upper bound is at least this times the reported "
                               "engine torque over its A mu (it must take the whole input torque over)", lo=0.5, hi=10)
    q0_window: float = param(0.2, "s", "positive", "pre-shift window averaged for the initial quality level and the road load", lo=0.001, hi=5)
    quality_tau: float = param(0.02, "s", "nonnegative", "low-pass time constant of the quality indicator seen by the triggers", lo=0, hi=5)
    trigger_1: float = param(0.2, "fraction", "fraction", "trigger #1 on A_o: drop of the quality indicator, fraction of initial - target")
    trigger_2: float = param(0.6, "fraction", "fraction", "trigger #2 on A_o: drop of the quality indicator, fraction of initial - target")
    trigger_1_torque: float = param(0.1, "fraction", "fraction", "trigger #1 on T_s (the output torque lags A_o: earlier)")
    trigger_2_torque: float = param(0.5, "fraction", "fraction", "trigger #2 on T_s")
    slip_angle: float = param(0.7, "rad", "positive", "trigger #3: off-going slip angle theta_1 - theta_2/R_1 accumulated since shift start", lo=0.001, hi=100)
    slip_detect: float = param(6.0, "rad/s", "positive", "windowed off-going slip above which its torque counts as sliding", lo=0.001, hi=1000)
    lock_angle: float = param(0.3, "rad", "positive", "on-coming lock: largest spread of theta_1 - theta_2/R_2 over lock_cycles", lo=0.001, hi=100)
    lock_cycles: int = param(4, "cycles", "positive", "cycles over which the on-coming slip angle must stand still", lo=1, hi=1000)
    speed_window: int = param(4, "cycles", "positive", "window of the slip speeds taken from shaft angles", lo=1, hi=1000)
    output_window: int = param(8, "cycles", "positive", "Schemes I/II: window of the output speed w_2 from its shaft angle", lo=1, hi=1000)
    accel_window: int = param(6, "cycles", "positive", "window of the input acceleration from shaft angles (second difference)", lo=1, hi=1000)

    # --- desired speed-phase trajectory (Figs. 3.2, 3.3)
    speed_time: float = param(0.75, "s", "positive", "desired speed-phase time (sets the inertia torque)", lo=0.01, hi=10)
    speed_edge: float = param(0.25, "fraction", "fraction", "fraction of speed_time spent raising and lowering the slip rate")
    slip_gain: float = param(4.0, "1/s", "nonnegative", "correction of the desired trajectory by the on-coming slip error", lo=0, hi=1000)

    # --- acceleration-based sliding surface S = A_o - A_od (§3.2.3)
    alpha_3: float = param(400.0, "rad/s^3", "positive", "sliding gain alpha_3 (eq. 26)", lo=0.001, hi=1000000.0)
    phi_3: float = param(20.0, "rad/s^2", "positive", "boundary layer of S = A_o - A_od", lo=0.001, hi=10000.0)

    # --- torque-based multiple-surface sliding control (§3.2.2, appendix B design inputs)
    delta_1: float = param(60.0, "N m", "positive", "desired regulation bound of S_1 = T_s - T_sd", lo=0.001, hi=10000.0)
    B_1: float = param(400.0, "N m/s", "nonnegative", "B1,B2,B3 of surface 1: bound on cycle change of dT_sd, dT_s and model error", lo=0, hi=1000000.0)
    B_2: float = param(15.0, "rad/s^2", "nonnegative", "B1,B2,B3 of surface 2: bound on cycle change of dw_2d, dw_2 and model error", lo=0, hi=100000.0)
    C_1: float = param(0.1, "-", "nonnegative", "relative uncertainty of g_1 = K_s2 R_d", lo=0, hi=10)
    C_2: float = param(0.3, "-", "nonnegative", "relative uncertainty of g_2 = 1/(R_2 I_2)", lo=0, hi=10)

    # --- Schemes I and II (§6.2): output-speed sliding control
    scheme_lambda: float = param(3.0, "1/s", "positive", "output-speed surface gain (S = w_2 - w_2d)", lo=0.001, hi=1000)
    scheme_phi: float = param(1.0, "rad/s", "positive", "boundary layer of the output-speed surface", lo=0.001, hi=1000)
    scheme_torque_time: float = param(0.15, "s", "nonnegative", "Schemes I/II: desired trajectory holds the torque-phase target this long before the speed-phase profile", lo=0, hi=10)
    scheme2_off_rate: float = param(4000.0, "kPa/s", "positive", "Scheme II off-going ramp-down rate", lo=1, hi=100000.0)

    # --- the thesis as printed (docs/thesis-profile.md): the profile, and each departure of shipped as a switch
    profile: str = param(DEFAULT_PROFILE, check=None,
                         doc="shipped (the calibrated controllers) or thesis (as printed: every switch below, "
                             "quality_tau = 0, one trigger pair for every sensor kind); keys given beside it "
                             "override its values")
    release_at_trigger_2: bool = param(False, check=None,
                                       doc="off-going as §3.2.1 (c)-(d) print it: held at zero slip (the hold floor) "
                                           "only from trigger #1, command zero from trigger #2 (false: never below "
                                           "the hold floor until trigger #3)")
    ramp_from_trigger_1: bool = param(True, check=None,
                                      doc="trigger #1 during the fill ends it and starts the on-coming ramp (false: "
                                          "as §3.2.1 (b), the ramp starts at the calibrated fill end t1 only)")
    accel_law: str = param("quasi-static", check=None,
                           doc="acceleration-based speed phase: quasi-static (T_c2d of the plan, integrated "
                               "switching term, actuator lead) or eq-27 (the printed rate law integrated)")
    torque_law: str = param("desired-speed", check=None,
                            doc="torque-based speed phase: desired-speed (T_fd at w_2d, S_2 from the torque "
                                "signal) or eq-25 (as printed: T_fd and S_2 from the measured speeds)")
    mssc_gains: str = param("discrete", check=None,
                            doc="MSSC gains: discrete (appendix B, the middle of each gain range) or continuous "
                                "(§3.2.2: the smallest gains of the sliding conditions (22), (24), no loop-time "
                                "bound)")
    speed_target: str = param("slip-plan", check=None,
                              doc="the hybrid's speed-phase target: slip-plan (half-cosine slip-rate edges, "
                                  "slip_gain feedback) or levels (Figs. 3.2/3.3: one level that closes the slip in "
                                  "speed_time, then the end level; no feedback)")
    scheme_start: str = param("fill-end", check=None,
                              doc="Schemes I/II: the off-going drops (I) or starts its ramp (II) at fill-end "
                                  "(the calibrated fill end) or shift-start (§6.2: at the beginning of the shift)")

    # --- downshifts and coast shifts (tcu/strategies.py, docs/shift-types.md): one element slipping under
    # control takes the input speed to the new gear's synchronous speed, the on-coming engages there
    fill_time_1: float = param(0.0, "s", "nonnegative", "estimated fill time of the low gear's element (P_d1), the "
                               "on-coming one of a downshift (Table 4.1's C1 has no fill)", lo=0, hi=10)
    sync_time: float = param(0.4, "s", "positive", "desired time of a speed phase that a slipping element shapes "
                             "(downshifts)", lo=0.01, hi=10)
    sync_gain: float = param(15.0, "1/s", "nonnegative", "feedback of the on-coming slip error in that speed phase",
                             lo=0, hi=1000)
    sync_band: float = param(3.0, "rad/s", "positive", "the on-coming engages once its slip is this close to zero",
                             lo=0.01, hi=100)
    sync_torque_share: float = param(0.7, "fraction", "fraction", "share of the engine's torque a power-on "
                                     "downshift's speed phase may spend on the input's inertia: its plan takes at "
                                     "least that long", lo=0.05)
    release_rate: float = param(4000.0, "kPa/s", "positive", "an off-going element's release once the on-coming "
                                "carries the torque (downshifts, coast upshift)", lo=1, hi=100000.0)
    torque_cut: float = param(0.0, "fraction", "fraction", "share of the driver's torque at shift start the TCU asks "
                              "the engine controller to take off: a fast reduction in the speed phase of power-on "
                              "upshifts, a limit over the closing half of a power-on downshift's (0: no "
                              "intervention, the thesis)", hi=0.9)
    coast_torque: float = param(10.0, "N m", "finite", "engine torque at or below which a requested shift is a coast "
                                "shift (above the idle-speed controller's own torque at a stop)", lo=-1000, hi=1000)

    # --- launch from standstill (tcu/launch.py, docs/drive.md): the first-gear element the 1-2 upshift releases
    # slips as the launch clutch (no torque converter); speeds of the input shaft, rad/s
    P_kiss: float = param(0.2, "kPa", "positive", "kiss pressure: keeps an element filled (one without command "
                          "exhausts): the launch element's at a stop, a synchronising shift's on-coming; its torque P A mu too small to move the car on its brake (0.26 N m on "
                          "the six-speed's D: 12 N at the wheels)", lo=0.05, hi=50)
    launch_speed_min: float = param(125.66, "rad/s", "positive", "launch speed the element holds the input (engine) at "
                                    "with the pedal just pressed (1200 rpm)", lo=10, hi=1000)
    launch_speed_max: float = param(251.33, "rad/s", "positive", "launch speed at full pedal (2400 rpm); linear in the "
                                    "pedal between", lo=10, hi=1000)
    launch_kp: float = param(1.0, "N m/(rad/s)", "nonnegative", "launch element torque per rad/s of input speed above "
                             "the launch speed (on the engine torque the engine controller reports)", lo=0, hi=100)
    launch_ki: float = param(2.0, "N m/rad", "nonnegative", "integral gain of that speed error", lo=0, hi=1000)
    launch_lock_slip: float = param(10.0, "rad/s", "positive", "the launch element closes to P_hold once its slip "
                                    "w_1 - w_2/R_1 is below this for launch_lock_cycles", lo=0.1, hi=200)
    launch_lock_cycles: int = param(3, "cycles", "count", "cycles the slip must stay below launch_lock_slip", lo=1,
                                    hi=1000)
    launch_open_speed: float = param(104.72, "rad/s", "positive", "in first gear an input speed below this opens the "
                                     "launch element (kiss pressure, or slip control on the pedal): the engine keeps "
                                     "idling (1000 rpm; above the engine's idle speed); it locks only with w_2/R_1 "
                                     "above this + launch_lock_slip", lo=10, hi=1000)
    launch_ready_speed: float = param(157.08, "rad/s", "nonnegative", "a 2-1 requested with first gear's input "
                                      "speed w_2/R_1 below this (1500 rpm) is no shift: second's element lets go and "
                                      "first's goes to its kiss point (launch-ready), as the launch control would "
                                      "open first gear again within about a shift's time (0: every 2-1 locks first)",
                                      lo=0, hi=1000)

    P_max: float = param(400.0, "kPa", "positive", "largest pressure command", lo=1, hi=2000)
    shift_timeout: float = param(2.5, "s", "positive", "shift aborted (ShiftTimeout) if not locked this long after the request", lo=0.05, hi=60)

    # --- fault memory and safe states (tcu/safety.py)
    frame_timeout: float = param(0.1, "s", "positive", "a plant frame lost this long (k = round(frame_timeout / its "
                                 "GenMsgCycleTime) cycles) sets its fault", lo=0.001, hi=10)
    error_window: int = param(16, "cycles", "count", "window of the lost-frame and corrupt-frame counts", lo=1, hi=1000)
    loss_limit: int = param(5, "frames", "count", "frames of one plant message lost within error_window that set its "
                            "fault", lo=1, hi=1000)
    error_limit: int = param(3, "frames", "count", "corrupt frames of one message within error_window that set its fault",
                             lo=1, hi=1000)
    max_shaft_accel: float = param(2000.0, "rad/s^2", "positive", "a shaft speed changing faster (plus two pulse "
                                   "quanta per cycle) is implausible", lo=1, hi=1000000.0)
    pressure_tolerance: float = param(50.0, "kPa", "positive", "a pressure sensor this far from the model of the "
                                      "commands is off", lo=1, hi=2000)
    pressure_cycles: int = param(5, "cycles", "count", "cycles a pressure sensor must be off to be implausible",
                                 lo=1, hi=1000)
    heal_cycles: int = param(8, "cycles", "count", "consecutive good cycles after which a fault heals", lo=1, hi=10000)
    # --- shift-to-shift adaptation (tcu/adaptation.py; the TCU's --adapt)
    adapt_gain: float = param(0.5, "fraction", "fraction", "share of the detected fill-time and friction error the "
                              "memory corrects after each shift", lo=0.05)
    adapt_step: float = param(0.05, "s", "positive", "largest change of the learned fill time in one shift", lo=0.001, hi=1)
    adapt_range: float = param(0.25, "s", "positive", "the learned fill time stays within fill_time +- this", lo=0.001, hi=5)
    adapt_friction_step: float = param(0.05, "-", "positive", "largest change of the learned on-coming friction "
                                       "factor in one shift", lo=0.001, hi=1)
    adapt_friction_range: float = param(0.3, "-", "positive", "the learned friction factor stays within 1 +- this",
                                        lo=0.01, hi=0.5)
    adapt_onset: float = param(20.0, "N m", "positive", "on-coming torque, observed from speeds and engine torque, "
                               "that marks its onset (the observer's pre-shift noise must stay below a third of it)",
                               lo=1, hi=1000)
    adapt_window: int = param(2, "cycles", "positive", "half-width of the centred angle differences of the on-coming "
                              "torque observer", lo=1, hi=20)
    adapt_fit_cycles: int = param(8, "cycles", "positive", "cycles after the onset that the fill-end fit uses",
                                  lo=1, hi=100)

    TOML_TABLE = "tcu"

    def check(self):
        if self.sensor_kind not in SENSOR_KINDS:
            raise ParameterError(f"Calibration.sensor_kind = {self.sensor_kind!r}: choose from {', '.join(SENSOR_KINDS)}")
        for name, choices in {"profile": tuple(PROFILES), **SWITCH_CHOICES}.items():
            if getattr(self, name) not in choices:
                raise ParameterError(f"Calibration.{name} = {getattr(self, name)!r}: choose from {', '.join(choices)}")
        if not self.R_1 < self.R_2:
            raise ParameterError("Calibration.R_1 must be < R_2 (1-2 upshift)")
        if not (self.trigger_1 < self.trigger_2 and self.trigger_1_torque < self.trigger_2_torque):
            raise ParameterError("Calibration.trigger_1 must be < trigger_2 (and trigger_1_torque < trigger_2_torque)")
        if self.speed_edge > 0.5:
            raise ParameterError("Calibration.speed_edge must be <= 0.5")
        if not self.launch_open_speed + self.launch_lock_slip < self.launch_speed_min <= self.launch_speed_max:
            raise ParameterError(f"Calibration: launch_open_speed + launch_lock_slip ({self.launch_open_speed:g} + "
                                 f"{self.launch_lock_slip:g} rad/s) < launch_speed_min ({self.launch_speed_min:g}) <= "
                                 f"launch_speed_max ({self.launch_speed_max:g}) does not hold: a launch would lock "
                                 f"where first gear opens again")
        if not self.P_kiss < self.P_hold:
            raise ParameterError(f"Calibration.P_kiss = {self.P_kiss:g} kPa must be below P_hold = {self.P_hold:g} kPa")

    @classmethod
    def from_toml(cls, path=DEFAULT_TOML, table=None):
        """Calibration from table ``[tcu]`` of a TOML file (default: the shipped defaults).

        Missing keys keep the dataclass defaults (the default kind's); :meth:`for_kind`
        lays a file over the shipped calibration of its sensor kind instead.
        """
        return super().from_toml(path, table)

    @classmethod
    def for_kind(cls, kind: str | None = None, mapping: dict | None = None, where: str | None = None):
        """The shipped calibration of sensor kind ``kind``, its profile's values and the keys of ``mapping``
        (a ``[tcu]`` table) over it, in this order.

        ``kind`` None: the mapping's own ``sensor_kind``, else the default kind.  A
        ``sensor_kind`` in ``mapping`` other than ``kind`` is replaced by ``kind``
        (``--sensors KIND`` sets the kind of plant and TCU alike).  The profile is the
        mapping's ``profile`` (default ``shipped``, which changes nothing).
        """
        from ..params import read_toml
        if mapping is None:
            mapping = {}
        elif not isinstance(mapping, dict):
            return cls.from_mapping(mapping, where=where)   # says what is wrong with it
        kind = kind or mapping.get("sensor_kind") or DEFAULT_SENSOR_KIND
        if kind not in SENSOR_KINDS:
            raise ParameterError(f"Calibration.sensor_kind = {kind!r}: choose from {', '.join(SENSOR_KINDS)}")
        profile = mapping.get("profile", DEFAULT_PROFILE)
        if profile not in PROFILES:
            raise ParameterError(f"{where or 'Calibration'}: profile = {profile!r}: choose from {', '.join(PROFILES)}")
        shipped = {}
        if kind in KIND_TOML:
            shipped = read_toml(KIND_TOML[kind]).get(cls.TOML_TABLE, {})
        return cls.from_mapping({**shipped, **PROFILES[profile], **mapping, "sensor_kind": kind},
                                where=where or f"calibration for {kind} sensors")

    # --- derived nominal quantities
    @property
    def J_engine(self):
        """Inertia that the on-coming clutch decelerates in the speed phase (engine + upstream), kg m^2."""
        return self.I_e + self.I_1

    @property
    def J_vehicle(self):
        """Vehicle-side inertia referred to w_2 (downstream + wheels + mass), kg m^2."""
        wheel = self.I_wf + self.I_wr * (self.h_f / self.h_r) ** 2 + self.M_h * self.h_f ** 2
        return self.I_2 + wheel * self.R_d ** 2

    @property
    def teeth(self):
        """Teeth of the (input shaft, output shaft, driven wheel) sensor wheels."""
        return self.teeth_input, self.teeth_output, self.teeth_wheel

    def gear_ratio(self, gear):
        return self.R_1 if gear == 1 else self.R_2

    def for_pair(self, gearbox, g: int) -> "Calibration":
        """This calibration on the pair (g, g+1) of ``gearbox`` (a :class:`shiftbench.gearbox.Gearbox`, the TCU's
        belief, read from the shared gearbox format, never from the plant's parameters), or on its reverse pair
        (``g`` = ``REVERSE``: R_1 the magnitude of reverse's speed ratio, the TCU measuring the output as reverse turns
        it).

        Slot 1 (R_1, A_1, mu_1, ``tau_c1``, ``fill_time_1``) takes the element engaged in g only, slot 2
        (R_2, A_2, mu_2, ``omega_n``, ``zeta``, ``fill_time``) the one engaged in g+1 only; the final drive
        and the reflected inertias are the gearbox's.  The TCU models slot 1 first-order and slot 2
        second-order (eqs. 20, 21): a second-order slot-1 element is taken as the lag 2 zeta/omega_n, a
        first-order slot-2 element as zeta = 1, omega_n = 2/tau (the same lag).  Everything else (the
        shift constants, the vehicle) stays this calibration's, but for the pressures that stand for a torque:
        the estimated lock-up pressure ``P_lock_bound`` and the holding pressures ``P_hold`` (slot 1) and
        ``P_full`` (slot 2), each scaled by the ratio of its element's A mu to this calibration's, so that every
        element holds its gear with the torque capacity Table 4.1's clutch has at them (257 N m at 250 kPa:
        2.5 times Table 4.1's 102.7 N m, 1.3 times the 2-litre map engine's full-load peak of 196 N m; the
        six-speed's elements at 250 kPa itself hold 146-325 N m and the smaller ones slip at full load), at most
        the largest command ``P_max`` (the six-speed's B and E: 400 kPa, 250 and 233 N m).
        """
        low, high = (gearbox.element(name) for name in gearbox.pair(g))
        tau = low.tau if low.order == 1 else 2.0 * low.zeta / low.omega_n
        omega_n, zeta = (high.omega_n, high.zeta) if high.order == 2 else (2.0 / high.tau, 1.0)
        R_1, R_2 = (abs(gearbox.ratio(gear)) for gear in gearbox.pair_gears(g))
        return self.replace(R_1=R_1, R_2=R_2, R_d=gearbox.final_drive,
                            I_1=gearbox.I_1, I_2=gearbox.I_2, A_1=low.A, A_2=high.A, mu_1=low.mu_static,
                            mu_2=high.mu_static, tau_c1=tau, omega_n=omega_n, zeta=zeta, fill_time_1=low.fill_time,
                            fill_time=high.fill_time,
                            P_hold=min(self.P_hold * ((self.A_1 * self.mu_1) / (low.A * low.mu_static)), self.P_max),
                            P_full=min(self.P_full * ((self.A_2 * self.mu_2) / (high.A * high.mu_static)), self.P_max),
                            P_lock_bound=self.P_lock_bound * ((self.A_2 * self.mu_2) / (high.A * high.mu_static)))


_DEFAULTS = {f.name: f.default for f in dataclasses.fields(Calibration)}
#: profile -> the values it gives the switches (laid over the sensor kind's calibration by
#: Calibration.for_kind).  ``thesis``: every departure of the shipped calibration from the
#: printed text turned back (docs/thesis-profile.md has the table, the text and why):
PROFILES = {
    DEFAULT_PROFILE: {},
    "thesis": {
        "release_at_trigger_2": True,    # §3.2.1 (d): "the off-going clutch pressure command is set to zero"
        "ramp_from_trigger_1": False,    # §3.2.1 (b): the ramp starts "at the end of the estimated fill time"
        "quality_tau": 0.0,              # the indicator itself, no low-pass before the triggers
        # §3.2.1 (c), (d): one "first" and one "second specified percentage"; the default kind's pair for all
        "trigger_1": _DEFAULTS["trigger_1"], "trigger_2": _DEFAULTS["trigger_2"],
        # eqs. (25), (27), §3.2.2, §6.2, Figs. 3.2/3.3
        **{name: choices[1] for name, choices in SWITCH_CHOICES.items()},
    },
}
