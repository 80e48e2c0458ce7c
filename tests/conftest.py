import pytest

from shiftbench.plant import PlantParams
from shiftbench.plant.openloop import OpenLoopSchedule
from shiftbench.plant.openloop import simulate_open_loop


@pytest.fixture(scope="session")
def open_loop_shift():
    """Truth of the default open-loop 1-2 upshift (Table 4.1, 8 m/s, 2.5 s)."""
    params = PlantParams()
    schedule = OpenLoopSchedule()
    truth = simulate_open_loop(params, schedule, speed=8.0, duration=2.5, loop_time=0.016, samples=4)
    return params, schedule, truth
