"""The parameters QGroundControl's ArduPilot Rover setup pages read, and MAV_SYSID.

QGroundControl shows "missing parameters" and broken setup pages for an ArduPilot
vehicle that lacks a parameter one of its pages reads. :data:`QGC_READS` lists, page by
page, what QGroundControl (master, ``src/AutoPilotPlugins/APM``) reads for a Rover
without first checking that it exists; the tests check every one is declared, with
ArduPilot Rover 4.5's type, default and units (:data:`ARDUPILOT_DECLARES`), that the
checks QGroundControl runs on them see a rover, and that a ground station downloads
and sets them over MAVLink in a lockstep run of both bundled frames.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from autopilot.gcs_compat import GCS_COMPAT_PARAMS
from autopilot.parameters import ParameterError, ParamType, default_store
from autopilot.vehicle_model import FrameKind
from autopilot.vehicle_params import frame_values, startup_system_id
from mavlink_bridge.services.param_service import MAV_PARAM_TYPE
from mavlink_bridge.wire.messages import (
    Heartbeat,
    ParamRequestList,
    ParamSet,
    ParamValue,
    Statustext,
)
from sitl.mavlink_sitl import LockstepSitl, Peer
from sitl.scenario import load_scenario
from sitl.scenarios import bundled

RC_STICKS = tuple(f"RC{n}_{field}" for n in range(1, 5) for field in ("MIN", "TRIM", "MAX"))
RCMAP = ("RCMAP_ROLL", "RCMAP_PITCH", "RCMAP_YAW", "RCMAP_THROTTLE")
COMPASSES = tuple(
    f"COMPASS_{kind}{suffix}" for suffix in ("", "2", "3") for kind in ("DEV_ID", "USE")
) + tuple(f"COMPASS_OFS{suffix}_{axis}" for suffix in ("", "2", "3") for axis in "XYZ")
ACCEL_OFFSETS = ("INS_ACCOFFS_X", "INS_ACCOFFS_Y", "INS_ACCOFFS_Z")
MODES = tuple(f"MODE{n}" for n in range(1, 7))

#: What QGroundControl reads for an ArduPilot Rover and reports missing when absent:
#: the source, then the names. Names it reads only after ``parameterExists`` (SIMPLE,
#: BATT2_*, MNT1_*, SERVOn_*, COMPASS_PRIO*, INS_ACC_ID...) are not needed.
QGC_READS: dict[str, tuple[str, ...]] = {
    # Frame: requiresSetup when FRAME_CLASS exists, complete when it is not 0.
    "APMAirframeComponent.cc APMAirframeComponent(), setupComplete()": ("FRAME_CLASS",),
    "APMAirframeComponentSummary.qml _frameClass, _frameType": ("FRAME_CLASS", "FRAME_TYPE"),
    # Radio: the stick channels, then RC<ch>_MIN/_MAX/_TRIM of each mapped channel.
    "APMRadioComponent.cc _mapParams, setupComplete(), _connectSetupTriggers()": (
        *RCMAP,
        *RC_STICKS,
    ),
    "APMRadioComponentSummary.qml mapRollFact...mapThrottleFact": RCMAP,
    # RC<n>_REVERSED is the reverse format once RC1_REVERSED exists, read per channel.
    "RadioComponentController.cc _channelReversedParamValue()": tuple(
        f"RC{n}_REVERSED" for n in range(1, 5)
    ),
    # Flight modes: MODE1 existing means ArduRover, so MODE1..6 and MODE_CH; without
    # CH7_OPT the switch options are RC6_OPTION..RC16_OPTION.
    "APMFlightModesComponentController.cc _modeParamPrefix, _modeChannelParam": (
        *MODES,
        "MODE_CH",
    ),
    "APMFlightModesComponent.qml Switch Options r.RC<n>_OPTION": tuple(
        f"RC{n}_OPTION" for n in range(6, 17)
    ),
    "APMFlightModesComponentSummary.qml flightMode1..6": MODES,
    # Sensors: compass and accelerometer calibration, board rotation, declination.
    "Sensors/APMSensorsComponent.cc compassSetupNeeded(), accelSetupNeeded()": (
        *COMPASSES,
        *ACCEL_OFFSETS,
    ),
    "APMSensorParams.qml compass<n>Id, compass<n>Ofs*Fact, declinationFact": (
        *(name for name in COMPASSES if "_USE" not in name),
        "COMPASS_DEC",
    ),
    "APMSensorsComponent.qml boardRot, autoDecFact": ("AHRS_ORIENTATION", "COMPASS_AUTODEC"),
    # Power: complete when BATT_CAPACITY is not 0; a monitor shows the sensor settings.
    "APMPowerComponent.cc setupComplete()": ("BATT_CAPACITY",),
    "APMPowerComponentSummary.qml battMonitor, battCapacity": ("BATT_MONITOR", "BATT_CAPACITY"),
    "APMPowerComponent.qml battery1Loader (BATT_MONITOR != 0)": (
        "BATT_MONITOR",
        "BATT_ARM_VOLT",
        "BATT_AMP_PERVLT",
        "BATT_AMP_OFFSET",
        "BATT_CAPACITY",
        "BATT_CURR_PIN",
        "BATT_VOLT_MULT",
        "BATT_VOLT_PIN",
    ),
    # Safety: the Rover failsafe triggers, the arming checks, the battery failsafe.
    "APMSafetyComponent.qml roverGeneralFS, _armingCheck": (
        "FS_GCS_ENABLE",
        "FS_THR_ENABLE",
        "FS_THR_VALUE",
        "FS_ACTION",
        "FS_CRASH_CHECK",
        "ARMING_CHECK",
        "BATT_MONITOR",
    ),
    "APMSafetyComponent.qml batteryFailsafeComponent (BATT_MONITOR != 0)": (
        "BATT_FS_LOW_ACT",
        "BATT_FS_CRT_ACT",
        "BATT_LOW_MAH",
        "BATT_CRT_MAH",
        "BATT_LOW_VOLT",
        "BATT_CRT_VOLT",
    ),
    "APMSafetyComponentSummary.qml (_roverFirmware)": (
        "ARMING_CHECK",
        "FS_THR_ENABLE",
        "FS_ACTION",
        "FS_CRASH_CHECK",
        "BATT_MONITOR",
    ),
}
QGC_NEEDS = sorted({name for names in QGC_READS.values() for name in names})

_I8, _I16, _I32, _F = ParamType.INT8, ParamType.INT16, ParamType.INT32, ParamType.REAL32

#: How ArduPilot Rover 4.5 declares each compatibility parameter: type, default, units
#: (Rover/Parameters.cpp, RC_Channel.cpp, AP_RCMapper.cpp, AP_Compass.cpp,
#: AP_InertialSensor_Params.cpp, AP_AHRS.cpp, AP_Arming.cpp, AP_BattMonitor_Params.cpp,
#: AP_BattMonitor_Analog.cpp with the generic board's pins).
ARDUPILOT_DECLARES: dict[str, tuple[ParamType, float, str]] = {
    "ARMING_CHECK": (_I32, 1, ""),
    "FS_THR_ENABLE": (_I8, 1, ""),
    "FS_THR_VALUE": (_I16, 910, ""),
    "FS_CRASH_CHECK": (_I8, 0, ""),
    "MODE_CH": (_I8, 8, ""),
    **{name: (_I8, 0, "") for name in MODES},
    **{f"RC{n}_OPTION": (_I16, 0, "") for n in range(6, 17)},
    "RCMAP_ROLL": (_I8, 1, ""),
    "RCMAP_PITCH": (_I8, 2, ""),
    "RCMAP_THROTTLE": (_I8, 3, ""),
    "RCMAP_YAW": (_I8, 4, ""),
    # RC1-4 range and the accelerometer offsets: ArduPilot SITL's values (rover.parm),
    # not the firmware's, so QGroundControl does not ask for a calibration.
    **{f"RC{n}_MIN": (_I16, 1000, "PWM") for n in range(1, 5)},
    **{f"RC{n}_TRIM": (_I16, 1500, "PWM") for n in range(1, 5)},
    **{f"RC{n}_MAX": (_I16, 2000, "PWM") for n in range(1, 5)},
    **{f"RC{n}_REVERSED": (_I8, 0, "") for n in range(1, 5)},
    "AHRS_ORIENTATION": (_I8, 0, ""),
    **{f"COMPASS_DEV_ID{s}": (_I32, 0, "") for s in ("", "2", "3")},
    **{f"COMPASS_USE{s}": (_I8, 1, "") for s in ("", "2", "3")},
    **{name: (_F, 0.0, "mGauss") for name in COMPASSES if "_OFS" in name},
    "COMPASS_DEC": (_F, 0.0, "rad"),
    "COMPASS_AUTODEC": (_I8, 1, ""),
    **{name: (_F, 0.001, "m/s/s") for name in ACCEL_OFFSETS},
    "BATT_ARM_VOLT": (_F, 0.0, "V"),
    "BATT_LOW_VOLT": (_F, 0.0, "V"),  # Rover's default; only Copter's is 10.5 V
    "BATT_CRT_VOLT": (_F, 0.0, "V"),
    "BATT_LOW_MAH": (_F, 0.0, "mAh"),
    "BATT_CRT_MAH": (_F, 0.0, "mAh"),
    "BATT_FS_LOW_ACT": (_I8, 0, ""),
    "BATT_FS_CRT_ACT": (_I8, 0, ""),
    "BATT_VOLT_PIN": (_I8, -1, ""),
    "BATT_CURR_PIN": (_I8, -1, ""),
    "BATT_VOLT_MULT": (_F, 10.1, ""),
    "BATT_AMP_PERVLT": (_F, 17.0, "A/V"),
    "BATT_AMP_OFFSET": (_F, 0.0, "V"),
}

NO_EFFECT = "Accepted for ground-station compatibility; no effect on this vehicle"


def param_set(name: str, value: float, param_type: int = 9) -> ParamSet:
    return ParamSet(
        target_system=1,
        target_component=1,
        param_id=name,
        param_value=value,
        param_type=param_type,
    )


def download(sitl: LockstepSitl, peer: Peer) -> dict[str, ParamValue]:
    """PARAM_REQUEST_LIST, then step until every PARAM_VALUE has come; by name."""
    peer.take()
    peer.send(ParamRequestList(target_system=1, target_component=1))
    got: dict[int, ParamValue] = {}
    for _ in range(100):
        sitl.step(0.05)
        for value in peer.of_type(ParamValue):
            got[value.param_index] = value
        peer.take()
        count = {v.param_count for v in got.values()}
        if len(count) == 1 and len(got) == count.pop():
            break
    else:
        raise AssertionError(f"only {len(got)} parameters arrived")
    assert sorted(got) == list(range(len(got)))  # indices 0..N-1, none missing
    return {value.param_id: value for value in got.values()}


@pytest.fixture(params=["default", "park_ackermann"])
def sitl(request: pytest.FixtureRequest, tmp_path: Path) -> LockstepSitl:
    return LockstepSitl(load_scenario(bundled()[request.param]), tmp_path / "state")


# -- the list ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", QGC_NEEDS)
def test_every_parameter_qgroundcontrol_reads_for_a_rover_is_declared(name: str) -> None:
    store = default_store()
    assert name in store, f"QGroundControl would report {name} missing"
    spec = store.spec(name)
    assert len(name) <= 16
    assert spec.type in MAV_PARAM_TYPE  # INT8, INT16, INT32 or REAL32: QGC decodes them


#: Declared as ArduPilot declares them, but with a meaning here (the battery failsafe), so
#: they live in the battery table, not the compatibility one.
BATTERY_FAILSAFE = (
    "BATT_ARM_VOLT",
    "BATT_LOW_VOLT",
    "BATT_CRT_VOLT",
    "BATT_LOW_MAH",
    "BATT_CRT_MAH",
    "BATT_FS_LOW_ACT",
    "BATT_FS_CRT_ACT",
)


def test_the_compatibility_table_holds_what_qgroundcontrol_reads_and_nothing_else() -> None:
    # Only what a page reads: the table does not grow with unread ArduPilot parameters.
    # (The rest of what QGroundControl reads has a meaning here and lives elsewhere.)
    compat = {spec.name for spec in GCS_COMPAT_PARAMS}
    assert compat <= set(QGC_NEEDS)
    assert set(QGC_NEEDS) - compat == {
        "FRAME_CLASS",
        "FRAME_TYPE",
        "BATT_MONITOR",
        "BATT_CAPACITY",
        "FS_GCS_ENABLE",
        "FS_ACTION",
        "COMPASS_DEC",
        "COMPASS_AUTODEC",
        "AHRS_ORIENTATION",
        *BATTERY_FAILSAFE,
    }


@pytest.mark.parametrize("name", sorted(ARDUPILOT_DECLARES))
def test_compatibility_parameters_are_declared_as_ardupilot_rover_declares_them(
    name: str,
) -> None:
    spec = default_store().spec(name)
    assert (spec.type, spec.default, spec.units) == ARDUPILOT_DECLARES[name]


def test_every_compatibility_parameter_says_what_it_does_here() -> None:
    # The battery failsafe, the declination and the board's mounting are the vehicle's
    # own (they act here).
    acting = set(BATTERY_FAILSAFE) | {"COMPASS_DEC", "COMPASS_AUTODEC", "AHRS_ORIENTATION"}
    assert {spec.name for spec in GCS_COMPAT_PARAMS} == set(ARDUPILOT_DECLARES) - acting
    for spec in GCS_COMPAT_PARAMS:
        # Either it takes no other value (and says why), or it has no effect (and says so).
        assert (spec.fixed and "Fixed: " in spec.description) or NO_EFFECT in spec.description, (
            spec.name
        )


# -- what QGroundControl's checks see ------------------------------------------------------


def test_qgroundcontrol_setup_checks_see_an_ardupilot_rover() -> None:
    p = default_store()
    # APMAirframeComponent::setupComplete: a frame class is set, and it is Rover (1).
    assert p["FRAME_CLASS"] == 1
    # APMPowerComponent::setupComplete: a battery capacity is set.
    assert p["BATT_CAPACITY"] == 5000
    # APMPowerComponent.qml: a monitor is enabled, so the page shows the battery settings.
    assert p["BATT_MONITOR"] != 0
    # APMFlightModesComponentController: MODE1 exists, so it is ArduRover, and the mode
    # channel is one the page's combo box offers (Not assigned, Channel 1..8).
    assert "MODE1" in p and "FLTMODE1" not in p
    assert 0 <= p["MODE_CH"] <= 8
    # APMRadioComponent: every stick is mapped to a channel whose calibration exists.
    for name in RCMAP:
        channel = int(p[name])
        assert channel > 0
        for field in ("MIN", "TRIM", "MAX", "REVERSED"):
            assert f"RC{channel}_{field}" in p
    # RadioComponentController: RC1_REVERSED exists, so reversing is 0/1, not RCn_REV.
    assert "RC1_REVERSED" in p and "RC1_REV" not in p
    # APMRadioComponent::setupComplete: a mapped stick off 1100/1500/1900 is calibrated.
    assert any(
        (p[f"RC{int(p[m])}_MIN"], p[f"RC{int(p[m])}_TRIM"], p[f"RC{int(p[m])}_MAX"])
        != (1100, 1500, 1900)
        for m in RCMAP
    )
    # APMSensorsComponent::accelSetupNeeded: all three offsets zero means "calibrate".
    assert any(p[name] != 0.0 for name in ACCEL_OFFSETS)
    # APMSensorsComponent::compassSetupNeeded: no compass device, so no compass setup.
    assert all(p[f"COMPASS_DEV_ID{s}"] == 0 for s in ("", "2", "3"))
    # APMFlightModesComponent.qml: no CH7_OPT, so the options are RC6..RC16.
    assert "CH7_OPT" not in p


def test_rc_mode_switch_positions_take_ardupilot_rover_modes_only() -> None:
    store = default_store()
    for mode in (0, 1, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 15):
        assert store.set("MODE3", mode) == mode
    for not_a_rover_mode in (2, 13, 14, 16, -1):
        with pytest.raises(ParameterError, match=r"^MODE3: .*(not one of|out of range)"):
            store.set("MODE3", not_a_rover_mode)
        assert store["MODE3"] == 15
    assert all(store[name] == 0 for name in ("MODE1", "MODE2", "MODE4", "MODE5", "MODE6"))


# -- FRAME_CLASS / FRAME_TYPE --------------------------------------------------------------


@pytest.mark.parametrize("kind", list(FrameKind))
def test_every_frame_kind_is_an_ardupilot_rover_that_is_not_omni(kind: FrameKind) -> None:
    assert frame_values(kind) == {"FRAME_CLASS": 1.0, "FRAME_TYPE": 0.0}
    store = default_store()
    # The fixed values are the frame's, so the vehicle of either kind describes itself.
    for name, value in frame_values(kind).items():
        assert store.spec(name).fixed and store[name] == value


def test_the_bundled_scenarios_cover_both_frames() -> None:
    kinds = {load_scenario(bundled()[n]).model.kind for n in ("default", "park_ackermann")}
    assert kinds == set(FrameKind)


def test_the_vehicle_reports_its_own_frame_and_refuses_another(sitl: LockstepSitl) -> None:
    params = sitl.vehicle.params
    kind = sitl.vehicle.model.kind
    assert {name: params[name] for name in frame_values(kind)} == frame_values(kind)
    qgc = sitl.connect("qgc")
    sitl.step(0.1)
    index = [spec.name for spec in params.specs].index("FRAME_TYPE")
    count = len(params.specs)
    qgc.take()
    # QGroundControl's Frame page offers Omni3: refused with the reason, value echoed.
    qgc.send(param_set("FRAME_TYPE", 1.0, param_type=2))
    replies = [f.message for f in qgc.take() if not isinstance(f.message, Heartbeat)]
    assert replies == [
        Statustext(severity=4, text="FRAME_TYPE is fixed: set by the vehicle model"),
        ParamValue(
            param_id="FRAME_TYPE",
            param_value=0.0,
            param_type=2,
            param_count=count,
            param_index=index,
        ),
    ]
    qgc.send(param_set("FRAME_CLASS", 2.0, param_type=2))  # Boat
    texts = [m.text for m in qgc.of_type(Statustext)]
    assert texts == ["FRAME_CLASS is fixed: the vehicle is a rover"]
    assert qgc.of_type(ParamValue)[-1].param_value == 1.0
    assert (params["FRAME_CLASS"], params["FRAME_TYPE"]) == (1.0, 0.0)


# -- over MAVLink ------------------------------------------------------------------------


def test_a_ground_station_downloads_every_parameter_it_reads(sitl: LockstepSitl) -> None:
    qgc = sitl.connect("qgc")
    values = download(sitl, qgc)
    store = sitl.vehicle.params
    assert len(values) == len(store.specs)
    assert set(values) == {spec.name for spec in store.specs}
    for name in QGC_NEEDS:
        spec = store.spec(name)
        value = values[name]
        assert value.param_type == MAV_PARAM_TYPE[spec.type]
        assert value.param_value == pytest.approx(store[name], rel=1e-6)
    assert values["BATT_CAPACITY"].param_value == 5000.0
    assert values["MAV_SYSID"].param_value == 1.0
    assert values["MODE_CH"].param_value == 8.0


def test_ground_station_pages_set_parameters_that_survive_a_restart(tmp_path: Path) -> None:
    state = tmp_path / "state"
    sitl = LockstepSitl(load_scenario(bundled()["default"]), state)
    qgc = sitl.connect("qgc")
    sitl.step(0.1)
    changes = {
        "MODE1": (4.0, 2),  # Flight Modes page: position 1 is Hold
        "BATT_CAPACITY": (2200.0, 6),  # Power page
        "RC1_MIN": (1000.0, 4),  # Radio page calibration
        "COMPASS_OFS_X": (12.5, 9),
        "MAV_SYSID": (7.0, 4),
    }
    for name, (value, param_type) in changes.items():
        qgc.take()
        qgc.send(param_set(name, value, param_type))
        echo = qgc.of_type(ParamValue)
        assert [(e.param_id, e.param_value) for e in echo] == [(name, value)]
        assert not qgc.of_type(Statustext)
    sitl.step(0.1)
    # A change to MAV_SYSID waits for the next start: this run keeps its system id.
    qgc.take()
    sitl.step(1.5)
    assert {f.src_system for f in qgc.received} == {1}
    sitl.close()
    saved = json.loads((state / "params.json").read_text(encoding="utf-8"))
    assert {name: saved[name] for name in changes} == {n: v for n, (v, _) in changes.items()}

    again = LockstepSitl(load_scenario(bundled()["default"]), state)
    assert {name: again.vehicle.params[name] for name in changes} == {
        n: v for n, (v, _) in changes.items()
    }
    assert startup_system_id(again.vehicle.params) == 7
    again.close()


def test_an_out_of_range_set_is_refused_and_the_value_echoed(sitl: LockstepSitl) -> None:
    qgc = sitl.connect("qgc")
    sitl.step(0.1)
    qgc.take()
    qgc.send(param_set("MAV_SYSID", 255.0, param_type=4))  # a ground station's id
    assert qgc.of_type(ParamValue)[-1].param_value == 1.0
    assert "out of range" in qgc.of_type(Statustext)[-1].text
    qgc.send(param_set("MODE2", 2.0, param_type=2))  # not a Rover mode
    assert qgc.of_type(ParamValue)[-1].param_value == 0.0
    assert sitl.vehicle.params["MODE2"] == 0.0


# -- MAV_SYSID ---------------------------------------------------------------------


def test_the_system_id_at_start_is_sysid_thismav_unless_overridden() -> None:
    store = default_store()
    assert startup_system_id(store) == 1
    store.set("MAV_SYSID", 42)
    assert startup_system_id(store) == 42
    assert startup_system_id(store, 3) == 3  # rover sitl --sysid 3
    assert store["MAV_SYSID"] == 42  # the override is not stored
    for bad in (0, 255, -1, 1000):
        with pytest.raises(ParameterError, match="MAV_SYSID"):
            startup_system_id(store, bad)
    spec = store.spec("MAV_SYSID")
    assert (spec.type, spec.default, spec.min, spec.max) == (ParamType.INT16, 1, 1, 254)
    assert "next start" in spec.description
