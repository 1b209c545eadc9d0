"""Status of each side of the monitor, with the levels of ROS diagnostics: OK, WARN, ERROR, STALE."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass


class Level(enum.IntEnum):
    """Levels of `diagnostic_msgs/DiagnosticStatus` (same numbers): OK 0, WARN 1, ERROR 2, STALE 3."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


@dataclass(frozen=True)
class SideStatus:
    """The state of one side (`"rotor"` or `"link"`) of a `Monitor` at one moment.

    Attributes:
        side: `"rotor"` or `"link"`.
        level: OK (running, nothing active), WARN (not testing yet: start-up, settling,
            a restart after a gap or an absurd sample), ERROR (an alarm is active),
            STALE (no sample for longer than `stale_after`).
        message: one line saying why.
        t: time of the latest sample [s] (NaN before the first).
        age: wall-clock time since the latest sample arrived [s] (inf before the first).
    """

    side: str
    level: Level
    message: str
    t: float = math.nan
    age: float = math.inf

    def __str__(self) -> str:
        return f"{self.side}: {self.level.name} {self.message}"


def side_status(
    side: str, *, active: str | None, warming: str | None, t: float, age: float, stale_after: float
) -> SideStatus:
    """The level of a side from what it reports: staleness first, then an alarm, then start-up.

    Args:
        side: the side's name.
        active: a description of the active alarm, or None.
        warming: why the side does not test yet, or None.
        t: latest sample time [s].
        age: wall-clock seconds since it arrived [s].
        stale_after: age beyond which the side is STALE [s].
    """
    if not age <= stale_after:
        since = "no sample yet" if math.isinf(age) else f"no sample for {age:.3g} s"
        return SideStatus(side, Level.STALE, since, t, age)
    if active is not None:
        return SideStatus(side, Level.ERROR, active, t, age)
    if warming is not None:
        return SideStatus(side, Level.WARN, warming, t, age)
    return SideStatus(side, Level.OK, "running, nothing active", t, age)
