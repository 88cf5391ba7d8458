"""Who sent a frame to a service, so that its replies go back to the sender."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Peer:
    """A sender: replies go on ``link``, addressed to ``system``/``component``."""

    link: str
    system: int
    component: int
