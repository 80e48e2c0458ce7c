import json
import subprocess
import sys

import pytest

from shiftbench.dbc import contract
from shiftbench.tools.children import Child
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
    """The closed-loop runs behind the thesis claims (``shiftbench.tools.reproduce``), each simulated once.

    Runs are made when a claim first asks for them, so a module alone runs only its own; the claims
    that share a run (the true-acceleration runs, the NN's test shifts) share its numbers.
    """
    from shiftbench.tools.reproduce import Matrix
    return Matrix(tmp_path_factory.mktemp("claims"))


def claim_cases(keys, missed):
    """pytest params (claim key, case label) of every case of the claims ``keys``; the ``missed`` ones,
    {(key, label): measured numbers and why}, as strict xfails with that reason."""
    from shiftbench.tools.reproduce import claim
    for key in keys:
        for label in claim(key).labels:
            why = missed.get((key, label))
            yield pytest.param(key, label, marks=pytest.mark.xfail(strict=True, reason=why) if why else (),
                               id=f"{key}:{label}")
