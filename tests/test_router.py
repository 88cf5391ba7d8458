"""Tests of mavlink_bridge.links.router: who hears what, as ArduPilot's MAVLink_routing.cpp.

The cast: we are 1/1; QGroundControl (255/190) on channel "a", MAVProxy (255/230) on
"b", a companion component of our own system (1/191) on "c", and another vehicle (2/1)
on "d". Frames are real: encoded by a :class:`Codec` with the sender's ids and parsed
back, so ``raw`` is the wire frame the runner would forward. The expected answers are
written out by hand from the rules of MAVLink_routing.cpp, not computed.
"""

from __future__ import annotations

import pytest
from conftest import wire_frame
from hypothesis import given
from hypothesis import strategies as st

from mavlink_bridge.links.router import Router, RouterStats
from mavlink_bridge.services.service import addressed_to_us
from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import (
    CommandAck,
    CommandLong,
    Heartbeat,
    Message,
    ParamRequestRead,
    SetMode,
    Statustext,
)

US = (1, 1)
QGC = (255, 190)
MAVPROXY = (255, 230)
COMPANION = (1, 191)
VEHICLE_2 = (2, 1)

GCS_HEARTBEAT = Heartbeat(
    type=6, autopilot=8, base_mode=0, custom_mode=0, system_status=4, mavlink_version=3
)
COMPANION_HEARTBEAT = Heartbeat(
    type=18, autopilot=8, base_mode=0, custom_mode=0, system_status=4, mavlink_version=3
)
ROVER_HEARTBEAT = Heartbeat(
    type=10, autopilot=3, base_mode=1, custom_mode=4, system_status=3, mavlink_version=3
)


def read(system: int, component: int) -> ParamRequestRead:
    return ParamRequestRead(
        target_system=system, target_component=component, param_id="WP_RADIUS", param_index=-1
    )


def command(system: int, component: int) -> CommandLong:
    return CommandLong(
        target_system=system,
        target_component=component,
        command=512,
        confirmation=0,
        param1=148.0,
        param2=0.0,
        param3=0.0,
        param4=0.0,
        param5=0.0,
        param6=0.0,
        param7=0.0,
    )


def ack(system: int, component: int) -> CommandAck:
    return CommandAck(command=512, result=0, target_system=system, target_component=component)


TEXT = Statustext(severity=6, text="hello")

# (channel, source, message, for_us, forwarded to): a session, in order.
SESSION: list[tuple[str, tuple[int, int], Message, bool, list[str]]] = [
    # Heartbeats are broadcasts; each reaches every other channel heard so far.
    ("a", QGC, GCS_HEARTBEAT, True, []),
    ("b", MAVPROXY, GCS_HEARTBEAT, True, ["a"]),
    ("a", QGC, GCS_HEARTBEAT, True, ["b"]),
    ("c", COMPANION, COMPANION_HEARTBEAT, True, ["a", "b"]),
    ("d", VEHICLE_2, ROVER_HEARTBEAT, True, ["a", "b", "c"]),
    ("a", QGC, TEXT, True, ["b", "c", "d"]),
    # To us alone: nothing to forward.
    ("a", QGC, read(1, 1), True, []),
    ("b", MAVPROXY, command(1, 1), True, []),
    # To our whole system: us, and our companion component.
    ("a", QGC, read(1, 0), True, ["c"]),
    ("b", MAVPROXY, SetMode(target_system=1, base_mode=1, custom_mode=10), True, ["c"]),
    # To the companion alone.
    ("a", QGC, command(1, 191), False, ["c"]),
    # The companion answers QGC: only where 255/190 was heard.
    ("c", COMPANION, ack(255, 190), False, ["a"]),
    # To another vehicle: only where system 2 was heard.
    ("a", QGC, read(2, 1), False, ["d"]),
    ("b", MAVPROXY, read(2, 0), False, ["d"]),
    # Vehicle 2 answers both ground stations (system 255, component 0).
    ("d", VEHICLE_2, ack(255, 0), False, ["a", "b"]),
    ("d", VEHICLE_2, ack(255, 230), False, ["b"]),
    # Target system 0 is a broadcast; component 5 is not us, but others may be it.
    ("a", QGC, command(0, 5), False, ["b", "c", "d"]),
    ("a", QGC, command(0, 0), True, ["b", "c", "d"]),
    ("a", QGC, command(0, 1), True, ["b", "c", "d"]),
]


def test_a_session_with_two_ground_stations_a_companion_and_another_vehicle() -> None:
    router = Router(1, 1)
    for step, (channel, source, message, for_us, forwarded) in enumerate(SESSION):
        assert router.route(wire_frame(message, *source), channel) == (for_us, forwarded), step
    assert router.stats == RouterStats(
        frames=len(SESSION),
        for_us=sum(1 for s in SESSION if s[3]),
        forwarded=sum(1 for s in SESSION if s[4]),
        copies=sum(len(s[4]) for s in SESSION),
        dropped_loops=0,
        unroutable=0,
        no_raw=0,
        invalid=0,
        routes=4,
        routes_evicted=0,
    )
    assert router.channels_of(255) == {"a", "b"}
    assert router.channels_of(255, 230) == {"b"}
    assert router.channels_of(1) == {"c"}


def _heard(router: Router) -> None:
    router.route(wire_frame(GCS_HEARTBEAT, *QGC), "a")
    router.route(wire_frame(GCS_HEARTBEAT, *MAVPROXY), "b")
    router.route(wire_frame(COMPANION_HEARTBEAT, *COMPANION), "c")
    router.route(wire_frame(ROVER_HEARTBEAT, *VEHICLE_2), "d")


def test_two_ground_stations_hear_each_others_heartbeats_and_nothing_comes_back() -> None:
    router = Router(1, 1)
    assert router.route(wire_frame(GCS_HEARTBEAT, *QGC), "a") == (True, [])
    assert router.route(wire_frame(GCS_HEARTBEAT, *MAVPROXY), "b") == (True, ["a"])
    assert router.route(wire_frame(GCS_HEARTBEAT, *QGC), "a") == (True, ["b"])
    assert router.route(wire_frame(GCS_HEARTBEAT, *MAVPROXY), "b") == (True, ["a"])


def test_our_own_frames_looped_back_are_dropped() -> None:
    router = Router(1, 1)
    _heard(router)
    for message in (ROVER_HEARTBEAT, TEXT, read(255, 190)):
        assert router.route(wire_frame(message, *US), "a") == (False, [])
    assert router.stats.dropped_loops == 3
    assert router.channels_of(1, 1) == frozenset()  # never learned as a route
    # Another component of our system is not a loop.
    assert router.route(wire_frame(TEXT, *COMPANION), "c") == (True, ["a", "b", "d"])


def test_a_frame_for_someone_never_heard_is_dropped_and_counted() -> None:
    router = Router(1, 1)
    _heard(router)
    assert router.route(wire_frame(read(3, 1), *QGC), "a") == (False, [])
    assert router.route(wire_frame(read(3, 0), *QGC), "a") == (False, [])
    # A component of our own system that never spoke: no fallback to the system.
    assert router.route(wire_frame(command(1, 100), *QGC), "a") == (False, [])
    assert router.stats.unroutable == 3
    # To our whole system with no other component heard is just for us.
    fresh = Router(1, 1)
    assert fresh.route(wire_frame(read(1, 0), *QGC), "a") == (True, [])
    assert fresh.stats.unroutable == 0


def test_an_unheard_component_of_another_system_goes_where_that_system_is() -> None:
    router = Router(1, 1)
    _heard(router)
    # 2/100 (a camera behind vehicle 2's own router) never spoke to us.
    assert router.route(wire_frame(command(2, 100), *QGC), "a") == (False, ["d"])
    assert router.stats.unroutable == 0


def test_never_back_to_the_channel_it_came_from() -> None:
    router = Router(1, 1)
    _heard(router)
    router.route(wire_frame(ROVER_HEARTBEAT, *(3, 1)), "a")  # vehicle 3 shares QGC's radio
    assert router.route(wire_frame(read(3, 1), *QGC), "a") == (False, [])
    assert router.stats.unroutable == 0  # it was heard: the radio already carried it
    router.route(wire_frame(ROVER_HEARTBEAT, *VEHICLE_2), "a")  # vehicle 2 now on two channels
    assert router.route(wire_frame(read(2, 1), *QGC), "a") == (False, ["d"])


def test_a_ground_station_on_two_channels_does_not_hear_itself() -> None:
    router = Router(1, 1)
    _heard(router)
    router.route(wire_frame(GCS_HEARTBEAT, *QGC), "e")  # QGC is also on a serial radio
    assert router.route(wire_frame(GCS_HEARTBEAT, *QGC), "a") == (True, ["b", "c", "d"])
    # Addressed to it, both of its channels get it.
    assert router.route(wire_frame(ack(255, 190), *COMPANION), "c") == (False, ["a", "e"])


def test_a_frame_without_raw_bytes_is_for_us_but_not_forwarded() -> None:
    router = Router(1, 1)
    _heard(router)
    forwarded = router.stats.forwarded
    bare = Frame(src_system=255, src_component=190, message=TEXT, signed=False)
    assert router.route(bare, "a") == (True, [])
    bare_read = Frame(src_system=255, src_component=190, message=read(2, 1), signed=False)
    assert router.route(bare_read, "a") == (False, [])
    assert (router.stats.no_raw, router.stats.forwarded) == (2, forwarded)


def test_forget_drops_the_routes_of_a_channel_that_went_away() -> None:
    router = Router(1, 1)
    _heard(router)
    router.forget("c")
    assert router.channels_of(1, 191) == frozenset()
    assert router.route(wire_frame(GCS_HEARTBEAT, *QGC), "a") == (True, ["b", "d"])
    assert router.route(wire_frame(read(1, 0), *QGC), "a") == (True, [])
    assert router.route(wire_frame(command(1, 191), *QGC), "a") == (False, [])
    assert router.stats.unroutable == 1
    assert router.stats.routes == 3


def test_always_forward_channels_get_broadcasts_before_anything_is_heard_there() -> None:
    udpout = "udpout:127.0.0.1:14550"
    router = Router(1, 1, always_forward=[udpout])
    assert router.route(wire_frame(COMPANION_HEARTBEAT, *COMPANION), "c") == (True, [udpout])
    assert router.route(wire_frame(read(2, 1), *COMPANION), "c") == (False, [])  # not targeted ones
    router.forget(udpout)  # a mark is configuration, not a learned route
    assert router.route(wire_frame(TEXT, *COMPANION), "c") == (True, [udpout])
    router.set_always_forward(udpout, False)
    assert router.route(wire_frame(TEXT, *COMPANION), "c") == (True, [])
    router.set_always_forward("tcp:gcs:5760")
    assert router.route(wire_frame(TEXT, *COMPANION), "c") == (True, ["tcp:gcs:5760"])
    # Heard on a channel, the companion is not sent its own broadcasts there.
    router.set_always_forward("c")
    assert router.route(wire_frame(TEXT, *COMPANION), "c") == (True, ["tcp:gcs:5760"])


def test_routes_are_capped_forgetting_the_least_recently_heard() -> None:
    router = Router(1, 1, max_routes=2)
    router.route(wire_frame(GCS_HEARTBEAT, *QGC), "a")
    router.route(wire_frame(GCS_HEARTBEAT, *MAVPROXY), "b")
    router.route(wire_frame(GCS_HEARTBEAT, *QGC), "a")  # MAVProxy is now the oldest
    router.route(wire_frame(ROVER_HEARTBEAT, *VEHICLE_2), "d")
    assert router.channels_of(255, 230) == frozenset()
    assert router.channels_of(255, 190) == {"a"}
    assert (router.stats.routes, router.stats.routes_evicted) == (2, 1)


def test_invalid_sources_and_targets_are_dropped_and_counted() -> None:
    router = Router(1, 1)
    _heard(router)
    from_zero = Frame(
        src_system=0, src_component=0, message=TEXT, signed=False, raw=wire_frame(TEXT, *QGC).raw
    )
    assert router.route(from_zero, "a") == (False, [])
    assert router.channels_of(0) == frozenset()
    wild = Frame(src_system=255, src_component=190, message=read(300, 1), signed=False, raw=b"x")
    assert router.route(wild, "a") == (False, [])
    assert router.stats.invalid == 2


@pytest.mark.parametrize(
    ("system_id", "component_id", "max_routes"), [(0, 1, 4), (256, 1, 4), (1, 0, 4), (1, 1, 0)]
)
def test_router_refuses_bad_settings(system_id: int, component_id: int, max_routes: int) -> None:
    with pytest.raises(ValueError):
        Router(system_id, component_id, max_routes=max_routes)


# -- Invariants, over arbitrary traffic ---------------------------------------------------

_ids = st.integers(0, 255)
_sources = st.sampled_from([US, QGC, MAVPROXY, COMPANION, VEHICLE_2, (3, 1), (1, 0)])
_channels = st.sampled_from(["a", "b", "c", "d"])
_messages = st.one_of(
    st.just(GCS_HEARTBEAT),
    st.just(TEXT),
    st.builds(read, st.sampled_from([0, 1, 2, 3, 255]), st.sampled_from([0, 1, 190, 191])),
    st.builds(ack, _ids, _ids),
    st.builds(lambda s: SetMode(target_system=s, base_mode=1, custom_mode=4), _ids),
)


@pytest.mark.slow
@given(st.lists(st.tuples(_channels, _sources, _messages), max_size=40))
def test_routing_invariants(traffic: list[tuple[str, tuple[int, int], Message]]) -> None:
    router = Router(1, 1, always_forward=["u"])
    heard: set[str] = {"u"}
    for channel, source, message in traffic:
        for_us, out = router.route(wire_frame(message, *source), channel)
        assert channel not in out
        assert out == sorted(set(out))
        if source == US:
            assert (for_us, out) == (False, [])
            continue
        heard.add(channel)
        assert set(out) <= heard
        target_system = getattr(message, "target_system", 0)
        target_component = getattr(message, "target_component", 0)
        assert for_us == addressed_to_us(target_system, target_component, 1, 1)
        if target_system == 1 and target_component == 1:
            assert out == []
        if target_system not in (0, 1):
            # An addressed frame goes only where its system was heard.
            assert set(out) <= router.channels_of(target_system)
    stats = router.stats
    assert stats.frames == len(traffic)
    assert stats.dropped_loops == sum(1 for _, s, _ in traffic if s == US)
