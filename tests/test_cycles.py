"""The drive cycles: the shipped files are the sources' bytes, each cycle is its published length,
duration and top speed, and a user's CSV is read in either speed unit or refused in one line."""
import base64
import hashlib
from importlib import resources

import numpy as np
import pytest

from shiftbench.errors import ParameterError
from shiftbench.tools.running.cycles import CYCLES, FOLDER, load_cycle

#: file -> SHA-256 as a wheel's RECORD writes it (urlsafe base64, no padding); the five FASTSim files are
#: the entries of fastsim-2.1.5.dist-info/RECORD, so the copies are the wheel's bytes
CHECKSUMS = {
    "wltc_3b.csv": "pgxc1WoiauFWG1Zn58ageuyy2dgz4KtZZ10epVnqeK0",
    "wltc_3a.csv": "xbSEPEwx737rSrF3R0PmKNCpB6BSd3gFDq0ITeilbUg",
    "udds.csv": "ki3gIKD6JEYAzM_9MxSfFZgNtOF5A1yLhcaYILGgtVg",
    "us06.csv": "23hBqB5lFnSLchY85GOzVZ6LqJOJoyCv0DRVZzSQj9k",
    "hwfet.csv": "_aq-Tgcqu2ydbgSIfC-C9qGrFGriJNg2jC5ldfCS1NY",
    "nedc.csv": "Qhj1pyxe-4mV-kZamE8Fl9GZpDofXQPZz0AUXXwdNr4",
}

#: cycle -> (duration s, distance km, max speed km/h) as published: UN GTR No. 15 (WLTC), EPA's
#: dynamometer schedules (UDDS 7.45 mi, FTP-75 11.04 mi over 1874 s of driving, US06 8.01 mi and
#: 80.3 mph over its 600 s schedule, HWFET 10.26 mi and 59.9 mph), UN R83 (NEDC 11.03 km)
PUBLISHED = {
    "wltc3b": (1800, 23.266, 131.3),
    "wltc3a": (1800, 23.194, 131.3),
    "udds": (1369, 11.99, 91.25),
    "ftp75": (1874, 17.77, 91.25),
    "us06": (600, 12.89, 129.2),
    "hwfet": (765, 16.51, 96.4),
    "nedc": (1180, 11.03, 120.0),
}


def _record_digest(data: bytes) -> str:
    return base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()


@pytest.mark.parametrize("file", sorted(CHECKSUMS))
def test_a_shipped_cycle_file_is_its_sources_bytes(file):
    data = resources.files("shiftbench.tools.running").joinpath(FOLDER, file).read_bytes()
    assert _record_digest(data) == CHECKSUMS[file]


def test_the_licences_ship_beside_the_cycles():
    folder = resources.files("shiftbench.tools.running").joinpath(FOLDER)
    assert "Apache License" in folder.joinpath("LICENSE-fastsim").read_text()
    notice = folder.joinpath("NOTICE").read_text()
    for file in CHECKSUMS:
        assert file in notice
    assert "EUPL" in notice and "Alliance for Sustainable Energy" in notice


def test_every_shipped_cycle_is_published():
    assert set(CYCLES) == set(PUBLISHED)


@pytest.mark.parametrize("name", sorted(PUBLISHED))
def test_a_cycle_has_its_published_length_duration_and_top_speed(name):
    duration, km, kmh = PUBLISHED[name]
    cycle = load_cycle(name)
    assert cycle.duration == duration
    assert cycle.distance / 1000 == pytest.approx(km, rel=2e-3)
    assert cycle.max_speed * 3.6 == pytest.approx(kmh, abs=0.05)
    assert np.all(np.diff(cycle.time) == 1.0) and cycle.speed[0] == 0 and cycle.speed[-1] == 0
    assert np.all(cycle.grade == 0)


@pytest.mark.parametrize("name, medium_km, high_km", [("wltc3b", 4.756, 7.162), ("wltc3a", 4.721, 7.124)])
def test_the_wltc_phases_have_their_published_lengths(name, medium_km, high_km):
    """GTR 15: low 0-589 s 3.095 km, medium to 1022 s, high to 1477 s, extra-high to 1800 s 8.254 km; 3a and 3b
    differ in the medium and high phases."""
    cycle = load_cycle(name)
    phase = lambda a, b: np.trapezoid(cycle.speed[a:b + 1], cycle.time[a:b + 1]) / 1000
    assert [round(phase(*p), 3) for p in ((0, 589), (589, 1022), (1022, 1477), (1477, 1800))] == \
        [3.095, medium_km, high_km, 8.254]


def test_the_ftp75_is_the_udds_and_its_hot_start_bag():
    udds, ftp = load_cycle("udds"), load_cycle("ftp75")
    assert np.array_equal(ftp.speed[:1370], udds.speed)
    assert np.array_equal(ftp.speed[1370:], udds.speed[1:506])
    assert ftp.distance / 1000 == pytest.approx(11.04 * 1.609344, rel=2e-3)


@pytest.mark.parametrize("header, scale", [("time_s,speed_kmh", 1 / 3.6), ("time_s,speed_mps", 1.0)])
def test_a_user_cycle_is_read_in_either_unit_with_an_optional_grade(tmp_path, header, scale):
    path = tmp_path / "hill.csv"
    path.write_text(f"{header},grade_percent\n0,0,0\n10,36,2.5\n30,36,2.5\n40,0,0\n")
    cycle = load_cycle(path)
    assert cycle.duration == 40
    assert cycle.max_speed == pytest.approx(36 * scale)
    assert cycle.distance == pytest.approx(36 * scale * 30)   # 10 s ramps each half
    assert cycle.grade_at(20) == 2.5
    assert cycle.speed_at(5) == pytest.approx(18 * scale)
    plain = tmp_path / "plain.csv"
    plain.write_text(f"{header}\n5,0\n6,1\n")
    assert load_cycle(plain).time.tolist() == [0.0, 1.0] and load_cycle(plain).grade.tolist() == [0.0, 0.0]


@pytest.mark.parametrize("text, message", [
    ("", "an empty drive cycle file"),
    ("t,v\n0,0\n", "no time column"),
    ("time_s,speed\n0,0\n", "no speed column"),
    ("time_s,speed_kmh\n0,0\n", "at least two rows"),
    ("time_s,speed_kmh\n0,0\n1,x\n", "bad.csv:3: no number in the speed_kmh column"),
    ("time_s,speed_kmh\n0,0\n1,5\n1,6\n", "bad.csv:4: times must increase strictly"),
    ("time_s,speed_kmh\n0,0\n1,-5\n", "bad.csv:3: a negative speed"),
    ("time_s,speed_kmh\n0,0\n1,nan\n", "bad.csv:3: speed_kmh is not finite"),
    ("time_s,speed_kmh,speed_mps\n0,0,0\n1,1,1\n", "two speed columns"),
])
def test_a_bad_user_cycle_is_one_parameter_error(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ParameterError, match=message):
        load_cycle(path)


def test_an_unknown_cycle_name_lists_the_shipped_ones():
    with pytest.raises(ParameterError, match="unknown drive cycle 'wltc4'.*wltc3b, wltc3a"):
        load_cycle("wltc4")
    with pytest.raises(ParameterError, match="missing.csv"):
        load_cycle("missing.csv")
