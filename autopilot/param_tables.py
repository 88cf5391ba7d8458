"""Every parameter table of the vehicle, in the order ground stations see them.

Each table lives beside the code that reads it; this registry only orders them. The
order is the PARAM_VALUE index of every parameter and the order of docs/parameters.md:
a table added goes at the end of its section or in a new section, never between two
existing parameters. The failsafes' section is the tables of its failsafes, in the
order the vehicle checks them.
"""

from __future__ import annotations

from autopilot.avoidance import AVOID_PARAMS
from autopilot.estimator import ESTIMATOR_PARAMS
from autopilot.executor import NAV_PARAMS
from autopilot.failsafes.battery import BATTERY_PARAMS
from autopilot.failsafes.board_link import BOARD_LINK_PARAMS
from autopilot.failsafes.ekf_check import EKF_CHECK_PARAMS
from autopilot.failsafes.fence import FENCE_PARAMS
from autopilot.failsafes.ground_station import GROUND_STATION_PARAMS
from autopilot.failsafes.guided import GUIDED_PARAMS
from autopilot.gcs_compat import GCS_COMPAT_PARAMS
from autopilot.modes import MODE_PARAMS
from autopilot.parameters import ParameterStore, ParamSpec
from autopilot.tracker import TRACKER_PARAMS
from autopilot.vehicle_params import VEHICLE_PARAMS

#: Every table with the title of its section in the parameter reference.
SECTIONS: tuple[tuple[str, tuple[ParamSpec, ...]], ...] = (
    ("Navigation", NAV_PARAMS),
    ("Modes", MODE_PARAMS),
    ("Tracker", TRACKER_PARAMS),
    ("Estimation", ESTIMATOR_PARAMS),
    ("Failsafes", GROUND_STATION_PARAMS + BOARD_LINK_PARAMS + EKF_CHECK_PARAMS + GUIDED_PARAMS),
    ("Fence", FENCE_PARAMS),
    ("Avoidance", AVOID_PARAMS),
    ("Vehicle", VEHICLE_PARAMS),
    ("Battery", BATTERY_PARAMS),
    ("Ground station compatibility", GCS_COMPAT_PARAMS),
)
ALL_TABLES: tuple[tuple[ParamSpec, ...], ...] = tuple(table for _, table in SECTIONS)


def default_store() -> ParameterStore:
    """Every parameter of the vehicle, at its default."""
    return ParameterStore(ALL_TABLES)
