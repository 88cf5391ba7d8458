"""What the simulated vehicle streams beyond the estimate, in lockstep: the simulator's
truth (SIMSTATE, SIM_STATE), NAV_CONTROLLER_OUTPUT from the estimate, and the identity
(AUTOPILOT_VERSION's git hash and version, the banner), as ArduPilot's SITL sends them.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from test_vehicle_node import GCS_HEARTBEAT, acks, command, messages, ready

from mavlink_bridge.wire.messages import (
    Ahrs2,
    AutopilotVersion,
    GlobalPositionInt,
    NavControllerOutput,
    ParamRequestList,
    PositionTargetGlobalInt,
    SimState,
    Simstate,
    Statustext,
)
from sitl.mavlink_sitl import UNKNOWN_HASH, LockstepSitl, source_hash


def test_simstate_is_the_simulators_truth_and_ahrs2_the_estimate(sitl: LockstepSitl) -> None:
    qgc = sitl.connect("qgc")
    sitl.step(5.0)
    qgc.take()
    sitl.step(1.0)  # one 1 Hz grid point, its messages from that cycle
    frames = qgc.take()
    (truth,) = messages(frames, Simstate)
    real = sitl.board.truth()
    lat, lon, _ = sitl.vehicle.frame.to_geodetic(real.n_m, real.e_m, real.d_m)
    # The truth of the cycle that sent it: the board moved on one step (at rest, 0 m).
    assert truth.lat == round(lat * 1e7) and truth.lng == round(lon * 1e7)
    assert truth.yaw == pytest.approx(math.remainder(real.yaw_rad, math.tau), abs=1e-6)
    assert truth.zacc == pytest.approx(-9.80665, abs=1e-4)  # at rest, on level ground
    (estimate,) = messages(frames, Ahrs2)
    (position,) = messages(frames, GlobalPositionInt)
    assert (estimate.lat, estimate.lng) == (position.lat, position.lon)
    qgc.send(command(512, SimState.MSG_ID))
    (full,) = messages(qgc.take(), SimState)
    assert full.lat_int == truth.lat and full.std_dev_horz == 0.0
    assert full.q1**2 + full.q2**2 + full.q3**2 + full.q4**2 == pytest.approx(1.0)


def test_without_a_truth_no_simstate_is_sent(sitl: LockstepSitl) -> None:
    sitl.node.truth = None  # as on a real vehicle
    qgc = sitl.connect("qgc")
    sitl.step(3.0)
    frames = qgc.take()
    assert not messages(frames, Simstate)
    assert messages(frames, Ahrs2)
    qgc.send(command(512, SimState.MSG_ID))
    assert acks(qgc.take()) == [(512, 4)]  # nothing to build


def test_a_board_that_never_ran_or_whose_clock_is_elsewhere_gives_no_truth(
    sitl: LockstepSitl,
) -> None:
    truth = sitl.node.truth
    assert truth is not None
    assert truth(0.0) is None  # never run: not the board moving the vehicle (rover run)
    sitl.step(1.0)
    assert truth(sitl.now) is not None
    assert truth(60.0) is None  # its clock elsewhere (rover sitl --board-link)


@pytest.mark.slow
def test_nav_controller_output_is_the_estimates_distance_from_the_leg(sitl: LockstepSitl) -> None:
    qgc = sitl.connect("qgc")
    ready(sitl, qgc)
    qgc.send(command(400, 1.0))
    qgc.send(command(300))
    assert acks(qgc.take()) == [(400, 0), (300, 0)]
    checked = 0
    for k in range(round(40.0 / sitl.dt_s)):
        sitl.step(sitl.dt_s)
        if k % 50 == 0:
            qgc.send(GCS_HEARTBEAT)
        frames = qgc.take()
        outputs = messages(frames, NavControllerOutput)
        if not outputs:
            continue
        (nav,) = outputs
        (target,) = messages(frames, PositionTargetGlobalInt)
        leg = sitl.vehicle.tracker.leg
        assert leg is not None
        pose = sitl.vehicle.pose  # the estimate of the cycle that sent it
        right_m, _ = leg.offsets(pose.n_m, pose.e_m)
        assert nav.xtrack_error == pytest.approx(-right_m, abs=1e-5)  # ArduPilot: + left
        dn, de = leg.dest_n_m - pose.n_m, leg.dest_e_m - pose.e_m
        assert nav.wp_dist == round(math.hypot(dn, de))
        bearing = round(math.degrees(math.atan2(de, dn))) % 360
        assert nav.target_bearing == bearing
        lat, lon, _ = sitl.vehicle.frame.to_geodetic(leg.dest_n_m, leg.dest_e_m, 0.0)
        assert (target.lat_int, target.lon_int) == (round(lat * 1e7), round(lon * 1e7))
        checked += 1
    assert checked >= 30


def test_autopilot_version_names_the_code_and_the_ardupilot_it_follows(
    sitl: LockstepSitl,
) -> None:
    qgc = sitl.connect("qgc")
    sitl.step(0.1)
    qgc.take()
    qgc.send(command(512, AutopilotVersion.MSG_ID))
    (version,) = messages(qgc.take(), AutopilotVersion)
    assert version.flight_sw_version == 0x04_07_00_00  # 4.7.0, type DEV, as the peer
    git_hash = source_hash()
    assert bytes(version.flight_custom_version).rstrip(b"\x00").decode() == git_hash[:8]
    qgc.send(ParamRequestList(target_system=1, target_component=1))
    texts = [m.text for m in messages(qgc.take(), Statustext)]
    assert texts[:1] == [f"ArduRover V4.7.0-dev ({git_hash})"]


def _git(tmp_path: Path, head: str) -> Path:
    git = tmp_path / "checkout" / ".git"
    (git / "refs" / "heads").mkdir(parents=True)
    (git / "HEAD").write_text(head)
    inner = tmp_path / "checkout" / "pkg" / "module.py"
    inner.parent.mkdir()
    inner.write_text("")
    return inner


def test_source_hash_reads_the_checkout_without_git(tmp_path: Path) -> None:
    sha = "3dfe39b1c0ffee00112233445566778899aabbcc"
    inner = _git(tmp_path, "ref: refs/heads/main\n")
    assert source_hash(inner) == UNKNOWN_HASH  # the branch has no commit yet
    git = tmp_path / "checkout" / ".git"
    (git / "packed-refs").write_text(f"# pack-refs with: peeled\n{sha} refs/heads/main\n")
    assert source_hash(inner) == "3dfe39b1"
    (git / "refs" / "heads" / "main").write_text("ABCDEF0123" + sha[10:] + "\n")
    assert source_hash(inner) == "abcdef01"  # a loose ref wins over the packed one
    (git / "HEAD").write_text(sha + "\n")  # detached
    assert source_hash(inner) == "3dfe39b1"
    (git / "HEAD").write_text("garbage\n")
    assert source_hash(inner) == UNKNOWN_HASH
    assert source_hash(tmp_path / "elsewhere" / "x.py") in (UNKNOWN_HASH, source_hash())
