"""Classification of what the two sides found: actuator fault, contact, torque-sensor bias, or ambiguous.

The physics (`link` module): an actuator fault `f` shows on the rotor side only, a
contact on the link side only, a bias `b` of the measured `tau_J_i` on both, on joint
i, as `+b` on the rotor side and `-b` on the link side. A rotor event the link side
could not have seen (a bias of that size would stay below the link side's threshold)
is therefore either: its kind is `"actuator_or_torque_sensor"`, with the numbers, and
never a confident `"actuator"` (`classify`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..exceptions import InputError
from .events import Episode, FaultEvent
from .link.contacts import Contact
from .link.observer import LinkResidual

#: Kinds of `Incident` (and of `FaultEvent.kind`).
KINDS = ("actuator", "contact", "torque_sensor", "actuator_or_torque_sensor")
#: The kind of a rotor event the link side could not have told apart from a sensor bias.
AMBIGUOUS = "actuator_or_torque_sensor"


@dataclass(frozen=True)
class Evidence:
    """The numbers behind an incident's kind (`classify`).

    Attributes:
        rotor_amplitude: the rotor-side amplitude estimate on the incident's joint [N m], or
            None (the rotor side saw nothing there or did not run).
        rotor_bound: its error bound (`FaultEvent.amplitude_bound`) [N m], or None.
        link_amplitude: median of the link side's `r_i - b_i` on that joint over the
            overlap with the rotor event (or at the link episode's peak for a contact) [N m],
            or None.
        link_bound: the link side's threshold on that joint there [N m], or None.
        link_strength: peak `|r_i - b_i| / threshold_i` of the link episode [-], or None.
        summary: one line with the numbers and the reason.
    """

    rotor_amplitude: float | None
    rotor_bound: float | None
    link_amplitude: float | None
    link_bound: float | None
    link_strength: float | None
    summary: str

    def __str__(self) -> str:
        return self.summary


@dataclass(frozen=True)
class Incident:
    """One thing found on a log, classified (`Diagnosis.incidents`).

    Attributes:
        kind: `"actuator"` (rotor side only, and a sensor bias of its size would have shown
            on the link side), `"contact"` (link side only), `"torque_sensor"` (both,
            consistent with a bias of the measured `tau_J`) or
            `"actuator_or_torque_sensor"` (rotor side only, but a sensor bias of its size
            would stay below the link side's threshold: either; the evidence says why).
        joint: 0-based joint: the rotor episode's isolated joint, or for a contact the last
            significant joint at its peak (the touched link is the one it moves or a later
            one); None if no joint was significant at the peak.
        joint_name: its name, or None.
        start: first alarm [s].
        end: last alarm [s] (the rotor episode's last firing, the contact's last alarm).
        evidence: the numbers behind `kind`.
    """

    kind: str
    joint: int | None
    joint_name: str | None
    start: float
    end: float
    evidence: Evidence


def link_threshold(res: LinkResidual) -> np.ndarray:
    """(T, n) the thresholds of a link residual: its per-joint ones, else its guaranteed bound."""
    if res.threshold is not None:
        return np.broadcast_to(np.asarray(res.threshold, dtype=float), res.r.shape)
    if res.bound is not None:
        return res.bound
    raise InputError("the link residual has no thresholds")


def _episode_of(event: FaultEvent, episodes: tuple[Episode, ...]) -> Episode | None:
    """The rotor episode that holds `event` (by time and joint)."""
    for ep in episodes:
        if ep.t_start <= event.t <= ep.t_end and event.joint in ep.joints:
            return ep
    return None


def classify(
    joint_names: tuple[str, ...],
    events: tuple[FaultEvent, ...],
    episodes: tuple[Episode, ...],
    link: LinkResidual,
    found: tuple[Contact, ...],
    *,
    rotor: bool = True,
) -> tuple[tuple[FaultEvent, ...], tuple[Contact, ...], tuple[Incident, ...]]:
    """Read the two sides together: the kind of each rotor event, the contacts, the incidents.

    The physics (`link` module): an actuator fault `f` shows on the rotor side
    only, a contact on the link side only, a bias `b` of the measured `tau_J_i`
    on both, on joint i, as `+b` on the rotor side and `-b` on the link side.
    Rule. A rotor event on joint i, with amplitude `a_r` (error bound `e_r`,
    `FaultEvent.amplitude_bound`), is `"torque_sensor"` when a link episode
    overlaps the event's rotor episode in time and, over the overlap (from
    `5 / K_i` after the link episode opened, when the filter has reached 99 %
    of a step), the median `a_l` of the link side's `r_i - b_i` and its
    threshold `e_l` (the largest there) satisfy

    1. `|a_l| > e_l`: joint i is significant on the link side;
    2. `a_l a_r < 0`: opposite signs;
    3. `|a_r + a_l| <= e_r + e_l`: some `b` lies within `e_r` of `a_r` and within
       `e_l` of `-a_l` (both sides' error bounds; with guaranteed link thresholds,
       `e_l` bounds `|r - F[tau_ext]|`). An event not yet settled (the log ends
       within the rotor residual's settling time) has an estimate still on its way
       to `b` along the step response of eq. (23), which has two real poles and so
       rises without overshoot: then `|a_r| <= |a_l| + e_r + e_l`;
    4. every other joint's median stays within its threshold (a bias of `tau_J_i`
       enters only row i of the link side's equation).

    Otherwise the link side either showed something on joint i that no bias explains
    (a check other than 1 failed: `"actuator"`), or it stayed below its threshold
    there. Then the question is whether it could have seen a bias of this size: a
    bias `b` explaining the rotor event has `|b| >= |a_r| - e_r` (the estimate rises
    to `b` without overshoot), and on the link side it would settle at `-b`. With
    `e_l` the link threshold on joint i from `5 / K_i` after the event to
    `5 / K_i` after the rotor episode ends (the largest there), the event is

    5. `"actuator"` when `|a_r| - e_r > e_l`: such a bias would have crossed the link
       threshold, and it did not;
    6. `"actuator_or_torque_sensor"` otherwise (or when the log ends before the link
       side settles): a bias of that size would stay hidden on the link side, so the
       two causes cannot be told apart; the evidence gives the numbers.

    Every link episode no rotor event explains is a `"contact"`. Limits: a contact
    and an actuator fault on the same joint at once, opposite and of equal size,
    would pass as a sensor bias. Without the rotor side (`rotor=False`) every link episode is a
    contact, and the evidence says a sensor bias cannot be told apart.

    Args:
        joint_names: (n,) joint names.
        events: the rotor side's events.
        episodes: the rotor side's episodes.
        link: the link residual.
        found: its episodes (`LinkResidual.contacts`).
        rotor: whether the rotor side ran.

    Returns:
        `(events, contacts, incidents)`: the events with `kind` and `evidence`, the link
        episodes that are contacts, and every incident in time order.
    """
    t = link.t
    thr = link_threshold(link)
    settle = 5.0 / np.asarray(link.K, dtype=float)
    explained: dict[int, int] = {}  # link episode -> rotor event that explains it
    out_events: list[FaultEvent] = []
    event_evidence: dict[int, tuple[Evidence, Contact | None]] = {}
    for k, ev in enumerate(events):
        ep = _episode_of(ev, episodes)
        end = ep.t_end if ep is not None else ev.t
        evidence, c_idx = _read_event(ev, end, found, link, thr, float(settle[ev.joint]))
        if c_idx is not None:
            explained[c_idx] = k
            event_evidence[k] = (evidence, found[c_idx])
            out_events.append(dataclasses.replace(ev, kind="torque_sensor", evidence=evidence.summary))
            continue
        event_evidence[k] = (evidence, None)
        kind = AMBIGUOUS if evidence.summary.startswith(AMBIGUOUS) else "actuator"
        out_events.append(dataclasses.replace(ev, kind=kind, evidence=evidence.summary))
    incidents = _rotor_incidents(episodes, out_events, event_evidence)
    contacts = tuple(c for c_idx, c in enumerate(found) if c_idx not in explained)
    incidents += [_contact_incident(c, t, thr, rotor) for c in contacts]
    incidents.sort(key=lambda inc: (inc.start, inc.kind))
    return tuple(out_events), contacts, tuple(incidents)


def _read_event(
    ev: FaultEvent, end: float, found: tuple[Contact, ...], link: LinkResidual, thr: np.ndarray, settle: float
) -> tuple[Evidence, int | None]:
    """One rotor event against the link episodes (`classify`): `(evidence, episode)`.

    The first link episode that passes rules 1-4 explains the event as a torque-sensor
    bias (its index is returned); else the evidence is the actuator's, or rules 5 and 6
    (`_visibility`) decide between actuator and ambiguous (index None).
    """
    t, x = link.t, link.corrected
    near: Evidence | None = None
    near_hidden = False  # the nearest link episode failed only for being below its threshold
    for c_idx, c in enumerate(found):
        lo, hi = max(ev.t, c.start), min(end, c.end)
        if lo > hi:
            continue
        window = (t >= lo) & (t <= hi) & link.ready
        if not window.any():
            continue
        evidence, checks = _against_episode(ev, c, window, t, x, thr, settle, (lo, hi))
        if all(checks):
            return evidence, c_idx
        near = evidence
        near_hidden = not checks[0] and all(checks[1:])
    if near is None or near_hidden:
        near = _visibility(ev, end, t, x, thr, link.ready, settle, near)
    return near, None


def _against_episode(
    ev: FaultEvent,
    c: Contact,
    window: np.ndarray,
    t: np.ndarray,
    x: np.ndarray,
    thr: np.ndarray,
    settle: float,
    span: tuple[float, float],
) -> tuple[Evidence, tuple[bool, bool, bool, bool]]:
    """Rules 1-4 of `classify` for a rotor event and a link episode that overlaps it over `span` [s].

    Returns:
        The evidence (a torque sensor's when every check passes, else an actuator's that
        names the checks that failed) and the four checks.
    """
    i = ev.joint
    lo, hi = span
    steady = window & (t >= c.start + settle)
    use = steady if steady.any() else window
    medians = np.median(x[use], axis=0)
    bounds = thr[use].max(axis=0)
    a_l, e_l = float(medians[i]), float(bounds[i])
    others = np.delete(np.abs(medians) / np.where(bounds > 0, bounds, np.inf), i)
    worst = float(others.max()) if others.size else 0.0
    tolerance = ev.amplitude_bound + e_l
    agree = (
        abs(ev.amplitude + a_l) <= tolerance
        if ev.settled
        else abs(ev.amplitude) <= abs(a_l) + tolerance  # still rising towards b
    )
    checks = (abs(a_l) > e_l, a_l * ev.amplitude < 0, agree, worst <= 1.0)
    numbers = (
        f"rotor {ev.amplitude:+.4g} +- {ev.amplitude_bound:.3g} N m"
        f"{'' if ev.settled else ' (not settled)'}, "
        f"link {a_l:+.4g} +- {e_l:.3g} N m on joint {i} over {lo:.3f}-{hi:.3f} s"
    )
    if all(checks):
        summary = (
            f"torque sensor: {numbers}: opposite signs, "
            + (
                f"|sum| {abs(ev.amplitude + a_l):.3g} <= {tolerance:.3g} N m"
                if ev.settled
                else f"rotor {abs(ev.amplitude):.3g} <= link {abs(a_l):.3g} + {tolerance:.3g} N m"
            )
            + f", other joints at most {worst:.2f} x their thresholds"
        )
        return Evidence(ev.amplitude, ev.amplitude_bound, a_l, e_l, c.strength, summary), checks
    why = ("link side below its threshold", "same sign", "sizes disagree", "other joints significant")
    failed = ", ".join(w for w, ok in zip(why, checks, strict=True) if not ok)
    evidence = Evidence(
        ev.amplitude, ev.amplitude_bound, a_l, e_l, c.strength, f"actuator: {numbers}: {failed}"
    )
    return evidence, checks


def _rotor_incidents(
    episodes: tuple[Episode, ...],
    events: list[FaultEvent],
    event_evidence: dict[int, tuple[Evidence, Contact | None]],
) -> list[Incident]:
    """One incident per rotor episode, of the kind of the event that isolates it (and its link episode)."""
    incidents: list[Incident] = []
    for ep in episodes:
        isolating = next(
            (m for m, e in enumerate(events) if e.joint == ep.joint and ep.t_start <= e.t <= ep.t_end),
            None,
        )
        if isolating is None:
            continue
        evidence, matched = event_evidence[isolating]
        start, end = ep.t_start, ep.t_end
        if matched is not None:
            start, end = min(start, matched.start), max(end, matched.end)
        incidents.append(Incident(events[isolating].kind, ep.joint, ep.joint_name, start, end, evidence))
    return incidents


def _contact_incident(c: Contact, t: np.ndarray, thr: np.ndarray, rotor: bool) -> Incident:
    """The incident of a link episode no rotor event explains: a contact."""
    joints = ", ".join(f"{j} ({c.peak[j]:+.3g} N m)" for j in c.significant) or "none"
    rotor_note = (
        "rotor side quiet or not consistent with a sensor bias"
        if rotor
        else "rotor side did not run: a torque-sensor bias would look the same"
    )
    j = c.joint
    evidence = Evidence(
        None,
        None,
        None if j is None else float(c.peak[j]),
        None if j is None else float(thr[np.searchsorted(t, c.peak_time), j]),
        c.strength,
        f"contact: link side {c.strength:.3g} x its threshold at {c.peak_time:.3f} s, significant joints "
        f"{joints}; {rotor_note}",
    )
    return Incident("contact", j, c.joint_name, c.start, c.end, evidence)


def _visibility(
    ev: FaultEvent,
    end: float,
    t: np.ndarray,
    x: np.ndarray,
    thr: np.ndarray,
    ready: np.ndarray,
    settle: float,
    near: Evidence | None,
) -> Evidence:
    """Rules 5 and 6 of `classify`: could the link side have seen a sensor bias the size of `ev`?"""
    i = ev.joint
    head = f"rotor {ev.amplitude:+.4g} +- {ev.amplitude_bound:.3g} N m on joint {i}"
    lo, hi = ev.t + settle, max(end, ev.t) + settle
    window = (t >= lo) & (t <= hi) & ready
    smallest = abs(ev.amplitude) - ev.amplitude_bound  # |b| of any bias that explains the event
    if not window.any():
        return Evidence(
            ev.amplitude,
            ev.amplitude_bound,
            None,
            None,
            None,
            f"{AMBIGUOUS}: {head}; the log ends before the link side settles ({settle:.3g} s after "
            "the event): a torque-sensor bias cannot be ruled out",
        )
    a_l = float(np.median(x[window, i]))
    e_l = float(thr[window, i].max())
    numbers = f"{head}; link {a_l:+.4g} N m, threshold {e_l:.3g} N m over {lo:.3f}-{hi:.3f} s"
    if smallest > e_l:
        return Evidence(
            ev.amplitude,
            ev.amplitude_bound,
            a_l,
            e_l,
            None if near is None else near.link_strength,
            f"actuator: {numbers}: a torque-sensor bias explaining it (|b| >= {smallest:.3g} N m) would "
            "have crossed the link threshold, and the link side stayed quiet",
        )
    return Evidence(
        ev.amplitude,
        ev.amplitude_bound,
        a_l,
        e_l,
        None if near is None else near.link_strength,
        f"{AMBIGUOUS}: {numbers}: a torque-sensor bias of this size (|b| >= {max(smallest, 0.0):.3g} N m) "
        f"would stay below the link threshold, so an actuator fault and a sensor bias look the same",
    )
