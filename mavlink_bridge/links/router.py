"""MAVLink routing between channels, as ArduPilot's ``MAVLink_routing.cpp``.

:meth:`Router.route` tells, for each decoded frame, whether the services should see it
and on which other channels to resend it unchanged; routes are learnt from every frame
and :meth:`Router.forget` drops a channel's. Pure: no I/O, no clock. The rules are in
docs/architecture.md (the router).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Iterable
from dataclasses import dataclass

from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import Message

__all__ = ["MAX_ROUTES", "Router", "RouterStats"]

MAX_ROUTES = 256
"""Routes kept (system, component, channel); ArduPilot keeps 20."""


@dataclass(frozen=True, slots=True, kw_only=True)
class RouterStats:
    """Counters since the router was made (a snapshot).

    ``frames``: frames routed. ``for_us``: of those, for the services. ``forwarded``:
    frames sent on at least one channel; ``copies``: channel sends in all.
    ``dropped_loops``: our own frames looped back. ``unroutable``: addressed to someone
    never heard. ``no_raw``: to forward, but without raw bytes. ``invalid``: from
    system 0 or with a target id outside 0...255. ``routes``: routes known now;
    ``routes_evicted``: routes forgotten to stay within ``max_routes``.
    """

    frames: int
    for_us: int
    forwarded: int
    copies: int
    dropped_loops: int
    unroutable: int
    no_raw: int
    invalid: int
    routes: int
    routes_evicted: int


def _target(message: Message, field: str) -> int | None:
    value = getattr(message, field, None)
    return value if isinstance(value, int) and not isinstance(value, bool) else None


class Router:
    """Learns where each (system, component) is and forwards frames (docs/architecture.md,
    the router).

    ``system_id``/``component_id`` are ours. ``always_forward``: channels that get every
    broadcast even before anything was heard on them.
    """

    def __init__(
        self,
        system_id: int,
        component_id: int,
        *,
        always_forward: Iterable[str] = (),
        max_routes: int = MAX_ROUTES,
    ) -> None:
        if not isinstance(system_id, int) or not 1 <= system_id <= 255:
            raise ValueError(f"system_id must be 1…255, not {system_id!r}")
        if not isinstance(component_id, int) or not 1 <= component_id <= 255:
            raise ValueError(f"component_id must be 1…255, not {component_id!r}")
        if not isinstance(max_routes, int) or max_routes < 1:
            raise ValueError(f"max_routes must be a positive integer, not {max_routes!r}")
        self._system_id = system_id
        self._component_id = component_id
        self._always_forward: set[str] = set(always_forward)
        self._max_routes = max_routes
        # (system, component, channel), least recently heard first.
        self._routes: OrderedDict[tuple[int, int, str], None] = OrderedDict()
        self._frames = 0
        self._for_us = 0
        self._forwarded = 0
        self._copies = 0
        self._dropped_loops = 0
        self._unroutable = 0
        self._no_raw = 0
        self._invalid = 0
        self._routes_evicted = 0

    @property
    def stats(self) -> RouterStats:
        return RouterStats(
            frames=self._frames,
            for_us=self._for_us,
            forwarded=self._forwarded,
            copies=self._copies,
            dropped_loops=self._dropped_loops,
            unroutable=self._unroutable,
            no_raw=self._no_raw,
            invalid=self._invalid,
            routes=len(self._routes),
            routes_evicted=self._routes_evicted,
        )

    def set_always_forward(self, channel: str, enabled: bool = True) -> None:
        """Mark (or unmark) a channel to get every broadcast; :meth:`forget` keeps marks."""
        if enabled:
            self._always_forward.add(channel)
        else:
            self._always_forward.discard(channel)

    def channels_of(self, system: int, component: int | None = None) -> frozenset[str]:
        """Channels where ``system`` (and ``component``, unless None) was heard."""
        return frozenset(
            channel
            for s, c, channel in self._routes
            if s == system and (component is None or c == component)
        )

    def forget(self, channel: str) -> None:
        """The channel is gone: drop every route learned on it."""
        for key in [key for key in self._routes if key[2] == channel]:
            del self._routes[key]

    def route(self, frame: Frame, channel: str) -> tuple[bool, list[str]]:
        """(for_us, the channels to forward ``frame.raw`` to, sorted), and learn its route."""
        self._frames += 1
        source = (frame.src_system, frame.src_component)
        if source == (self._system_id, self._component_id):
            self._dropped_loops += 1
            return False, []
        target_system = _target(frame.message, "target_system")
        target_component = _target(frame.message, "target_component")
        if frame.src_system == 0 or any(
            t is not None and not 0 <= t <= 255 for t in (target_system, target_component)
        ):
            self._invalid += 1
            return False, []
        self._learn(frame.src_system, frame.src_component, channel)

        if target_system is None or target_system == 0:
            for_us = target_component in (None, 0, self._component_id)
            out = self._broadcast_channels(source, channel)
        else:
            for_us = target_system == self._system_id and target_component in (
                None,
                0,
                self._component_id,
            )
            out = self._targeted_channels(target_system, target_component, channel)

        if for_us:
            self._for_us += 1
        if out and not frame.raw:
            self._no_raw += 1
            out = []
        if out:
            self._forwarded += 1
            self._copies += len(out)
        return for_us, out

    def _learn(self, system: int, component: int, channel: str) -> None:
        key = (system, component, channel)
        if key in self._routes:
            self._routes.move_to_end(key)
            return
        if len(self._routes) >= self._max_routes:
            self._routes.popitem(last=False)
            self._routes_evicted += 1
        self._routes[key] = None

    def _broadcast_channels(self, source: tuple[int, int], incoming: str) -> list[str]:
        heard = {channel for _, _, channel in self._routes} | self._always_forward
        sender = self.channels_of(*source)
        return sorted(heard - sender - {incoming})

    def _targeted_channels(self, system: int, component: int | None, incoming: str) -> list[str]:
        ours = system == self._system_id
        if ours and component == self._component_id:
            return []  # only for us
        whole_system = component is None or component == 0
        # Our own (system, component) is never learned: loops are dropped first.
        found = self.channels_of(system, None if whole_system else component)
        if not found and not whole_system and not ours:
            found = self.channels_of(system)
        if not found and not (ours and whole_system):
            self._unroutable += 1  # nobody with that address was ever heard
        return sorted(found - {incoming})
