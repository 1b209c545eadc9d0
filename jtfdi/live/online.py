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

    Args:
        joint_names: (n,) joint names.
        hold: an episode closes after `hold` seconds without alarm [s] (as `find_contacts`).
    """

    def __init__(self, joint_names: tuple[str, ...], hold: float = 0.1) -> None:
        self.joint_names = tuple(joint_names)
        self.hold = float(hold)
        self.reset()

    def reset(self) -> None:
        """Forget any open episode."""
        self.is_open = False
        self.start = math.nan
        self.last = -math.inf
        self._peak = -math.inf
        self._peak_t = math.nan
        self._peak_x = np.zeros(len(self.joint_names))
        self._peak_ratio = np.zeros(len(self.joint_names))

    def _close(self, closed: bool) -> Contact:
        sig = tuple(int(j) for j in np.flatnonzero(self._peak_ratio > 1))
        joint = sig[-1] if sig else None
        out = Contact(
            start=self.start,
            end=self.last,
            closed=closed,
            peak_time=self._peak_t,
            strength=float(self._peak),
            peak=self._peak_x.copy(),
            significant=sig,
            joint=joint,
            joint_name=self.joint_names[joint] if joint is not None else None,
        )
        self.reset()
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
        closed = None
        if self.is_open and t - self.last >= self.hold:
            closed = self._close(True)
        opened = False
        if alarm:
            if not self.is_open:
                self.is_open, self.start, opened = True, t, True
            self.last = t
            top = float(ratio.max())
            if top > self._peak:  # the first of equal maxima, as numpy's argmax
                self._peak, self._peak_t = top, t
                self._peak_x[...] = corrected
                self._peak_ratio[...] = ratio
        return opened, closed

    def finish(self) -> Contact | None:
        """Close the open episode at the end of the stream (`closed=False`), if any."""
        return self._close(False) if self.is_open else None


def rotor_alarm_kind(event: FaultEvent, link_open: bool, corrected: np.ndarray, ratio: np.ndarray) -> str:
    """`"torque_sensor"` or `"actuator"` for a rotor event, from the link side at its sample (module rule)."""
    i = event.joint
    if link_open and ratio[i] > 1 and corrected[i] * event.amplitude < 0:
        return "torque_sensor"
    return "actuator"
