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
  last `hold` seconds (the slowest settling time); an episode holds at most one
  event per joint, and the next episode starts afresh (a joint that faults again
  later gets a new event). Isolation is the lowest joint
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
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # an annotation only: events sit below the rotor side
    from .rotor.thresholds import ThresholdConstants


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
        supersedes: joints of earlier events of the same episode whose isolation this revises.
        certified: the joint's guaranteed threshold was crossed too while the event was open
            (always True without a calibration, where the thresholds are the guaranteed ones).
        kind: what caused it, as `diagnose` classifies it with the link side: `"actuator"`
            (the default, and all the rotor side alone can say), `"torque_sensor"` or
            `"actuator_or_torque_sensor"` (the link side could not have seen a sensor bias of
            this size; `jtfdi.detection.classification`).
        evidence: the numbers behind `kind`, one line (empty without the link side).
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
    certified: bool = True
    kind: str = "actuator"
    evidence: str = ""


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


#: Rows of `EventTracker.state`, one column per joint.
OPEN, T_OPEN, FIRST, MEAN, M2, COUNT, CLOSED, LATEST, CERTIFIED = range(9)
STATE_ROWS = 9


class EventTracker:
    """Events of a streaming detector, sample by sample (the module's rule).

    The state is one (9, n) array (`state`, rows `OPEN .. CERTIFIED`): whether joint i has
    an event, its time, the first settled estimate (NaN until settled), the running
    mean and sum of squared deviations of the estimates in the window (Welford's
    update, so nothing grows with the window), their count, whether the window closed,
    the latest estimate, and whether the guaranteed threshold was crossed. `chain_end`
    holds the last time some h fired in the current episode. The compiled update of the
    streaming detector writes the same arrays.

    Args:
        joint_names: (n,) joint names.
        constants: the threshold constants (gains, J, amplitude error bounds).
        state: (9, n) array to keep the state in (default: a new one).
        chain_end: (1,) array for the episode's last firing time (default: a new one).
    """

    def __init__(
        self,
        joint_names: tuple[str, ...],
        constants: Any,
        state: np.ndarray | None = None,
        chain_end: np.ndarray | None = None,
    ) -> None:
        n = len(joint_names)
        self.joint_names = joint_names
        self.state = np.zeros((STATE_ROWS, n)) if state is None else state
        self.state[:] = 0.0
        self.state[FIRST] = math.nan
        self.chain_end = np.full(1, -math.inf) if chain_end is None else chain_end
        self.chain_end[0] = -math.inf
        self.constants = constants
        self._supersedes: dict[int, tuple[int, ...]] = {}
        self._episodes: list[list] = []  # [t_start, t_end, isolated, first, joints]
        self._history: list[FaultEvent] = []  # events of the episodes before the current one

    @property
    def constants(self) -> Any:
        """The threshold constants the estimates and windows use."""
        return self._constants

    @constants.setter
    def constants(self, c: Any) -> None:
        self._constants = c
        known = getattr(self, "_derived", None)
        if known is not None and known[0] is c:
            self.settle, self.hold, self.gain, self.limit = known[1:]
            return
        self.settle = np.array([settling_time(c.k, float(Li)) for Li in c.L])
        self.hold = float(self.settle.max())
        self.gain = c.J * c.k * c.L  # amplitude_estimate = gain * q_tilde
        self.limit = 2.0 * np.asarray(c.amplitude_error, dtype=float)  # window_breaks' band
        # A restart after a gap puts the same constants back: remember what they gave.
        self._derived = (c, self.settle, self.hold, self.gain, self.limit)

    def __bool__(self) -> bool:
        return bool(self.state[OPEN].any())

    def fired(self, t: float) -> None:
        """Note that some h fired at `t`: it extends the current episode, or ends it and starts afresh."""
        if t - self.chain_end[0] <= self.hold:
            self.chain_end[0] = t
        elif self._episodes:
            self.archive(self.state)
            self.state[:] = 0.0
            self.state[FIRST] = math.nan

    def archive(self, state: np.ndarray) -> None:
        """Keep the events of `state`, the state of the episode that just ended."""
        self._episodes[-1][1] = float(self.chain_end[0])
        self._history.extend(self.event(i, state) for i in np.flatnonzero(state[OPEN]).tolist())
        self._supersedes.clear()

    def update(
        self,
        t: float,
        r: np.ndarray,
        h: np.ndarray,
        q_tilde: np.ndarray,
        h_guaranteed: np.ndarray | None = None,
    ) -> tuple[FaultEvent, ...]:
        """Open events where r_i fires first; average the amplitudes of the open windows.

        Args:
            t: sample time [s].
            r: (n,) signature.
            h: (n,) residuals above the thresholds in force.
            q_tilde: (n,) residuals [rad].
            h_guaranteed: (n,) residuals above the guaranteed thresholds (default `h`).

        Returns:
            The events opened at this sample.
        """
        S = self.state
        new = [i for i in np.flatnonzero(r).tolist() if not S[OPEN, i]]
        for i in new:
            self.open(i, t)
        hg = h if h_guaranteed is None else h_guaranteed
        if True in hg.tolist():
            S[CERTIFIED] = np.where((S[OPEN] == 1.0) & hg, 1.0, S[CERTIFIED])
        for i in np.flatnonzero((S[OPEN] == 1.0) & (S[CLOSED] == 0.0)).tolist():
            estimate = float(self.gain[i] * q_tilde[i])
            if t - S[T_OPEN, i] >= self.settle[i]:
                if math.isnan(S[FIRST, i]):
                    S[FIRST, i] = estimate
                if window_breaks(estimate, S[FIRST, i], 0.5 * float(self.limit[i]), bool(h[:i].any())):
                    S[CLOSED, i] = 1.0
                    continue
                S[COUNT, i] += 1.0
                delta = estimate - S[MEAN, i]
                S[MEAN, i] += delta / S[COUNT, i]
                S[M2, i] += delta * (estimate - S[MEAN, i])
            S[LATEST, i] = estimate
        return tuple(self.event(i) for i in new)

    def open(self, joint: int, t: float) -> None:
        """Open the event of `joint` at `t` and place it in its episode (the module's rule)."""
        S = self.state
        S[OPEN, joint] = 1.0
        S[T_OPEN, joint] = t
        self.place(joint, t)

    def place(self, joint: int, t: float) -> None:
        """Put the event of `joint`, opened at `t`, in its episode (the state is already set)."""
        ep = self._episodes[-1] if self._episodes else None
        if ep is not None and t - self.chain_end[0] <= self.hold:
            if joint < ep[2]:
                self._supersedes[joint] = (ep[2],)
                ep[2] = joint
            ep[4].append(joint)
        else:
            self._episodes.append([t, t, joint, joint, [joint]])
        self.chain_end[0] = t

    @property
    def episodes(self) -> list[Episode]:
        """Episodes so far, in time order."""
        out = []
        for k, e in enumerate(self._episodes):
            end = float(self.chain_end[0]) if k == len(self._episodes) - 1 else e[1]
            out.append(
                Episode(
                    t_start=e[0],
                    t_end=max(e[0], end),
                    joint=e[2],
                    joint_name=self.joint_names[e[2]],
                    first_joint=e[3],
                    joints=tuple(e[4]),
                )
            )
        return out

    def event(self, joint: int, state: np.ndarray | None = None) -> FaultEvent:
        """The event of `joint` with its current amplitude estimate (from `state`, default the current)."""
        S = self.state if state is None else state
        count = int(S[COUNT, joint])
        settled = count > 0
        return FaultEvent(
            joint=joint,
            joint_name=self.joint_names[joint],
            t=float(S[T_OPEN, joint]),
            amplitude=float(S[MEAN, joint]) if settled else float(S[LATEST, joint]),
            amplitude_std=math.sqrt(S[M2, joint] / (count - 1)) if count > 1 else math.nan,
            amplitude_bound=float(self.constants.amplitude_error[joint]),
            settled=settled,
            samples=count if settled else 1,
            supersedes=self._supersedes.get(joint, ()),
            certified=bool(S[CERTIFIED, joint]),
        )

    @property
    def events(self) -> list[FaultEvent]:
        """Events so far, in time order, with current amplitude estimates."""
        opened = np.flatnonzero(self.state[OPEN]).tolist()
        current = sorted((self.event(i) for i in opened), key=lambda e: (e.t, e.joint))
        return self._history + current


def chains(t: np.ndarray, h: np.ndarray, hold: float) -> np.ndarray:
    """(C, 2) sample index ranges [start, stop) of the episodes' chains.

    A chain starts at a sample where some h fires after none fired for more than
    `hold`, and runs to the next start.
    """
    fired = np.flatnonzero(h.any(axis=1))
    if not fired.size:
        return np.zeros((0, 2), dtype=int)
    starts = fired[np.r_[True, np.diff(t[fired]) > hold]]
    return np.stack([starts, np.r_[starts[1:], t.size]], axis=1)


def episodes_from_arrays(
    joint_names: tuple[str, ...], hold: float, t: np.ndarray, h: np.ndarray, events: tuple[FaultEvent, ...]
) -> tuple[tuple[FaultEvent, ...], tuple[Episode, ...]]:
    """The episodes of a run's events and the events with their `supersedes` (the module's rule).

    The samples where some `h` fires form chains whose consecutive times differ by at
    most `hold`; the events of one chain form one episode (as `EventTracker` builds them).
    """
    fired = np.asarray(h.any(axis=1), dtype=bool)
    out_events: list[FaultEvent] = []
    episodes = []
    for start, stop in chains(t, h, hold).tolist():
        inside = [ev for ev in events if t[start] <= ev.t < (t[stop] if stop < t.size else math.inf)]
        if not inside:
            continue
        isolated = inside[0].joint
        joints: list[int] = []
        for ev in inside:  # in time order
            sup: tuple[int, ...] = ()
            if joints and ev.joint < isolated:
                sup = (isolated,)
                isolated = ev.joint
            joints.append(ev.joint)
            out_events.append(dataclasses.replace(ev, supersedes=sup) if sup else ev)
        last = start + int(np.flatnonzero(fired[start:stop])[-1])
        episodes.append(
            Episode(
                t_start=inside[0].t,
                t_end=float(t[last]),
                joint=isolated,
                joint_name=joint_names[isolated],
                first_joint=inside[0].joint,
                joints=tuple(joints),
            )
        )
    return tuple(out_events), tuple(episodes)


def events_from_arrays(
    joint_names: tuple[str, ...],
    constants: Any,
    t: np.ndarray,
    r: np.ndarray,
    h: np.ndarray,
    q_tilde: np.ndarray,
    hold: float | None = None,
    h_guaranteed: np.ndarray | None = None,
) -> tuple[FaultEvent, ...]:
    """Events of a whole run from its (T, n) signatures, h and residuals (the module's rule).

    The same events, amplitudes and windows as `EventTracker` fed sample by sample: per
    episode (chain of firings, `chains`), the first sample of each joint's signature, and
    its amplitude window, which ends with the episode at the latest.

    Args:
        joint_names: (n,) joint names.
        constants: the threshold constants.
        t: (T,) sample times [s].
        r: (T, n) signatures.
        h: (T, n) residuals above their thresholds.
        q_tilde: (T, n) residuals [rad].
        hold: episode hold [s] (default: the slowest settling time, as `EventTracker`).
        h_guaranteed: (T, n) residuals above the guaranteed thresholds (default `h`).
    """
    c = constants
    hg = h if h_guaranteed is None else h_guaranteed
    n = len(joint_names)
    settle = [settling_time(c.k, float(Li)) for Li in c.L]
    hold = max(settle) if hold is None else hold
    out = []
    for start, stop in chains(t, h, hold).tolist():
        for i in range(n):
            hits = np.flatnonzero(r[start:stop, i])
            if not hits.size:
                continue
            j = start + int(hits[0])
            est = amplitude_estimate(c, i, q_tilde[j:stop, i])
            after = t[j:stop] - t[j] >= settle[i]
            first = est[int(np.argmax(after))] if after.any() else 0.0
            stop_at = after & window_breaks(
                est, first, float(c.amplitude_error[i]), h[j:stop, :i].any(axis=1)
            )
            end = int(np.argmax(stop_at)) if stop_at.any() else stop - j
            window = est[:end][after[:end]]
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
                    certified=bool(hg[j:stop, i].any()),
                )
            )
    return tuple(sorted(out, key=lambda e: (e.t, e.joint)))
