"""Benchmarks: peers side by side in one process, reported as ratios.

Run them all with ``make bench`` (``python -m benchmarks``) or one with
``python -m benchmarks <name>`` where ``<name>`` is a ``bench_<name>.py``
module in this folder. Nothing here is asserted by the test suite.
"""
