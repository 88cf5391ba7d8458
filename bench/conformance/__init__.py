"""Differential conformance: the same scripted sessions against ArduPilot Rover and us.

``python -m bench.conformance`` prints the table; ``tests/test_conformance.py`` asserts
on it. :mod:`.peers` starts the two vehicles, :mod:`.client` is the recording ground
station, :mod:`.normalise` says what of a message counts, :mod:`.sessions` holds the
scripts and :mod:`.engine` runs and compares them.
"""
