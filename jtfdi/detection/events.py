"""Signatures and fault events: eq. (27), when an event opens, and how its amplitude window runs.

One rule, used by the streaming `Detector` (`EventTracker`, sample by sample)
and by the batch `diagnose` (`events_from_arrays`, whole arrays):

- an event of joint i opens at the first sample with `r_i = 1` (eq. 27);
- its amplitude estimate `f_i ~ J_i k L_i q_tilde_i` (ERRATA 5) is averaged
  over a window that opens once the residual has settled (`settling_time`
  after the event) and closes at the first settled sample where the estimate
  leaves the first settled one by more than twice `amplitude_error` (both lie
  within it of a constant fault: the fault changed or ended) or where a lower
  joint's `h` fires (another fault took over): `window_breaks`;
- events belong to an episode, which lasts while some `h` has fired within the
  last `hold` seconds (the slowest settling time). Isolation is the lowest joint
  whose signature fired in the episode. By eqs. (24)-(26) a fault on joint j
  never moves the residuals of the joints before j (rows `i < j` of the error
  dynamics do not contain `f_j`), so with thresholds that hold, `h_i` of an
  `i < j` cannot fire; a residual of a later joint can cross first, as `f_j`
  leaks into `s_i` through `T_ij` (with `N_i = 1` and parallel axes,
  `s_i ~ -s_j`). When a lower joint fires later in the same episode, its event
  `supersedes` the earlier one and the episode's isolated joint is revised.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .thresholds import ThresholdConstants


@dataclass(frozen=True)
class FaultEvent:
    """A fault isolated to one joint: the first sample at which its signature r_i = 1.

    Attributes:
        joint: 0-based index of the faulty joint.
        joint_name: its name.
        t: time of the first sample with r_i = 1 [s].
        amplitude: fault estimate f_i ~ J_i k L_i q_tilde_i over the settled samples
            seen so far (ERRATA section 5) [N m]; from the latest sample while not settled.
        amplitude_std: sample standard deviation of that estimate over the window [N m]
            (NaN with fewer than two settled samples).
        amplitude_bound: bound of the estimate's error once settled, for the lowest-index
            faulty joint, `ThresholdConstants.amplitude_error` [N m].
        settled: whether the window after the settling time holds any sample.
        samples: number of samples in the estimate.
    """

    joint: int
    joint_name: str
    t: float
    amplitude: float
    amplitude_std: float
    amplitude_bound: float
    settled: bool
    samples: int
    supersedes: tuple[int, ...] = ()


@dataclass(frozen=True)
class Episode:
    """Events close in time, isolated to the lowest joint that fired (the module's rule).

    Attributes:
        t_start: time of its first event [s].
        t_end: last time some `h` fired while it was open [s].
        joint: 0-based index of the isolated joint (the lowest that fired).
        joint_name: its name.
        first_joint: the joint of the first event; differs from `joint` when revised.
        joints: joints of its events, in time order.
    """

    t_start: float
    t_end: float
    joint: int
    joint_name: str
    first_joint: int
    joints: tuple[int, ...]

    @property
    def revised(self) -> bool:
        """Whether a lower joint fired after the first event and took the isolation."""
        return self.joint != self.first_joint


def signature(h: np.ndarray) -> np.ndarray:
    """r_i = h_i AND NOT h_j for all j < i, eq. (27); works on (n,) or (T, n) arrays."""
    h = np.asarray(h, dtype=bool)
    before = np.cumsum(h, axis=-1) - h
    return h & (before == 0)


def settling_time(k: float, L: float, tol: float = 1e-3) -> float:
    """Time after which the step response of eq. (23) is within `tol` of its final value [s].

    The residual's poles are -k and -L; with `m = min(k, L)` the slowest mode
    decays as e^{-m t}, with a factor (1 + m t) when k = L.
    """
    m = min(k, L)
    t = -math.log(tol) / m
    for _ in range(50):  # fixed point of (1 + m t) e^{-m t} = tol, conservative for k != L
        t = (math.log(1.0 + m * t) - math.log(tol)) / m
    return t


def amplitude_estimate(constants: ThresholdConstants, joint: int, q_tilde: np.ndarray | float) -> np.ndarray:
    """`J_i k L_i q_tilde_i`, the fault estimate of ERRATA section 5 [N m] (scalar or array)."""
    c = constants
    return c.J[joint] * c.k * c.L[joint] * np.asarray(q_tilde, dtype=float)


def window_breaks(
    estimate: np.ndarray | float, first: np.ndarray | float, bound: float, lower_fired: Any
) -> np.ndarray:
    """Whether a settled sample closes an event's amplitude window (the module's rule).

    Args:
        estimate: amplitude estimate of the sample(s) [N m].
        first: the first settled estimate of the window [N m].
        bound: `amplitude_error` of the joint [N m].
        lower_fired: whether some lower joint's `h` fires at the sample(s).
    """
    return (np.abs(np.asarray(estimate) - first) > 2.0 * bound) | np.asarray(lower_fired, dtype=bool)


@dataclass
class _Window:
    joint: int
    t: float
    window: list[float] = field(default_factory=list)
    latest: float = math.nan
    closed: bool = False
    first: float | None = None


class EventTracker:
    """Events of a streaming detector, sample by sample (the module's rule).

    Args:
        joint_names: (n,) joint names.
        constants: the threshold constants (gains, J, amplitude error bounds).
    """

    def __init__(self, joint_names: tuple[str, ...], constants: Any) -> None:
        self.joint_names = joint_names
        self.constants = constants
        self._settle = [settling_time(constants.k, float(Li)) for Li in constants.L]
        self.hold = max(self._settle)
        self._open: dict[int, _Window] = {}
        self._supersedes: dict[int, tuple[int, ...]] = {}
        self._episodes: list[list] = []  # [t_start, t_end, isolated, first, joints]

    def __bool__(self) -> bool:
        return bool(self._open)

    def fired(self, t: float) -> None:
        """Note that some h fired at `t` (keeps the current episode open)."""
        if self._episodes and t - self._episodes[-1][1] <= self.hold:
            self._episodes[-1][1] = t

    def update(self, t: float, r: np.ndarray, h: np.ndarray, q_tilde: np.ndarray) -> tuple[FaultEvent, ...]:
        """Open events where r_i fires first; average the amplitudes of the open windows.

        Returns:
            The events opened at this sample.
        """
        new = []
        for idx in np.flatnonzero(r).tolist():
            if idx not in self._open:
                self._open[idx] = _Window(joint=idx, t=t)
                new.append(idx)
                self._join_episode(idx, t)
        c = self.constants
        for i, ev in self._open.items():
            if ev.closed:
                continue
            estimate = float(amplitude_estimate(c, i, q_tilde[i]))
            if t - ev.t >= self._settle[i]:
                if ev.first is None:
                    ev.first = estimate
                if window_breaks(estimate, ev.first, float(c.amplitude_error[i]), bool(h[:i].any())):
                    ev.closed = True
                    continue
                ev.window.append(estimate)
            ev.latest = estimate
        return tuple(self._event(self._open[i]) for i in new)

    def _join_episode(self, joint: int, t: float) -> None:
        ep = self._episodes[-1] if self._episodes else None
        if ep is not None and t - ep[1] <= self.hold:
            if joint < ep[2]:
                self._supersedes[joint] = (ep[2],)
                ep[2] = joint
            ep[4].append(joint)
            ep[1] = t
        else:
            self._episodes.append([t, t, joint, joint, [joint]])

    @property
    def episodes(self) -> list[Episode]:
        """Episodes so far, in time order."""
        return [
            Episode(
                t_start=e[0],
                t_end=e[1],
                joint=e[2],
                joint_name=self.joint_names[e[2]],
                first_joint=e[3],
                joints=tuple(e[4]),
            )
            for e in self._episodes
        ]

    def _event(self, ev: _Window) -> FaultEvent:
        c = self.constants
        i = ev.joint
        settled = len(ev.window) > 0
        amp = float(np.mean(ev.window)) if settled else ev.latest
        std = float(np.std(ev.window, ddof=1)) if len(ev.window) > 1 else math.nan
        return FaultEvent(
            joint=i,
            joint_name=self.joint_names[i],
            t=ev.t,
            amplitude=amp,
            amplitude_std=std,
            amplitude_bound=float(c.amplitude_error[i]),
            settled=settled,
            samples=len(ev.window) if settled else 1,
            supersedes=self._supersedes.get(i, ()),
        )

    @property
    def events(self) -> list[FaultEvent]:
        """Events so far, in time order, with current amplitude estimates."""
        return sorted((self._event(ev) for ev in self._open.values()), key=lambda e: (e.t, e.joint))


def episodes_from_arrays(
    joint_names: tuple[str, ...], hold: float, t: np.ndarray, h: np.ndarray, events: tuple[FaultEvent, ...]
) -> tuple[tuple[FaultEvent, ...], tuple[Episode, ...]]:
    """The episodes of a run's events and the events with their `supersedes` (the module's rule).

    The samples where some `h` fires form chains whose consecutive times differ by at
    most `hold`; the events of one chain form one episode (as `EventTracker` builds them).
    """
    fired_t = t[h.any(axis=1)]
    chain = np.concatenate(([0], np.cumsum(np.diff(fired_t) > hold))) if fired_t.size else np.zeros(0, int)
    out_events = []
    episodes: list[list] = []
    current = -1
    for ev in events:  # in time order
        c = int(chain[np.searchsorted(fired_t, ev.t)])
        if episodes and c == current:
            ep = episodes[-1]
            sup: tuple[int, ...] = ()
            if ev.joint < ep[2]:
                sup = (ep[2],)
                ep[2] = ev.joint
            ep[4].append(ev.joint)
            out_events.append(dataclasses.replace(ev, supersedes=sup) if sup else ev)
        else:
            end = float(fired_t[chain == c][-1])
            episodes.append([ev.t, end, ev.joint, ev.joint, [ev.joint]])
            current = c
            out_events.append(ev)
    return tuple(out_events), tuple(
        Episode(
            t_start=e[0],
            t_end=e[1],
            joint=e[2],
            joint_name=joint_names[e[2]],
            first_joint=e[3],
            joints=tuple(e[4]),
        )
        for e in episodes
    )


def events_from_arrays(
    joint_names: tuple[str, ...],
    constants: ThresholdConstants,
    t: np.ndarray,
    r: np.ndarray,
    h: np.ndarray,
    q_tilde: np.ndarray,
) -> tuple[FaultEvent, ...]:
    """Events of a whole run from its (T, n) signatures, h and residuals (the module's rule).

    The same events, amplitudes and windows as `EventTracker` fed sample by sample.
    """
    c = constants
    out = []
    for i in range(len(joint_names)):
        hits = np.flatnonzero(r[:, i])
        if not hits.size:
            continue
        j = int(hits[0])
        est = amplitude_estimate(c, i, q_tilde[:, i])
        after = t[j:] - t[j] >= settling_time(c.k, float(c.L[i]))
        first = est[j + int(np.argmax(after))] if after.any() else 0.0
        stop_at = after & window_breaks(est[j:], first, float(c.amplitude_error[i]), h[j:, :i].any(axis=1))
        end = j + int(np.argmax(stop_at)) if stop_at.any() else t.size
        window = est[j:end][after[: end - j]]
        latest = float(est[end - 1])
        settled = window.size > 0
        out.append(
            FaultEvent(
                joint=i,
                joint_name=joint_names[i],
                t=float(t[j]),
                amplitude=float(np.mean(window)) if settled else latest,
                amplitude_std=float(np.std(window, ddof=1)) if window.size > 1 else math.nan,
                amplitude_bound=float(c.amplitude_error[i]),
                settled=settled,
                samples=int(window.size) if settled else 1,
            )
        )
    return tuple(sorted(out, key=lambda e: (e.t, e.joint)))
