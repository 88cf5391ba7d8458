"""Tests of the board's mounting (:mod:`autopilot.orientation`, AHRS_ORIENTATION)."""

from __future__ import annotations

import gzip
import json
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from samples import level_imu
from test_board_log import scenario
from test_vehicle_node import GCS_HEARTBEAT

from autopilot.orientation import ROTATIONS, BoardRotation, board_rotation
from autopilot.parameters import default_store
from mavlink_bridge.wire.messages import RawImu
from sitl.mavlink_sitl import LockstepSitl
from sitl.runner import LockstepRun
from sitl.scenario import load_scenario
from sitl.scenarios import bundled

Vector = tuple[float, float, float]
PDEF = Path(__file__).resolve().parents[2] / "shared/peers/ardupilot/apm.pdef.json.gz"


def _yaw_90(x: float, y: float, z: float) -> Vector:
    return -y, x, z


def _roll_180(x: float, y: float, z: float) -> Vector:
    return x, -y, -z


def _pitch_180(x: float, y: float, z: float) -> Vector:
    return -x, y, -z


def _roll_90_yaw_270(x: float, y: float, z: float) -> Vector:
    y, z = -z, y  # roll 90
    return y, -x, z  # then yaw 270


def _roll_90_pitch_180_yaw_90(x: float, y: float, z: float) -> Vector:
    y, z = -z, y  # roll 90
    x, z = -x, -z  # pitch 180
    return -y, x, z  # yaw 90


#: ArduPilot's Vector3::rotate for some of its rotations, step by step as it writes them.
ARDUPILOT_ROTATE: dict[int, Callable[[float, float, float], Vector]] = {
    2: _yaw_90,
    8: _roll_180,
    12: _pitch_180,
    37: _roll_90_yaw_270,
    36: _roll_90_pitch_180_yaw_90,
}


@pytest.mark.parametrize("number", sorted(ROTATIONS))
def test_every_option_is_a_rotation(number: int) -> None:
    r = np.array(BoardRotation(number).matrix)
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("number", sorted(ARDUPILOT_ROTATE))
def test_the_options_turn_as_ardupilots_do(number: int) -> None:
    v = (0.3, -1.7, 9.2)
    assert BoardRotation(number).turn(*v) == pytest.approx(ARDUPILOT_ROTATE[number](*v))


def test_the_odd_rotation_is_ardupilots_matrix() -> None:
    # ROTATION_ROLL_90_PITCH_68_YAW_293, written out in ArduPilot as its matrix.
    expected = (
        (0.143038972312237, 0.368776486503204, -0.918446381343087),
        (-0.332132777796647, -0.856289421466419, -0.395545502562965),
        (-0.932323801215512, 0.361624570082092, 0.0),
    )
    assert np.allclose(BoardRotation(38).matrix, expected, atol=1e-12)


def test_a_sample_turned_into_the_board_and_back_is_the_same() -> None:
    s = level_imu(1.0, 0.7, 0.2)
    for number in ROTATIONS:
        r = BoardRotation(number)
        back = r.imu(r.imu(s, inverse=True))
        assert back.time_s == s.time_s
        got = (back.gyro_z_radps, back.accel_z_mps2, back.mag_x_ga, back.mag_y_ga)
        want = (s.gyro_z_radps, s.accel_z_mps2, s.mag_x_ga, s.mag_y_ga)
        assert got == pytest.approx(want, abs=1e-12)


def test_upside_down_reads_gravity_up_and_turns_mirrored() -> None:
    level = level_imu(0.0, 0.0, 0.5)  # turning right at 0.5 rad/s
    board = BoardRotation(8).imu(level, inverse=True)  # a board mounted so reads
    assert board.accel_z_mps2 == pytest.approx(-level.accel_z_mps2)
    assert board.gyro_z_radps == pytest.approx(-0.5)
    assert BoardRotation(8).imu(board).gyro_z_radps == pytest.approx(0.5)


def test_none_is_no_rotation_and_an_unknown_option_is_refused() -> None:
    assert board_rotation(0) is None
    assert board_rotation(8.0) is not None
    with pytest.raises(ValueError, match="AHRS_ORIENTATION 41"):
        BoardRotation(41)


@pytest.mark.skipif(not PDEF.exists(), reason="ArduPilot's parameter metadata is not beside")
def test_the_parameter_offers_ardupilots_options_by_their_labels() -> None:
    with gzip.open(PDEF, "rt", encoding="utf-8") as f:
        metadata = json.load(f)
    labels = next(
        group["AHRS_ORIENTATION"]["Values"]
        for group in metadata.values()
        if "AHRS_ORIENTATION" in group
    )
    ours = dict(default_store().spec("AHRS_ORIENTATION").values)
    # Every option but the custom ones (100-102), under ArduPilot's label.
    assert {int(k): v for k, v in labels.items() if int(k) < 100} == ours


def test_the_ground_station_sees_the_imu_in_the_body_frame(tmp_path: Path) -> None:
    """RAW_IMU shows the samples as the vehicle took them, turned (as ArduPilot's does):
    a board upside down with AHRS_ORIENTATION 8 reads gravity down, as a level one."""
    default = scenario()
    mounted = replace(default, profile=replace(default.profile, board_orientation=8))
    sitl = LockstepSitl(mounted, tmp_path / "state")
    assert sitl.vehicle.board_rotation is not None
    qgc = sitl.connect("qgc")
    for _ in range(3):
        qgc.send(GCS_HEARTBEAT)
        sitl.step(1.0)
    imus = qgc.of_type(RawImu)
    sitl.close()
    assert imus and all(-1100 < m.zacc < -900 for m in imus)  # mG: -1 g, body z down


@pytest.mark.parametrize("number", [2, 4, 6])  # yaw 90, 180, 270
def test_a_board_mounted_turned_untold_stops_the_rover_at_the_start(number: int) -> None:
    """Mounted turned with AHRS_ORIENTATION left at none, the rover drove its mission
    with the heading off by the turn (a kilometre route ended 3 km away). The EKF tells
    the turn from the first second's acceleration, forgets the compass's heading, and
    the rover holds within metres of the start; told, it drives the mission as level."""
    default = load_scenario(bundled()["default"])
    mounted = replace(default, profile=replace(default.profile, board_orientation=number))
    untold = replace(mounted, params={**mounted.params, "AHRS_ORIENTATION": 0})
    log = LockstepRun(untold).run()
    assert not log.completed
    said = "\n".join(log.status_texts)
    assert "check AHRS_ORIENTATION" in said and "Failsafe: no heading, HOLD" in said
    home = np.array([log.columns["true_n_m"][0], log.columns["true_e_m"][0]])
    where = np.column_stack([log.columns["true_n_m"], log.columns["true_e_m"]])
    assert np.max(np.linalg.norm(where - home, axis=1)) < 10.0
    told = LockstepRun(mounted).run()
    assert told.completed and "AHRS_ORIENTATION" not in "\n".join(told.status_texts)
