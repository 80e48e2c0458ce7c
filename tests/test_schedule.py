"""The shift schedule (tcu/schedules/*.toml): checked on load, versioned by its digest; the gear selector's rules."""
import itertools
import math

import pytest

from shiftbench.errors import ParameterError
from shiftbench.params import read_toml
from shiftbench.tcu.schedule import (NEUTRAL, REVERSE, SCHEDULE_DIR, GearSelector, Lever, load_schedule,
                                     schedule_from_mapping)

#: the six-speed's speed ratios R_g = w_2/w_1 (1 / the gear ratios 4.171 ... 0.691)
RATIOS = tuple(1.0 / i for i in (4.171, 2.340, 1.521, 1.143, 0.867, 0.691))
RPM = 2 * math.pi / 60


def shipped_table():
    return read_toml(SCHEDULE_DIR / "six-speed.toml")["schedule"]


@pytest.fixture
def selector():
    return GearSelector(load_schedule("six-speed"), RATIOS)


def test_shipped_schedule_loads_and_its_digest_names_its_values(tmp_path):
    s = load_schedule("six-speed")
    assert s.gears == 6 and len(s.up) == len(s.down) == 5
    assert s.summary()["sha256"] == load_schedule(SCHEDULE_DIR / "six-speed.toml").summary()["sha256"]
    table = shipped_table()
    table["up"]["3"][2] += 0.5
    changed = schedule_from_mapping(table)
    assert changed.summary()["sha256"] != s.summary()["sha256"]


@pytest.mark.parametrize("edit, key", [
    (lambda t: t["down"]["2"].__setitem__(1, t["up"]["2"][1]), "schedule.down.2"),        # no hysteresis
    (lambda t: t["up"]["4"].__setitem__(3, t["up"]["4"][2] - 1), "schedule.up.4"),        # falls with the pedal
    (lambda t: (t["up"]["3"].__setitem__(0, 84.0), t["down"]["3"].__setitem__(0, 80.0)),
     "schedule.up.3"),                                                                   # below the 2-3 line
    (lambda t: t["down"].pop("5"), "schedule.down"),                                      # a pair without a line
    (lambda t: t["up"]["1"].pop(), "schedule.up.1"),                                      # too few values
    (lambda t: t.__setitem__("pedal", [0.0, 0.5, 0.4, 0.75, 1.0]), "schedule.pedal"),
    (lambda t: t.pop("overspeed"), "schedule.overspeed"),
    (lambda t: t.__setitem__("kickdown", 0.9), "schedule.kickdown"),                      # a misspelt key
    (lambda t: t.__setitem__("limp_home", [7]), "schedule.limp_home"),
    (lambda t: t.__setitem__("brake_hard", "hard"), "schedule.brake_hard"),
])
def test_a_bad_schedule_is_refused_in_one_line_naming_the_key(edit, key):
    table = shipped_table()
    edit(table)
    with pytest.raises(ParameterError) as err:
        schedule_from_mapping(table, "my.toml")
    assert f"my.toml: {key} " in str(err.value) and "\n" not in str(err.value)


def test_unknown_schedule_name_and_table(tmp_path):
    with pytest.raises(ParameterError, match="no shift schedule 'nine-speed'.*six-speed"):
        load_schedule("nine-speed")
    bad = tmp_path / "s.toml"
    bad.write_text("[shedule]\ngears = 6\n")
    with pytest.raises(ParameterError, match=r"unknown table\(s\) \[shedule\]"):
        load_schedule(bad)


def test_schedule_and_gearbox_must_have_the_same_gears():
    with pytest.raises(ParameterError, match="a schedule for 6 gears, a gearbox of 2"):
        GearSelector(load_schedule("six-speed"), RATIOS[:2])


def test_lines_with_hysteresis(selector):
    s = selector.schedule
    up, down = s.up_speed(2, 0.3), s.down_speed(2, 0.3)     # the 2-3 pair at pedal 0.3
    assert down < up
    assert selector.select(2, up + 0.1, pedal=0.3) == 3
    assert selector.select(2, up - 0.1, pedal=0.3) == 2
    between = 0.5 * (up + down)                               # inside the hysteresis: stays, either gear
    assert selector.select(2, between, pedal=0.3) == 2 and selector.select(3, between, pedal=0.3) == 3
    assert selector.select(3, down - 0.1, pedal=0.3) == 2
    # more pedal: the same speed no longer shifts up (lines rise with the pedal)
    assert selector.select(2, up + 0.1, pedal=0.6) == 2


def test_kick_down_steps_down_to_the_lowest_gear_within_the_engine_limit(selector):
    s = selector.schedule
    w_2 = 2500 * RPM * RATIOS[4]           # 2500 rpm in fifth
    gear, steps = 5, []
    for _ in range(6):                     # one single step per decision
        nxt = selector.select(gear, w_2, pedal=1.0)
        if nxt == gear:
            break
        assert nxt == gear - 1
        gear = nxt
        steps.append(gear)
    assert steps == [4, 3]                 # 4386 rpm in third; second would be 6747 rpm, above 5200
    assert selector.input_speed(3, w_2) <= s.max_input_after_downshift < selector.input_speed(2, w_2)
    assert selector.select(5, w_2, pedal=0.5) == 5   # half pedal: the lines keep fifth


def test_no_downshift_the_lines_would_undo_at_once(selector):
    """Kick-down or line: a downshift never lands above the up line of the gear it lands in (no shifting to and
    fro; the two-speed bench's kick-down at 172 rad/s in second found it)."""
    table = {**shipped_table(), "gears": 2, "pedal": [0.0, 1.0], "up": {"1": [95.0, 150.0]},
             "down": {"1": [50.0, 100.0]}, "limp_home": [1]}
    two = GearSelector(schedule_from_mapping(table), (0.3609, 0.6481))
    assert two.select(2, 172.0, pedal=1.0) == 2 and two.select(2, 140.0, pedal=1.0) == 1
    for gear, v, pedal in itertools.product(range(2, 7), range(60, 700, 5), (0.0, 0.3, 0.8, 0.95, 1.0)):
        w_2 = v * RATIOS[gear - 1]
        if selector.select(gear, w_2, pedal) == gear - 1:
            assert selector.select(gear - 1, w_2, pedal) != gear, (gear, v, pedal)


def test_no_upshift_below_the_minimum_engine_speed_after_it(selector):
    s = selector.schedule
    w_2 = s.up_speed(1, 0.0) + 1.0         # past the 1-2 line at pedal 0
    assert selector.select(1, w_2) == 2
    low = GearSelector(schedule_from_mapping({**shipped_table(), "min_input_after_upshift": 130.0}), RATIOS)
    assert selector.input_speed(2, w_2) < 130.0
    assert low.select(1, w_2) == 1


def test_braking_hard_holds_the_gear_but_not_into_a_stall(selector):
    s = selector.schedule
    w_2 = s.down_speed(3, 0.0) - 5.0       # below the 4-3 line
    assert selector.select(4, w_2, brake=0.3) == 3
    assert selector.select(4, w_2, brake=0.6) == 4
    crawl = 0.9 * s.min_input_speed * RATIOS[3]   # 720 rpm in fourth: the engine needs third
    assert selector.select(4, crawl, brake=1.0) == 3


def test_manual_tips_are_events_of_wrapping_counters(selector):
    w_2 = 2500 * RPM * RATIOS[2]           # 2500 rpm in third
    assert selector.select(3, w_2, lever=Lever.M, tip_up=14) == 3      # first sight of the counters: no event
    assert selector.select(3, w_2, lever=Lever.M, tip_up=15) == 4      # one press
    assert selector.select(4, w_2, lever=Lever.M, tip_up=15) == 4      # the counter unchanged: held in M
    assert selector.select(4, w_2, lever=Lever.M, tip_up=0) == 5       # 15 -> 0 is a press too
    assert selector.select(5, w_2, lever=Lever.M, tip_up=0, tip_down=1) == 4
    # a tip up that would take the engine below 1000 rpm is ignored: 1100 rpm in fifth is 877 rpm in sixth
    assert selector.select(5, 1100 * RPM * RATIOS[4], lever=Lever.M, tip_up=1, tip_down=1) == 5


def test_a_gear_the_output_speed_forbids_is_never_chosen(selector):
    s = selector.schedule
    w_2 = 5800 * RPM * RATIOS[3]           # 5800 rpm in fourth: third would be 7718 rpm
    assert not selector.allowed(3, w_2) and selector.allowed(4, w_2)
    assert selector.select(4, w_2, lever=Lever.M, tip_up=0, tip_down=0) == 4
    assert selector.select(4, w_2, lever=Lever.M, tip_up=0, tip_down=1) == 4          # tip down refused
    assert selector.select(4, w_2, pedal=1.0) == 4                                      # no kick-down into it
    assert selector.select(4, s.overspeed * RATIOS[3] + 1.0, lever=Lever.M) == 5       # red line in M: up
    # every decision, any inputs: one step at most, never a forbidden gear
    for gear, v, pedal, brake, lever in itertools.product(range(1, 7), range(0, 700, 7), (0, 0.3, 0.8, 1),
                                                          (0, 1), (Lever.D, Lever.M)):
        w_2 = v * RATIOS[gear - 1]         # input speed v in the current gear
        nxt = selector.select(gear, w_2, pedal, brake, lever, tip_up=v % 16, tip_down=(v // 7) % 16)
        assert abs(nxt - gear) <= 1
        if nxt != gear:
            assert selector.allowed(nxt, w_2), (gear, v, pedal, brake, lever, nxt)


def test_only_gears_the_gearbox_has(selector):
    assert selector.allowed(NEUTRAL, 500.0) and not selector.allowed(7, 1.0) and not selector.allowed(-2, 0.0)


def test_lever_positions(selector):
    assert selector.select(3, 100.0, lever=Lever.N) == NEUTRAL
    assert selector.select(3, 100.0, lever=Lever.P) == NEUTRAL
    assert selector.select(3, 100.0, lever=Lever.R) == NEUTRAL     # reverse while rolling forward: refused
    assert selector.select(NEUTRAL, 0.5, lever=Lever.R) == REVERSE
    assert selector.select(NEUTRAL, 0.0, lever=Lever.D) == 1
    w_2 = selector.schedule.up_speed(3, 0.2) + 1.0
    assert selector.select(NEUTRAL, w_2, pedal=0.2, lever=Lever.D) == 4   # engaging at speed: the scheduled gear


def test_limp_home_gear(selector):
    assert selector.limp_home_gear(0.0) == 3
    w_2 = 6000 * RPM * RATIOS[4]           # 6000 rpm in fifth: third would overspeed
    assert selector.limp_home_gear(w_2) == 5
