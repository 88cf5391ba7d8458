"""The pure autopilot core: it steps on ``now`` and typed inputs and returns typed outputs.

Nothing in this package touches a socket, a serial port, the wall clock or
global randomness.
"""
