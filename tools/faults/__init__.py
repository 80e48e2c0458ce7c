"""Faults: the fault layer between a node and its bus, the intruder, and the fault matrix."""
