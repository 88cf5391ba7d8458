"""The MAVLink side: links, the codec, sans-IO services and the runners that drive them.

Only this package (and its runners) talks to sockets and serial ports; the
autopilot core it serves stays pure.
"""
