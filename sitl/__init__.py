"""The simulator: physics, sensors, worlds and the simulated board.

It sits at the hardware boundary: normalised actuator setpoints in, sensor
samples out, exactly what the board exchanges with the companion.
"""
