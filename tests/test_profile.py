"""The thesis profile (docs/thesis-profile.md): each switch shows the printed behaviour on the bus, shipped its own.

Each switch is turned on alone on the shipped calibration (``[tcu] SWITCH = printed value``) and the run's
CAN log shows what the printed text says; the same run without it shows the shipped behaviour.  The
printed laws (eqs. 25, 27) and the continuous MSSC gains are checked by recomputing each cycle's
command from the log's own signals (the TCU's speed front end rerun on the logged sensor frames, the
logged pressures, torques and desired values) with the printed equation: the log's P_d2 follows it,
the shipped law's does not.
"""
import math

import numpy as np
import pytest

from shiftbench.params import ParameterError
from shiftbench.plant.sensors import NOISE_PRESETS, SENSOR_PRESETS, SensorParams
from shiftbench.tcu import trajectories as tj
from shiftbench.tcu.calibration import PROFILES, SWITCH_CHOICES, Calibration
from shiftbench.tcu.mssc import design
from shiftbench.tcu.signals import ShiftPhase
from shiftbench.tools.cli import main
from shiftbench.tools.logs.reading import read_log
from shiftbench.tools.running.scenario import load_setup, setup_from_tables
from shiftbench.tools.running.simulation import simulate
from shiftbench.tools.thesis.estimation import log_speeds
from shiftbench.dbc.enums import SENSOR_KINDS

DT = 0.016
K_SHIFT = round(0.5 / DT)    # the request's cycle (t_shift 0.5 s)


def run(tmp_path, name, tcu=None, sensors=None, kind=None, **scenario):
    """(setup, SimulationResult, decoded log) of one lockstep run with ``[tcu]`` / ``[sensors]`` keys."""
    log = tmp_path / f"{name}.blf"
    setup = setup_from_tables({"tcu": tcu or {}, "sensors": sensors or {}}, sensor_kind=kind,
                              **{"duration": 2.3, **scenario})
    return setup, simulate(setup, log=log), read_log(log)


def cycles(d, message, signal):
    """A TCU frame's signal per cycle (the TCU answers every cycle from 0: row k is cycle k)."""
    assert np.array_equal(d.messages["TcuStatus"]["CycleEcho"], np.arange(len(d.messages["TcuStatus"]["CycleEcho"])))
    return np.asarray(d.messages[message][signal], dtype=float)


def first(flags):
    return int(np.flatnonzero(flags)[0])


# --- the profile and its plumbing ------------------------------------------------------------------------

def test_the_thesis_profile_sets_every_switch_to_its_printed_value_on_every_sensor_kind():
    printed = PROFILES["thesis"]
    assert set(SWITCH_CHOICES) <= set(printed) and {"release_at_trigger_2", "ramp_from_trigger_1", "quality_tau",
                                                      "trigger_1", "trigger_2"} <= set(printed)
    pairs = set()
    for kind in SENSOR_KINDS:
        shipped, thesis = Calibration.for_kind(kind), Calibration.for_kind(kind, {"profile": "thesis"})
        assert shipped.profile == "shipped" and thesis.profile == "thesis"
        assert all(getattr(thesis, k) == v for k, v in printed.items()), kind
        assert all(getattr(shipped, k) == SWITCH_CHOICES[k][0] for k in SWITCH_CHOICES), kind
        assert thesis.quality_tau == 0.0
        pairs.add((thesis.trigger_1, thesis.trigger_2))
        # everything but the switches is the kind's own calibration
        assert {k: v for k, v in thesis.values().items() if k not in printed and k != "profile"} == \
               {k: v for k, v in shipped.values().items() if k not in printed and k != "profile"}
    assert pairs == {(0.2, 0.6)}                        # one trigger pair for every kind
    assert Calibration.for_kind("noisy-speed").trigger_2 == 0.8   # the shipped pair is per kind
    assert set(SENSOR_PRESETS) == set(PROFILES)


def test_one_departure_alone_either_way():
    """Keys beside the profile override it: the thesis with one shipped choice, the shipped with one printed."""
    back = Calibration.for_kind("noisy-speed", {"profile": "thesis", "quality_tau": 0.08})
    assert back.quality_tau == 0.08 and back.release_at_trigger_2 and back.accel_law == "eq-27"
    alone = Calibration.for_kind("edge-time", {"release_at_trigger_2": True})
    assert alone.profile == "shipped" and alone.non_default() == {"release_at_trigger_2": True}


def test_profile_picks_the_plant_sensor_preset_and_the_tcu_never_reads_it(tmp_path):
    """``--profile thesis`` (or ``[tcu] profile``): the TCU's calibration and the plant's noise on w_2 only, as each
    node's provenance in the log says; a [sensors] key the run sets wins over the preset."""
    log = tmp_path / "thesis.blf"
    assert main(["simulate", "--profile", "thesis", "--sensors", "noisy-speed", "--duration", "1.2", "--log",
                 str(log), "--json"]) in (0, 1)
    prov = read_log(log).provenance
    assert prov["tcu"][0]["Calibration"]["set"]["profile"] == "thesis"
    assert prov["plant"][0]["SensorParams"]["set"]["noise_shafts"] == "output"
    by_table = setup_from_tables({"tcu": {"profile": "thesis"}}, sensor_kind="noisy-speed")
    assert by_table.sensors.noise_shafts == "output" and by_table.calibration.release_at_trigger_2
    kept = setup_from_tables({"tcu": {"profile": "thesis"}, "sensors": {"noise_shafts": "all"}})
    assert kept.sensors.noise_shafts == "all"
    assert load_setup().sensors.noise_shafts == "all" and load_setup().calibration.profile == "shipped"


def test_a_wrong_profile_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[tcu]\nprofile = "thesi"\n')
    assert main(["simulate", "--scenario", str(bad), "--log", str(tmp_path / "x.blf")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "thesi" in err[0] and "thesis" in err[0], err
    with pytest.raises(SystemExit) as exit:
        main(["simulate", "--profile", "printed"])
    assert exit.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "printed" in err[0], err
    assert not (tmp_path / "x.blf").exists()


@pytest.mark.parametrize("command", ["simulate", "bench", "series", "plant", "tcu"])
def test_every_run_command_takes_the_profile(command, capsys):
    with pytest.raises(SystemExit):
        main([command, "--help"])
    assert "--profile {shipped,thesis}" in capsys.readouterr().out


def test_a_bench_hands_the_profile_to_its_plant_and_tcu():
    """bench's children load the same set-up: the profile is among the options it hands them."""
    import argparse
    from shiftbench.tools.running.runargs import NODE_OPTIONS, ONE_SHIFT_OPTIONS, add_setup_arguments, setup_argv
    parser = argparse.ArgumentParser()
    add_setup_arguments(parser, ONE_SHIFT_OPTIONS)
    argv = setup_argv(parser.parse_args(["--profile", "thesis", "--sensors", "noisy-speed"]), NODE_OPTIONS)
    assert argv == ["--sensors", "noisy-speed", "--profile", "thesis"]
    child = argparse.ArgumentParser()
    add_setup_arguments(child, NODE_OPTIONS)
    from shiftbench.tools.running.runargs import setup_from_args
    setup = setup_from_args(child.parse_args(argv))
    assert setup.calibration.profile == "thesis" and setup.sensors.noise_shafts == "output"


def test_a_sweep_varies_the_profile(tmp_path):
    from shiftbench.tools.running.sweep import design as sweep_design, load_spec
    spec = tmp_path / "profiles.toml"
    spec.write_text('[sensors]\nkind = "noisy-speed"\n[tcu]\nsensor_kind = "noisy-speed"\n'
                    '[sweep]\nname = "profiles"\nsampling = "grid"\n'
                    '[sweep.axes]\n"tcu.profile" = ["shipped", "thesis"]\n')
    runs = sweep_design(load_spec(spec))
    assert [(r.setup.calibration.profile, r.setup.calibration.scheme_start, r.setup.sensors.noise_shafts)
            for r in runs] == [("shipped", "fill-end", "all"), ("thesis", "shift-start", "output")]


# --- the noise readings ----------------------------------------------------------------------------------

def test_both_readings_of_example_5_1s_noise_are_presets():
    assert NOISE_PRESETS["0.22 (rad/s)^2"] == 0.22
    rpm2 = NOISE_PRESETS["0.22 rpm^2"]
    assert rpm2 == pytest.approx(0.22 * (2 * math.pi / 60) ** 2) == pytest.approx(0.0024126, rel=1e-4)
    assert SensorParams(noise="0.22 rpm^2").noise_variances == (NOISE_PRESETS["0.22 rpm^2"],) * 3
    assert SensorParams().noise_variances == (0.22, 0.22, 0.22) == SensorParams(noise="0.22 (rad/s)^2").noise_variances
    assert SensorParams(noise_shafts="output", noise_output=0.5).noise_variances == (0.0, 0.5, 0.0)
    for bad, what in (({"noise": "0.22"}, "choose from"), ({"noise": "0.22 rpm^2", "noise_output": 0.1}, "preset"),
                      ({"noise_shafts": "output", "noise_wheel": 0.3}, "noise_wheel"),
                      ({"noise_shafts": "input"}, "choose from")):
        with pytest.raises(ParameterError, match=what):
            SensorParams(**bad)


@pytest.mark.parametrize("sensors, noisy, std", [
    ({}, (True, True, True), math.sqrt(0.22)),
    ({"noise_shafts": "output"}, (False, True, False), math.sqrt(0.22)),
    ({"noise_shafts": "output", "noise": "0.22 rpm^2"}, (False, True, False), math.sqrt(NOISE_PRESETS["0.22 rpm^2"])),
], ids=["shipped, every shaft", "thesis, w_2 only", "thesis, w_2 only, rpm^2"])
def test_the_noise_is_on_the_bus_where_the_sensors_put_it(tmp_path, sensors, noisy, std):
    """The noisy-speed frames against the plant's truth at each cycle instant: noise where the switch puts it,
    the speed itself (within the frame's resolution) on the quiet shafts."""
    _, r, d = run(tmp_path, "noise", sensors=sensors, kind="noisy-speed", duration=1.0)
    truth = r.truth[::4][1:]          # the truth sample at each cycle instant (4 per 16 ms cycle), cycles 1..
    m = d.messages
    logged = {"w_1": m["PlantSpeeds"]["SpeedInputShaft"], "w_2": m["PlantSpeeds"]["SpeedOutputShaft"],
              "w_wf": m["PlantWheelSpeed"]["SpeedDrivenWheel"]}
    for (name, speed), is_noisy in zip(logged.items(), noisy):
        n = min(len(speed), len(truth))
        err = np.asarray(speed[1:n], dtype=float) - truth[name][:n - 1]
        if is_noisy:
            assert 0.8 * std < np.std(err) < 1.2 * std, (name, np.std(err), std)
        else:
            assert np.max(np.abs(err)) < 0.02, (name, np.max(np.abs(err)))


# --- the rule-based module (§3.2.1) ----------------------------------------------------------------------

def test_release_at_trigger_2_sets_the_off_going_to_zero_at_t3(tmp_path):
    """§3.2.1 (d): P_d1 = 0 from trigger #2; before trigger #1 the plain ramp (a)-(b), between the two the
    zero-slip floor (c).  Shipped: the floor holds the off-going after trigger #2 until trigger #3."""
    cal = Calibration()
    for switch, name in ((False, "shipped"), (True, "printed")):
        _, _, d = run(tmp_path, name, tcu={"release_at_trigger_2": switch})
        P_d1 = cycles(d, "TcuPressureCmd", "P_d1")
        k1, k2, k3 = (first(cycles(d, "TcuStatus", f"Trigger{i}")) for i in (1, 2, 3))
        assert K_SHIFT < k1 < k2 < k3
        if switch:
            assert np.all(P_d1[k2:] == 0.0)
            ramp = cal.P_hold - cal.off_rate * DT * np.arange(k1 - K_SHIFT)
            assert np.allclose(P_d1[K_SHIFT:k1], ramp, atol=0.03)
        else:
            # the hold floor, falling as the on-coming takes the torque (measured 67.6, 50.9, 38.8 kPa)
            assert np.all(P_d1[k2:k2 + 3] > 30.0) and np.all(np.diff(P_d1[k2:k3]) <= 0.0), P_d1[k2:k3]


def test_ramp_from_trigger_1_or_from_the_calibrated_fill_end(tmp_path):
    """An early fill (-0.1 s) fires trigger #1 during the calibrated fill.  Shipped: the on-coming ramp starts
    then; printed (§3.2.1 b): P_d2 stays at the fill pressure and the phase FILL until t1 = t0 + fill_time."""
    cal = Calibration()
    k_t1 = K_SHIFT + round(cal.fill_time / DT)
    for switch in (True, False):
        _, _, d = run(tmp_path, f"ramp-{switch}", tcu={"ramp_from_trigger_1": switch}, fill_time_error=-0.1)
        P_d2, phase = cycles(d, "TcuPressureCmd", "P_d2"), cycles(d, "TcuStatus", "ShiftPhase")
        k1 = first(cycles(d, "TcuStatus", "Trigger1"))
        assert k1 < k_t1 - 1
        if switch:
            assert phase[k1] == ShiftPhase.TORQUE and P_d2[k1 + 1] == pytest.approx(cal.P_fill + cal.on_rate * DT)
        else:
            assert np.all(P_d2[K_SHIFT:k_t1] == cal.P_fill) and np.all(phase[K_SHIFT:k_t1] == ShiftPhase.FILL)
            assert phase[k_t1] == ShiftPhase.TORQUE


def _raw_crossings(d, cal, fractions):
    """The first cycles at which the logged quality indicator itself has dropped by ``fractions`` of
    initial - target (the TCU's q0: the mean of the q0_window cycles up to the request's)."""
    q = cycles(d, "TcuControl", "QualityAccel")
    n = round(cal.q0_window / DT)
    q0 = float(np.mean(q[K_SHIFT - n + 1:K_SHIFT + 1]))
    T_e = float(d.messages["EcmEngineStatus"]["EngineTorque"][K_SHIFT])
    target = tj.quasi_steady_A_o(cal, 2, T_e, tj.load_from_A_o(cal, 1, T_e, q0))
    drop = (q0 - q) / (q0 - target)
    return [K_SHIFT + first(drop[K_SHIFT:] >= f) for f in fractions]


@pytest.mark.parametrize("estimator", ["true", "scheme-a"])
def test_the_triggers_compare_the_raw_indicator_with_one_pair_for_every_kind(tmp_path, estimator):
    """quality_tau = 0 and the printed pair (0.2, 0.6) on noisy speed: triggers #1 and #2 fire in the cycles the
    logged indicator itself crosses 20 % and 60 % of its drop.  Shipped: the 80 ms filter and the kind's 0.8
    fire trigger #2 later than the raw indicator's 80 % crossing."""
    printed = Calibration.for_kind("noisy-speed", {"quality_tau": 0.0, "trigger_2": 0.6})
    _, _, d = run(tmp_path, "raw", tcu={"quality_tau": 0.0, "trigger_2": 0.6}, kind="noisy-speed",
                  estimator=estimator, duration=1.2)
    fired = [first(cycles(d, "TcuStatus", f"Trigger{i}")) for i in (1, 2)]
    assert fired == _raw_crossings(d, printed, (0.2, 0.6))
    shipped = Calibration.for_kind("noisy-speed")
    _, _, d = run(tmp_path, "filtered", kind="noisy-speed", estimator=estimator, duration=1.2)
    assert first(cycles(d, "TcuStatus", "Trigger2")) > _raw_crossings(d, shipped, (0.8,))[0]


# --- the speed phase (§3.2.2, §3.2.3) --------------------------------------------------------------------

def _speed_phase(d):
    phase = cycles(d, "TcuStatus", "ShiftPhase")
    k = np.flatnonzero(phase == ShiftPhase.SPEED)
    return k[0], k[-1]


def test_the_levels_of_figs_3_2_3_3(tmp_path):
    """speed_target = levels: A_od holds one level over speed_time from trigger #3, then the end level; the
    shipped slip plan's A_od rises and falls on its half-cosine edges with the slip feedback."""
    cal = Calibration()
    for target in ("levels", "slip-plan"):
        _, _, d = run(tmp_path, target, tcu={"speed_target": target})
        A_od = cycles(d, "TcuControl", "DesiredAccel")
        k3, k_end = _speed_phase(d)
        # the plan starts half the slip window before trigger #3: its level lasts speed_time from then
        k_level = k3 - cal.speed_window // 2 + round(cal.speed_time / DT)
        during = A_od[k3:min(k_level - 1, k_end)]
        if target == "levels":
            assert np.ptp(during) <= 0.011, np.ptp(during)
            if k_level + 1 <= k_end:
                assert np.all(A_od[k_level + 1:k_end + 1] < during[0] - 1.0)
        else:
            assert np.ptp(during) > 3.0, np.ptp(during)


def _tcu_inputs(d, cal):
    """What the TCU measured each cycle, rebuilt from the log: angles and speeds (its front end rerun on the
    sensor frames), the off-going torque estimate T_c1 (pressure sensor x slip direction, windowed slip)."""
    k, w, theta = log_speeds(d, cal.teeth)
    n = len(d.messages["TcuStatus"]["CycleEcho"])    # the cycles the TCU answered (the plant's last one is not)
    assert np.array_equal(k[:n], np.arange(n))
    k, w, theta = k[:n], w[:n], theta[:n]
    P_c1 = np.asarray(d.messages["PlantPressures"]["PressureC1"], dtype=float)[:n]
    phi1 = theta[:, 0] - theta[:, 1] / cal.R_1
    n = cal.speed_window
    s1 = np.zeros(len(k))
    s1[n:] = (phi1[n:] - phi1[:-n]) / (n * DT)
    T_c1 = np.where(np.abs(s1) < cal.slip_detect, 0.0, np.copysign(np.maximum(P_c1, 0.0) * cal.A_1 * cal.mu_1, s1))
    return w, theta, T_c1


def _eq_27_steps(d, cal):
    """Per speed-phase cycle: the logged change of P_d2 and the change eq. (27) asks for (kPa), unclipped cycles."""
    w, theta, T_c1 = _tcu_inputs(d, cal)
    A_od, S = cycles(d, "TcuControl", "DesiredAccel"), cycles(d, "TcuControl", "S_1Accel")
    P_d2 = cycles(d, "TcuPressureCmd", "P_d2")
    twist = cal.R_d * theta[:, 1] - theta[:, 2]
    T_fd = cal.C_t * (cal.R_d * w[:, 1] - w[:, 2])
    k3, k_end = _speed_phase(d)
    ks = np.arange(k3 + 1, k_end + 1)
    sat = np.clip(S[ks] / cal.phi_3, -1, 1)
    dT = cal.R_2 * (cal.I_2 * (A_od[ks] - A_od[ks - 1]) + cal.R_d * (cal.K_s2 * (twist[ks] - twist[ks - 1])
                    + T_fd[ks] - T_fd[ks - 1]) - (T_c1[ks] - T_c1[ks - 1]) / cal.R_1
                    - DT * cal.I_2 * cal.alpha_3 * sat)
    free = (P_d2[ks] > 0.1) & (P_d2[ks - 1] > 0.1) & (P_d2[ks] < cal.P_max) & (P_d2[ks - 1] < cal.P_max)
    return (P_d2[ks] - P_d2[ks - 1])[free], (dT / (cal.A_2 * cal.mu_2))[free]


def test_eq_27_as_printed_is_the_speed_phase_law_on_the_bus(tmp_path):
    """accel_law = eq-27: each cycle's P_d2 change is R_2 [I_2 dA_od + R_d dT_s + R_d dT_fd - I_2 alpha_3 sat(S/phi_3)
    dt - dT_c1/R_1]/(A_2 mu_2) of the logged signals (dT_s = K_s2 times the twist angle's change, eq. 15), to the
    command's 0.05 kPa (measured: at most 0.041); the shipped law's changes are not (up to 31 kPa off)."""
    cal = Calibration()
    _, _, d = run(tmp_path, "eq27", tcu={"accel_law": "eq-27"}, duration=2.6)
    logged, printed = _eq_27_steps(d, cal)
    assert len(logged) > 30 and np.max(np.abs(logged - printed)) <= 0.06, np.max(np.abs(logged - printed))
    _, _, d = run(tmp_path, "quasi-static", tcu={})
    logged, printed = _eq_27_steps(d, cal)
    assert np.max(np.abs(logged - printed)) > 2.0


def _eq_25_commands(d, cal, gains):
    """Per speed-phase cycle: the logged P_d2 and eqs. (23), (25) of the logged signals with MSSC ``gains``."""
    w, _, T_c1 = _tcu_inputs(d, cal)
    m = design(DT, [cal.B_1, cal.B_2], [cal.C_1, cal.C_2], [cal.K_s2 * cal.R_d], cal.delta_1)
    T_s, T_sd = cycles(d, "TcuControl", "QualityTorque"), cycles(d, "TcuControl", "DesiredTorque")
    P_d2 = cycles(d, "TcuPressureCmd", "P_d2")
    k3, k_end = _speed_phase(d)
    ks = np.arange(k3 + 2, k_end + 1)
    S1 = T_s - T_sd
    dT_sd = np.zeros(len(T_sd))
    dT_sd[1:] = np.diff(T_sd) / DT
    w_2d = (dT_sd - gains[0] * np.clip(S1 / m.delta[0], -1, 1) + cal.K_s2 * w[:, 2]) / (cal.K_s2 * cal.R_d)
    S2 = w[:, 1] - w_2d
    T_fd = cal.C_t * (cal.R_d * w[:, 1] - w[:, 2])
    T_c2 = cal.R_2 * (cal.R_d * (T_s[ks] + T_fd[ks]) + cal.I_2 * ((w_2d[ks] - w_2d[ks - 1]) / DT
                      - gains[1] * np.clip(S2[ks] / m.delta[1], -1, 1)) - T_c1[ks] / cal.R_1)
    free = (P_d2[ks] > 0.1) & (P_d2[ks] < cal.P_max)
    return P_d2[ks][free], (T_c2 / (cal.A_2 * cal.mu_2))[free]


@pytest.mark.parametrize("gains", ["discrete", "continuous"])
def test_eq_25_as_printed_with_either_gains_is_the_speed_phase_law_on_the_bus(tmp_path, gains):
    """torque_law = eq-25: P_d2 = T_c2/(A_2 mu_2) with T_c2 of (25) and w_2d of (23) from the logged speeds, torque
    and T_sd, to the command's 0.05 kPa (measured: at most 0.027), with the gains of ``mssc_gains`` -- appendix B's
    middle of each range, or the continuous law's lower ends -- and not with the other's (median 0.48 kPa off);
    the shipped law is not (25) of the measured speeds (median 6-10 kPa off)."""
    cal = Calibration()
    m = design(DT, [cal.B_1, cal.B_2], [cal.C_1, cal.C_2], [cal.K_s2 * cal.R_d], cal.delta_1)
    own, other = (m.k, m.k_min) if gains == "discrete" else (m.k_min, m.k)
    _, _, d = run(tmp_path, "eq25", tcu={"torque_law": "eq-25", "mssc_gains": gains}, quality="torque",
                  estimator="sensor", duration=2.6)
    logged, printed = _eq_25_commands(d, cal, own)
    assert len(logged) > 30
    assert np.max(np.abs(logged - printed)) <= 0.06, np.max(np.abs(logged - printed))
    assert np.median(np.abs(logged - _eq_25_commands(d, cal, other)[1])) > 0.3
    _, _, d = run(tmp_path, "shipped-torque", tcu={"mssc_gains": gains}, quality="torque", estimator="sensor")
    logged, printed = _eq_25_commands(d, cal, own)
    assert np.median(np.abs(logged - printed)) > 3.0


# --- Schemes I and II (§6.2) -----------------------------------------------------------------------------

@pytest.mark.parametrize("strategy", ["scheme1", "scheme2"])
def test_the_schemes_start_their_off_going_at_shift_start(tmp_path, strategy):
    """scheme_start = shift-start: Scheme I's P_d1 = 0 from the request cycle, Scheme II's ramp starts there;
    shipped: both hold P_hold until the calibrated fill end."""
    cal = Calibration()
    k_t1 = K_SHIFT + round(cal.fill_time / DT)
    for start in ("shift-start", "fill-end"):
        _, _, d = run(tmp_path, f"{strategy}-{start}", tcu={"scheme_start": start}, strategy=strategy)
        P_d1 = cycles(d, "TcuPressureCmd", "P_d1")
        assert np.all(P_d1[:K_SHIFT] == cal.P_hold)
        if start == "fill-end":
            assert np.all(P_d1[K_SHIFT:k_t1] == cal.P_hold)
        elif strategy == "scheme1":
            assert np.all(P_d1[K_SHIFT:k_t1] == 0.0)
        else:
            ramp = np.maximum(cal.P_hold - cal.scheme2_off_rate * DT * np.arange(k_t1 - K_SHIFT), 0.0)
            assert np.allclose(P_d1[K_SHIFT:k_t1], ramp, atol=0.03) and ramp[1] < cal.P_hold


def test_the_doc_has_a_row_for_every_switch_and_states_the_hold_rule():
    """docs/thesis-profile.md: one row per switch of the thesis profile (the trigger pair in trigger_2's row), the
    reading of the garbled symbols, the two noise readings, the seeds rule."""
    from pathlib import Path
    from shiftbench.tools.thesis.profile import DOC_BEGIN, DOC_END, SWITCHES
    from shiftbench.tools.thesis.reproduce import doc_summary
    doc = Path(__file__).resolve().parents[1] / "docs" / "thesis-profile.md"
    block = doc_summary(doc, DOC_BEGIN, DOC_END)
    names = {s.name for s in SWITCHES}
    assert set(PROFILES["thesis"]) - {"trigger_1"} | set(SENSOR_PRESETS["thesis"]) == names
    assert all(f"| `{s.name} = " in block for s in SWITCHES) and "| `profile = thesis` |" in block
    text = doc.read_text()
    for needed in ('"R_l" is **R_1**', '"R_d (A_o − A_od)" is **R_d dT_s/dt**', "**T_fd** is the downstream",
                   "0.22 (2π/60)² = 0.0024 (rad/s)²", "**The shipped default is the (rad/s)² reading**",
                   "holds when it holds at 4 of the 5 seeds or more"):
        assert needed in text, needed
