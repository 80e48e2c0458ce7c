"""CAN logs: reading every python-can format, decoding frames into signals, shift metrics,
analysis (shifts, health, faults), the terminal report, export, and figures."""
