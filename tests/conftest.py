import pytest

from shiftbench.dbc import contract
from shiftbench.plant import PlantParams
from shiftbench.plant.openloop import OpenLoopSchedule
from shiftbench.plant.openloop import simulate_open_loop


@pytest.fixture(scope="session")
def open_loop_shift():
    """Truth of the default open-loop 1-2 upshift (Table 4.1, 8 m/s, 2.5 s)."""
    params = PlantParams()
    schedule = OpenLoopSchedule()
    c = contract()
    truth = simulate_open_loop(params, schedule, speed=8.0, duration=2.5, loop_time=c.loop_time,
                               samples=round(c.loop_time / c.truth_sample_time))
    return params, schedule, truth
