"""The parameters the vehicle keeps as attributes (it reads them once, not by name every
cycle) still apply at the first cycle after they are set, as when they were read where
used: through ``set``, ``update``, ``reset_to_defaults`` or a new store.
"""

from __future__ import annotations

import pytest
from conftest import ORIGIN
from samples import gps_fix, level_imu

from autopilot.geodesy import LocalFrame
from autopilot.parameters import ParameterError, ParameterStore, default_store
from autopilot.vehicle import Vehicle
from autopilot.vehicle_model import DifferentialDrive

FRAME = LocalFrame(ORIGIN)
LOST = "Failsafe: board link lost"


def fed_vehicle(store: ParameterStore) -> Vehicle:
    """A vehicle that heard the board once, at t = 0."""
    v = Vehicle(DifferentialDrive(), ORIGIN, store)
    v.handle_samples([level_imu(0.0, 0.0), gps_fix(FRAME, 0.0, 0.0, 0.0)])
    return v


def lost_at(v: Vehicle, now: float) -> bool:
    v.step(now)
    return any(t.text == LOST for t in v.take_status_texts())


def test_the_version_moves_at_every_change() -> None:
    store = default_store()
    seen = [store.version]
    store.set("FS_BOARD_TIMEOUT", 0.5)
    seen.append(store.version)
    store.update({"FS_BOARD_TIMEOUT": 0.6, "FS_DR_TIMEOUT": 5.0})
    seen.append(store.version)
    store.reset_to_defaults()
    seen.append(store.version)
    assert seen == sorted(set(seen))
    assert store["FS_BOARD_TIMEOUT"] == 1.0


def test_a_refused_set_leaves_the_version() -> None:
    store = default_store()
    before = store.version
    with pytest.raises(ParameterError):
        store.set("FS_BOARD_TIMEOUT", -1.0)
    assert store.version == before


def test_a_timeout_set_between_cycles_applies_at_the_next() -> None:
    store = default_store()
    v = fed_vehicle(store)
    assert not lost_at(v, 0.5)  # FS_BOARD_TIMEOUT 1 s
    store.set("FS_BOARD_TIMEOUT", 0.2)
    assert lost_at(v, 0.52)


def test_update_and_reset_apply_at_the_next_cycle() -> None:
    store = default_store()
    store.set("FS_BOARD_TIMEOUT", 0.2)
    v = fed_vehicle(store)
    store.update({"FS_BOARD_TIMEOUT": 5.0})
    assert not lost_at(v, 1.5)
    store.reset_to_defaults()  # back to 1 s
    assert lost_at(v, 1.52)


def test_a_new_store_applies_at_the_next_cycle() -> None:
    v = fed_vehicle(default_store())
    assert not lost_at(v, 0.5)
    other = default_store()
    other.set("FS_BOARD_TIMEOUT", 0.2)
    # Another store may have the same version number: the vehicle notices the swap.
    assert other.version == 1
    v.params = other
    assert lost_at(v, 0.52)
