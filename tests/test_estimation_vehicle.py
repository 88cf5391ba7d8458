"""The estimator seen from the vehicle: arming checks, the dead-reckoning failsafe, mode
refusals, status texts and the choice of estimator, closed loop on the simulated board.

The closed loop mirrors :meth:`sitl.runner.LockstepRun.run` (samples in, step, setpoint
out, physics on) so that a test can switch the simulated GPS off, corrupt its fixes, or
try to arm at any cycle. Simulated time only.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import pytest
from samples import gps_fix, level_imu

from autopilot.ekf import Ekf
from autopilot.estimator import GPS_RECENT_S
from autopilot.geodesy import GeoPoint
from autopilot.messages import GpsSample, ImuSample, SensorSample
from autopilot.modes import ModeNumber, ModeRefusedError
from autopilot.parameters import ParameterStore, default_store
from autopilot.pose import ComplementaryPose
from autopilot.vehicle import ArmingRefusedError, Severity, StatusText, Vehicle, VehicleOutput
from sitl.runner import LockstepRun, build_vehicle
from sitl.scenario import Scenario, load_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "sitl" / "scenarios"
SCENARIO = load_scenario(SCENARIOS / "default.toml")
FIX_PERIOD_S = 1.0 / SCENARIO.profile.gps_rate_hz


class ClosedLoop:
    """The vehicle on the simulated board, one control cycle at a time."""

    def __init__(self, scenario: Scenario = SCENARIO, **params: float) -> None:
        scenario = dataclasses.replace(scenario, params={**scenario.params, **params})
        run = LockstepRun(scenario)
        self.vehicle = run.vehicle
        self.board = run.board
        self.dt = 1.0 / scenario.control_rate_hz
        self.cycle = 0
        self.texts: list[StatusText] = []
        #: GPS fixes received in [start, end) are moved by (dn, de) metres.
        self.gps_offset: tuple[float, float, float, float] | None = None

    @property
    def now(self) -> float:
        return self.cycle * self.dt

    @property
    def ekf(self) -> Ekf:
        est = self.vehicle.estimator
        assert isinstance(est, Ekf)
        return est

    def _corrupt(self, s: SensorSample) -> SensorSample:
        if self.gps_offset is None or not isinstance(s, GpsSample):
            return s
        start, end, dn, de = self.gps_offset
        if not start <= s.time_s < end:
            return s
        frame = self.vehicle.frame
        n, e, d = frame.to_ned(s.lat_deg, s.lon_deg, s.alt_m)
        lat, lon, alt = frame.to_geodetic(n + dn, e + de, d)
        return dataclasses.replace(s, lat_deg=lat, lon_deg=lon, alt_m=alt)

    def step(self, operator: Callable[[float], None] | None = None) -> VehicleOutput:
        """One cycle; ``operator(now)`` acts (arms, switches mode) after the samples are in."""
        now = self.now
        self.vehicle.handle_samples([self._corrupt(s) for s in self.board.samples()])
        if operator is not None:
            operator(now)
        out = self.vehicle.step(now)
        self.board.apply(out.setpoint)
        self.texts.extend(self.vehicle.take_status_texts())
        self.board.advance(self.dt)
        self.cycle += 1
        return out

    def run_until(
        self, t: float, operator: Callable[[float], None] | None = None
    ) -> list[tuple[float, VehicleOutput, float]]:
        """Cycles up to time ``t``: (time, output, true speed) of each."""
        log = []
        while self.now < t - 1e-9:
            now = self.now
            out = self.step(operator)
            log.append((now, out, self.board.kinematics.speed_mps))
        return log

    def start_auto(self) -> None:
        """Arm and start the mission half a second in, as the runner's operator does."""
        self.run_until(0.5)
        self.vehicle.set_mode(ModeNumber.AUTO, self.now)
        self.vehicle.arm(self.now)

    def said(self, words: str) -> list[StatusText]:
        return [t for t in self.texts if words in t.text]


def arm_probe(
    loop: ClosedLoop, outcomes: list[tuple[float, str | None]]
) -> Callable[[float], None]:
    """An operator that tries to arm at every cycle (and disarms again at once)."""

    def probe(now: float) -> None:
        try:
            loop.vehicle.arm(now)
        except ArmingRefusedError as exc:
            outcomes.append((now, str(exc)))
            return
        ekf = loop.ekf
        # One cycle of slack: the checks run at the last step's time (see
        # test_arming_checks_the_estimator_at_the_time_of_the_request).
        assert ekf.initialized and ekf.gps_age_s(now) < GPS_RECENT_S + loop.dt + 1e-9
        outcomes.append((now, None))
        loop.vehicle.disarm(now)

    return probe


def between(outcomes: list[tuple[float, str | None]], start: float, end: float) -> list[str | None]:
    return [why for t, why in outcomes if start <= t < end]


# -- arming ----------------------------------------------------------------------------------


def test_arming_waits_for_an_ekf_fusing_gps() -> None:
    """Before the first fix, through an outage and through a glitch, arming is refused;
    it is allowed exactly while the EKF is initialised and fusing GPS."""
    loop = ClosedLoop()
    outcomes: list[tuple[float, str | None]] = []
    probe = arm_probe(loop, outcomes)
    loop.run_until(1.0, probe)
    loop.board.sensors.set_gps_enabled(False)
    loop.run_until(4.0, probe)
    loop.board.sensors.set_gps_enabled(True)
    loop.gps_offset = (6.0, 7.0, 100.0, 0.0)
    loop.run_until(8.0, probe)

    first_fix = SCENARIO.profile.gps_latency_s
    assert set(between(outcomes, 0.0, first_fix - 0.01)) == {"PreArm: GPS: no 3D fix"}
    assert set(between(outcomes, first_fix + 0.01, 1.85)) == {None}
    # The last fix before the outage was received at 0.9 s: a second later it is stale.
    assert set(between(outcomes, 1.95, 4.0)) == {"PreArm: EKF has no GPS position"}
    assert set(between(outcomes, 4.0 + first_fix + 0.01, 6.05)) == {None}
    assert set(between(outcomes, 6.15, 6.85)) == {"PreArm: EKF GPS position rejected"}
    glitching = set(between(outcomes, 6.15, 7.05))
    assert all(why is not None and why.startswith("PreArm: EKF") for why in glitching)
    assert set(between(outcomes, 7.15, 8.0)) == {None}
    glitch = loop.said("jump rejected")
    assert len(glitch) == 1 and glitch[0].severity == Severity.WARNING
    assert len(loop.said("glitch cleared")) == 1


@pytest.mark.parametrize(
    ("yaw_source", "reason"), [(1, "EKF not initialised"), (2, "EKF heading not aligned")]
)
def test_arming_refusal_names_the_ekf_before_it_can_be_used(yaw_source: int, reason: str) -> None:
    params = default_store()
    params.set("EK3_SRC1_YAW", yaw_source)
    v = Vehicle(SCENARIO.model, SCENARIO.home, params, SCENARIO.mission)
    # A stationary GPS and no compass: with the compass as heading source the EKF cannot
    # start; with GPS course it starts but cannot align.
    v.handle_samples([gps_at(v, 0.2 * i) for i in range(1, 6)])
    v.step(1.0)
    assert not v.estimator.yaw_valid
    with pytest.raises(ArmingRefusedError) as info:
        v.arm(1.0)
    assert str(info.value) == f"PreArm: {reason}"


def test_arming_checks_the_estimator_at_the_time_of_the_request() -> None:
    v = build_vehicle(SCENARIO)
    v.handle_samples([compass_at(0.0), gps_at(v, 0.1)])
    v.step(0.1)
    assert v.prearm_failure() is None
    # Five seconds on, no fix since: the request comes before the next control cycle.
    v.handle_samples([compass_at(5.1)])
    with pytest.raises(ArmingRefusedError, match=r"^PreArm: EKF has no GPS position"):
        v.arm(5.1)


def gps_at(v: Vehicle, t: float, n_m: float = 0.0, e_m: float = 0.0) -> GpsSample:
    return gps_fix(v.frame, t, n_m, e_m)


def compass_at(t: float, yaw_rad: float = 0.0) -> ImuSample:
    return level_imu(t, yaw_rad)


# -- the dead-reckoning failsafe -----------------------------------------------------------------

FS_DR_TIMEOUT_S = 3.0
OUTAGE_START_S = 8.0  # on the first leg, driving north at 2 m/s


def test_gps_outage_longer_than_fs_dr_timeout_holds_and_stops() -> None:
    loop = ClosedLoop()
    loop.vehicle.params.set("FS_DR_TIMEOUT", FS_DR_TIMEOUT_S)  # read at run time
    loop.start_auto()
    before = loop.run_until(OUTAGE_START_S)
    assert all(out.mode == ModeNumber.AUTO for _, out, _ in before)
    assert before[-1][2] > 1.5  # driving
    last_fix = loop.ekf.last_gps
    assert last_fix is not None
    loop.board.sensors.set_gps_enabled(False)
    during = loop.run_until(OUTAGE_START_S + 6.0)
    held = [t for t, out, _ in during if out.mode == ModeNumber.HOLD]
    assert held, "no failsafe"
    hold_s = held[0]
    deadline = last_fix.time_s + FS_DR_TIMEOUT_S
    assert deadline - 1e-6 <= hold_s <= deadline + 2.0 * loop.dt
    assert all(out.mode == ModeNumber.AUTO for t, out, _ in during if t < hold_s)
    failsafe = loop.said("Failsafe")
    assert [(t.severity, t.text) for t in failsafe] == [
        (Severity.CRITICAL, "Failsafe: no GPS for 3 s, HOLD")
    ]
    assert failsafe[0].time_s == pytest.approx(hold_s)
    lost = loop.said("GPS lost")
    assert len(lost) == 1 and lost[0].severity == Severity.WARNING
    assert lost[0].time_s < hold_s
    # The vehicle stops and stays stopped.
    assert all(speed < 0.05 for t, _, speed in during if t >= hold_s + 1.5)
    assert all(out.speed_cmd_mps == 0.0 for t, out, _ in during if t >= hold_s)
    # AUTO is refused while the position is not trusted...
    with pytest.raises(ModeRefusedError, match="requires a position estimate"):
        loop.vehicle.set_mode(ModeNumber.AUTO, loop.now)
    loop.board.sensors.set_gps_enabled(True)
    after = loop.run_until(loop.now + 2.0)
    # ...and the vehicle does not drive off by itself when GPS returns,
    assert all(out.mode == ModeNumber.HOLD for _, out, _ in after)
    assert len(loop.said("Failsafe")) == 1
    assert len(loop.said("fused again")) == 1
    # but AUTO is allowed again and the mission goes on.
    loop.vehicle.set_mode(ModeNumber.AUTO, loop.now)
    resumed = loop.run_until(loop.now + 5.0)
    assert max(speed for _, _, speed in resumed) > 1.5


@pytest.mark.slow
def test_gps_outage_shorter_than_fs_dr_timeout_keeps_driving() -> None:
    loop = ClosedLoop()
    loop.vehicle.params.set("FS_DR_TIMEOUT", FS_DR_TIMEOUT_S)
    loop.start_auto()
    loop.run_until(OUTAGE_START_S)
    loop.board.sensors.set_gps_enabled(False)
    during = loop.run_until(OUTAGE_START_S + FS_DR_TIMEOUT_S - 0.5)
    loop.board.sensors.set_gps_enabled(True)
    assert all(out.mode == ModeNumber.AUTO for _, out, _ in during)
    assert min(speed for _, _, speed in during) > 1.5
    assert len(loop.said("GPS lost")) == 1
    while not loop.vehicle.mission_complete and loop.now < SCENARIO.time_limit_s:
        loop.step()
    assert loop.vehicle.mission_complete
    assert loop.said("Failsafe") == []
    assert len(loop.said("fused again")) == 1


def test_status_texts_carry_the_estimator_events() -> None:
    loop = ClosedLoop()
    loop.run_until(1.0)
    origin = loop.said("EKF: origin set")
    assert len(origin) == 1 and origin[0].severity == Severity.INFO
    assert origin[0].time_s == pytest.approx(SCENARIO.profile.gps_latency_s)  # the first fix


# -- modes that need a position ----------------------------------------------------------------


def test_auto_is_refused_while_the_position_is_not_trusted() -> None:
    v = build_vehicle(SCENARIO)
    v.params.set("FS_DR_TIMEOUT", FS_DR_TIMEOUT_S)
    with pytest.raises(ModeRefusedError, match="requires a position estimate"):
        v.set_mode(ModeNumber.AUTO, 0.0)  # nothing yet
    v.handle_samples([gps_at(v, 0.1)])
    v.step(0.1)
    with pytest.raises(ModeRefusedError):
        v.set_mode(ModeNumber.AUTO, 0.1)  # a position but no heading
    v.handle_samples([compass_at(0.12), gps_at(v, 0.3)])
    v.step(0.3)
    v.set_mode(ModeNumber.AUTO, 0.3)
    v.set_mode(ModeNumber.HOLD, 0.3)
    # No GPS until just past FS_DR_TIMEOUT: jump there.
    v.handle_samples([compass_at(0.3 + FS_DR_TIMEOUT_S - 0.1)])
    v.step(0.3 + FS_DR_TIMEOUT_S - 0.1)
    v.set_mode(ModeNumber.AUTO, 0.3 + FS_DR_TIMEOUT_S - 0.1)  # still trusted
    v.set_mode(ModeNumber.HOLD, 0.3 + FS_DR_TIMEOUT_S - 0.1)
    late = 0.3 + FS_DR_TIMEOUT_S + 0.1
    v.handle_samples([compass_at(late)])
    v.step(late)
    assert not v.position_valid
    with pytest.raises(ModeRefusedError, match="requires a position estimate"):
        v.set_mode(ModeNumber.AUTO, late)
    assert mode_of(v) == ModeNumber.HOLD
    v.handle_samples([compass_at(late + 0.1), gps_at(v, late + 0.1)])
    v.step(late + 0.1)
    v.set_mode(ModeNumber.AUTO, late + 0.1)
    assert mode_of(v) == ModeNumber.AUTO


def mode_of(v: Vehicle) -> ModeNumber:
    return v.mode


# -- which estimator -----------------------------------------------------------------------------


def store(**values: float) -> ParameterStore:
    params = default_store()
    for name, value in values.items():
        params.set(name, value)
    return params


def test_ahrs_ekf_type_0_selects_the_complementary_filter() -> None:
    home = GeoPoint(lat_deg=SCENARIO.home.lat_deg, lon_deg=SCENARIO.home.lon_deg)
    assert isinstance(Vehicle(SCENARIO.model, home).estimator, Ekf)
    assert isinstance(Vehicle(SCENARIO.model, home, store(AHRS_EKF_TYPE=3)).estimator, Ekf)
    chosen = Vehicle(SCENARIO.model, home, store(AHRS_EKF_TYPE=0)).estimator
    assert isinstance(chosen, ComplementaryPose)
    # Read once, when the vehicle is built.
    v = Vehicle(SCENARIO.model, home, store(AHRS_EKF_TYPE=0))
    v.params.set("AHRS_EKF_TYPE", 3)
    assert isinstance(v.estimator, ComplementaryPose)


def test_the_ek3_parameters_configure_the_ekf() -> None:
    params = store(
        GPS1_DELAY_MS=250,
        EK3_SRC1_YAW=2,
        EK3_TAU_OUTPUT=50,
        EK3_POS_I_GATE=300,
        EK3_POSNE_M_NSE=1.5,
    )
    est = Vehicle(SCENARIO.model, SCENARIO.home, params).estimator
    assert isinstance(est, Ekf)
    cfg = est.config
    assert cfg.gps_delay_s == pytest.approx(0.25)
    assert not cfg.use_compass
    assert cfg.tau_output_s == pytest.approx(0.5)
    assert cfg.pos_gate == pytest.approx(3.0)
    assert cfg.gps_pos_noise_m == pytest.approx(1.5)
    default = Vehicle(SCENARIO.model, SCENARIO.home).estimator
    assert isinstance(default, Ekf) and default.config.use_compass


def test_the_complementary_filter_drives_the_default_mission() -> None:
    scenario = dataclasses.replace(SCENARIO, params={**SCENARIO.params, "AHRS_EKF_TYPE": 0})
    run = LockstepRun(scenario)
    assert isinstance(run.vehicle.estimator, ComplementaryPose)
    log = run.run()
    assert log.completed and log.collisions == 0


def test_samples_of_a_subclass_reach_the_estimator_as_their_kind() -> None:
    """The vehicle hands each sample straight to the EKF's handler for its class; one of
    a subclass goes through the estimator's own ``handle`` and is fused the same."""

    class LoggedImu(ImuSample):
        __slots__ = ()

    class LoggedFix(GpsSample):
        __slots__ = ()

    def logged(s: SensorSample) -> SensorSample:
        fields = {f.name: getattr(s, f.name) for f in dataclasses.fields(s)}
        if type(s) is ImuSample:
            return LoggedImu(**fields)
        if type(s) is GpsSample:
            return LoggedFix(**fields)
        return s

    loop = ClosedLoop()
    other = LockstepRun(SCENARIO).vehicle
    for _ in range(200):
        samples = loop.board.samples()
        loop.vehicle.handle_samples(samples)
        other.handle_samples([logged(s) for s in samples])
        out = loop.vehicle.step(loop.now)
        other.step(loop.now)
        loop.board.apply(out.setpoint)
        loop.board.advance(loop.dt)
        loop.cycle += 1
    est, logged_est = loop.ekf, other.estimator
    assert isinstance(logged_est, Ekf)
    assert est.initialized and est.updates > 10
    assert (logged_est.updates, logged_est.rejected) == (est.updates, est.rejected)
    assert logged_est.pose == est.pose
