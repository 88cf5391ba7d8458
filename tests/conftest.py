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

Tests that take seconds are marked ``slow`` (``python -m pytest -m "not slow"`` is
the quick loop), in their module, or for a few modules in :data:`SLOW_TESTS` here.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
from hypothesis import settings

from autopilot.geodesy import GeoPoint
from mavlink_bridge.wire.codec import Codec, Frame
from mavlink_bridge.wire.messages import Message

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


#: Test functions marked ``slow`` from here, by module: each takes seconds.
SLOW_TESTS: dict[str, frozenset[str]] = {
    "test_ekf.py": frozenset(
        {
            "test_arbitrary_samples_never_make_the_pose_non_finite",
            "test_position_well_below_raw_gps_without_drift",
            "test_gps_delay_compensation_reduces_the_error_when_moving",
        }
    ),
    "test_replay_cmd.py": frozenset(
        {
            "test_each_kind_of_recording_replays_into_metrics_track_and_report",
            "test_bad_input_is_one_line_and_exit_code_2",
            "test_the_report_draws_glitches_resets_and_outages",
            "test_the_declination_is_the_models_on_the_logs_date_or_the_vehicles_without_one",
            "test_a_reference_file_is_what_the_estimate_is_measured_against",
        }
    ),
    "test_campaign_spec.py": frozenset(
        {
            "test_a_run_in_process_gives_the_row_of_rover_sim",
            "test_a_changed_seed_changes_every_run",
            "test_adding_points_or_runs_changes_no_other_run",
            "test_expansion_is_deterministic_and_ids_hash_the_spec",
        }
    ),
}


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark :data:`SLOW_TESTS` before ``-m`` selects; a name no longer in its module is
    an error, so that a renamed test does not leave the quick loop slow unnoticed."""
    checked: set[str] = set()
    for item in items:
        names = SLOW_TESTS.get(item.path.name)
        if names is None or not isinstance(item, pytest.Function):
            continue
        if item.path.name not in checked:
            checked.add(item.path.name)
            gone = sorted(name for name in names if not hasattr(item.module, name))
            if gone:
                raise pytest.UsageError(
                    f"tests/conftest.py SLOW_TESTS: {item.path.name} has no {gone[0]}"
                )
        if item.originalname in names:
            item.add_marker(pytest.mark.slow)
    if hasattr(config, "workerinput"):
        _slow_modules_first(items)


def _slow_modules_first(items: list[pytest.Item]) -> None:
    """Under pytest-xdist (``-n 2 --dist loadfile``, as CI runs): the modules with the most
    ``slow`` tests first, so that no long module starts last while the other worker has
    nothing left to do. Each worker collects, and sorts, the same way."""
    slow: dict[Path, int] = {}
    for item in items:
        slow[item.path] = slow.get(item.path, 0) + (item.get_closest_marker("slow") is not None)
    first_seen = {path: i for i, path in enumerate(dict.fromkeys(item.path for item in items))}
    items.sort(key=lambda item: (-slow[item.path], first_seen[item.path]))
