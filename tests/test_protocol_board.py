"""Tests of the simulated board on the wire (:mod:`sitl.protocol_board`), in simulated time.

The companion is the project's own :class:`~mavlink_bridge.wire.codec.Codec` (system 1,
component 1) fed with what the board sends; time moves only by ``advance``. Expected
rates, scalings and ids are written out from ``firmware/PROTOCOL.md`` by hand; where a
sample must be compared with what the board measured, a twin SimulatedBoard of the
same scenario, stepped alike, gives the same samples (the boards are deterministic).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import replace
from typing import TypeVar

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.mavlink_enums import MavSysStatusSensor
from autopilot.messages import (
    ActuatorSetpoint,
    ImuSample,
    RangeSample,
    ThrottleSteeringCommand,
    WheelCommand,
)
from autopilot.seed_kalman import AngleBiasKalman
from mavlink_bridge.board import board_protocol as bp
from mavlink_bridge.board.board_protocol import frame_of
from mavlink_bridge.wire.codec import Codec, Frame
from mavlink_bridge.wire.messages import (
    Attitude,
    BatteryStatus,
    DistanceSensor,
    GpsRawInt,
    Heartbeat,
    Message,
    ParamRequestList,
    ScaledImu,
    ServoOutputRaw,
    SetActuatorControlTarget,
    Statustext,
    SysStatus,
    WheelDistance,
)
from sitl.board import SimulatedBoard
from sitl.protocol_board import STEP_S, ProtocolBoard
from sitl.runner import build_board, build_vehicle
from sitl.scenario import Scenario, load_scenario
from sitl.scenarios import bundled
from sitl.sensors import PROFILES
from sitl.world import Circle, World

M = TypeVar("M", bound=Message)
DT = 0.02
LINK_BYTES_PER_S = 11520.0  # 115200 baud, 8N1
PAGE_MESSAGES = {
    "HEARTBEAT",
    "SCALED_IMU",
    "ATTITUDE",
    "GPS_RAW_INT",
    "WHEEL_DISTANCE",
    "DISTANCE_SENSOR",
    "SYS_STATUS",
    "BATTERY_STATUS",
    "SERVO_OUTPUT_RAW",
    "STATUSTEXT",
}


def scenario(name: str = "default") -> Scenario:
    return load_scenario(bundled()[name])


def simulated(sc: Scenario) -> SimulatedBoard:
    return build_board(sc, build_vehicle(sc))


class Companion:
    """The companion's end of the link: a codec, what arrived and when."""

    def __init__(
        self, sc: Scenario | None = None, gps_outages: tuple[tuple[float, float], ...] = ()
    ) -> None:
        self.scenario = sc or scenario()
        board = simulated(self.scenario)
        self.board = ProtocolBoard(board, frame_of(board.model), gps_outages=gps_outages)
        self.codec = Codec(bp.BOARD_SYSTEM_ID, bp.COMPANION_COMPONENT_ID)
        self.frames: list[tuple[float, Frame]] = []
        self.collect()

    def collect(self) -> list[Frame]:
        frames = self.codec.parse(self.board.read())
        self.frames.extend((self.board.time_s, f) for f in frames)
        return frames

    def send(self, message: Message) -> None:
        self.board.write(self.codec.encode(message))

    def command(self, a: float, b: float, *, group: int | None = None, **target: int) -> None:
        """One SET_ACTUATOR_CONTROL_TARGET (controls a, b) in the board's group by default."""
        setpoint: ActuatorSetpoint
        if self.board.frame is bp.BoardFrame.DIFFERENTIAL:
            setpoint = WheelCommand(time_s=0.0, left_norm=a, right_norm=b)
        else:
            setpoint = ThrottleSteeringCommand(time_s=0.0, throttle_norm=a, steering_norm=b)
        msg = bp.command_message(setpoint, round(self.board.time_s * 1e6))
        msg = replace(msg, controls=(a, b) + (0.0,) * 6, **target)
        if group is not None:
            msg = replace(msg, group_mlx=group)
        self.send(msg)

    def run(self, seconds: float, each: Callable[[Companion], None] | None = None) -> None:
        """``seconds`` of 50 Hz cycles; ``each`` (sending) runs before every advance."""
        for _ in range(round(seconds / DT)):
            if each is not None:
                each(self)
            self.board.advance(DT)
            self.collect()

    def of(self, kind: type[M], since_s: float = -1.0) -> list[M]:
        return [f.message for t, f in self.frames if isinstance(f.message, kind) and t > since_s]

    def texts(self) -> list[str]:
        return [m.text for m in self.of(Statustext)]

    def last(self, kind: type[M]) -> M:
        found = self.of(kind)
        assert found, f"no {kind.NAME} yet"
        return found[-1]


def forward(c: Companion) -> None:
    c.command(0.5, 0.5)


def stopping_times(board: SimulatedBoard) -> list[float]:
    """Record the board times, after power-on, at which the motors are switched off."""
    times: list[float] = []
    kinematics = board.kinematics
    original = kinematics.apply

    def apply(setpoint: ActuatorSetpoint | None) -> None:
        if setpoint is None and kinematics.time_s > 0.0:
            times.append(kinematics.time_s)
        original(setpoint)

    kinematics.apply = apply  # type: ignore[method-assign]
    return times


# -- the message set and its rates --------------------------------------------------------


def test_message_set_and_rates_over_10_s() -> None:
    c = Companion()
    c.run(10.0, forward)
    counts = Counter(f.message.NAME for _, f in c.frames)
    assert set(counts) == PAGE_MESSAGES
    expected = {
        "HEARTBEAT": 10,
        "SCALED_IMU": 500,
        "ATTITUDE": 100,
        "GPS_RAW_INT": 50,  # the consumer receiver: 5 Hz
        "WHEEL_DISTANCE": 200,
        "SERVO_OUTPUT_RAW": 100,
        "SYS_STATUS": 10,
        "BATTERY_STATUS": 10,
        "DISTANCE_SENSOR": 10.0 * 7 / 0.18,  # seven sonars, each every three 60 ms slots
    }
    for name, count in expected.items():
        assert abs(counts[name] - count) <= 1, (name, counts[name], count)
    # Each sonar reads every 180 ms.
    per_sonar = Counter(m.id for m in c.of(DistanceSensor))
    assert sorted(per_sonar) == list(range(7))
    assert all(abs(n - 10.0 / 0.18) <= 1 for n in per_sonar.values()), per_sonar
    # Nothing happened but power-on: one text.
    assert c.texts() == ["Board: simulated, differential frame"]
    # All from the board's identity, MAVLink 2, unsigned.
    assert {(f.src_system, f.src_component) for _, f in c.frames} == {(1, 158)}
    assert all(f.raw[0] == 0xFD and not f.signed for _, f in c.frames)
    assert c.codec.stats.bad_crc == 0


def test_power_on_says_who_and_what_first() -> None:
    c = Companion()
    first = [f.message for t, f in c.frames if t == 0.0]
    assert isinstance(first[0], Heartbeat)
    assert isinstance(first[1], Statustext) and first[1].text.startswith("Board: ")
    assert "simulated" in first[1].text and "differential" in first[1].text


def test_rates_on_the_ideal_profile() -> None:
    c = Companion(replace(scenario("square_ideal"), profile=PROFILES["ideal"]))
    c.run(10.0)
    counts = Counter(f.message.NAME for _, f in c.frames)
    assert abs(counts["GPS_RAW_INT"] - 100) <= 1
    assert "DISTANCE_SENSOR" not in counts  # no ring fitted
    status = c.last(SysStatus)
    assert not status.onboard_control_sensors_present & MavSysStatusSensor.SENSOR_PROXIMITY


def test_heartbeat_fields_and_status() -> None:
    c = Companion()
    beat = c.last(Heartbeat)
    assert (beat.type, beat.autopilot, beat.base_mode, beat.custom_mode) == (18, 8, 0, 0)
    assert beat.system_status == 3  # STANDBY before the first command
    c.run(2.0, forward)
    assert c.last(Heartbeat).system_status == 4  # ACTIVE while obeying
    c.run(2.0)
    assert c.last(Heartbeat).system_status == 3  # STANDBY: the watchdog holds the motors
    ack = Companion(scenario("park_ackermann"))
    assert ack.last(Heartbeat).custom_mode == 1


# -- scaling ------------------------------------------------------------------------------


def twin_samples(sc: Scenario, seconds: float) -> Iterator[object]:
    """The samples a twin board of ``sc`` takes, stepped as the ProtocolBoard steps."""
    twin = simulated(sc)
    yield from twin.samples()
    twin.battery_sample()
    for _ in range(round(seconds / DT)):
        twin.advance(DT)
        yield from twin.samples()
        twin.battery_sample()


def test_imu_round_trips_within_one_lsb() -> None:
    sc = scenario()
    c = Companion(sc)
    c.run(3.0)
    sent = c.of(ScaledImu)
    taken = [s for s in twin_samples(sc, 3.0) if isinstance(s, ImuSample)]
    assert len(sent) == len(taken) == 151
    lsb = {"gyro": 1e-3, "accel": bp.MG_MPS2, "mag": 1e-3}
    for message, sample in zip(sent, taken, strict=True):
        assert message.time_boot_ms == round(sample.time_s * 1000)
        back = bp.imu_sample(message, sample.time_s)
        for axis in "xyz":
            for kind, unit in (("gyro", "radps"), ("accel", "mps2"), ("mag", "ga")):
                name = f"{kind}_{axis}_{unit}"
                assert abs(getattr(back, name) - getattr(sample, name)) <= lsb[kind], name
    # Not all zeros: gravity is about -1000 mG, the field about 450 mgauss down.
    assert all(abs(m.zacc + 1000) < 50 and abs(m.zmag - 450) < 30 for m in sent)


def test_distance_sensor_fields_and_no_echo_is_max_plus_one() -> None:
    c = Companion()  # the default park: nothing within 2 m of home
    c.run(1.0)
    readings = c.of(DistanceSensor)
    assert readings
    for m in readings:
        assert (m.min_distance, m.max_distance, m.current_distance) == (2, 200, 201)
        assert (m.type, m.covariance) == (1, 255)
    orientation = {m.id: m.orientation for m in readings}
    # -60 and -30 both read YAW_315 (7); 0, 30 and 60 read 0, 1, 1; -90 and 90 read 6, 2.
    assert orientation == {0: 7, 1: 7, 2: 0, 3: 1, 4: 1, 5: 6, 6: 2}


def test_distance_sensor_echo_round_trips() -> None:
    sc = replace(scenario(), world=World(circles=[Circle(n_m=1.4, e_m=0.0, radius_m=0.3)]))
    c = Companion(sc)
    c.run(1.0)
    sent = c.of(DistanceSensor)
    taken = [s for s in twin_samples(sc, 1.0) if isinstance(s, RangeSample)]
    assert len(sent) == len(taken)
    echoes = 0
    for message, sample in zip(sent, taken, strict=True):
        back = bp.range_sample(message, sample.time_s)
        assert (back.sensor_id, back.echo) == (sample.sensor_id, sample.echo)
        assert abs(back.distance_m - sample.distance_m) <= 0.005 + 1e-9
        echoes += sample.echo
    assert echoes > 0
    ahead = [m.current_distance for m in sent if m.id == 2]
    assert all(50 < d < 120 for d in ahead), ahead


def test_attitude_is_the_seed_filter_on_the_imu_stream_as_sent() -> None:
    c = Companion()

    def turn(c: Companion) -> None:
        c.command(0.6, 0.2)

    c.run(6.0, turn)
    kf = AngleBiasKalman(wrap=True)
    last: float | None = None
    expected: dict[int, tuple[float, float]] = {}
    for imu in c.of(ScaledImu):
        s = bp.imu_sample(imu, imu.time_boot_ms / 1000.0)
        heading = math.degrees(math.atan2(-s.mag_y_ga, s.mag_x_ga))
        t = imu.time_boot_ms / 1000.0
        if last is None:
            kf.set_angle(heading)
        else:
            kf.update(heading, math.degrees(s.gyro_z_radps), t - last)
        last = t
        expected[imu.time_boot_ms] = (kf.angle_deg, kf.rate_degps)
    attitudes = c.of(Attitude)
    assert abs(len(attitudes) - 61) <= 1
    for a in attitudes:
        angle, rate = expected[a.time_boot_ms]
        assert math.isclose(a.yaw, math.radians(angle), abs_tol=1e-6) or math.isclose(
            abs(a.yaw), math.pi, abs_tol=1e-6
        )
        assert math.isclose(a.yawspeed, math.radians(rate), abs_tol=1e-6)
        assert -math.pi < a.yaw <= math.pi
        assert (a.roll, a.pitch, a.rollspeed, a.pitchspeed) == (0.0, 0.0, 0.0, 0.0)
    # It follows the turning vehicle's magnetic heading (the board knows no declination;
    # the consumer compass has a few degrees of offset).
    board = c.board.board
    magnetic = board.truth().yaw_rad - board.sensors.declination_rad
    truth = board.truth().yaw_rad
    error = math.remainder(attitudes[-1].yaw - magnetic, 2 * math.pi)
    assert abs(truth) > 0.5 and abs(error) < math.radians(6.0)


def test_battery_in_sys_status_and_battery_status() -> None:
    c = Companion()
    c.run(2.0, forward)
    status, battery = c.last(SysStatus), c.last(BatteryStatus)
    assert 11000 < status.voltage_battery < 12700
    assert battery.voltages[0] == status.voltage_battery
    assert battery.voltages[1:] == (0xFFFF,) * 9
    assert status.current_battery == battery.current_battery > 100  # driving: amps
    assert 0 < status.battery_remaining == battery.battery_remaining <= 100
    present = 0x1 | 0x2 | 0x4 | 0x20 | 0x8000 | 0x4000000
    assert status.onboard_control_sensors_present == present
    assert status.onboard_control_sensors_enabled == present
    assert status.onboard_control_sensors_health == present


# -- commands and the watchdog ------------------------------------------------------------


def test_commands_move_the_vehicle_and_the_watchdog_stops_it() -> None:
    c = Companion()
    stops = stopping_times(c.board.board)
    c.run(0.5)
    assert c.last(WheelDistance).distance[:2] == (0.0, 0.0)
    c.board.advance(0.013)  # commands off the 20 ms grid
    c.run(2.0, forward)
    last_command_s = c.board.time_s - DT
    c.board.advance(0.007)  # the deadline falls inside a 20 ms step from here on
    wheels = c.last(WheelDistance)
    assert wheels.count == 2 and wheels.distance[0] > 0.5 and wheels.distance[1] > 0.5
    servo = c.last(ServoOutputRaw)
    assert (servo.servo1_raw, servo.servo3_raw) == (1750, 1750)
    assert c.board.board.truth().speed_mps > 0.3
    c.run(0.46)
    assert "Board: watchdog stop" not in c.texts()
    c.run(0.06)
    assert c.texts().count("Board: watchdog stop") == 1
    # The motors went off within a millisecond of 0.5 s after the last command.
    assert len(stops) == 1
    assert 0.5 < stops[0] - last_command_s <= 0.501
    c.run(3.0)
    servo = c.last(ServoOutputRaw)
    assert (servo.servo1_raw, servo.servo3_raw) == (1500, 1500)
    assert c.board.board.truth().speed_mps < 0.01
    assert c.last(SysStatus).errors_count3 == 1
    assert c.texts().count("Board: watchdog stop") == 1  # said once
    # The next good command resumes.
    c.run(0.2, forward)
    assert c.texts()[-1] == "Board: commands resumed"
    assert c.last(Heartbeat).system_status == 4 or c.board.applied is not None


def test_heartbeats_garbage_and_refused_commands_do_not_feed_the_watchdog() -> None:
    c = Companion()
    stops = stopping_times(c.board.board)
    c.run(1.0, forward)
    last_command_s = c.board.time_s - DT
    c.board.advance(0.011)

    def noise(c: Companion) -> None:
        c.send(
            Heartbeat(type=10, autopilot=3, base_mode=0, custom_mode=0, system_status=4,
                      mavlink_version=3)
        )  # fmt: skip
        c.board.write(b"\xfd\x09garbage\xfe\x00\x01")
        c.command(0.5, 0.5, group=0)  # another frame's group
        c.command(math.nan, 0.5)
        c.command(0.5, 0.5, target_component=1)  # not addressed to the board
        c.command(0.5, 0.5, target_system=2)

    c.run(0.46, noise)
    assert c.board.applied is not None
    c.run(0.06, noise)
    assert c.board.applied is None
    assert len(stops) == 1 and 0.5 < stops[0] - last_command_s <= 0.501
    assert c.texts().count("Board: watchdog stop") == 1


def test_a_flood_of_commands_keeps_the_newest() -> None:
    c = Companion()

    def flood(c: Companion) -> None:
        for k in range(20):
            c.command(0.1 * (k % 10), 0.5)
        c.command(0.2, 0.8)

    c.run(1.0, flood)
    servo = c.last(ServoOutputRaw)
    assert (servo.servo1_raw, servo.servo3_raw) == (1600, 1900)
    counts = Counter(f.message.NAME for _, f in c.frames)
    assert abs(counts["SCALED_IMU"] - 50) <= 1  # the sensor schedule holds
    assert c.board.commands_obeyed == 21 * 50


def test_wrong_group_is_refused_counted_and_announced_once() -> None:
    c = Companion()

    def wrong(c: Companion) -> None:
        c.command(0.5, 0.5, group=0)

    c.run(1.0, wrong)
    assert c.board.applied is None
    assert c.texts()[1:] == ["Board: refused group 0 (frame differential)"]
    c.run(1.0)
    assert c.last(SysStatus).errors_count2 == 50
    servo = c.last(ServoOutputRaw)
    assert (servo.servo1_raw, servo.servo3_raw) == (1500, 1500)
    assert c.last(WheelDistance).distance[:2] == (0.0, 0.0)
    c.command(math.inf, 0.0)  # another kind: announced too
    c.command(0.3, 0.3)  # a good one: the next refusal is announced again
    c.command(0.5, 0.5, group=0)
    c.command(0.5, 0.5, group=0)
    assert c.board.applied is not None  # the last good command holds
    c.collect()
    assert c.texts()[1:] == [
        "Board: refused group 0 (frame differential)",
        "Board: refused command: NaN or infinite control",
        "Board: refused group 0 (frame differential)",
    ]
    assert c.board.commands_refused == 53


def test_ackermann_mapping_and_refusal() -> None:
    c = Companion(scenario("park_ackermann"))

    def drive(c: Companion) -> None:
        c.command(0.4, -0.5)  # throttle, steering (left)

    c.run(1.0, drive)
    servo = c.last(ServoOutputRaw)
    assert (servo.servo1_raw, servo.servo3_raw) == (1250, 1700)  # 1 steering, 3 throttle
    assert c.board.board.truth().speed_mps > 0.1
    c.command(0.5, 0.5, group=1)
    c.collect()
    assert c.texts()[-1] == "Board: refused group 1 (frame ackermann)"
    c.command(2.0, -3.0)  # clamped into [-1, 1]
    c.run(0.1)
    servo = c.last(ServoOutputRaw)
    assert (servo.servo1_raw, servo.servo3_raw) == (1000, 2000)


# -- bad input ----------------------------------------------------------------------------


def test_garbage_and_truncated_frames_are_counted_in_errors_comm() -> None:
    c = Companion()
    good = c.codec.encode(
        bp.command_message(WheelCommand(time_s=0.0, left_norm=0.4, right_norm=0.4), 0)
    )
    corrupt = bytearray(good)
    corrupt[12] ^= 0x55
    c.board.write(bytes(corrupt))
    c.board.write(good[: len(good) // 2])  # cut short, then a good frame
    c.board.write(good)
    assert c.board.applied is not None  # the good frame behind the cut one counts
    c.send(ParamRequestList(target_system=1, target_component=158))  # not handled
    c.board.write(bytes(range(256)) * 4)
    c.run(1.0)
    status = c.last(SysStatus)
    assert status.errors_comm >= 2
    assert status.errors_comm == c.board.codec.stats.bad_crc
    assert status.errors_count1 == 1
    assert status.errors_count2 == 0


def test_mavlink1_frames_are_ignored() -> None:
    from pymavlink.dialects.v10 import ardupilotmega as mav1

    c = Companion()
    link = mav1.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = link.set_actuator_control_target_encode(0, 1, 1, 158, [0.5] * 8).pack(link)
    c.board.write(bytes(frame))
    c.run(1.0)
    assert c.board.applied is None
    assert c.board.codec.stats.v1 == 1  # it arrived intact, and was ignored
    status = c.last(SysStatus)
    assert (status.errors_comm, status.errors_count1, status.errors_count2) == (0, 0, 0)


@pytest.mark.slow
@settings(max_examples=50, deadline=None)
@given(st.lists(st.binary(max_size=300), max_size=8))
def test_arbitrary_bytes_never_crash_the_board(chunks: list[bytes]) -> None:
    c = Companion(scenario("square_ideal"))
    for chunk in chunks:
        c.board.write(chunk)
        c.board.advance(STEP_S)
    assert c.board.applied is None or c.board.commands_obeyed > 0
    c.collect()


def test_gps_outage_marks_gps_unhealthy_and_critical() -> None:
    c = Companion(gps_outages=((3.0, 5.0),))
    c.run(4.8)
    assert "Board: GPS lost" not in c.texts()
    c.run(0.2)  # the last fix came at 2.9 s (100 ms of latency): lost at 4.9 s
    assert c.texts()[-1] == "Board: GPS lost"
    c.run(2.0)
    assert c.last(Heartbeat).system_status == 5
    status = c.last(SysStatus)
    assert not status.onboard_control_sensors_health & MavSysStatusSensor.SENSOR_GPS
    assert status.onboard_control_sensors_present & MavSysStatusSensor.SENSOR_GPS
    no_fix = c.of(GpsRawInt, since_s=4.85)
    assert len(no_fix) == 3 and all(m.fix_type == 1 for m in no_fix)  # 4.9, 5.9, 6.9 s
    assert all(m.vel == m.cog == 0xFFFF for m in no_fix)
    c.run(1.5)
    assert c.texts()[-1] == "Board: GPS recovered"
    assert c.last(GpsRawInt).fix_type == 3
    c.run(1.0)
    assert c.last(SysStatus).onboard_control_sensors_health & MavSysStatusSensor.SENSOR_GPS
    assert c.last(Heartbeat).system_status == 3


def test_frame_and_step_are_checked() -> None:
    board = simulated(scenario())
    with pytest.raises(ValueError, match="differential"):
        ProtocolBoard(board, bp.BoardFrame.ACKERMANN)
    pb = ProtocolBoard(board, bp.BoardFrame.DIFFERENTIAL)
    for bad in (-0.1, math.nan, math.inf):
        with pytest.raises(ValueError):
            pb.advance(bad)


def test_a_long_advance_is_cut_into_board_steps() -> None:
    a, b = Companion(), Companion()
    a.run(2.0)
    b.board.advance(2.0)
    b.collect()
    assert b.board.read() == b""
    assert math.isclose(a.board.time_s, b.board.time_s, abs_tol=1e-9)
    assert Counter(f.message.NAME for _, f in a.frames) == Counter(
        f.message.NAME for _, f in b.frames
    )


# -- budget and determinism ---------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("profile", ["consumer", "ideal"])
def test_byte_rate_is_within_the_budget(profile: str) -> None:
    c = Companion(replace(scenario(), profile=PROFILES[profile]))
    c.run(5.0)
    c.run(25.0, forward)
    total = sum(len(f.raw) for _, f in c.frames)
    assert total == c.board.bytes_sent
    rate = total / c.board.time_s
    assert rate < 0.60 * LINK_BYTES_PER_S, {
        name: n / c.board.time_s for name, n in c.board.bytes_by_message.items()
    }
    assert rate > 0.45 * LINK_BYTES_PER_S  # the whole page's set, not a silent board


@pytest.mark.slow
def test_two_boards_of_one_scenario_send_identical_bytes() -> None:
    outputs = []
    for seed in (None, None, 7):
        sc = scenario() if seed is None else replace(scenario(), seed=seed)
        board = simulated(sc)
        pb = ProtocolBoard(board, frame_of(board.model))
        codec = Codec(1, 1)
        out = bytearray(pb.read())
        for k in range(500):
            if k % 250 < 150:
                sp = WheelCommand(
                    time_s=0.0, left_norm=0.5 + 0.3 * math.sin(k / 20), right_norm=0.5
                )
                pb.write(codec.encode(bp.command_message(sp, k * 20000)))
            if k % 97 == 0:
                pb.write(b"\xfd\x05junk")
            pb.advance(DT)
            out += pb.read()
        outputs.append(bytes(out))
    assert len(outputs[0]) > 50_000
    assert outputs[0] == outputs[1]
    assert outputs[0] != outputs[2]  # the seed matters: the comparison can fail


def test_the_wire_carries_set_actuator_control_target_of_the_page() -> None:
    # The companion's own command encoder and the board agree on the addressing.
    msg = bp.command_message(WheelCommand(time_s=0.0, left_norm=0.1, right_norm=0.2), 5)
    assert isinstance(msg, SetActuatorControlTarget)
    assert (msg.target_system, msg.target_component, msg.group_mlx) == (1, 158, 1)
