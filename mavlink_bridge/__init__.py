"""The MAVLink side: links, the codec, sans-IO services and the runners that drive them.

Only this package (and its runners) talks to sockets and serial ports; the
autopilot core it serves stays pure. Its sub-packages say what their modules are:
``wire``, ``links``, ``services``, ``board``, ``node`` and ``clients``
(docs/architecture.md, the MAVLink bridge).
"""
