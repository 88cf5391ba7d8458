"""Real ``rover sitl`` processes on one state directory: the lock, and storage that fails.

A second vehicle on a directory in use is refused with one line and exit 2. With the
directory refusing writes (the bench's :class:`~bench.storage_faults.Fault`: ``chmod
0o500`` as a non-root user, ``chattr +i`` as root, the test-only hook
``ROVER_STORAGE_FAULT_FILE`` only where neither works) a PARAM_SET is
echoed with the old value and an upload answered MAV_MISSION_ERROR, the health says
so, and a restart loads exactly what the last acknowledged change stored. Driven by
pymavlink; every wait is bounded and waits on a real event.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from sitl_process import (
    connect,
    free_port,
    from_vehicle,
    read_param,
    recv,
    running_sitl,
    sitl_command,
)

from bench.storage_faults import Fault, hook_environment, run_storage_faults

pytestmark = pytest.mark.slow

LOGGING = 16777216
PREARM_CHECK = 268435456


def test_a_second_vehicle_on_a_state_directory_in_use_is_refused(tmp_path: Path) -> None:
    state = tmp_path / "state"
    with running_sitl(state, "--gcs", f"udpout:127.0.0.1:{free_port()}") as first:
        second = subprocess.run(
            sitl_command(state, "--gcs", f"udpout:127.0.0.1:{free_port()}"),
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        assert second.returncode == 2, second
        assert second.stderr.strip().splitlines() == [
            f"rover sitl: error: state directory {state} in use by PID {first.process.pid}"
        ]
        assert "Traceback" not in second.stdout + second.stderr
    # The first is gone (stopped), its lock with it: a vehicle starts there again.
    with running_sitl(state, "--gcs", f"udpout:127.0.0.1:{free_port()}"):
        pass


def set_param(conn: Any, name: str, value: float, texts: list[str] | None = None) -> float:
    """PARAM_SET; the value its echo carries (the texts before it kept in ``texts``)."""
    conn.mav.param_set_send(1, 1, name.encode(), value, 9)

    def echo_or_text(m: Any) -> bool:
        if m.get_type() == "STATUSTEXT" and texts is not None:
            texts.append(m.text)
        return bool(m.get_type() == "PARAM_VALUE" and m.param_id == name)

    echo = recv(conn, ["PARAM_VALUE", "STATUSTEXT"], 5.0, echo_or_text)
    return float(echo.param_value)


def upload(conn: Any, lat_deg: float, lon_deg: float, count: int) -> Any:
    """An upload of ``count`` items by hand; its MISSION_ACK."""
    conn.mav.mission_count_send(1, 1, count, 0)
    while True:
        msg = recv(conn, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 5.0)
        if msg.get_type() == "MISSION_ACK":
            return msg
        seq = msg.seq
        conn.mav.mission_item_int_send(
            1, 1, seq, 0 if seq == 0 else 3, 16, 0, 1, 0, 0, 0, 0,
            round((lat_deg + seq * 1e-4) * 1e7), round(lon_deg * 1e7), 0.0, 0,
        )  # fmt: skip


def mission_count(conn: Any) -> int:
    conn.mav.mission_request_list_send(1, 1, 0)
    count: int = recv(conn, ["MISSION_COUNT"], 5.0).count
    conn.mav.mission_ack_send(1, 1, 0, 0)
    return count


def test_a_change_the_disk_refuses_is_refused_on_the_wire_and_a_restart_loads_the_last_acked(
    tmp_path: Path,
) -> None:
    state = tmp_path / "state"
    state.mkdir()
    fault = Fault(state, tmp_path / "storage-fault")  # the bench's: real where it can be
    port = free_port()
    with hook_environment(fault.hook_file, fault.mode):
        with running_sitl(state, "--gcs", f"udpout:127.0.0.1:{port}"):
            conn = connect(f"udpin:127.0.0.1:{port}")
            conn.mav.heartbeat_send(6, 8, 0, 0, 4)
            home = recv(
                conn, ["GLOBAL_POSITION_INT"], 10.0, lambda m: from_vehicle(m) and m.lat != 0
            )
            lat, lon = home.lat / 1e7, home.lon / 1e7
            assert set_param(conn, "WP_RADIUS", 3.5) == 3.5
            assert upload(conn, lat, lon, 4).type == 0
            try:
                fault.inject()
                texts: list[str] = []
                assert set_param(conn, "WP_RADIUS", 7.0, texts) == 3.5  # the old value echoed
                assert any(t.startswith("WP_RADIUS not stored: ") for t in texts), texts
                assert upload(conn, lat, lon, 6).type == 1  # MAV_MISSION_ERROR
                assert mission_count(conn) == 4  # the old plan is still the one in use
                status = recv(
                    conn,
                    ["SYS_STATUS"],
                    5.0,
                    lambda m: not m.onboard_control_sensors_health & LOGGING,
                )
                assert status.onboard_control_sensors_present & LOGGING
                assert not status.onboard_control_sensors_health & PREARM_CHECK
            finally:
                fault.clear()
            conn.close()
        # A restart (the stop above was Ctrl-C; nothing is left to save at exit).
        with running_sitl(state, "--gcs", f"udpout:127.0.0.1:{port}"):
            conn = connect(f"udpin:127.0.0.1:{port}")
            assert read_param(conn, "WP_RADIUS").param_value == 3.5
            assert mission_count(conn) == 4
            conn.close()


def test_the_storage_fault_bench_loses_no_acknowledged_change(tmp_path: Path) -> None:
    result = run_storage_faults(trials=8, seed=3, restart_every=4, workdir=tmp_path)
    assert result.trials == 8
    assert result.refusals_seen > 0  # faults did reach the vehicle
    assert result.acknowledged_lost == 0
    assert result.memory_differs == 0
    assert result.acked_while_failing == 0
    assert result.restarts_ok == result.restarts == 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
