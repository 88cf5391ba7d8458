"""The vehicle as ground stations see it: the autopilot behind the MAVLink services.

A :class:`VehicleNode` composes the pure :class:`~autopilot.vehicle.Vehicle` with the
sans-IO services and is itself sans-IO: frames in with :meth:`VehicleNode.receive`, one
control cycle per :meth:`VehicleNode.control_step`, messages out with
:meth:`VehicleNode.messages_to_send`, one deadline. Every translation between the
vehicle and the wire lives here: commands through :class:`VehicleCommands`, the
services' events through :meth:`VehicleNode.apply`, the vehicle's state into the
heartbeat and telemetry, the ground-station allowlist, the storage port.

See docs/architecture.md, the vehicle node.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import assert_never

from autopilot.estimator import PoseEstimator
from autopilot.fence import Fence
from autopilot.geodesy import GeoPoint
from autopilot.mavlink_enums import MavMissionType, MavResult
from autopilot.messages import BatterySample, SensorSample
from autopilot.mission import Mission, MissionError, check_speeds
from autopilot.modes import ManualInput, ModeNumber, ModeRefusedError
from autopilot.parameters import ParameterStore
from autopilot.storage import StorageError, StoragePort
from autopilot.vehicle import ArmingRefusedError, Severity, Vehicle, VehicleOutput
from mavlink_bridge.node.state_dir import StateDir
from mavlink_bridge.services.command_service import CommandService, Outcome, PositionTarget
from mavlink_bridge.services.ftp_service import FtpService
from mavlink_bridge.services.heartbeat_service import (
    MAV_TYPE_GCS,
    HeartbeatService,
    VehicleIdentityState,
)
from mavlink_bridge.services.log_service import LogDirectory, LogService
from mavlink_bridge.services.mission_service import MissionService
from mavlink_bridge.services.param_service import ParamService
from mavlink_bridge.services.service import Outgoing, Service
from mavlink_bridge.services.statustext import StatusTextSender
from mavlink_bridge.services.telemetry_messages import Identity
from mavlink_bridge.services.telemetry_service import TelemetryService
from mavlink_bridge.services.telemetry_snapshot import SimTruth, SnapshotBuilder, TelemetrySnapshot
from mavlink_bridge.services.vehicle_events import (
    GuidedTarget,
    ParamsChanged,
    PlanCommitted,
    SetCurrent,
    VehicleEvent,
)
from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import (
    FileTransferProtocol,
    Heartbeat,
    ManualControl,
    Message,
    MissionClearAll,
    MissionCount,
    MissionCurrent,
    MissionItem,
    MissionItemInt,
    MissionItemReached,
    MissionSetCurrent,
    MissionWritePartialList,
    ParamSet,
)

MAV_RESULT_ACCEPTED = MavResult.ACCEPTED
MAV_RESULT_DENIED = MavResult.DENIED
MAV_RESULT_UNSUPPORTED = MavResult.UNSUPPORTED
MAV_RESULT_FAILED = MavResult.FAILED

MSG_ID_MISSION_CURRENT = MissionCurrent.MSG_ID
#: MAV_OPTIONS bit 0: accept changes only from MAV_GCS_SYSID.
MAV_OPTIONS_GCS_ONLY = 1

_MODES = {int(mode): mode for mode in ModeNumber}
#: A MANUAL_CONTROL axis the sender does not use.
_AXIS_UNUSED = 32767

#: What a sender outside the allowlist may not send (the commands are the command
#: service's to refuse, with an ACK).
_WRITES: tuple[type[Message], ...] = (
    ParamSet,
    MissionCount,
    MissionItem,
    MissionItemInt,
    MissionWritePartialList,
    MissionClearAll,
    MissionSetCurrent,
    ManualControl,
)


class VehicleNode:
    """One vehicle (``system_id``, component 1) serving any number of links."""

    component_id = 1

    def __init__(
        self,
        vehicle: Vehicle,
        now: float,
        *,
        identity: Identity,
        plans: dict[int, Mission] | None = None,
        system_id: int = 1,
    ) -> None:
        self.vehicle = vehicle
        self.system_id = system_id
        stored = dict(plans or {})
        self._initialising = not vehicle.estimator.health(now).initialized
        # One chunk-id counter for every STATUSTEXT of this vehicle, whoever sends it.
        self._texts = StatusTextSender()
        self.heartbeat = HeartbeatService(self._identity_state(), now)
        self.params_service = ParamService(
            vehicle.params, system_id, self.component_id, texts=self._texts, emit=self.apply
        )
        self.missions = MissionService(
            system_id,
            self.component_id,
            missions=stored,
            home=lambda: vehicle.home_item,
            validators={
                MavMissionType.MISSION: self._check_mission,
                MavMissionType.FENCE: self._check_fence,
            },
            texts=self._texts,
            emit=self.apply,
        )
        self.missions.current_seq = lambda: vehicle.mission_current_seq
        self.telemetry = TelemetryService(
            identity, now, system_id=system_id, component_id=self.component_id
        )
        # Logs and MAVLink FTP serve the state directory's files (see use_storage).
        self.log_service = LogService(
            system_id, self.component_id, texts=self._texts, armed=lambda: vehicle.armed
        )
        self.ftp = FtpService(vehicle.params, system_id, self.component_id)
        self._target = VehicleCommands(self)
        self.commands = CommandService(
            self._target,
            system_id=system_id,
            component_id=self.component_id,
            texts=self._texts,
            allowed=self.gcs_allowed,
            intervals=self.telemetry.message_interval,
        )
        #: Writes dropped from senders outside the allowlist (docs/architecture.md).
        self.refused_not_gcs = 0
        self._outbox: list[Outgoing] = []
        self._snapshots = SnapshotBuilder(ring=vehicle.sonar_ring)
        # This cycle's inputs to its telemetry snapshot, which is built only if a message
        # needs it (see TelemetryService.update_lazily); the bound method made once.
        self._cycle_output: VehicleOutput | None = None
        self._cycle_home = vehicle.home_position
        self._cycle_now_s = now
        self._build_snapshot = self._snapshot_of_cycle
        self._storage: StoragePort | None = None
        self._reboot = False
        self._announced: tuple[ModeNumber, bool, bool, bool] | None = None
        # The order replies leave in, and it matters (docs/architecture.md, the bridge): the command
        # service before every service a command's effect is queued in.
        self._service_tuple = (
            self.commands,
            self.missions,
            self.params_service,
            self.log_service,
            self.ftp,
            self.telemetry,
            self.heartbeat,
        )
        # The protocol services (commands, missions, parameters, logs, FTP) have something
        # to send only after a frame, a timer, a change of links, storage or arming, or
        # at their own deadline: between those they are not asked (see messages_to_send).
        self._protocols = self._service_tuple[:5]
        self._clocked = (self.telemetry, self.heartbeat)
        self._stirred = True
        self._protocol_deadline: float | None = None
        #: Which services each message goes to (each service declares what it handles).
        self._routes: dict[type[Message], tuple[Service, ...]] = {}
        for service in self._services():
            for kind in service.HANDLES:
                self._routes[kind] = (*self._routes.get(kind, ()), service)
        # FTP is the FTP service's alone (the parameter service would NAK it).
        self._routes[FileTransferProtocol] = (self.ftp,)
        mission = stored.get(MavMissionType.MISSION)
        if mission:
            vehicle.set_mission(mission)
        fence = stored.get(MavMissionType.FENCE)
        if fence:
            try:
                vehicle.set_fence(fence)
            except MissionError as exc:
                self.announce_error(f"Stored fence not used: {exc}")

    # -- what the shell reads -------------------------------------------------------

    @property
    def truth(self) -> Callable[[float], SimTruth | None] | None:
        """A simulator's truth at a time, for SIMSTATE and SIM_STATE (None: a real vehicle)."""
        return self._snapshots.truth

    @truth.setter
    def truth(self, truth: Callable[[float], SimTruth | None] | None) -> None:
        self._snapshots.truth = truth

    @property
    def params(self) -> ParameterStore:
        return self.vehicle.params

    def plan(self, mission_type: int) -> Mission:
        return self.missions.current(mission_type)

    def use_storage(self, storage: StoragePort | None) -> None:
        """Store every change through ``storage`` before it is acknowledged (None: none)."""
        self._stirred = True
        self.telemetry.capture()  # LOGGING as it was this cycle
        self._storage = storage
        self.vehicle.has_storage = storage is not None
        self.params_service.persist = None if storage is None else self._store_params
        self.missions.persist = None if storage is None else self._store_plan
        logs = None
        if isinstance(storage, StateDir):
            logs = LogDirectory(storage.logs, storage.first_own_log_number)
        self.log_service.files = logs
        self.ftp.logs = logs

    @property
    def storage_fault(self) -> str | None:
        """Why the last store failed, until one succeeds (None: storage is fine)."""
        return self.vehicle.storage_fault

    def _store_params(self, store: ParameterStore) -> None:
        self._stored(lambda port: port.store_params(store))

    def _store_plan(self, mission_type: int, plan: Mission) -> None:
        self._stored(lambda port: port.store_plan(mission_type, plan))

    def _stored(self, write: Callable[[StoragePort], None]) -> None:
        """Run ``write`` on the port; note the fault (health) or its end; re-raise."""
        port = self._storage
        if port is None:
            return
        try:
            write(port)
        except StorageError as error:
            self.vehicle.storage_fault = str(error) or "storage failed"
            raise
        self.vehicle.storage_fault = None

    def take_reboot(self) -> bool:
        """True once after a reboot was commanded (and acknowledged)."""
        reboot, self._reboot = self._reboot, False
        return reboot

    def announce_error(self, text: str) -> None:
        self._say(Severity.ERROR, text)

    def announce(self, severity: int, text: str) -> None:
        """A STATUSTEXT to every ground station (what the board says, for one)."""
        self._say(severity, text)

    # -- links ------------------------------------------------------------------------

    def add_link(self, link: str, now: float) -> None:
        self._stirred = True
        self.telemetry.add_link(link, now)

    def remove_link(self, link: str) -> None:
        self._stirred = True
        self.telemetry.remove_link(link)
        self.log_service.remove_link(link)

    # -- the Service shape ------------------------------------------------------------

    def gcs_allowed(self, src_system: int) -> bool:
        """May ``src_system`` change the vehicle? Always, unless MAV_OPTIONS has bit 0 set: then
        only MAV_GCS_SYSID and our own system (our components) may."""
        params = self.vehicle.params
        if not int(params["MAV_OPTIONS"]) & MAV_OPTIONS_GCS_ONLY:
            return True
        return src_system in (int(params["MAV_GCS_SYSID"]), self.system_id)

    def receive(self, frame: Frame, link: str, now: float) -> None:
        self._stirred = True
        message = frame.message
        if isinstance(message, ManualControl):
            self.handle_manual_control(frame, message, now)
            return
        services = self._routes.get(type(message), ())
        if not services:
            return
        # What this frame changes belongs to the next cycle's telemetry, not this one's.
        self.telemetry.capture()
        if isinstance(message, _WRITES) and not self.gcs_allowed(frame.src_system):
            self.refused_not_gcs += 1
            return
        if isinstance(message, Heartbeat) and message.type == MAV_TYPE_GCS:
            self.vehicle.note_gcs_heartbeat(frame.src_system, now)
        for service in services:
            service.receive(frame, link, now)

    def handle_manual_control(self, frame: Frame, message: ManualControl, now: float) -> None:
        """The sticks, as ArduPilot Rover reads MANUAL_CONTROL: ``y`` steering, ``z``
        throttle, -1000 to 1000 with 0 centred (an axis of INT16_MAX is centred)."""
        if message.target != self.system_id:
            return
        if not self.gcs_allowed(frame.src_system):
            self.refused_not_gcs += 1
            return

        def axis(value: int) -> float:
            if value == _AXIS_UNUSED:
                return 0.0
            return max(-1.0, min(1.0, value / 1000.0))

        self.vehicle.set_manual_input(
            ManualInput(time_s=now, throttle_norm=axis(message.z), steering_norm=axis(message.y))
        )

    def messages_to_send(self, now: float) -> list[Outgoing]:
        vehicle = self.vehicle
        key = (vehicle.mode, vehicle.armed, vehicle.failsafe_active, self._initialising)
        if key != self._announced:
            # Only a change is worth the heartbeat service's attention (this runs after
            # every frame received, so it must be cheap when nothing changed).
            self._announced = key
            self.heartbeat.update(self._identity_state(), now)
            self._stirred = True  # the log service sends nothing while armed
        # Events first: a MISSION_ITEM_REACHED or a STATUSTEXT tells of what happened
        # before the state the streams now report (MAVSDK's mission progress takes a
        # MISSION_CURRENT naming the next item, then an older REACHED, as going back).
        out, self._outbox = self._outbox, []
        due = self._protocol_deadline
        if self._stirred or (due is not None and due <= now):
            # Every service, in order; the protocols' next deadline noted for the calls
            # that follow while nothing stirs them.
            for service in self._service_tuple:
                sent = service.messages_to_send(now)
                if sent:
                    out.extend(sent)
            self._stirred = False
            self._protocol_deadline = _earliest(self._protocols)
            return out
        # The protocols would return nothing: only the clocked services are asked.
        for service in self._clocked:
            sent = service.messages_to_send(now)
            if sent:
                out.extend(sent)
        return out

    def next_deadline(self) -> float | None:
        earliest = self._protocol_deadline if not self._stirred else _earliest(self._protocols)
        for service in self._clocked:
            deadline = service.next_deadline()
            if deadline is not None and (earliest is None or deadline < earliest):
                earliest = deadline
        return earliest

    def on_timer(self, now: float) -> None:
        # No capture of the telemetry snapshot: no service's timer changes the vehicle
        # (retries, bursts, repeats only), so a snapshot built later says the same.
        self._stirred = True
        for service in self._service_tuple:
            service.on_timer(now)

    def _services(
        self,
    ) -> tuple[
        CommandService,
        MissionService,
        ParamService,
        LogService,
        FtpService,
        TelemetryService,
        HeartbeatService,
    ]:
        return self._service_tuple

    # -- the control cycle ------------------------------------------------------------

    def control_step(
        self, now: float, samples: list[SensorSample], battery: BatterySample | None
    ) -> VehicleOutput:
        vehicle = self.vehicle
        taken = vehicle.handle_samples(samples)  # the IMU's in the body frame
        if battery is not None:
            vehicle.handle_battery(battery)
        self._snapshots.note_samples(taken, battery)
        output = vehicle.step(now)
        self._initialising = not _initialized(vehicle.estimator, now)
        for seq in vehicle.take_reached():
            self._outbox.append(Outgoing(message=MissionItemReached(seq=seq)))
        for text in vehicle.take_status_texts():
            self._say(text.severity, text.text)
        home = self.home_geo()
        self._cycle_output = output
        self._cycle_home = home
        self._cycle_now_s = now
        self.telemetry.update_lazily(self._build_snapshot, home, now)
        return output

    def _snapshot_of_cycle(self) -> TelemetrySnapshot:
        """The last control cycle's snapshot (called by telemetry when a message needs it)."""
        output = self._cycle_output
        assert output is not None  # only handed to telemetry by control_step
        # The estimator is as the cycle left it (see capture), so its health is too.
        return self._snapshots.snapshot(self.vehicle, output, self._cycle_home, self._cycle_now_s)

    # -- what the services tell the vehicle ---------------------------------------------

    def apply(self, event: VehicleEvent, now: float) -> None:
        """Make the vehicle take ``event`` (the services' sink: called as it happens)."""
        vehicle = self.vehicle
        match event:
            case ParamsChanged():
                vehicle.apply_params(now)
            case PlanCommitted(mission_type=MavMissionType.MISSION, plan=plan):
                vehicle.set_mission(plan)
            case PlanCommitted(mission_type=MavMissionType.FENCE, plan=plan):
                vehicle.set_fence(plan)  # checked by _check_fence before the ACK
            case PlanCommitted():
                pass  # rally points are stored and served; the vehicle has no use for them
            case GuidedTarget():
                self._tell(self._target.reposition(event.lat_deg, event.lon_deg, None, now))
            case SetCurrent(seq=seq):
                self._tell(self._target.set_mission_current(seq, now))
            case _:
                assert_never(event)

    def _tell(self, outcome: Outcome) -> None:
        """The text of an outcome no ACK carries (a "go to" item's, MISSION_SET_CURRENT's)."""
        if outcome.text:
            self._say(Severity(outcome.severity), outcome.text)

    # -- helpers ----------------------------------------------------------------------

    def _identity_state(self) -> VehicleIdentityState:
        vehicle = self.vehicle
        return VehicleIdentityState(
            mode=vehicle.mode,
            armed=vehicle.armed,
            failsafe=vehicle.failsafe_active,
            initialising=self._initialising,
        )

    def home_geo(self) -> GeoPoint:
        return self.vehicle.home_position

    def _check_mission(self, plan: Mission) -> None:
        check_speeds(plan, self.vehicle.model.speed_max_mps)

    def _check_fence(self, plan: Mission) -> None:
        Fence.from_mission(plan, self.vehicle.frame)

    def _say(self, severity: int, text: str) -> None:
        for message in self._texts.messages(int(severity), text):
            self._outbox.append(Outgoing(message=message))

    def request_reboot(self) -> None:
        self._reboot = True


class VehicleCommands:
    """The command service's view of the vehicle (see ``CommandTarget``)."""

    def __init__(self, node: VehicleNode) -> None:
        self._node = node
        self._vehicle = node.vehicle

    def arm(self, force: bool, now: float) -> Outcome:
        try:
            self._vehicle.arm(now, force=force)
        except ArmingRefusedError as exc:
            return Outcome(result=MAV_RESULT_FAILED, text=str(exc), severity=Severity.CRITICAL)
        return Outcome(result=MAV_RESULT_ACCEPTED)

    def disarm(self, force: bool, now: float) -> Outcome:
        self._vehicle.disarm(now)
        return Outcome(result=MAV_RESULT_ACCEPTED)

    def set_mode(self, custom_mode: int, now: float) -> Outcome:
        mode = _MODES.get(custom_mode)
        if mode is None:
            return _failed(f"No such mode {custom_mode}")
        try:
            self._vehicle.set_mode(mode, now)
        except ModeRefusedError as exc:
            # ArduPilot's two texts: the mode's reason (NOTICE), then the refusal.
            self._node._say(Severity.NOTICE, str(exc))
            return _failed("Flight mode change failed")
        return Outcome(result=MAV_RESULT_ACCEPTED)

    def mission_start(self, first_seq: int, last_seq: int, now: float) -> Outcome:
        try:
            self._vehicle.start_mission(now, first_seq or None)
        except ModeRefusedError as exc:
            # AUTO refused: ArduPilot's two texts, as for DO_SET_MODE.
            self._node._say(Severity.NOTICE, str(exc))
            return _failed("Flight mode change failed")
        except ValueError as exc:
            return _failed(f"Mission start failed: {exc}")
        return Outcome(result=MAV_RESULT_ACCEPTED)

    def return_to_launch(self, now: float) -> Outcome:
        return self.set_mode(int(ModeNumber.RTL), now)

    def reposition(
        self, lat_deg: float, lon_deg: float, speed_mps: float | None, now: float
    ) -> Outcome:
        if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
            return Outcome(result=MAV_RESULT_DENIED)
        vehicle = self._vehicle
        if vehicle.mode != ModeNumber.GUIDED:
            outcome = self.set_mode(int(ModeNumber.GUIDED), now)
            if outcome.result != MAV_RESULT_ACCEPTED:
                return outcome
        n_m, e_m, _ = vehicle.frame.to_ned(lat_deg, lon_deg, vehicle.frame.origin.alt_m)
        try:
            vehicle.set_guided_target(n_m, e_m, now)
            if speed_mps is not None:
                vehicle.set_speed(speed_mps, now)
        except (ValueError, ModeRefusedError) as exc:
            return _failed(f"Reposition refused: {exc}")
        return Outcome(result=MAV_RESULT_ACCEPTED)

    def position_target(self, target: PositionTarget, now: float) -> None:
        vehicle = self._vehicle
        if vehicle.mode != ModeNumber.GUIDED:
            return
        pose = vehicle.pose
        target = target.resolved(n_m=pose.n_m, e_m=pose.e_m, yaw_rad=pose.yaw_rad)
        try:
            if target.lat_deg is not None and target.lon_deg is not None:
                n_m, e_m, _ = vehicle.frame.to_ned(
                    target.lat_deg, target.lon_deg, vehicle.frame.origin.alt_m
                )
                vehicle.set_guided_target(n_m, e_m, now, streamed=True)
            elif target.n_m is not None and target.e_m is not None:
                vehicle.set_guided_target(target.n_m, target.e_m, now, streamed=True)
            elif target.vn_mps is not None and target.ve_mps is not None:
                vehicle.set_guided_velocity(target.vn_mps, target.ve_mps, now)
            elif target.yaw_rad is not None or target.yaw_rate_radps is not None:
                # Heading (or turn rate) and speed: zero, or the thrust's share of the
                # default speed (SET_ATTITUDE_TARGET), as ArduPilot Rover.
                speed = (target.thrust_norm or 0.0) * vehicle.nav_speed_mps
                vehicle.set_guided_yaw(
                    now,
                    heading_rad=target.yaw_rad,
                    yaw_rate_radps=None if target.yaw_rad is not None else target.yaw_rate_radps,
                    speed_mps=speed,
                )
        except (ValueError, ModeRefusedError):
            return

    def change_speed(self, speed_mps: float, now: float) -> Outcome:
        try:
            self._vehicle.set_speed(speed_mps, now)
        except ValueError as exc:
            return _failed(f"Speed change refused: {exc}")
        return Outcome(result=MAV_RESULT_ACCEPTED)

    def set_home(
        self, lat_deg: float | None, lon_deg: float | None, alt_m: float | None, now: float
    ) -> Outcome:
        vehicle = self._vehicle
        if lat_deg is None or lon_deg is None:
            if not vehicle.position_valid:
                return _failed("Home not set: no position")
            pose = vehicle.pose
            n_m, e_m = pose.n_m, pose.e_m
        else:
            if not (-90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0):
                return Outcome(result=MAV_RESULT_DENIED)
            n_m, e_m, _ = vehicle.frame.to_ned(lat_deg, lon_deg, vehicle.frame.origin.alt_m)
        try:
            vehicle.set_home_ne(n_m, e_m, now)
        except ValueError as exc:
            return _failed(f"Home not set: {exc}")
        return Outcome(result=MAV_RESULT_ACCEPTED)

    def set_mission_current(self, seq: int, now: float) -> Outcome:
        try:
            self._vehicle.set_mission_current(seq, now)
        except ValueError as exc:
            return _failed(f"Mission current not set: {exc}")
        vehicle = self._vehicle
        self._node.telemetry.amend(
            lambda s: replace(
                s,
                mission=replace(
                    s.mission, seq=vehicle.mission_current_seq, mission_state=vehicle.mission_state
                ),
            )
        )
        self._node.telemetry.send_now(MSG_ID_MISSION_CURRENT)
        return Outcome(result=MAV_RESULT_ACCEPTED)

    def request_message(self, message_id: int, link: str, now: float) -> int:
        return self._node.telemetry.request_message(message_id, link)

    def set_message_interval(
        self, message_id: int, interval_us: float, link: str, now: float
    ) -> int:
        return self._node.telemetry.set_message_interval(message_id, interval_us, link, now=now)

    def preflight_storage(self, param_action: int, mission_action: int, now: float) -> Outcome:
        # As ArduPilot Rover 4.7's SITL answers: only the reset to defaults (2) is taken;
        # reads and writes are DENIED (every set is stored as it is made).
        node = self._node
        if param_action != 2:
            return Outcome(result=MAV_RESULT_DENIED)
        if self._vehicle.armed:
            return _failed("Disarm before resetting parameters")
        before = node.params.as_dict()
        node.params.reset_to_defaults()
        try:
            node._store_params(node.params)
        except StorageError as error:
            node.params.update(before)  # what a restart would load
            return _storage_failed("Parameters", error)
        after = node.params.as_dict()
        changed = tuple(name for name, value in after.items() if before.get(name) != value)
        node.apply(ParamsChanged(names=changed), now)
        return Outcome(
            result=MAV_RESULT_ACCEPTED, text="All parameters reset", severity=Severity.INFO
        )

    def reboot(self, autopilot_action: int, now: float) -> Outcome:
        if autopilot_action != 1:
            return Outcome(result=MAV_RESULT_UNSUPPORTED)
        if self._vehicle.armed:
            return _failed("Disarm before rebooting")
        self._node.request_reboot()
        return Outcome(result=MAV_RESULT_ACCEPTED, text="Rebooting", severity=Severity.INFO)


def _earliest(services: tuple[Service, ...]) -> float | None:
    """The earliest of the services' next deadlines (None: none has one)."""
    earliest: float | None = None
    for service in services:
        deadline = service.next_deadline()
        if deadline is not None and (earliest is None or deadline < earliest):
            earliest = deadline
    return earliest


def _initialized(estimator: PoseEstimator, now: float) -> bool:
    """``estimator.health(now).initialized``, without building the whole health record
    every cycle when the estimator says it directly (the EKF: its ``initialized``)."""
    flag = getattr(estimator, "initialized", None)
    if isinstance(flag, bool):
        return flag
    return estimator.health(now).initialized


def _storage_failed(what: str, error: StorageError) -> Outcome:
    return Outcome(
        result=MAV_RESULT_FAILED, text=f"{what} not stored: {error}", severity=Severity.ERROR
    )


def _failed(text: str) -> Outcome:
    return Outcome(result=MAV_RESULT_FAILED, text=text, severity=Severity.WARNING)
