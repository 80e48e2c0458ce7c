import json
import os
import pathlib
import re
import shutil
import subprocess
import sys
import time

import pytest

from shiftbench.dbc import contract
from shiftbench.tools.running.children import Child
from shiftbench.plant import PlantParams
from shiftbench.plant.openloop import OpenLoopSchedule, simulate_open_loop


@pytest.fixture(scope="session")
def open_loop_shift():
    """Truth of the default open-loop 1-2 upshift (Table 4.1, 8 m/s, 2.5 s)."""
    params = PlantParams()
    schedule = OpenLoopSchedule()
    c = contract()
    truth = simulate_open_loop(params, schedule, speed=8.0, duration=2.5, loop_time=c.loop_time,
                               samples=round(c.loop_time / c.truth_sample_time))
    return params, schedule, truth


@pytest.fixture(autouse=True)
def close_figures():
    """Tests (and the code they run in-process) draw many figures: close them, as matplotlib keeps every
    open one.  Only where pyplot is loaded already, so a test that draws nothing does not load it."""
    yield
    if "matplotlib.pyplot" in sys.modules:
        sys.modules["matplotlib.pyplot"].close("all")


def children_of(pid):
    """Pids of the live processes whose parent is ``pid`` (from /proc)."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                fields = open(f"/proc/{entry}/stat").read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != "Z":
                out.append(int(entry))
    return out


def wait_until(what, timeout=60.0):
    deadline = time.monotonic() + timeout
    while not what():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)
    return True


@pytest.fixture(scope="session")
def hub():
    """One hub process on 127.0.0.1 (any free port) for the session; its clients come and go per test.

    Starting a hub is an interpreter start-up (about a second); the tests use it one after the other
    and each stops every node it started, so they can share it.  Stopped (cleanly) after the last test.
    """
    child = Child("hub", ["hub", "--port", "0"])
    url = child.wait_for(r"listening on (ws://127\.0\.0\.1:\d+/)", 30).group(1)
    yield url
    assert child.stop() == 0


_DRIVER = """
import contextlib, io, json, sys, traceback
from shiftbench.tools.cli import main
results = []
for argv in json.loads(sys.argv[1]):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code
        except BaseException:
            code = "raised"
            traceback.print_exc(file=err)
    results.append((code, out.getvalue(), err.getvalue()))
print(json.dumps(results))
"""


def cli_in_a_fresh_interpreter(argvs, preamble=""):
    """(exit code, stdout, stderr) of each ``shiftbench ARGV`` run one after the other in one new interpreter.

    A new process per command would cost an interpreter start-up each (about a second); what a command
    does to its process (signal handlers, a blocked import via ``preamble``) stays out of the test run.
    An exception escaping ``main`` is code "raised" with its traceback on stderr.
    """
    proc = subprocess.run([sys.executable, "-c", preamble + _DRIVER, json.dumps(argvs)], capture_output=True,
                          text=True, timeout=120, check=True)
    return [tuple(r) for r in json.loads(proc.stdout.splitlines()[-1])]


@pytest.fixture(scope="session")
def claims_matrix(tmp_path_factory):
    """The closed-loop runs behind the thesis claims (``shiftbench.tools.thesis.reproduce``), each simulated once.

    Runs are made when a claim first asks for them, so a module alone runs only its own; the claims
    that share a run (the true-acceleration runs, the NN's test shifts) share its numbers.
    """
    from shiftbench.tools.thesis.reproduce import Matrix
    return Matrix(tmp_path_factory.mktemp("claims"))


def claim_cases(keys, missed):
    """pytest params (claim key, case label, reading) of every case of the claims ``keys`` under each of the
    claim's readings (profile, and noise reading on noisy speed: the matrix of ``shiftbench reproduce``); the
    ``missed`` ones, {(key, label, reading label): measured numbers and why} -- a (key, label) key is the first
    reading, shipped --, as strict xfails with that reason."""
    from shiftbench.tools.thesis.reproduce import claim
    for key in keys:
        c = claim(key)
        for label in c.labels:
            for i, reading in enumerate(c.readings):
                why = missed.get((key, label, reading.label)) or (missed.get((key, label)) if i == 0 else None)
                yield pytest.param(key, label, reading, marks=pytest.mark.xfail(strict=True, reason=why) if why else (),
                                   id=f"{key}:{label}:{reading.label}")


def installed_copy(site):
    """Lay out in ``site`` what a wheel installs, from pyproject.toml (each package's modules and package-data
    globs), away from the checkout: run with ``PYTHONPATH=site`` it is the installed package."""
    from shiftbench.params import read_toml
    root = pathlib.Path(__file__).resolve().parents[1]
    cfg = read_toml(root / "pyproject.toml")["tool"]["setuptools"]
    for package in cfg["packages"]:
        source, target = root / cfg["package-dir"][package], site.joinpath(*package.split("."))
        target.mkdir(parents=True)
        for pattern in ["*.py"] + cfg.get("package-data", {}).get(package, []):
            for f in source.glob(pattern):   # package data in sub-folders keeps them (plant/gearboxes/)
                (target / f.relative_to(source)).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy(f, target / f.relative_to(source))
    return site


#: an axis label's unit: in parentheses at its end ("time (s)", "dip ratio (-)")
UNIT = re.compile(r"\(\S.*\)$")


def render(fig):
    """Lay out and draw ``fig`` on an Agg canvas (a figure closed to pyplot has lost its own)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    FigureCanvasAgg(fig).draw()


def assert_one_legend_clear_of_the_axes(fig):
    """``fig`` has one legend, a figure legend (none on its axes), inside the figure and clear of every axes
    (so it covers no data whatever the data); returns it."""
    render(fig)   # the layout places the legend
    assert not [ax for ax in fig.axes if ax.get_legend()]
    (legend,) = fig.legends
    box = legend.get_window_extent()
    assert fig.bbox.x0 <= box.x0 and box.x1 <= fig.bbox.x1 and fig.bbox.y0 <= box.y0 and box.y1 <= fig.bbox.y1
    for ax in fig.axes:
        assert not box.overlaps(ax.get_window_extent()), (legend.get_texts()[0].get_text(), ax.get_ylabel())
    return legend


def assert_every_axis_has_its_unit(fig):
    """Every axis with tick labels has a label ending in its unit, unless its ticks name its values (strategies,
    shift phases: categories have no unit)."""
    from matplotlib.ticker import FixedFormatter, FixedLocator, FuncFormatter
    render(fig)
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            if not axis.get_visible() or not any(t.get_visible() and t.get_text() for t in axis.get_ticklabels()):
                continue   # a twin's x axis, a panel whose x ticks are the one below's
            label = axis.get_label_text()
            assert label, ax.get_title() or ax.get_ylabel()
            # set_ticks(ticks, labels): a FixedLocator whose labels are looked up, not formatted numbers
            named = (isinstance(axis.get_major_locator(), FixedLocator)
                     and isinstance(axis.get_major_formatter(), (FixedFormatter, FuncFormatter)))
            assert named or UNIT.search(label), label
