"""The parameter protocol: golden message sequences on in-memory frames, no clock.

Time is only ever the ``now`` the test passes; pacing is checked by jumping ``now`` to
``next_deadline()``. pymavlink is used here, and only here, as the independent
reference for enum values and for what a ground station decodes.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import pytest
from conftest import frame
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.parameters import (
    ParameterError,
    ParameterStore,
    ParamSpec,
    ParamType,
    default_store,
)
from autopilot.storage import StorageError
from mavlink_bridge.services.param_service import MAV_PARAM_TYPE, ParamService, ParamStats
from mavlink_bridge.services.service import Outgoing, Service
from mavlink_bridge.services.statustext import statustext_messages
from mavlink_bridge.wire.codec import Codec
from mavlink_bridge.wire.messages import (
    Heartbeat,
    Message,
    ParamRequestList,
    ParamRequestRead,
    ParamSet,
    ParamValue,
    Statustext,
)

GCS = "udp:qgc"
OTHER = "serial:telem"
WARNING = 4


def f32(value: float) -> float:
    return float(np.float32(value))


def make(store: ParameterStore | None = None, **kwargs: Any) -> tuple[ParamService, ParameterStore]:
    store = default_store() if store is None else store
    return ParamService(store, **kwargs), store


def send(
    service: ParamService, message: Message, link: str = GCS, now: float = 0.0
) -> list[Outgoing]:
    service.receive(frame(message), link, now)
    return service.messages_to_send(now)


def value_of(store: ParameterStore, index: int) -> ParamValue:
    """What a PARAM_VALUE for ``index`` must say, built from pymavlink's enum names."""
    spec = store.specs[index]
    return ParamValue(
        param_id=spec.name,
        param_value=f32(store[spec.name]),
        param_type=int(getattr(mav, f"MAV_PARAM_TYPE_{spec.type.value}")),
        param_count=len(store.specs),
        param_index=index,
    )


def warning(text: str, link: str = GCS) -> Outgoing:
    return Outgoing(message=Statustext(severity=WARNING, text=text), to=link)


def test_is_a_service() -> None:
    service: Service = make()[0]
    assert service.next_deadline() is None
    assert service.messages_to_send(0.0) == []


def test_mav_param_type_numbers_are_pymavlinks() -> None:
    assert MAV_PARAM_TYPE == {
        ParamType.INT8: mav.MAV_PARAM_TYPE_INT8,
        ParamType.INT16: mav.MAV_PARAM_TYPE_INT16,
        ParamType.INT32: mav.MAV_PARAM_TYPE_INT32,
        ParamType.REAL32: mav.MAV_PARAM_TYPE_REAL32,
    }
    assert (mav.MAV_PARAM_TYPE_INT8, mav.MAV_PARAM_TYPE_REAL32) == (2, 9)
    assert mav.MAV_SEVERITY_WARNING == WARNING
    assert set(MAV_PARAM_TYPE) == set(ParamType)


# ---------------------------------------------------------------------------------------
# PARAM_REQUEST_LIST


def run_list(service: ParamService, start: float) -> list[tuple[float, list[Outgoing]]]:
    """Follow the deadlines until the stream ends: (time, burst) pairs."""
    bursts = []
    now = start
    while True:
        service.on_timer(now)
        bursts.append((now, service.messages_to_send(now)))
        deadline = service.next_deadline()
        if deadline is None:
            return bursts
        assert deadline > now
        assert service.messages_to_send(math.nextafter(deadline, -math.inf)) == []
        now = deadline


def test_list_sends_every_parameter_once_in_order_paced() -> None:
    service, store = make(burst=10, interval_s=0.01)
    count = len(store.specs)
    assert count > 20  # so that the list takes several bursts
    service.receive(frame(ParamRequestList(target_system=1, target_component=1)), GCS, 5.0)
    assert service.next_deadline() == 5.0
    bursts = run_list(service, 5.0)
    sent = [out for _, burst in bursts for out in burst]
    assert sent == [Outgoing(message=value_of(store, i), to=GCS) for i in range(count)]
    assert [len(burst) for _, burst in bursts] == [10] * (count // 10) + (
        [count % 10] if count % 10 else []
    )
    times = [t for t, _ in bursts]
    assert times[0] == 5.0
    assert all(b - a == pytest.approx(0.01) for a, b in itertools.pairwise(times))
    assert service.stats.lists == 1


def test_a_second_list_restarts_the_stream_of_that_link() -> None:
    service, store = make(burst=4, interval_s=1.0)
    count = len(store.specs)
    first = send(service, ParamRequestList(target_system=1, target_component=1), now=0.0)
    assert [o.message for o in first] == [value_of(store, i) for i in range(4)]
    assert service.next_deadline() == 1.0
    # QGC repeats LIST until the first reply reaches it; each one starts over at 0.
    again = send(service, ParamRequestList(target_system=1, target_component=1), now=0.5)
    assert [o.message for o in again] == [value_of(store, i) for i in range(4)]
    assert service.next_deadline() == 1.5
    rest = [o.message for _, burst in run_list(service, 1.5) for o in burst]
    assert rest == [value_of(store, i) for i in range(4, count)]
    assert service.stats.lists == 2


def test_lists_on_two_links_run_independently_and_broadcast_addresses_count() -> None:
    service, store = make(burst=1000, interval_s=0.01)
    count = len(store.specs)
    service.receive(frame(ParamRequestList(target_system=0, target_component=0)), GCS, 0.0)
    service.receive(frame(ParamRequestList(target_system=1, target_component=0)), OTHER, 0.0)
    out = service.messages_to_send(0.0)
    assert [o for o in out if o.to == GCS] == [
        Outgoing(message=value_of(store, i), to=GCS) for i in range(count)
    ]
    assert [o for o in out if o.to == OTHER] == [
        Outgoing(message=value_of(store, i), to=OTHER) for i in range(count)
    ]
    assert service.next_deadline() is None


def test_list_values_are_current_when_sent() -> None:
    service, store = make(burst=1, interval_s=1.0)
    send(service, ParamRequestList(target_system=1, target_component=1))
    store.set(store.specs[1].name, store.specs[1].max)
    service.on_timer(1.0)
    [second] = service.messages_to_send(1.0)
    assert second.message == value_of(store, 1)
    assert isinstance(second.message, ParamValue)
    assert second.message.param_value == f32(store.specs[1].max)


# ---------------------------------------------------------------------------------------
# PARAM_REQUEST_READ


def test_read_by_name_and_by_index_reply_with_the_real_index() -> None:
    service, store = make()
    index = [s.name for s in store.specs].index("TRK_GAIN")
    by_name = ParamRequestRead(
        target_system=1, target_component=1, param_id="TRK_GAIN", param_index=-1
    )
    assert send(service, by_name) == [Outgoing(message=value_of(store, index), to=GCS)]
    padded = ParamRequestRead(
        target_system=1, target_component=0, param_id="TRK_GAIN\x00\x00\x00", param_index=-1
    )
    assert send(service, padded, link=OTHER) == [Outgoing(message=value_of(store, index), to=OTHER)]
    # By index, the name is ignored (QGC leaves it empty or stale).
    by_index = ParamRequestRead(target_system=1, target_component=1, param_id="XX", param_index=3)
    assert send(service, by_index) == [Outgoing(message=value_of(store, 3), to=GCS)]
    last = len(store.specs) - 1
    by_last = ParamRequestRead(target_system=1, target_component=1, param_id="", param_index=last)
    assert send(service, by_last) == [Outgoing(message=value_of(store, last), to=GCS)]
    assert service.stats.reads == 4
    assert service.next_deadline() is None


def test_read_of_an_unknown_name_or_index_sends_only_a_warning() -> None:
    service, store = make()
    count = len(store.specs)

    def read(name: str, index: int) -> list[Outgoing]:
        request = ParamRequestRead(
            target_system=1, target_component=1, param_id=name, param_index=index
        )
        return send(service, request)

    assert read("NO_SUCH_PARAM", -1) == [warning("Unknown parameter NO_SUCH_PARAM")]
    assert read("trk_gain", -1) == [warning("Unknown parameter trk_gain")]  # exact case
    assert read("", -1) == [warning("Unknown parameter ")]
    assert read("TRK_GAIN", count) == [warning(f"Unknown parameter index {count}")]
    assert read("TRK_GAIN", -2) == [warning("Unknown parameter index -2")]
    assert read("\xe9T\x01", -1) == [warning("Unknown parameter ?T?")]  # STATUSTEXT is ASCII
    assert service.stats.unknown == 6
    assert service.stats.reads == 0


# ---------------------------------------------------------------------------------------
# PARAM_SET


def set_param(name: str, value: float, param_type: int = 9) -> ParamSet:
    return ParamSet(
        target_system=1,
        target_component=1,
        param_id=name,
        param_value=value,
        param_type=param_type,
    )


def index_of(store: ParameterStore, name: str) -> int:
    return [s.name for s in store.specs].index(name)


def test_set_in_range_is_stored_and_echoed_to_every_link() -> None:
    service, store = make()
    out = send(service, set_param("WP_RADIUS", f32(3.5)))
    assert store["WP_RADIUS"] == 3.5
    assert out == [Outgoing(message=value_of(store, index_of(store, "WP_RADIUS")), to=None)]
    assert service.take_changed() is True
    assert service.take_changed() is False
    # The same value again: still echoed, but nothing to save.
    assert send(service, set_param("WP_RADIUS", 3.5)) == out
    assert service.take_changed() is False
    assert service.stats.sets == 2


def test_set_of_a_float32_value_stores_the_decimal_that_was_typed() -> None:
    service, store = make()
    # 0.1 is the top of the range; its float32 is a little above 0.1.
    assert f32(0.1) > 0.1 == store.spec("EK3_GYRO_P_NSE").max
    [echo] = send(service, set_param("EK3_GYRO_P_NSE", f32(0.1)))
    assert store["EK3_GYRO_P_NSE"] == 0.1
    assert isinstance(echo.message, ParamValue)
    assert echo.message.param_value == f32(0.1)  # what the ground station sent
    send(service, set_param("TRK_LOOKAHEAD", f32(0.3)))
    assert store["TRK_LOOKAHEAD"] == 0.3
    # Just above the top, it is refused.
    above = float(np.nextafter(np.float32(0.1), np.float32(1.0)))
    out = send(service, set_param("EK3_GYRO_P_NSE", above))
    assert store["EK3_GYRO_P_NSE"] == 0.1
    assert [type(o.message) for o in out][-1] is ParamValue
    assert all(isinstance(o.message, Statustext) for o in out[:-1])


def test_set_out_of_range_is_refused_echoed_unchanged_and_explained() -> None:
    service, store = make()
    before = store["EK3_GYRO_P_NSE"]
    with pytest.raises(ParameterError) as refusal:
        store.coerce("EK3_GYRO_P_NSE", 0.5)
    reason = str(refusal.value)
    assert len(reason) > 50  # so that the chunking is tested
    out = send(service, set_param("EK3_GYRO_P_NSE", 0.5))
    assert store["EK3_GYRO_P_NSE"] == before
    assert out == [
        *(
            Outgoing(message=chunk, to=GCS)
            for chunk in statustext_messages(WARNING, reason, chunk_id=1)
        ),
        Outgoing(message=value_of(store, index_of(store, "EK3_GYRO_P_NSE")), to=None),
    ]
    assert service.take_changed() is False
    assert service.stats == ParamStats(lists=0, reads=0, sets=0, refused=1, unknown=0, not_for_us=0)


def test_set_of_an_enumeration_outside_its_values_is_refused() -> None:
    service, store = make()
    out = send(service, set_param("AHRS_EKF_TYPE", 2.0, mav.MAV_PARAM_TYPE_INT8))
    assert store["AHRS_EKF_TYPE"] == 3
    assert isinstance(out[0].message, Statustext)
    assert out[0].message.text.startswith("AHRS_EKF_TYPE: 2")
    assert out[-1].message == value_of(store, index_of(store, "AHRS_EKF_TYPE"))


@pytest.mark.parametrize(
    ("name", "sent"), [("TRK_REVERSE", 0.5), ("TRK_REVERSE", 0.4), ("EK3_POS_I_GATE", 250.4)]
)
def test_a_fraction_for_an_integer_type_is_refused_and_the_echo_has_the_old_value(
    name: str, sent: float
) -> None:
    service, store = make()
    before = store[name]
    out = send(service, set_param(name, f32(sent), MAV_PARAM_TYPE[store.spec(name).type]))
    assert store[name] == before
    text, echo = out
    assert isinstance(text.message, Statustext)
    assert text.message.text == f"{name}: {_typed(sent)} is not an integer"
    assert echo == Outgoing(message=value_of(store, index_of(store, name)), to=None)
    assert service.take_changed() is False
    assert service.stats.refused == 1


def _typed(value: float) -> str:
    return f"{float(f'{f32(value):.7g}'):g}"


def test_an_exact_integer_for_an_integer_type_is_taken() -> None:
    service, store = make()
    [echo] = send(service, set_param("TRK_REVERSE", 1.0, mav.MAV_PARAM_TYPE_INT8))
    assert store["TRK_REVERSE"] == 1.0
    assert isinstance(echo.message, ParamValue) and echo.message.param_value == 1.0


class FlakyStorage:
    """A storage port that fails while ``failing`` (unit-test stand-in for the disk)."""

    def __init__(self) -> None:
        self.failing = False
        self.stored: list[dict[str, float]] = []

    def __call__(self, store: ParameterStore) -> None:
        if self.failing:
            raise StorageError("Read-only file system")
        self.stored.append(store.as_dict())


def test_a_set_is_stored_before_it_is_echoed() -> None:
    service, _store = make()
    disk = FlakyStorage()
    service.persist = disk
    [echo] = send(service, set_param("WP_RADIUS", 3.0))
    assert disk.stored[-1]["WP_RADIUS"] == 3.0
    assert isinstance(echo.message, ParamValue) and echo.message.param_value == 3.0
    assert service.take_changed() is True
    send(service, set_param("WP_RADIUS", 3.0))  # unchanged: nothing to store
    assert len(disk.stored) == 1


def test_a_set_that_cannot_be_stored_keeps_the_old_value_and_says_so() -> None:
    service, store = make()
    disk = FlakyStorage()
    service.persist = disk
    disk.failing = True
    out = send(service, set_param("WP_RADIUS", 3.0))
    assert store["WP_RADIUS"] == 2.0  # memory is what a restart loads
    text, echo = out
    assert isinstance(text.message, Statustext) and text.message.severity == 3
    assert text.message.text == "WP_RADIUS not stored: Read-only file system"
    assert isinstance(echo.message, ParamValue) and echo.message.param_value == 2.0
    assert echo.to is None
    assert service.take_changed() is False
    assert service.stats.storage_failed == 1
    disk.failing = False
    [echo] = send(service, set_param("WP_RADIUS", 3.0))
    assert isinstance(echo.message, ParamValue) and echo.message.param_value == 3.0
    assert disk.stored[-1]["WP_RADIUS"] == 3.0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e300])
def test_set_of_a_non_number_is_refused(bad: float) -> None:
    service, store = make()
    out = send(service, set_param("WP_RADIUS", bad))
    assert store["WP_RADIUS"] == 2.0
    assert [type(o.message) for o in out] == [Statustext, ParamValue]
    assert out[0].to == GCS and out[1].to is None
    assert service.stats.refused == 1


def test_set_of_an_unknown_name_sends_only_a_warning() -> None:
    service, store = make()
    before = store.as_dict()
    assert send(service, set_param("NOPE", 1.0)) == [warning("Unknown parameter NOPE")]
    assert send(service, set_param("wp_radius", 1.0)) == [warning("Unknown parameter wp_radius")]
    assert store.as_dict() == before
    assert service.take_changed() is False
    assert service.stats.unknown == 2


def test_set_with_a_nul_padded_name() -> None:
    service, store = make()
    [echo] = send(service, set_param("WP_RADIUS\x00\x00\x00", 4.0))
    assert store["WP_RADIUS"] == 4.0 and echo.to is None


# ---------------------------------------------------------------------------------------
# Addressing, FTP, encoding


def test_frames_for_another_system_or_component_are_ignored() -> None:
    service, store = make()
    before = store.as_dict()
    for system, component in [(2, 1), (2, 0), (1, 2)]:
        for message in (
            ParamRequestList(target_system=system, target_component=component),
            ParamRequestRead(
                target_system=system,
                target_component=component,
                param_id="WP_RADIUS",
                param_index=-1,
            ),
            ParamSet(
                target_system=system,
                target_component=component,
                param_id="WP_RADIUS",
                param_value=5.0,
                param_type=9,
            ),
        ):
            assert send(service, message) == []
    assert service.next_deadline() is None
    assert store.as_dict() == before
    assert service.stats == ParamStats(lists=0, reads=0, sets=0, refused=0, unknown=0, not_for_us=9)


def test_other_messages_are_ignored() -> None:
    service, _ = make()
    heartbeat = Heartbeat(
        type=6, autopilot=8, base_mode=0, custom_mode=0, system_status=4, mavlink_version=3
    )
    assert send(service, heartbeat) == []
    assert service.stats.not_for_us == 0


def test_every_param_value_is_the_c_cast_of_the_stored_value() -> None:
    service, store = make(burst=1000)
    for spec in store.specs:  # off the defaults, and away from float32-exact values
        store.set(spec.name, spec.max if spec.type is ParamType.REAL32 else spec.min)
    values = [
        o.message for o in send(service, ParamRequestList(target_system=1, target_component=1))
    ]
    peer: Any = mav.MAVLink(None)
    tx = Codec(1, 1)
    for index, (spec, message) in enumerate(zip(store.specs, values, strict=True)):
        assert isinstance(message, ParamValue)
        assert message.param_value == f32(store[spec.name])
        assert message.param_type == getattr(mav, f"MAV_PARAM_TYPE_{spec.type.value}")
        [decoded] = peer.parse_buffer(tx.encode(message))
        assert decoded.param_id == spec.name
        assert decoded.param_value == f32(store[spec.name])
        assert (decoded.param_count, decoded.param_index) == (len(store.specs), index)
        if spec.type is not ParamType.REAL32:
            assert int(decoded.param_value) == store[spec.name]  # what a C-cast client reads


def test_the_whole_exchange_through_the_codec() -> None:
    """pymavlink as the ground station: LIST in as bytes, every PARAM_VALUE back out."""
    service, store = make(burst=7, interval_s=0.05)
    gcs: Any = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    vehicle = Codec(1, 1)
    [incoming] = vehicle.parse(mav.MAVLink_param_request_list_message(1, 1).pack(gcs))
    service.receive(incoming, GCS, 0.0)
    received: list[Any] = []
    for _, burst in run_list(service, 0.0):
        for out in burst:
            received.extend(gcs.parse_buffer(vehicle.encode(out.message)) or [])
    assert [m.param_index for m in received] == list(range(len(store.specs)))
    assert {m.param_count for m in received} == {len(store.specs)}
    assert [m.param_id for m in received] == [s.name for s in store.specs]


def test_construction_is_checked() -> None:
    with pytest.raises(ValueError, match="at least one parameter"):
        ParamService(ParameterStore([]))
    with pytest.raises(ValueError, match="burst"):
        make(burst=0)
    with pytest.raises(ValueError, match="interval_s"):
        make(interval_s=0.0)
    only = ParamSpec(
        name="X", type=ParamType.INT32, default=0, units="", min=0, max=1, description="x"
    )
    assert ParamService(ParameterStore([(only,)])).param_count == 1
