"""Whether the robot is upright, when the robot can tell at all.

A robot without an IMU cannot measure its torso tilt: it publishes
`RobotStatus.torso_tilt` = NaN (proto/README.md), and its `upright` flag then
means nothing. Every reader goes through these helpers so that "unknown"
never reads as "fallen" (NaN) or as "stayed upright" (a made-up 0).
"""

from __future__ import annotations

import math
from typing import Iterable


def tilt_known(tilt: float) -> bool:
    return isinstance(tilt, (int, float)) and math.isfinite(tilt)


def upright_of(status) -> bool | None:
    """True / False from a RobotStatus, None when the robot reports no tilt."""
    if status is None or not tilt_known(status.torso_tilt):
        return None
    return bool(status.upright)


def all_upright(verdicts: Iterable[bool | None]) -> bool | None:
    """False if any verdict is False, None if none is known, else True."""
    known = [v for v in verdicts if v is not None]
    if not known:
        return None
    return all(known)


def upright_word(verdict: bool | None, yes: str = "upright", no: str = "FELL",
                 unknown: str = "upright unknown (the robot reports no torso tilt)") -> str:
    return unknown if verdict is None else (yes if verdict else no)
