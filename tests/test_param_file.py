"""Parameter files: round trips, warnings for what cannot be applied, atomic saves."""

from __future__ import annotations

import json
import os
import re
from collections.abc import Callable
from pathlib import Path

import pytest

from autopilot.files import LIMITS
from autopilot.parameters import ParameterStore, ParamType, default_store
from mavlink_bridge.node.param_file import (
    ParmFileError,
    format_params,
    load_params,
    read_parm,
    read_parm_files,
    save_params,
)


def changed_store() -> ParameterStore:
    store = default_store()
    store.update({"WP_RADIUS": 3.25, "TRK_LOOKAHEAD": 0.3, "TRK_REVERSE": 0, "EK3_POS_I_GATE": 250})
    return store


def test_save_then_load_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "params.json"
    saved = changed_store()
    save_params(path, saved)
    loaded = default_store()
    assert load_params(path, loaded) == []
    assert loaded.as_dict() == saved.as_dict()


def test_a_file_saved_with_the_names_before_ardupilot_4_7_loads_under_the_new_ones(
    tmp_path: Path,
) -> None:
    path = tmp_path / "params.json"
    path.write_text(
        json.dumps({"SYSID_THISMAV": 7, "SYSID_MYGCS": 200, "SYSID_ENFORCE": 1}), "utf-8"
    )
    store = default_store()
    assert load_params(path, store) == []
    assert (store["MAV_SYSID"], store["MAV_GCS_SYSID"], store["MAV_OPTIONS"]) == (7, 200, 1)
    # Both names in one file: the new one holds.
    path.write_text(json.dumps({"SYSID_THISMAV": 7, "MAV_SYSID": 9}), "utf-8")
    assert load_params(path, store) == []
    assert store["MAV_SYSID"] == 9


def test_the_file_is_complete_sorted_and_typed(tmp_path: Path) -> None:
    path = tmp_path / "params.json"
    store = changed_store()
    save_params(path, store)
    text = path.read_text(encoding="utf-8")
    assert text == format_params(store)
    data = json.loads(text)
    assert list(data) == sorted(s.name for s in store.specs)
    assert data["TRK_REVERSE"] == 0 and isinstance(data["TRK_REVERSE"], int)
    assert isinstance(data["EK3_POS_I_GATE"], int)
    assert data["TRK_LOOKAHEAD"] == 0.3  # shortest repr, diffable
    for spec in store.specs:
        assert isinstance(data[spec.name], float if spec.type is ParamType.REAL32 else int)


def test_a_missing_file_loads_nothing(tmp_path: Path) -> None:
    store = default_store()
    assert load_params(tmp_path / "absent.json", store) == []
    assert store.as_dict() == default_store().as_dict()


def test_unknown_names_and_refused_values_warn_and_the_rest_loads(tmp_path: Path) -> None:
    path = tmp_path / "params.json"
    path.write_text(
        '{"WP_RADIUS": 9.0, "OLD_RETIRED": 1, "TRK_TURN_SPEED": 1e6, "CRUISE_SPEED": "fast",'
        ' "TRK_REVERSE": true, "AHRS_EKF_TYPE": 2, "WP_SPEED": NaN, "TRK_ACCEL": 1e400,'
        ' "EK3_POS_I_GATE": 10000000000000000000000000000000000000000000000000000000000000000'
        "0000000000000000000000000000000000000000000000000000000000000000000000000000000000000"
        "0000000000000000000000000000000000000000000000000000000000000000000000000000000000000"
        "0000000000000000000000000000000000000000000000000000000000000000000000000000000000000"
        '00000000, "GPS1_DELAY_MS": 150.4, "TRK_GAIN": 3.0, "WP_RADIUS": 4.5}',
        encoding="utf-8",
    )
    store = default_store()
    warnings = load_params(path, store)
    expected = default_store()
    # An integer parameter given 150.4 is refused, not rounded (autopilot.parameters).
    expected.update({"WP_RADIUS": 4.5, "TRK_GAIN": 3.0})
    assert store.as_dict() == expected.as_dict()
    assert len(warnings) == 10
    assert all(w.startswith(f"{path}: ") for w in warnings)
    joined = "\n".join(warnings)
    for fragment in (
        "WP_RADIUS appears more than once",
        "unknown parameter OLD_RETIRED",
        "TRK_TURN_SPEED: 1000000.0 out of range",
        "CRUISE_SPEED = 'fast' is not a number",
        "TRK_REVERSE = True is not a number",
        "AHRS_EKF_TYPE: 2 is not one of",
        "WP_SPEED: nan is not a finite number",
        "TRK_ACCEL: inf is not a finite number",
        "EK3_POS_I_GATE is too large",
        "GPS1_DELAY_MS: 150.4 is not an integer",
    ):
        assert fragment in joined


def sparse(path: Path, size: int) -> None:
    with path.open("wb") as f:
        f.truncate(size)  # no disk used


@pytest.mark.parametrize(
    ("make", "reason"),
    [
        (lambda p: p.mkdir(), "is a directory"),
        (lambda p: p.symlink_to("/dev/zero"), "not a regular file"),
        (lambda p: os.mkfifo(p), "not a regular file"),
        (lambda p: sparse(p, LIMITS["parameters"] + 1), "more than"),
        (lambda p: p.write_bytes(b'{"WP_RADIUS": "\xff"}'), "not UTF-8"),
    ],
    ids=["directory", "dev-zero", "fifo", "huge", "non-utf8"],
)
def test_a_file_that_is_not_a_parameter_file_raises_at_once(
    tmp_path: Path, make: Callable[[Path], object], reason: str
) -> None:
    path = tmp_path / "params.json"
    make(path)
    store = default_store()
    with pytest.raises(ValueError, match=reason) as info:
        load_params(path, store)
    assert str(path) in str(info.value)
    assert store.as_dict() == default_store().as_dict()


@pytest.mark.parametrize("text", ["{not json", '["WP_RADIUS", 3]', "", '{"WP_RADIUS": 3', "\udcff"])
def test_a_corrupt_file_raises_naming_the_file(tmp_path: Path, text: str) -> None:
    path = tmp_path / "params.json"
    path.write_bytes(text.encode("utf-8", errors="surrogateescape"))
    store = default_store()
    with pytest.raises(ValueError, match=re.escape(str(path))):
        load_params(path, store)
    assert store.as_dict() == default_store().as_dict()


def test_an_unreadable_path_raises_naming_the_file(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="cannot read parameter file"):
        load_params(tmp_path, default_store())  # a directory


def test_a_failed_save_leaves_the_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "params.json"
    save_params(path, default_store())
    old = path.read_bytes()

    def fail(src: object, dst: object) -> None:
        raise OSError("disk pulled")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError, match="disk pulled"):
        save_params(path, changed_store())
    assert path.read_bytes() == old
    assert [p.name for p in tmp_path.iterdir()] == ["params.json"]


def test_a_parm_file_in_the_formats_ground_stations_write(tmp_path: Path) -> None:
    # MAVProxy's `param save` (spaces), Mission Planner (a comma), tabs, comments.
    path = tmp_path / "tuned.parm"
    path.write_text(
        "# rover tune\nWP_RADIUS 2.5\nCRUISE_SPEED,1.75\n\nWP_SPEED\t3  # fast\n", "utf-8"
    )
    assert read_parm(path) == [
        (2, "WP_RADIUS", 2.5),
        (3, "CRUISE_SPEED", 1.75),
        (5, "WP_SPEED", 3.0),
    ]
    later = tmp_path / "later.parm"
    later.write_text("WP_SPEED 2\nSYSID_THISMAV 7\nSERVO_ONLY_IN_ARDUPILOT 1\n", "utf-8")
    values, warnings = read_parm_files([path, later], default_store())
    assert values == {"WP_RADIUS": 2.5, "CRUISE_SPEED": 1.75, "WP_SPEED": 2.0, "MAV_SYSID": 7}
    assert warnings == [f"{later}:3: unknown parameter SERVO_ONLY_IN_ARDUPILOT ignored"]


@pytest.mark.parametrize(
    ("text", "error"),
    [
        ("WP_RADIUS\n", r":1: expected NAME VALUE, not 'WP_RADIUS'"),
        ("# c\nWP_RADIUS 1 2\n", r":2: expected NAME VALUE, not 'WP_RADIUS 1 2'"),
        ("WP_RADIUS fast\n", r":1: WP_RADIUS: 'fast' is not a number"),
        ("WP_RADIUS 1e9\n", r":1: .*WP_RADIUS"),
    ],
)
def test_a_bad_parm_file_names_its_line(tmp_path: Path, text: str, error: str) -> None:
    path = tmp_path / "bad.parm"
    path.write_text(text, "utf-8")
    store = default_store()
    before = store.as_dict()
    with pytest.raises(ParmFileError, match=re.escape(str(path)) + error):
        read_parm_files([path], store)
    assert store.as_dict() == before  # checked, never set


def test_a_missing_parm_file_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(ParmFileError, match="cannot read"):
        read_parm(tmp_path / "none.parm")
