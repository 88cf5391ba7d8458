"""What the tests share: the bundled scenarios' home, MAVLink frames as a service or a
peer receives them, and the Hypothesis profiles.

Test modules import the constants and helpers by name (``from conftest import
ORIGIN, frame``). The ``sitl`` fixture is the MAVLink vehicle on simulated time that
most lockstep tests drive; a module that needs another (a scenario of its own, a
``.tlog``) defines its own ``sitl``, which takes precedence.

Hypothesis runs the ``ci`` profile unless told otherwise: examples derived from each
test's name (the same ones every run, on every machine), no example database, no
deadline (the machine may be loaded). ``HYPOTHESIS_PROFILE=dev`` or
``--hypothesis-profile dev`` draws new examples each run and keeps the failing ones
in the local database, to look for what the fixed examples miss.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
from hypothesis import settings

from autopilot.geodesy import GeoPoint
from mavlink_bridge.codec import Codec, Frame
from mavlink_bridge.messages import Message

if TYPE_CHECKING:
    from sitl.mavlink_sitl import LockstepSitl

settings.register_profile("ci", derandomize=True, database=None, deadline=None, print_blob=True)
settings.register_profile("dev", derandomize=False, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

#: Latitude and longitude of the bundled scenarios' home (``square_ideal``, ``default``
#: and most others), degrees.
HOME_DEG = (40.95585, -76.8845)
#: Their home's altitude, metres above mean sea level.
HOME_ALT_M = 140.0
#: That place at sea level: the local frame's origin of most unit tests.
ORIGIN = GeoPoint(lat_deg=HOME_DEG[0], lon_deg=HOME_DEG[1], alt_m=0.0)
#: That place at the scenarios' altitude.
SCENARIO_HOME = GeoPoint(lat_deg=HOME_DEG[0], lon_deg=HOME_DEG[1], alt_m=HOME_ALT_M)

#: QGroundControl's system and component id, the sender of most test frames.
GCS_SYSTEM, GCS_COMPONENT = 255, 190
#: The vehicle's.
VEHICLE_SYSTEM, VEHICLE_COMPONENT = 1, 1


def frame(message: Message, system: int = GCS_SYSTEM, component: int = GCS_COMPONENT) -> Frame:
    """``message`` from ``system``/``component`` as the router hands it to a service:
    unsigned, without the bytes it came in (which a service does not read)."""
    return Frame(src_system=system, src_component=component, message=message, signed=False)


def wire_frame(message: Message, system: int = GCS_SYSTEM, component: int = GCS_COMPONENT) -> Frame:
    """``message`` through the wire: encoded by ``system``/``component``'s codec and
    parsed by the receiver's, one frame whose ``raw`` is the bytes sent."""
    data = Codec(system_id=system, component_id=component).encode(message)
    frames = Codec(system_id=VEHICLE_SYSTEM, component_id=VEHICLE_COMPONENT).parse(data)
    assert len(frames) == 1, frames
    assert frames[0].raw == data
    return frames[0]


@pytest.fixture
def sitl(tmp_path: Path) -> LockstepSitl:
    """The MAVLink vehicle on simulated time in ``square_ideal``, its state directory in
    ``tmp_path``."""
    from sitl.mavlink_sitl import LockstepSitl
    from sitl.scenario import load_scenario
    from sitl.scenarios import bundled

    return LockstepSitl(load_scenario(bundled()["square_ideal"]), tmp_path / "state")
