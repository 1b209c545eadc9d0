"""Online classification: link-side contact episodes as they open and close, and each alarm's kind.

The batch rule (`jtfdi.detection.classification.classify`) reads the two sides over
whole episodes. Online, an alarm must be raised when it happens, so the rule
is decided at the first sample of each side's alarm with what is known then
(the physics of `jtfdi.detection.link`: an actuator fault shows on the rotor
side only, a contact on the link side only, a bias `b` of the measured
`tau_J_i` on both, as `+b` on the rotor side and `-b` on the link side):

- a link episode opens while no rotor episode is active: `"contact"`;
- a rotor event on joint i: `"torque_sensor"` if a link episode is open in
  which joint i is significant with the sign opposite to the event's
  amplitude, else `"actuator"`;
- a link episode that opens while a rotor event of joint i is active, with
  joint i significant and of opposite sign: `"torque_sensor"`.

An alarm may be revised once the other side speaks (`Alarm.revises`): a
contact alarm becomes a torque-sensor alarm when the rotor side then fires
on its joint with the opposite sign. The batch classification stays the
reference for a log (`jtfdi.diagnose` on the flight recorder's log).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..detection.events import FaultEvent
from ..detection.hysteresis import Hysteresis
from ..detection.link.contacts import Contact


@dataclass(frozen=True)
class Alarm:
    """Something the monitor raised, at the sample it was decided.

    Attributes:
        t: sample time the alarm was raised at [s].
        kind: `"contact"`, `"actuator"` or `"torque_sensor"`.
        side: the side that fired at this sample: `"link"` or `"rotor"`.
        joint: 0-based joint: the rotor event's joint, or for a contact the last joint
            significant at this sample (the touched link is the one it moves or a later one).
        joint_name: its name.
        joints: every joint significant on the firing side at this sample.
        started: when the firing side's alarm began [s] (the link episode's first sample, or
            the rotor event's time).
        revises: index (in the monitor's `alarms`) of the earlier alarm this one revises, or None.
        message: one line with the numbers.
    """

    t: float
    kind: str
    side: str
    joint: int | None
    joint_name: str | None
    joints: tuple[int, ...]
    started: float
    revises: int | None = None
    message: str = ""

    def __str__(self) -> str:
        return self.message


class ContactTracker:
    """Streaming form of `find_contacts` on one alarm rule: the same episodes, peaks and localisation.

    The episodes are `hysteresis.Hysteresis`'s, the one rule `find_contacts` runs too.

    Args:
        joint_names: (n,) joint names.
        hold: an episode closes after `hold` seconds without alarm [s] (as `find_contacts`).
    """

    def __init__(self, joint_names: tuple[str, ...], hold: float = 0.1) -> None:
        self.joint_names = tuple(joint_names)
        self.hold = float(hold)
        self._rule = Hysteresis(self.hold)
        self.reset()

    @property
    def is_open(self) -> bool:
        """Whether an episode is open."""
        return self._rule.is_open

    @property
    def start(self) -> float:
        """First alarm of the open episode [s] (NaN when none is)."""
        return self._rule.start

    @property
    def last(self) -> float:
        """Latest alarm of the open episode [s]."""
        return self._rule.last

    def reset(self) -> None:
        """Forget any open episode."""
        self._rule.reset()
        self._latest = -math.inf
        self._clear_peak()

    def _clear_peak(self) -> None:
        self._peak = -math.inf
        self._peak_t = math.nan
        self._peak_x = np.zeros(len(self.joint_names))
        self._peak_ratio = np.zeros(len(self.joint_names))

    def _contact(self, start: float, end: float, closed: bool) -> Contact:
        sig = tuple(int(j) for j in np.flatnonzero(self._peak_ratio > 1))
        joint = sig[-1] if sig else None
        out = Contact(
            start=start,
            end=end,
            closed=closed,
            peak_time=self._peak_t,
            strength=float(self._peak),
            peak=self._peak_x.copy(),
            significant=sig,
            joint=joint,
            joint_name=self.joint_names[joint] if joint is not None else None,
        )
        self._clear_peak()
        return out

    def update(
        self, t: float, corrected: np.ndarray, ratio: np.ndarray, alarm: bool
    ) -> tuple[bool, Contact | None]:
        """Take one sample; return `(opened, closed)`: whether an episode opened here, the one that closed.

        Args:
            t: sample time [s].
            corrected: (n,) `r - b` [N m].
            ratio: (n,) `|r_i - b_i| / threshold_i` (0 where not tested) [-].
            alarm: whether this sample alarms.
        """
        start, last = self._rule.start, self._rule.last
        opened, ended = self._rule.update(t, alarm)
        closed = self._contact(start, last, True) if ended else None
        self._latest = t
        if alarm:
            top = float(ratio.max())
            if top > self._peak:  # the first of equal maxima, as numpy's argmax
                self._peak, self._peak_t = top, t
                self._peak_x[...] = corrected
                self._peak_ratio[...] = ratio
        return opened, closed

    def finish(self) -> Contact | None:
        """Close the open episode at the end of the stream, if any.

        Its `closed` is whether the hold had passed by the last sample, as `find_contacts`
        says at the end of a log (False but for `hold = 0`).
        """
        if not self._rule.is_open:
            return None
        out = self._contact(self._rule.start, self._rule.last, self._rule.ended(self._latest))
        self._rule.reset()
        return out


def rotor_alarm_kind(event: FaultEvent, link_open: bool, corrected: np.ndarray, ratio: np.ndarray) -> str:
    """`"torque_sensor"` or `"actuator"` for a rotor event, from the link side at its sample (module rule)."""
    i = event.joint
    if link_open and ratio[i] > 1 and corrected[i] * event.amplitude < 0:
        return "torque_sensor"
    return "actuator"
