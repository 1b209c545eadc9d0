"""The one hysteresis of an alarm's episodes: the link side's contacts, batch and live.

Beside `masks` at the bottom of the wing (it imports nothing of it): `Hysteresis` decides
sample by sample when an episode opens and ends (the live `ContactTracker`), and
`episodes` runs the same object over a whole alarm (`find_contacts`).
"""

from __future__ import annotations

import math

import numpy as np


class Hysteresis:
    """The one episode rule of an alarm: it opens at an alarm and closes after `hold` seconds without one.

    An alarm less than `hold` seconds after the episode's last alarm extends it; once the
    alarm has been off for `hold` seconds or more the episode has ended (so an alarm
    exactly `hold` after the last one starts the next episode). Streaming (`update`, one
    sample at a time: the live `ContactTracker`); `episodes` runs the same object over a
    whole alarm (the batch `find_contacts`), so batch and live give the same episodes
    (tests/live/test_monitor.py). (The rotor side's episodes of events are a different
    rule, in `events.py` and its compiled kernel: events within `hold` of each other,
    `hold` included, form one episode.)

    Args:
        hold: the time without alarm that ends an episode [s] (>= 0).

    Attributes:
        is_open: whether an episode is open.
        start: its first alarm [s] (NaN when none is open).
        last: its latest alarm [s].
    """

    def __init__(self, hold: float) -> None:
        self.hold = float(hold)
        self.reset()

    def reset(self) -> None:
        """Forget any open episode."""
        self.is_open = False
        self.start = math.nan
        self.last = -math.inf

    def ended(self, t: float) -> bool:
        """Whether the open episode has been without alarm for `hold` seconds at time `t` [s]."""
        return self.is_open and t - self.last >= self.hold

    def update(self, t: float, alarm: bool) -> tuple[bool, bool]:
        """Take one sample: `(opened, ended)`, whether an episode opened at it, and whether one ended.

        `ended`: the episode open before this sample ended first (it ran from `start` to
        `last` as they were before the call).
        """
        ended = self.ended(t)
        if ended:
            self.is_open = False
        opened = bool(alarm) and not self.is_open
        if opened:
            self.is_open, self.start = True, t
        if alarm:
            self.last = t
        return opened, ended


def episodes(t: np.ndarray, alarm: np.ndarray, hold: float) -> list[tuple[int, int, bool]]:
    """`Hysteresis` over a whole alarm: `(first, last, closed)` sample indices of its episodes.

    `last` is an episode's last alarm sample; `closed` is False when the log ends before
    the hold has passed (`t[-1] - t[last] < hold`).

    Args:
        t: (T,) sample times [s], increasing.
        alarm: (T,) bool.
        hold: the time without alarm that ends an episode [s].
    """
    t = np.asarray(t, dtype=float)
    idx = np.flatnonzero(np.asarray(alarm, dtype=bool))
    rule = Hysteresis(hold)
    out = []
    first = last = -1
    for k in idx.tolist():  # the rule changes state at alarm samples only
        opened, ended = rule.update(float(t[k]), True)
        if ended:
            out.append((first, last, True))
        if opened:
            first = k
        last = k
    if rule.is_open:
        out.append((first, last, rule.ended(float(t[-1]))))
    return out
