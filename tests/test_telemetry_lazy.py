"""The telemetry snapshot is built only when a message needs it, once per cycle.

The vehicle node hands telemetry a way to build the snapshot (``update_lazily``):
building one costs about a third of a control cycle, and on the default streams (every
one at 1 Hz, as ArduPilot's) 49 cycles in 50 send nothing. These tests count the builds:
none in a cycle where nothing is due, one in a cycle where several messages are, one for
a request between cycles, and a moved home broadcast at once without waiting for a build.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from test_telemetry_service import BASE, HOME, IDENTITY

from autopilot.geodesy import GeoPoint
from mavlink_bridge.services.telemetry_service import TelemetryService
from mavlink_bridge.services.telemetry_snapshot import TelemetrySnapshot
from mavlink_bridge.wire.messages import Attitude, AutopilotVersion, HomePosition, SysStatus

STEP_S = 0.02


class Counting:
    """A snapshot factory that counts its calls."""

    def __init__(self) -> None:
        self.calls = 0
        self.now = 0.0

    def __call__(self) -> TelemetrySnapshot:
        self.calls += 1
        return dataclasses.replace(BASE, time_boot_s=self.now)

    def at(self, now: float) -> Callable[[], TelemetrySnapshot]:
        self.now = now
        return self


def service_on(link: str = "gcs") -> TelemetryService:
    service = TelemetryService(IDENTITY, 0.0)
    service.add_link(link, 0.0)
    return service


def test_a_cycle_with_nothing_due_builds_no_snapshot_and_a_busy_one_builds_one() -> None:
    service = service_on()
    build = Counting()
    builds_by_cycle = []
    for k in range(150):
        now = k * STEP_S
        before = build.calls
        service.update_lazily(build.at(now), BASE.home, now)
        out = service.messages_to_send(now)
        builds_by_cycle.append(build.calls - before)
        assert (build.calls - before == 1) == bool(out), now
    assert max(builds_by_cycle) == 1
    # Every default stream at 1 Hz on one grid: the cycles at 0, 1 and 2 s send.
    assert [k for k, n in enumerate(builds_by_cycle) if n] == [0, 50, 100]


def test_lazy_and_eager_updates_send_the_same_messages() -> None:
    eager, lazy = service_on(), service_on()
    build = Counting()
    for k in range(150):
        now = k * STEP_S
        eager.update(dataclasses.replace(BASE, time_boot_s=now), now)
        lazy.update_lazily(build.at(now), BASE.home, now)
        assert lazy.messages_to_send(now) == eager.messages_to_send(now)


def test_a_request_between_cycles_builds_the_cycles_snapshot_once() -> None:
    service = service_on()
    build = Counting()
    service.update_lazily(build.at(0.0), BASE.home, 0.0)
    service.messages_to_send(0.0)
    service.update_lazily(build.at(STEP_S), BASE.home, STEP_S)
    assert build.calls == 1  # cycle 1 sends nothing
    assert service.request_message(SysStatus.MSG_ID, "gcs") == 0
    assert service.request_message(Attitude.MSG_ID, "gcs") == 0
    assert service.request_message(AutopilotVersion.MSG_ID, "gcs") == 0
    assert build.calls == 2
    sent = service.messages_to_send(STEP_S)
    assert [type(o.message) for o in sent] == [SysStatus, Attitude, AutopilotVersion]
    assert build.calls == 2


def test_capture_builds_now_and_only_once() -> None:
    service = service_on()
    build = Counting()
    service.update_lazily(build.at(0.0), BASE.home, 0.0)
    service.capture()
    service.capture()
    assert build.calls == 1
    service.messages_to_send(0.0)
    assert build.calls == 1


def test_a_moved_home_is_broadcast_at_once_from_the_lazy_snapshot() -> None:
    service = service_on()
    build = Counting()
    service.update_lazily(build.at(0.0), HOME, 0.0)
    service.messages_to_send(0.0)
    moved = GeoPoint(lat_deg=HOME.lat_deg + 1e-4, lon_deg=HOME.lon_deg, alt_m=HOME.alt_m)
    base = BASE

    def build_moved() -> TelemetrySnapshot:
        return dataclasses.replace(base, time_boot_s=STEP_S, home=moved)

    service.update_lazily(build_moved, moved, STEP_S)
    sent = service.messages_to_send(STEP_S)
    homes = [o.message for o in sent if isinstance(o.message, HomePosition)]
    assert len(homes) == 1 and sent[0].to is None
    assert homes[0].latitude == round(moved.lat_deg * 1e7)
