"""The example files shiftbench ships: scenario files, sweep SPECs, fault tables (package data).

``shiftbench examples`` lists them and copies them into a folder (``tools/running/examples.py``).
"""
