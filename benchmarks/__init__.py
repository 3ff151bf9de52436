"""The work-precision benchmark of kelvinnet, kept in the source checkout (not installed).

``harness`` runs every scene with every method and writes the report (``python -m
benchmarks``); ``references`` holds the exact references of the scenes that have one;
``compare`` times IDA on M2 and M3 in two source trees side by side
(``python -m benchmarks.compare``); ``floor`` sets IDA's time per step on M2 and M3
against the floor of the driver's own compiled pieces (``python -m benchmarks.floor``).
"""
