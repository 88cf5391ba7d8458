"""Streams and TIMESYNC of a real ``rover sitl`` against ArduPilot Rover's SITL binary.

The ``streams`` session of ``bench.conformance`` (the default stream set and rates with
nothing asked for, after REQUEST_DATA_STREAM of every group at 4 Hz and of EXTRA1 at
10 Hz, after SET_MESSAGE_INTERVAL 2 Hz, -1 and 0) and its ``timesync`` session run on
both peers at once; each must show a ground station the same, or differ only in steps
the deliberate-differences table of docs/mavlink.md lists. Skipped, with the reason,
where the binary is absent. (``tests/test_conformance.py`` runs every session; this one
is the quick check of the telemetry's own.)
"""

from __future__ import annotations

import pytest

from bench.conformance import engine, peers

SESSIONS = ("streams", "timesync")
SPEEDUP = 10.0
#: ArduPilot's instance for this module (TCP 5760 + 10 x 22).
INSTANCE = 22


@pytest.mark.slow
def test_default_streams_rates_and_timesync_are_as_ardupilots() -> None:
    if peers.ardupilot_binary() is None:
        pytest.skip(f"no ArduPilot Rover SITL binary at {peers.ardupilot_path()}")
    verdicts, results = engine.verdicts_of_two_runs(list(SESSIONS), SPEEDUP, instance=INSTANCE)
    failing = [v for runs in verdicts.values() if not engine.as_ardupilots(runs) for v in runs]
    assert not failing, engine.table(failing)
    # The default set itself was compared, not an empty one.
    observed = results["rover"]["streams"].observations
    for kind in ("RAW_IMU", "AHRS", "AHRS2", "RC_CHANNELS", "SERVO_OUTPUT_RAW", "SIMSTATE"):
        assert observed.get(f"default.{kind}") == "~1 Hz", (kind, observed)
