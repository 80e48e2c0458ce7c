"""Running things: what a run is (scenario, set-up, command-line options), the lockstep loop and
one-process simulation, series of shifts, sweeps on Dask, the loopback hub, bus and log opening,
and the processes of a bench."""
