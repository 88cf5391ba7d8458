"""Board logs: the board's stream written by a run, read back into the vehicle's samples.

The vehicle runs in lockstep on simulated time (``LockstepSitl``), its board in process
or over the board protocol; what the vehicle took each cycle is captured by a proxy in
front of the shell's board and compared with what ``read_board_log`` gives back from
the log, after the wire's rounding. The last test starts ``rover sitl`` itself, for a
few simulated seconds (``--duration``) and, with the board in its own process, until
the vehicle would arm, to check the command's logs and options.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from collections import Counter
from dataclasses import replace
from pathlib import Path

import pytest
from sitl_process import connect, free_port, running_sitl, wait_until_armable
from test_vehicle_node import GCS_HEARTBEAT, command, ready

from autopilot.messages import (
    ActuatorSetpoint,
    BatterySample,
    GpsFixType,
    GpsSample,
    ImuSample,
    RangeSample,
    SensorSample,
    WheelSample,
)
from autopilot.sonar_ring import SonarRing
from mavlink_bridge.board import board_protocol as bp
from mavlink_bridge.links.tlog import TlogWriter, read_tlog
from mavlink_bridge.node.shell import Board
from mavlink_bridge.node.state_dir import StateDir
from mavlink_bridge.wire.codec import Codec
from mavlink_bridge.wire.messages import (
    BatteryStatus,
    GpsRawInt,
    Heartbeat,
    Message,
    ScaledImu,
    Statustext,
    SysStatus,
)
from rover.cli import main
from sitl.byte_board import ByteBoard
from sitl.mavlink_sitl import LockstepSitl, protocol_device
from sitl.recordings import RecordingError
from sitl.recordings.board_log import read_board_log
from sitl.scenario import Scenario, load_scenario
from sitl.scenarios import bundled

T0_US = 1_700_000_000_000_000


def scenario(name: str = "default") -> Scenario:
    return load_scenario(bundled()[name])


class TakenSamples:
    """The shell's board, with every sample the vehicle took kept (in order)."""

    def __init__(self, board: Board) -> None:
        self.board = board
        self.taken: list[SensorSample] = []

    def samples(self) -> list[SensorSample]:
        out = self.board.samples()
        self.taken.extend(out)
        return out

    def battery_sample(self) -> BatterySample | None:
        return self.board.battery_sample()

    def apply(self, setpoint: ActuatorSetpoint) -> None:
        self.board.apply(setpoint)

    def take_texts(self) -> list[tuple[int, str]]:
        return self.board.take_texts()


def tapped(sitl: LockstepSitl) -> TakenSamples:
    taken = TakenSamples(sitl.shell.board)
    sitl.shell.board = taken
    return taken


def drive(sitl: LockstepSitl, seconds: float) -> None:
    """Ready, arm, AUTO, and drive the scenario's mission for ``seconds``."""
    qgc = sitl.connect("qgc")
    ready(sitl, qgc)
    qgc.send(command(400, 1.0))
    qgc.send(command(300))
    for _ in range(round(seconds)):
        sitl.step(1.0)
        qgc.send(GCS_HEARTBEAT)
    qgc.take()
    assert sitl.vehicle.armed


def on_the_wire(sample: SensorSample, ring: SonarRing | None, first_s: float) -> SensorSample:
    """``sample`` as the board protocol carries it, stamped in µs from ``first_s``."""
    time_s = (round(sample.time_s * 1e6) - round(first_s * 1e6)) * 1e-6
    if isinstance(sample, ImuSample):
        return bp.imu_sample(bp.imu_message(sample, 0), time_s)
    if isinstance(sample, GpsSample):
        return bp.gps_sample(bp.gps_message(sample, 0), time_s)
    if isinstance(sample, WheelSample):
        wheels = bp.wheel_sample(bp.wheel_message(sample, 0), time_s)
        assert wheels is not None
        return wheels
    assert ring is not None
    mount = ring.mount(sample.sensor_id)
    assert mount is not None
    return bp.range_sample(bp.range_message(sample, mount, 0), time_s)


def assert_same_samples(got: tuple[SensorSample, ...], expected: list[SensorSample]) -> None:
    assert len(got) == len(expected)
    for a, b in zip(got, expected, strict=True):
        assert type(a) is type(b)
        assert a.time_s == pytest.approx(b.time_s, abs=1e-9)
        assert replace(a, time_s=0.0) == replace(b, time_s=0.0)


# -- what a run writes ---------------------------------------------------------------------


@pytest.mark.slow
def test_an_in_process_boards_log_reads_back_into_the_samples_the_vehicle_took(
    tmp_path: Path,
) -> None:
    """A narrow gate (consumer sensors, seven sonars), armed and driving through it."""
    sitl = LockstepSitl(scenario("gate_narrow"), tmp_path / "state", board_log=True)
    taken = tapped(sitl)
    drive(sitl, 20.0)
    sitl.close()
    assert sitl.board_log_path == tmp_path / "state" / "logs" / "board-0001.tlog"
    recording = read_board_log(sitl.board_log_path)
    assert recording.kind == "board-log" and recording.source == str(sitl.board_log_path)
    assert recording.track_width_m is None
    first_s = taken.taken[0].time_s
    assert recording.start_unix_s == pytest.approx(first_s)  # the lockstep's epoch is 0
    sonar = sitl.scenario.sonar
    ring = sonar.ring if sonar is not None else None
    expected = [on_the_wire(sample, ring, first_s) for sample in taken.taken]
    assert_same_samples(recording.samples, expected)
    kinds = Counter(type(sample).__name__ for sample in recording.samples)
    assert set(kinds) == {"ImuSample", "GpsSample", "WheelSample", "RangeSample"}, kinds
    wheels = [s for s in recording.samples if isinstance(s, WheelSample)]
    assert wheels[-1].left_m > 1.0  # it drove
    assert any(s.echo for s in recording.samples if isinstance(s, RangeSample))


def test_at_a_speedup_the_board_log_runs_on_the_vehicles_clock(tmp_path: Path) -> None:
    """The runner's wall clock at --speedup 10 (the telemetry log's): the board log's
    stamps still advance with the vehicle's own time, so a replay is not 10 times
    slower than the drive."""
    sitl = LockstepSitl(scenario(), tmp_path / "state", board_log=True)
    wall0_us = 1_700_000_000_000_000
    sitl.shell.attach(sitl._deliver, lambda now: wall0_us + round(now / 10.0 * 1e6))
    taken = tapped(sitl)
    drive(sitl, 5.0)
    sitl.close()
    assert sitl.board_log_path is not None
    recording = read_board_log(sitl.board_log_path)
    assert recording.start_unix_s == pytest.approx(wall0_us * 1e-6 + taken.taken[0].time_s)
    span = recording.samples[-1].time_s - recording.samples[0].time_s
    assert span == pytest.approx(taken.taken[-1].time_s - taken.taken[0].time_s, abs=1e-6)
    assert span > 4.0


def test_an_in_process_boards_log_holds_the_frames_a_real_board_would_have_sent(
    tmp_path: Path,
) -> None:
    sitl = LockstepSitl(scenario(), tmp_path / "state", board_log=True)
    sitl.step(3.0)
    sitl.close()
    assert sitl.board_log_path is not None
    codec = Codec(255, 190)
    frames = [frame for _, raw in read_tlog(sitl.board_log_path) for frame in codec.parse(raw)]
    assert codec.stats.bad_crc == 0 and frames
    assert {(f.src_system, f.src_component) for f in frames} == {(1, bp.BOARD_COMPONENT_ID)}
    assert all(f.raw[0] == 0xFD and not f.signed for f in frames)
    names = Counter(f.message.NAME for f in frames)
    assert set(names) == {
        "SCALED_IMU",
        "GPS_RAW_INT",
        "WHEEL_DISTANCE",
        "DISTANCE_SENSOR",
        "BATTERY_STATUS",
    }, names
    # The board's clock in the messages: the samples' own times since power-on.
    fixes = [f.message for f in frames if isinstance(f.message, GpsRawInt)]
    stamps = [stamp for stamp, raw in read_tlog(sitl.board_log_path) if raw[7] == 24]
    assert [m.time_usec for m in fixes] == stamps


@pytest.mark.slow
def test_over_the_board_protocol_the_log_holds_the_frames_as_they_arrived(
    tmp_path: Path,
) -> None:
    chunks: list[tuple[float, bytes]] = []

    class Overheard:
        """The protocol board, with what it sent kept."""

        def __init__(self, board: ByteBoard) -> None:
            self.board = board

        @property
        def time_s(self) -> float:
            return self.board.time_s

        def write(self, data: bytes) -> None:
            self.board.write(data)

        def advance(self, dt_s: float) -> None:
            self.board.advance(dt_s)

        def read(self) -> bytes:
            data = self.board.read()
            chunks.append((self.board.time_s, data))
            return data

        def close(self) -> None:
            self.board.close()

    sitl = LockstepSitl(
        scenario(),
        tmp_path / "state",
        board_log=True,
        device=lambda board: Overheard(protocol_device(board)),
    )
    taken = tapped(sitl)
    drive(sitl, 10.0)
    sitl.close()
    assert sitl.board_log_path is not None
    codec = Codec(1, 1)
    sent = [(round(t * 1e6), f.raw) for t, data in chunks for f in codec.parse(data)]
    records = read_tlog(sitl.board_log_path)
    assert records == sent  # every frame, as it arrived, stamped with its arrival
    names = {Codec(1, 1).parse(raw)[0].message.NAME for _, raw in records}
    assert {"HEARTBEAT", "SYS_STATUS", "SERVO_OUTPUT_RAW", "ATTITUDE", "STATUSTEXT"} <= names
    recording = read_board_log(sitl.board_log_path)
    first_s = chunks[0][0]
    assert recording.start_unix_s == pytest.approx(first_s)
    # The vehicle's samples are the link's decodes: the log gives them back exactly,
    # and then those of the last step, which arrived after the last cycle took any.
    expected = [replace(s, time_s=s.time_s - first_s) for s in taken.taken]
    assert_same_samples(recording.samples[: len(expected)], expected)
    last_s = chunks[-1][0] - first_s
    assert all(s.time_s == pytest.approx(last_s) for s in recording.samples[len(expected) :])


def test_a_log_cut_off_by_a_crash_reads_to_within_a_quarter_second_of_it(tmp_path: Path) -> None:
    sitl = LockstepSitl(scenario(), tmp_path / "state", board_log=True)
    sitl.step(3.0)
    assert sitl.board_log_path is not None
    # Not closed, as after kill -9: what the writer handed to the system is whole records.
    recording = read_board_log(sitl.board_log_path)
    assert 2.7 <= recording.samples[-1].time_s < 3.0
    sitl.close()


def test_logs_are_numbered_one_number_per_run_and_as_numbers(tmp_path: Path) -> None:
    state = StateDir(tmp_path / "state")
    assert state.next_log_number() == 1
    for name in ("run-0003.tlog", "board-0007.tlog", "notes-0099.tlog", "run-x.tlog"):
        (state.logs / name).write_bytes(b"")
    assert state.next_log_number() == 8
    (state.logs / "run-9999.tlog").write_bytes(b"")
    (state.logs / "board-10000.tlog").write_bytes(b"")
    assert state.next_log_number() == 10001
    assert state.log_file("board", 12) == state.logs / "board-0012.tlog"
    with pytest.raises(ValueError, match="no log of kind"):
        state.log_file("notes", 1)


def test_each_lockstep_run_on_a_state_directory_writes_the_next_board_log(tmp_path: Path) -> None:
    paths = []
    for _ in range(2):
        sitl = LockstepSitl(scenario("square_ideal"), tmp_path / "state", board_log=True)
        sitl.step(0.5)
        sitl.close()
        paths.append(sitl.board_log_path)
    logs = tmp_path / "state" / "logs"
    assert paths == [logs / "board-0001.tlog", logs / "board-0002.tlog"]
    assert all(path is not None and read_board_log(path).samples for path in paths)


def test_a_board_log_the_file_system_refuses_is_announced_and_the_vehicle_carries_on(
    tmp_path: Path,
) -> None:
    class FullDisk(TlogWriter):
        def write(self, unix_time_us: int, frame: bytes) -> None:
            raise OSError(28, "No space left on device")

    sitl = LockstepSitl(scenario("square_ideal"), tmp_path / "state", board_log=True)
    board_log = sitl.shell.board_log
    assert board_log is not None
    board_log.writer = FullDisk(tmp_path / "full.tlog")
    qgc = sitl.connect("qgc")
    sitl.step(1.0)
    texts = [m.text for m in qgc.of_type(Statustext)]
    assert texts.count("Board log stopped: No space left on device") == 1, texts
    assert sitl.shell.board_log is None
    before = sitl.shell.stats.cycles
    sitl.step(1.0)
    assert sitl.shell.stats.cycles == before + 50


# -- bad input -------------------------------------------------------------------------------


def board_frames(*messages: Message, component: int = bp.BOARD_COMPONENT_ID) -> list[bytes]:
    codec = Codec(1, component)
    return [codec.encode(m) for m in messages]


def write_tlog(path: Path, frames: list[bytes]) -> Path:
    writer = TlogWriter(path)
    for i, frame in enumerate(frames):
        writer.write(T0_US + i * 20_000, frame)
    writer.close()
    return path


IMU = ScaledImu(
    time_boot_ms=0, xacc=0, yacc=0, zacc=-1000, xgyro=0, ygyro=0, zgyro=0, xmag=200, ymag=0, zmag=0
)
FIX = bp.gps_message(
    GpsSample(
        time_s=0.0,
        fix_type=GpsFixType.FIX_3D,
        lat_deg=40.0,
        lon_deg=-76.0,
        alt_m=100.0,
        vel_n_mps=1.0,
        vel_e_mps=0.0,
        hdop=0.8,
        satellites=9,
    ),
    0,
)
BEAT = Heartbeat(
    type=18, autopilot=8, base_mode=0, custom_mode=0, system_status=4, mavlink_version=3
)


def test_a_hand_made_board_log_gives_its_samples_from_the_first_board_frame(
    tmp_path: Path,
) -> None:
    frames = board_frames(BEAT, IMU, FIX, IMU) + board_frames(FIX, component=1)
    path = write_tlog(tmp_path / "board.tlog", frames)
    recording = read_board_log(path)
    assert recording.start_unix_s == pytest.approx(T0_US * 1e-6)
    assert [type(s).__name__ for s in recording.samples] == ["ImuSample", "GpsSample", "ImuSample"]
    assert [s.time_s for s in recording.samples] == pytest.approx([0.02, 0.04, 0.06])
    gps = recording.samples[1]
    assert isinstance(gps, GpsSample) and gps.lat_deg == pytest.approx(40.0)
    assert gps.vel_n_mps == pytest.approx(1.0)


def test_a_torn_last_record_is_ignored(tmp_path: Path) -> None:
    path = write_tlog(tmp_path / "board.tlog", board_frames(IMU, FIX, IMU))
    path.write_bytes(path.read_bytes()[:-5])
    assert [type(s).__name__ for s in read_board_log(path).samples] == ["ImuSample", "GpsSample"]


def test_battery_and_servo_outputs_are_not_sensor_samples(tmp_path: Path) -> None:
    battery = bp.battery_message(
        BatterySample(time_s=0.0, voltage_v=12.0, current_a=1.0, consumed_mah=5.0, remaining_pct=90)
    )
    assert isinstance(battery, BatteryStatus)
    servo = bp.servo_message(None, 0)
    path = write_tlog(tmp_path / "board.tlog", board_frames(battery, servo, FIX))
    assert [type(s).__name__ for s in read_board_log(path).samples] == ["GpsSample"]


def gcs_tlog(tmp_path: Path) -> Path:
    """A ground station's log of this vehicle (GPS_RAW_INT and all, from component 1)."""
    sitl = LockstepSitl(scenario("square_ideal"), tmp_path / "gcs", tlog=True)
    qgc = sitl.connect("qgc")
    sitl.step(3.0)
    assert qgc.of_type(GpsRawInt)
    sitl.close()
    return tmp_path / "gcs" / "logs" / "lockstep.tlog"


STATUS = SysStatus(
    onboard_control_sensors_present=0x27,
    onboard_control_sensors_enabled=0x27,
    onboard_control_sensors_health=0x27,
    load=0,
    voltage_battery=12000,
    current_battery=-1,
    battery_remaining=-1,
    drop_rate_comm=0,
    errors_comm=0,
    errors_count1=0,
    errors_count2=0,
    errors_count3=0,
    errors_count4=0,
)
NOT_A_BOARD_LOG = "not a board log: no .* messages from a board"
#: Each bad input, and what the error must say.
BAD = {
    "missing": "no such file",
    "a directory": "cannot read",
    "text": r"not a \.tlog",
    "empty": "empty",
    "frames that fail their checksum": r"not a \.tlog \(none of its 1 records",
    "a ground station's tlog": NOT_A_BOARD_LOG,
    "another vehicle's messages": NOT_A_BOARD_LOG,
    "a board's heartbeats and status only": NOT_A_BOARD_LOG,
    "no GPS": "no GPS_RAW_INT from the board",
}


def bad_input(case: str, tmp: Path) -> Path:
    if case == "missing":
        return tmp / "nothing.tlog"
    if case == "a directory":
        return tmp
    if case == "text":
        (tmp / "notes.tlog").write_text("lat,lon\n40,-76\n")
        return tmp / "notes.tlog"
    if case == "empty":
        (tmp / "empty.tlog").write_bytes(b"")
        return tmp / "empty.tlog"
    if case == "frames that fail their checksum":
        frame = board_frames(IMU)[0]
        return write_tlog(tmp / "bad.tlog", [frame[:-1] + bytes([frame[-1] ^ 0xFF])])
    if case == "a ground station's tlog":
        return gcs_tlog(tmp)
    if case == "another vehicle's messages":
        return write_tlog(tmp / "ap.tlog", board_frames(BEAT, IMU, FIX, component=1))
    if case == "a board's heartbeats and status only":
        return write_tlog(tmp / "hb.tlog", board_frames(BEAT, STATUS))
    assert case == "no GPS"
    return write_tlog(tmp / "imu.tlog", board_frames(BEAT, IMU, IMU))


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_is_one_clear_line_naming_the_file(tmp_path: Path, case: str) -> None:
    path = bad_input(case, tmp_path)
    with pytest.raises(RecordingError, match=BAD[case]) as raised:
        read_board_log(path)
    text = str(raised.value)
    assert text.startswith(str(path)) and "\n" not in text


# -- rover sitl ------------------------------------------------------------------------------


def rover_sitl(state: Path, *args: str) -> str:
    """``rover sitl`` for two simulated seconds at 20x; its output."""
    port = free_port(socket.SOCK_DGRAM)
    result = subprocess.run(
        [
            sys.executable, "-m", "rover", "sitl", "--scenario", "square_ideal",
            "--no-default-links", "--no-web", "--gcs", f"udpout:127.0.0.1:{port}",
            "--state-dir", str(state), "--duration", "2", "--speedup", "20", *args,
        ],
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


@pytest.mark.slow
def test_rover_sitl_writes_both_logs_under_one_number_and_each_option_turns_one_off(
    tmp_path: Path,
) -> None:
    state = tmp_path / "state"
    logs = state / "logs"
    out = rover_sitl(state)
    assert f"board log: {logs / 'board-0001.tlog'}" in out
    assert sorted(p.name for p in logs.iterdir()) == ["board-0001.tlog", "run-0001.tlog"]
    recording = read_board_log(logs / "board-0001.tlog")
    assert Counter(type(s).__name__ for s in recording.samples)["GpsSample"] >= 15
    # The run log's clock: both logs' stamps lie within the same two wall-clock tenths.
    run_stamps = [stamp for stamp, _ in read_tlog(logs / "run-0001.tlog")]
    assert recording.start_unix_s is not None
    assert abs(recording.start_unix_s - run_stamps[0] * 1e-6) < 0.2
    # rover replay takes what rover sitl wrote, end to end.
    out_dir = tmp_path / "replay"
    assert main(["replay", str(logs / "board-0001.tlog"), "--out", str(out_dir), "--no-plot"]) == 0
    metrics = json.loads((out_dir / "metrics.json").read_text())
    assert metrics["nonfinite"] == 0 and metrics["resets"] == 0
    assert metrics["duration_s"] > 1.0 and (out_dir / "track.csv").is_file()

    out = rover_sitl(state, "--no-board-log")
    assert "board log:" not in out
    # The board in its own process: until the vehicle would arm (it has heard the
    # board's fixes), then Ctrl-C.
    port = free_port(socket.SOCK_STREAM)
    args = ["--scenario", "square_ideal", "--speedup", "10", "--board-link", "pipe", "--no-tlog"]
    with running_sitl(state, *args, "--gcs", f"tcpin:127.0.0.1:{port}") as sitl:
        assert any(line.startswith("  board log:") for line in sitl.banner), sitl.banner
        assert not any(line.startswith("  log:") for line in sitl.banner), sitl.banner
        conn = connect(f"tcp:127.0.0.1:{port}")
        try:
            wait_until_armable(conn, 30.0)
        finally:
            conn.close()
        assert sitl.stop() == 0, sitl.output()
    assert sorted(p.name for p in logs.iterdir()) == [
        "board-0001.tlog",
        "board-0003.tlog",
        "run-0001.tlog",
        "run-0002.tlog",
    ]
    piped = read_board_log(logs / "board-0003.tlog")
    assert {type(s).__name__ for s in piped.samples} >= {"ImuSample", "GpsSample", "WheelSample"}
    names = {
        Codec(1, 1).parse(raw)[0].message.NAME for _, raw in read_tlog(logs / "board-0003.tlog")
    }
    assert "HEARTBEAT" in names and "SYS_STATUS" in names  # as they arrived: every frame
