"""Mission executor: runs a :class:`~autopilot.mission.Mission` item by item.

:class:`MissionExecutor` keeps ArduPilot's nav cursor and do list (``AP_Mission``,
``ModeAuto``), follows DO_JUMPs, says ArduPilot's texts, and returns a
:class:`NavDirective` plus events; it knows nothing of modes, the tracker or the frame.
See docs/architecture.md (the mission executor).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from autopilot.geodesy import LocalFrame
from autopilot.mission import MavCmd, Mission, MissionItem
from autopilot.parameters import ParameterStore, ParamSpec, ParamType
from autopilot.records import fast_init
from autopilot.tracker import Pose2D

#: The commands :meth:`MissionExecutor.update` tests every cycle. An enum member read
#: through its class (``MavCmd.NAV_DELAY``) costs several times a module global in
#: Python 3.11; these are the same members.
_NAV_WAYPOINT = MavCmd.NAV_WAYPOINT
_NAV_DELAY = MavCmd.NAV_DELAY
_NAV_LOITER_TIME = MavCmd.NAV_LOITER_TIME
_NAV_RTL = MavCmd.NAV_RETURN_TO_LAUNCH


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class DriveTo:
    """Drive the leg from origin to destination (local NED, m)."""

    seq: int
    origin_n_m: float
    origin_e_m: float
    dest_n_m: float
    dest_e_m: float
    speed_mps: float
    accept_radius_m: float
    stop_at_end: bool
    next_bearing_rad: float | None = None


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class HoldAt:
    """Stay stopped (at the given point, if any)."""

    seq: int
    n_m: float
    e_m: float


NavDirective = DriveTo | HoldAt


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class ExecutorEvent:
    """Something a ground station is told: ``kind`` is one of the class constants."""

    REACHED = "reached"
    STARTED = "started"
    SKIPPED = "skipped"
    SPEED = "speed"
    HOME = "home"
    COMPLETE = "complete"
    JUMP = "jump"
    #: Only a text for the pilot (``warning``: said as a WARNING, else INFO).
    NOTE = "note"

    kind: str
    seq: int
    #: What the pilot is told ("": nothing).
    text: str
    value: tuple[float, ...] = ()
    warning: bool = False


#: Waypoint navigation: how close is reached, how fast, and pivot turns.
NAV_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        name="WP_RADIUS",
        type=ParamType.REAL32,
        default=2.0,
        units="m",
        min=0.1,
        max=100.0,
        description="Distance from a waypoint at which it counts as reached.",
    ),
    ParamSpec(
        name="WP_SPEED",
        type=ParamType.REAL32,
        default=0.0,
        units="m/s",
        min=0.0,
        max=20.0,
        description="Speed in AUTO, RTL and GUIDED; 0 uses CRUISE_SPEED.",
    ),
    ParamSpec(
        name="CRUISE_SPEED",
        type=ParamType.REAL32,
        default=2.0,
        units="m/s",
        min=0.1,
        max=20.0,
        description="Target speed when WP_SPEED is 0.",
    ),
    ParamSpec(
        name="MIS_RESTART",
        type=ParamType.INT8,
        default=0,
        units="",
        min=0,
        max=1,
        description=(
            "Where AUTO starts a mission it has run before: at the item it was on when it "
            "left AUTO, or from the first item. A completed or new mission always starts "
            "from the first item; an item chosen with MISSION_SET_CURRENT is always used."
        ),
        values=((0, "resume"), (1, "restart")),
    ),
    ParamSpec(
        name="WP_PIVOT_ANGLE",
        type=ParamType.INT16,
        default=0,
        units="deg",
        min=0,
        max=360,
        description=(
            "Differential frame: pivot when the difference between the vehicle's heading and "
            "its target heading is more than this many degrees; 0 disables pivot turns, which "
            "need more than 5. As in ArduPilot it stops on a waypoint whose turn exceeds it, "
            "turns in place and then drives on. Off by default (ArduPilot's default is 60): "
            "the tracker turns through every corner within TRK_CORNER_ERR of the legs "
            "without stopping, and stopping at 60 took 1.2-1.3 times as long on routes of "
            "right angles and hairpins (python -m bench.corners)."
        ),
    ),
    ParamSpec(
        name="WP_PIVOT_RATE",
        type=ParamType.INT16,
        default=60,
        units="deg/s",
        min=0,
        max=360,
        description="Turn rate during pivot turns (0: the frame's own limit).",
    ),
    ParamSpec(
        name="WP_PIVOT_DELAY",
        type=ParamType.REAL32,
        default=0.0,
        units="s",
        min=0.0,
        max=60.0,
        description=(
            "Vehicle waits this many seconds after completing a pivot turn before proceeding."
        ),
    ),
)


def waypoint_speed_mps(store: ParameterStore) -> float:
    """The speed of AUTO, RTL and GUIDED unless something sets another: WP_SPEED, or
    CRUISE_SPEED while WP_SPEED is 0."""
    wp_speed = store["WP_SPEED"]
    return wp_speed if wp_speed > 0.0 else store["CRUISE_SPEED"]


@dataclass(frozen=True, slots=True, kw_only=True)
class ExecutorConfig:
    """Defaults the mission items may override (WP_RADIUS and WP_SPEED in the parameters)."""

    accept_radius_m: float = 2.0
    speed_mps: float = 2.0
    lookahead_m: float = 0.3
    #: The frame's top speed: a DO_CHANGE_SPEED above it is driven (and announced) at it.
    #: Uploads refuse such an item (``autopilot.mission.check_speeds``); this is for a
    #: mission that reached the vehicle another way (a scenario's file).
    speed_max_mps: float = math.inf

    @classmethod
    def from_params(cls, store: ParameterStore, *, speed_max_mps: float) -> ExecutorConfig:
        """WP_RADIUS, the waypoint speed and TRK_LOOKAHEAD from ``store``; the frame's top
        speed ``speed_max_mps``."""
        return cls(
            accept_radius_m=store["WP_RADIUS"],
            speed_mps=waypoint_speed_mps(store),
            lookahead_m=store["TRK_LOOKAHEAD"],
            speed_max_mps=speed_max_mps,
        )


@dataclass(slots=True)
class _NavState:
    seq: int
    item: MissionItem
    target_n_m: float
    target_e_m: float
    origin_n_m: float
    origin_e_m: float
    arrived_at_s: float | None = None
    started_at_s: float = 0.0
    #: The leg to drive, built once per item (and again if the speed changes).
    drive: DriveTo | None = None


@dataclass(slots=True)
class _Condition:
    seq: int
    item: MissionItem
    started_at_s: float


@dataclass
class MissionExecutor:
    """Steps a mission; call :meth:`start`, then :meth:`update` every control cycle."""

    mission: Mission
    frame: LocalFrame
    config: ExecutorConfig = field(default_factory=ExecutorConfig)
    home_n_m: float = 0.0
    home_e_m: float = 0.0
    speed_mps: float = field(init=False)
    finished: bool = field(init=False, default=False)
    _nav: _NavState | None = field(init=False, default=None)
    #: The do list of the active leg (item numbers), and how far it has run.
    _dos: list[int] = field(init=False, default_factory=list)
    _do_index: int = field(init=False, default=0)
    _condition: _Condition | None = field(init=False, default=None)
    _jumps_done: dict[int, int] = field(init=False, default_factory=dict)
    _events: list[ExecutorEvent] = field(init=False, default_factory=list)

    def __post_init__(self) -> None:
        self.speed_mps = self.config.speed_mps

    # -- public -----------------------------------------------------------------

    @property
    def current_seq(self) -> int:
        """The active nav item's index (0 before the start or when there is none)."""
        return self._nav.seq if self._nav else 0

    def start(self, now: float, pose: Pose2D, seq: int = 1, *, resume: bool = False) -> None:
        """(Re)start at item ``seq`` (1 = the beginning: DO_JUMP counters are reset).

        ``resume`` continues a mission already under way at ``seq``: the DO_JUMP
        counters and the speed are kept even when ``seq`` is 1.
        """
        if seq <= 1 and not resume:
            self._jumps_done.clear()
            self.speed_mps = self.config.speed_mps
        self.finished = False
        self._nav = None
        self._condition = None
        self._dos = []
        self._do_index = 0
        self._advance_from(max(seq, 1), now, pose, pose.n_m, pose.e_m)

    def take_events(self) -> list[ExecutorEvent]:
        events, self._events = self._events, []
        return events

    def update(self, now: float, pose: Pose2D) -> NavDirective:
        """Verify the active item, run due DO items and return what to drive."""
        # Every cycle of a leg: _verify is asked only when it may answer yes (an item not
        # a delay and not reached yet is done only once arrived), and the leg's directive
        # is handed out as directive() would (kept, at the same speed).
        nav = self._nav
        if nav is not None:
            if self._do_index < len(self._dos) or self._condition is not None:
                self._run_do_items(now, pose)
            if (
                nav.arrived_at_s is not None
                or nav.item.command == _NAV_DELAY
                or self._arrived(nav, pose)
            ) and self._verify(nav, now, pose):
                self._complete(nav)
                self._advance_from(nav.seq + 1, now, pose, nav.target_n_m, nav.target_e_m)
            nav = self._nav
            if nav is not None and nav.arrived_at_s is None and nav.item.command != _NAV_DELAY:
                drive = nav.drive
                if drive is not None and drive.speed_mps == self.speed_mps:
                    return drive
        return self.directive(pose)

    def directive(self, pose: Pose2D) -> NavDirective:
        nav = self._nav
        if nav is None:
            return HoldAt(seq=len(self.mission.items), n_m=pose.n_m, e_m=pose.e_m)
        if nav.arrived_at_s is not None or nav.item.command == _NAV_DELAY:
            return HoldAt(seq=nav.seq, n_m=nav.target_n_m, e_m=nav.target_e_m)
        drive = nav.drive
        if drive is None or drive.speed_mps != self.speed_mps:
            nav.drive = drive = self._drive_to(nav)
        return drive

    def _drive_to(self, nav: _NavState) -> DriveTo:
        cmd = nav.item.command
        next_bearing: float | None = None
        stop = True
        if cmd == MavCmd.NAV_WAYPOINT and nav.item.param1 <= 0.0:
            following = self._peek_next_nav(nav.seq + 1)
            if following is not None:
                stop = False
                next_bearing = math.atan2(
                    following[1] - nav.target_e_m, following[0] - nav.target_n_m
                )
        return DriveTo(
            seq=nav.seq,
            origin_n_m=nav.origin_n_m,
            origin_e_m=nav.origin_e_m,
            dest_n_m=nav.target_n_m,
            dest_e_m=nav.target_e_m,
            speed_mps=self.speed_mps,
            accept_radius_m=self._accept_radius(nav.item),
            stop_at_end=stop,
            next_bearing_rad=next_bearing,
        )

    # -- navigation items ---------------------------------------------------------

    def _accept_radius(self, item: MissionItem) -> float:
        if item.command == _NAV_WAYPOINT and item.param2 > 0.0:
            return float(item.param2)
        return self.config.accept_radius_m

    def _target_of(self, item: MissionItem, pose: Pose2D) -> tuple[float, float]:
        if item.command == MavCmd.NAV_RETURN_TO_LAUNCH:
            return self.home_n_m, self.home_e_m
        if item.command == MavCmd.NAV_DELAY:
            return pose.n_m, pose.e_m
        n, e, _ = self.frame.to_ned(item.x, item.y, 0.0)
        return n, e

    def _advance_from(
        self, seq: int, now: float, pose: Pose2D, origin_n: float, origin_e: float
    ) -> None:
        """Find the next nav item at or after ``seq`` (following jumps) and start it."""
        items = self.mission.items
        guard = 0
        dos: list[int] = []
        while seq < len(items):
            guard += 1
            if guard > 10 * len(items) + 100:
                # Only a DO_JUMP loop with no nav item in it can get here.
                self._events.append(
                    ExecutorEvent(kind=ExecutorEvent.SKIPPED, seq=seq, text="jump loop, stopped")
                )
                break
            item = items[seq]
            if item.command == MavCmd.DO_JUMP:
                seq = self._follow_jump(seq, item)
                continue
            if not item.is_nav:
                if seq not in dos:
                    dos.append(seq)
                seq += 1
                continue
            if item.command not in _NAV_SUPPORTED:
                self._events.append(
                    ExecutorEvent(
                        kind=ExecutorEvent.SKIPPED,
                        seq=seq,
                        text=f"Mission: {seq} skipped unsupported command {item.command}",
                    )
                )
                seq += 1
                continue
            target_n, target_e = self._target_of(item, pose)
            self._nav = _NavState(
                seq=seq,
                item=item,
                target_n_m=target_n,
                target_e_m=target_e,
                origin_n_m=origin_n,
                origin_e_m=origin_e,
                started_at_s=now,
            )
            self._dos = dos
            self._do_index = 0
            self._condition = None
            # ArduPilot starts the first do item it passes before the nav item it finds
            # (a DO_SET_HOME there moves the home an RTL item goes to).
            self._run_do_items(now, pose)
            self._nav.target_n_m, self._nav.target_e_m = self._target_of(item, pose)
            self._events.append(
                ExecutorEvent(
                    kind=ExecutorEvent.STARTED, seq=seq, text=f"Mission: {seq} {_type_name(item)}"
                )
            )
            if item.command == MavCmd.NAV_DELAY:
                self._note(seq, f"Delaying {max(int(item.param1), 0)} sec")
            return
        self._nav = None
        self.finished = True
        # The do items passed on the way to the end still run, as ArduPilot starts the
        # first one it passes before it finds there is no nav item left.
        for do_seq in dos:
            if items[do_seq].command not in _CONDITIONS:
                self._run_do_item(do_seq, items[do_seq], now, pose)
        self._dos = []
        self._events.append(
            ExecutorEvent(kind=ExecutorEvent.COMPLETE, seq=len(items), text="Mission Complete")
        )

    def _note(self, seq: int, text: str, *, warning: bool = False) -> None:
        self._events.append(
            ExecutorEvent(kind=ExecutorEvent.NOTE, seq=seq, text=text, warning=warning)
        )

    def _follow_jump(self, seq: int, item: MissionItem) -> int:
        target = int(item.param1)
        repeats = int(item.param2)
        done = self._jumps_done.get(seq, 0)
        if target <= 0 or target >= len(self.mission.items):
            self._events.append(
                ExecutorEvent(
                    kind=ExecutorEvent.SKIPPED, seq=seq, text=f"Mission: {seq} bad jump target"
                )
            )
            return seq + 1
        if repeats < 0 or done < repeats:
            self._jumps_done[seq] = done + 1
            self._events.append(
                ExecutorEvent(
                    kind=ExecutorEvent.JUMP,
                    seq=seq,
                    text=f"Mission: jump to {target}",
                    value=(target,),
                )
            )
            return target
        return seq + 1

    def _peek_next_nav(self, seq: int) -> tuple[float, float] | None:
        """Where the next positional nav item is, following jumps without using them up."""
        items = self.mission.items
        jumps = dict(self._jumps_done)
        for _ in range(len(items) + 1):
            if seq >= len(items):
                return None
            item = items[seq]
            if item.command == MavCmd.DO_JUMP:
                target, repeats = int(item.param1), int(item.param2)
                done = jumps.get(seq, 0)
                if 0 < target < len(items) and (repeats < 0 or done < repeats):
                    jumps[seq] = done + 1
                    seq = target
                else:
                    seq += 1
                continue
            if item.is_nav:
                if item.command == MavCmd.NAV_WAYPOINT:
                    n, e, _ = self.frame.to_ned(item.x, item.y, 0.0)
                    return n, e
                return None
            seq += 1
        return None

    def _verify(self, nav: _NavState, now: float, pose: Pose2D) -> bool:
        item = nav.item
        cmd = item.command
        if cmd == _NAV_DELAY:
            return now - nav.started_at_s >= max(item.param1, 0.0)
        if nav.arrived_at_s is None:
            if not self._arrived(nav, pose):
                return False
            nav.arrived_at_s = now
            if cmd == _NAV_RTL:
                text = "Reached destination"
            else:
                text = f"Reached waypoint #{nav.seq}"
                wait_s = _loiter_seconds(item)
                if wait_s > 0:
                    text += f". Loiter for {wait_s} seconds"
            self._events.append(ExecutorEvent(kind=ExecutorEvent.REACHED, seq=nav.seq, text=text))
        waited = now - nav.arrived_at_s
        if cmd in (_NAV_WAYPOINT, _NAV_LOITER_TIME):
            done = waited >= max(item.param1, 0.0)
            if done and cmd == _NAV_LOITER_TIME:
                self._note(nav.seq, "Finished active loiter", warning=True)
            return done
        # RTL is done on arrival; NAV_LOITER_UNLIM holds for ever.
        return cmd == _NAV_RTL

    def _arrived(self, nav: _NavState, pose: Pose2D) -> bool:
        # Every cycle: _accept_radius written out, and the two distance tests skipped
        # where neither can pass (see below); the answer is the same.
        item = nav.item
        if item.command == _NAV_WAYPOINT and item.param2 > 0.0:
            radius = float(item.param2)
        else:
            radius = self.config.accept_radius_m
        tn, te = nav.target_n_m, nav.target_e_m
        pn, pe = pose.n_m, pose.e_m
        h = self.config.lookahead_m
        # Farther than radius + |h| from the destination along either axis, neither the
        # centre nor the look-ahead point (h from it) is within the radius. The margin is
        # far above the rounding of the look-ahead point's distance (about 1e-16 of the
        # coordinates); a NaN anywhere fails every comparison and takes the full tests.
        dn, de = tn - pn, te - pe
        far = radius + abs(h) + 1e-3 + 1e-12 * (abs(tn) + abs(te))
        if not (dn > far or dn < -far or de > far or de < -far):
            if math.hypot(dn, de) <= radius:
                return True
            # The look-ahead point settles exactly on a stop point even when the centre,
            # h behind it, stays outside a small acceptance radius.
            hn = pn + h * math.cos(pose.yaw_rad)
            he = pe + h * math.sin(pose.yaw_rad)
            if math.hypot(tn - hn, te - he) <= radius:
                return True
        # Passed the finish line through the destination, square to the leg.
        on, oe = nav.origin_n_m, nav.origin_e_m
        dn, de = tn - on, te - oe
        length = math.hypot(dn, de)
        if length < 1e-6:
            return False
        along = ((pn - on) * dn + (pe - oe) * de) / length
        return along >= length

    def _complete(self, nav: _NavState) -> None:
        if nav.item.command == MavCmd.NAV_DELAY:
            # MISSION_ITEM_REACHED only: ArduPilot says nothing when a delay ends.
            self._events.append(ExecutorEvent(kind=ExecutorEvent.REACHED, seq=nav.seq, text=""))

    # -- do and condition items ---------------------------------------------------

    def _run_do_items(self, now: float, pose: Pose2D) -> None:
        """Run the active leg's do list up to the first CONDITION not yet satisfied."""
        items = self.mission.items
        while self._do_index < len(self._dos) or self._condition is not None:
            if self._condition is not None:
                if not self._condition_met(self._condition, now, pose):
                    return
                self._condition = None
                continue
            seq = self._dos[self._do_index]
            self._do_index += 1
            item = items[seq]
            if item.command in _CONDITIONS:
                self._note(seq, f"Mission: {seq} {_type_name(item)}")
                self._condition = _Condition(seq=seq, item=item, started_at_s=now)
            else:
                self._run_do_item(seq, item, now, pose)

    def _condition_met(self, cond: _Condition, now: float, pose: Pose2D) -> bool:
        item = cond.item
        if item.command == MavCmd.CONDITION_DELAY:
            return now - cond.started_at_s >= max(item.param1, 0.0)
        if item.command == MavCmd.CONDITION_DISTANCE and self._nav is not None:
            dist = math.hypot(self._nav.target_n_m - pose.n_m, self._nav.target_e_m - pose.e_m)
            return dist <= max(item.param1, 0.0)
        return True

    def _run_do_item(self, seq: int, item: MissionItem, now: float, pose: Pose2D) -> None:
        cmd = item.command
        if cmd in _CONDITIONS:
            return
        if cmd in _DO_SUPPORTED:
            self._note(seq, f"Mission: {seq} {_type_name(item)}")
        if cmd == MavCmd.DO_CHANGE_SPEED:
            speed = min(item.param2, self.config.speed_max_mps)
            if math.isfinite(speed) and speed > 0.0:
                self.speed_mps = float(speed)
                self._events.append(
                    ExecutorEvent(
                        kind=ExecutorEvent.SPEED,
                        seq=seq,
                        text=f"speed: {speed:.1f} m/s",
                        value=(float(speed),),
                    )
                )
            return
        if cmd == MavCmd.DO_SET_HOME:
            if item.param1 == 1.0:
                n, e = pose.n_m, pose.e_m
            else:
                n, e, _ = self.frame.to_ned(item.x, item.y, 0.0)
            self.home_n_m, self.home_e_m = n, e
            self._events.append(
                ExecutorEvent(kind=ExecutorEvent.HOME, seq=seq, text="", value=(n, e))
            )
            return
        self._events.append(
            ExecutorEvent(
                kind=ExecutorEvent.SKIPPED,
                seq=seq,
                text=f"Mission: {seq} skipped unsupported command {cmd}",
            )
        )


_NAV_SUPPORTED = frozenset(
    {
        MavCmd.NAV_WAYPOINT,
        MavCmd.NAV_LOITER_UNLIM,
        MavCmd.NAV_LOITER_TIME,
        MavCmd.NAV_RETURN_TO_LAUNCH,
        MavCmd.NAV_DELAY,
    }
)
_CONDITIONS = frozenset({MavCmd.CONDITION_DELAY, MavCmd.CONDITION_DISTANCE})
_DO_SUPPORTED = frozenset({MavCmd.DO_CHANGE_SPEED, MavCmd.DO_SET_HOME})

#: ``AP_Mission::Mission_Command::type()``: the name ArduPilot gives an item in
#: "Mission: N <name>".
_TYPE_NAMES: dict[int, str] = {
    MavCmd.NAV_WAYPOINT: "WP",
    MavCmd.NAV_RETURN_TO_LAUNCH: "RTL",
    MavCmd.NAV_LOITER_UNLIM: "LoitUnlim",
    MavCmd.NAV_LOITER_TIME: "LoitTime",
    MavCmd.NAV_LOITER_TURNS: "LoitTurns",
    MavCmd.NAV_DELAY: "Delay",
    MavCmd.CONDITION_DELAY: "CondDelay",
    MavCmd.CONDITION_DISTANCE: "CondDist",
    MavCmd.CONDITION_YAW: "CondYaw",
    MavCmd.DO_CHANGE_SPEED: "ChangeSpeed",
    MavCmd.DO_SET_HOME: "SetHome",
    MavCmd.DO_SET_RELAY: "SetRelay",
    MavCmd.DO_SET_SERVO: "SetServo",
    MavCmd.DO_JUMP: "Jump",
}


def _type_name(item: MissionItem) -> str:
    return _TYPE_NAMES.get(int(item.command), "?")


def _loiter_seconds(item: MissionItem) -> int:
    """ArduPilot's loiter_duration: param1 as whole seconds, for the items that wait."""
    if item.command not in (MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_TIME):
        return 0
    p1 = item.param1
    return int(p1) if math.isfinite(p1) and p1 > 0 else 0
