"""How `diagnose` sets up and runs the link side of a log: observer, velocity, thresholds, classification.

`diagnosis_sides` decides which sides run, `link_observer` builds the observer for
`diagnose`'s `link=` argument (its gain `LINK_GAIN`, guaranteed bound `LINK_MODEL_ERROR`,
or a `LinkCalibration`'s), `_link_velocity` picks its velocity (`LINK_VELOCITIES`; the
centred differences of quantised angles, `centred_difference_velocity`), and `_with_link`
and `_link_only` run it beside (or instead of) the rotor side and classify the events.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ...exceptions import InputError, LogError, ModelWarning
from ...io.log import missing_channels
from ...model.robot import Robot
from ..classification import classify
from ..classification import link_threshold as _link_threshold
from ..masks import GAP_PERIODS, Restart, difference_velocity, fresh, starts_at_rest
from ..metadata import declared_options
from .contacts import Contact
from .observer import LinkObserver, LinkResidual, Sampling
from .thresholds import LinkCalibration

if TYPE_CHECKING:  # annotations only: `diagnose` sits above the link side
    from ..diagnose import Diagnosis

#: Gain of the link-side observer `diagnose` builds [1/s] (the Franka study's choice: 1/K = 20 ms).
LINK_GAIN = 50.0
#: Relative model error of `P = M - J T`, `C` and `g` that `diagnose`'s guaranteed link thresholds
#: assume when no calibration is given (`LinkObserver`'s bound) [-].
LINK_MODEL_ERROR = 0.05
#: The link side's velocity sources `diagnose` takes (`link_velocity`).
#: A log may move a joint this much faster than the link calibration's data before `diagnose` warns.
LINK_SPEED_MARGIN = 1.2
LINK_VELOCITIES = ("auto", "measured", "difference", "rotor")


@dataclass(frozen=True)
class LinkSetup:
    """How `diagnose` set up the link side.

    Attributes:
        velocity: its velocity: `"measured"` (qd), `"difference"` (of q), `"rotor"` (the
            rotor observer's v), `"true"` (a simulation's `v_true`) or `"given"` (an array
            of the observer).
        sampling: `"held"` or `"continuous"` (`LinkObserver`).
        thresholds: `"guaranteed"` (the bound, `model_error`), `"calibrated"` (a
            `LinkCalibration`) or `"given"` (the observer's per-joint thresholds).
        model_error: relative model error of the guaranteed bound, or None.
        tau_J_noise: torque-sensor error bound in the guaranteed bound [N m].
        K: (n,) observer gains [1/s].
        velocity_window: half width of the centred differences of quantised angles
            (`velocity_window`) [s]; 0: one sample, or not a difference.
    """

    velocity: str
    sampling: str
    thresholds: str
    model_error: float | None
    tau_J_noise: float
    K: tuple[float, ...]
    velocity_window: float = 0.0


def diagnosis_sides(log: Any, link: object) -> tuple[str, ...]:
    """Which sides `diagnose` runs on `log` for its `link` argument (see there).

    Raises:
        InputError: `link` is not None, a bool, a `LinkObserver` or a `LinkCalibration`.
        LogError: `link=False` and the log has no `tau_m`.
    """
    if link is not None and not isinstance(link, (bool, LinkObserver, LinkCalibration)):
        raise InputError(
            "`link` must be None, True, False, a LinkObserver or a LinkCalibration, "
            f"got {type(link).__name__}"
        )
    has_tau_m = getattr(log, "tau_m", None) is not None
    if link is False or (link is None and has_tau_m):
        if not has_tau_m:
            raise LogError(
                "log has no `tau_m`; the rotor-side observer needs the motor torque (pass link=None or "
                "link=True to run the link side alone)"
            )
        return ("rotor",)
    return ("rotor", "link") if has_tau_m else ("link",)


def link_observer(
    robot: Robot, log: Any, link: object, noise_bound: float | None = None
) -> tuple[LinkObserver, str]:
    """The link-side observer `diagnose` runs for its `link` argument, and what its thresholds are.

    Args:
        robot: the robot.
        log: the log (its metadata decide the sampling and the noise bound).
        link: True (or None), a `LinkObserver` (used as it is) or a `LinkCalibration`.
        noise_bound: the torque-sensor error bound of the guaranteed thresholds [N m]
            (default: the log's declared noise bound, else 0).

    Returns:
        `(observer, thresholds)` with thresholds `"guaranteed"`, `"calibrated"` or `"given"`.

    Raises:
        InputError: an observer of another robot, or one without thresholds.
    """
    if isinstance(link, LinkObserver):
        if link.robot is not robot and link.robot.joint_names != robot.joint_names:
            raise InputError(f"`link` is a LinkObserver of '{link.robot.name}', not of '{robot.name}'")
        if link.threshold is None and link.model_error is None:
            raise InputError(
                "`link` observer has no thresholds: give it `threshold=` (e.g. a `jtfdi.calibrate` "
                "link part) or `model_error=`"
            )
        kind = (
            "calibrated"
            if isinstance(link.threshold, LinkCalibration)
            else ("guaranteed" if link.threshold is None else "given")
        )
        return link, kind
    meta = getattr(log, "metadata", None) or {}
    sampling: Sampling = "held" if meta.get("source") == "jtfdi.simulate" else "continuous"
    if isinstance(link, LinkCalibration):
        initial = link.initial
        if initial == "auto":
            initial = "rest" if starts_at_rest(log) else "zero"
        obs = LinkObserver(
            robot,
            link.K,
            velocity=link.velocity,  # type: ignore[arg-type]
            bias=link.bias,
            threshold=link,
            sampling=sampling,
            initial=initial,  # type: ignore[arg-type]
            parameters=link.parameters,
        )
        return obs, "calibrated"
    if noise_bound is None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ModelWarning)  # the rotor side warns about it already
            noise_bound = float(declared_options(log).get("noise_bound", 0.0))
    obs = LinkObserver(
        robot, LINK_GAIN, model_error=LINK_MODEL_ERROR, tau_J_noise=float(noise_bound), sampling=sampling
    )
    return obs, "guaranteed"


def _link_velocity(
    log: Any, obs: LinkObserver, choice: str, qd: np.ndarray | None, rotor_v: np.ndarray | None
) -> tuple[str, np.ndarray | None, float]:
    """`(source, velocity, window)` for `LinkObserver.residual` (velocity None: the observer's own)."""
    if choice not in LINK_VELOCITIES:
        raise InputError(f"`link_velocity` must be one of {', '.join(LINK_VELOCITIES)}; got {choice!r}")
    t = np.asarray(log.t, dtype=float)
    measured = qd if qd is not None else getattr(log, "qd", None)
    if choice == "auto" and not (isinstance(obs.velocity, str) and obs.velocity == "measured"):
        return ("given" if not isinstance(obs.velocity, str) else obs.velocity), None, 0.0
    if choice == "rotor":
        if rotor_v is None:
            raise InputError("`link_velocity='rotor'` needs the rotor side, which did not run (no `tau_m`)")
        return "rotor", rotor_v, 0.0
    if choice == "measured" or (choice == "auto" and measured is not None):
        if measured is None:
            raise LogError("`link_velocity='measured'` needs the log's `qd`, which it lacks")
        return "measured", np.asarray(measured, dtype=float), 0.0
    q, tau_J = np.asarray(log.q, dtype=float), np.asarray(log.tau_J, dtype=float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ModelWarning)
        resolution = np.asarray(declared_options(log).get("q_resolution") or 0.0, dtype=float)
    if np.any(resolution > 0):
        window = velocity_window(obs)
        return "difference", centred_difference_velocity(t, q, tau_J, window), window
    return "difference", difference_velocity(t, q, tau_J), 0.0


def velocity_window(obs: LinkObserver) -> float:
    """Half width of the centred differences of quantised angles for a link observer: `1 / (4 min K)` [s].

    Why: a difference of angles quantised to `dq` over one sample `h` is off by up
    to `dq / h` (6 mrad/s for 2^20 counts at 1 kHz), and the residual takes the
    momentum `(M - J T) v` through `K`: about `K ||M|| dq / h`, 1-2 N m on the UR5
    and the Panda, above the guaranteed threshold at rest (which assumes the velocity
    exact). Over `+-1 / (4 K)` (10 ms in all at K = 50 1/s, half the residual's time
    constant) the error is ten times smaller and the residual's response barely moves.
    """
    return 0.25 / float(np.min(obs.K))


def centred_difference_velocity(
    t: np.ndarray, q: np.ndarray, tau_J: np.ndarray, half_width: float
) -> np.ndarray:
    """Joint velocity from centred differences of `q` over `+-half_width` seconds of fresh samples [rad/s].

    `v_k = (q_b - q_a) / (t_b - t_a)` with `a` the first fresh sample at or after
    `t_k - half_width` and `b` the last at or before `t_k + half_width` (clipped at the
    ends of the log; fresh as in `difference_velocity`: not a repeat of the previous
    `q` and `tau_J`). Exact for a motion linear in time; for a smooth one the error is
    `O(half_width^2 |d^3 q / dt^3|)`, and a quantisation `dq` of the angles costs at
    most `dq / (t_b - t_a)`. Not causal: for batch diagnosis.

    Args:
        t: (T,) sample times [s].
        q: (T, n) joint angles [rad].
        tau_J: (T, n) joint torques [N m].
        half_width: half the window [s] (0: the next fresh sample after the previous one).

    Returns:
        (T, n) velocities [rad/s].
    """
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    tau_J = np.asarray(tau_J, dtype=float)
    idx = np.flatnonzero(fresh(q, tau_J))
    if idx.size < 2:
        return np.zeros_like(q)
    tf = t[idx]
    last = idx.size - 1
    # Sample times are rounded (t = k h): a relative slack keeps the window symmetric.
    slack = 1e-6 * half_width + 4.0 * float(np.spacing(np.abs(t).max()))
    a = np.clip(np.searchsorted(tf, t - half_width - slack, side="left"), 0, last)
    b = np.clip(np.searchsorted(tf, t + half_width + slack, side="right") - 1, 0, last)
    # Too narrow a window (or an end of the log): widen to two fresh samples.
    narrow = b <= a
    b = np.where(narrow, np.minimum(a + 1, last), b)
    a = np.where(narrow & (b == a), a - 1, a)
    lo, hi = idx[a], idx[b]
    return np.asarray((q[hi] - q[lo]) / (t[hi] - t[lo])[:, None])


def link_ratio(res: LinkResidual) -> np.ndarray:
    """(T, n) `|r_i - b_i| / threshold_i` of a link residual (0 on samples not `ready`) [-]."""
    x = np.abs(res.corrected)
    thr = _link_threshold(res)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(thr > 0, x / np.where(thr > 0, thr, 1.0), np.where(x > 0, np.inf, 0.0))
    return np.where(res.ready[:, None], out, 0.0)


def _run_link(
    robot: Robot,
    log: Any,
    link: object,
    choice: str,
    qd: np.ndarray | None,
    rotor_v: np.ndarray | None,
    options: Mapping[str, Any],
    skip: np.ndarray,
) -> tuple[LinkResidual, LinkSetup, tuple[Contact, ...]]:
    noise = options.get("noise_bound")
    if noise is not None and np.ndim(noise):
        noise = float(np.max(noise))  # the link bound takes one tau_J error for every joint
    obs, thresholds = link_observer(robot, log, link, None if noise is None else float(noise))
    if thresholds == "guaranteed" and obs.sampling == "continuous" and not isinstance(link, LinkObserver):
        warnings.warn(
            "the link side's guaranteed thresholds assume the URDF's dynamics right to "
            f"{100 * float(obs.model_error or 0.0):g} % and tau_J right to {obs.tau_J_noise:g} N m; on a "
            "real arm the model is seldom that good and they raise false contacts: learn the link side from "
            "fault-free logs (jtfdi.calibrate, and identify_link for the links' parameters)",
            ModelWarning,
            stacklevel=4,
        )
    source, velocity, window = _link_velocity(log, obs, choice, qd, rotor_v)
    # The rotor side's gap rule (its `max_gap`, GAP_PERIODS median steps): both sides restart there.
    max_gap = options.get("max_gap")
    if max_gap is None:
        period = options.get("dt", options.get("sample_period"))
        max_gap = GAP_PERIODS * float(
            np.median(np.diff(np.asarray(log.t, dtype=float))) if period is None else period
        )
    res = obs.residual(log, velocity=velocity, max_gap=float(max_gap))
    missing = missing_channels(robot, log, signals=("tau_J",))
    skip = skip | missing[None, :]  # a joint's missing tau_J: its row of (L) has no data
    if isinstance(link, LinkCalibration):
        _check_speed(robot, link, res, skip)
    if skip.any():
        base = _link_threshold(res)
        res = dataclasses.replace(res, threshold=np.where(skip, np.inf, base))
    setup = LinkSetup(
        velocity=source,
        sampling=obs.sampling,
        thresholds=thresholds,
        model_error=obs.model_error,
        tau_J_noise=obs.tau_J_noise,
        K=tuple(float(k) for k in obs.K),
        velocity_window=window,
    )
    return res, setup, tuple(res.contacts())


def _check_speed(robot: Robot, cal: LinkCalibration, res: LinkResidual, skip: np.ndarray) -> None:
    """Warn when a log moves a joint faster than the link calibration's data did (`LinkCalibration.speed`).

    The learned thresholds hold for motion like that learned from; beyond its speeds the
    model error (which grows with the speed) is extrapolated, and alarms may be false.
    """
    if cal.speed is None:
        return
    v = np.where(skip | ~res.ready[:, None], 0.0, np.abs(np.asarray(res.velocity, dtype=float)))
    peak = v.max(axis=0)  # (a residual has at least two samples)
    beyond = np.flatnonzero(peak > LINK_SPEED_MARGIN * cal.speed + 1e-9)
    if beyond.size:
        joints = ", ".join(
            f"{robot.joint_names[i]} {peak[i]:.3g} rad/s (learned up to {cal.speed[i]:.3g})" for i in beyond
        )
        warnings.warn(
            f"the log moves faster than the link calibration's data on {joints}: the link thresholds "
            "are extrapolated there and may raise false contacts; calibrate on such motion",
            ModelWarning,
            stacklevel=5,
        )


def _link_only(
    robot: Robot,
    log: Any,
    d: Diagnosis,
    link: object,
    choice: str,
    qd: np.ndarray | None,
    options: Mapping[str, Any],
    skip: np.ndarray,
) -> Diagnosis:
    """`d`, a diagnosis without a rotor part (a log without `tau_m`), with the link side run alone.

    Every link episode is then a contact (`classify(rotor=False)`).
    """
    res, setup, found = _run_link(robot, log, True if link is None else link, choice, qd, None, options, skip)
    _, contacts, incidents = classify(robot.joint_names, (), (), res, found, rotor=False)
    t = np.asarray(log.t, dtype=float)
    missing = missing_channels(robot, log, signals=("tau_J",))
    gaps = tuple(
        Restart(
            t=x, reason="gap", detail=f"{x - t[k - 1]:.6g} s without samples after t = {float(t[k - 1])!r}"
        )
        for x, k in zip(res.restarts, np.searchsorted(t, res.restarts), strict=True)
    )
    return dataclasses.replace(
        d,
        restarts=gaps,
        sides=("link",),
        monitored=~missing if missing.any() else None,
        link=res,
        link_setup=setup,
        link_episodes=found,
        contacts=contacts,
        incidents=incidents,
    )


def _with_link(
    robot: Robot,
    log: Any,
    d: Diagnosis,
    link: object,
    choice: str,
    qd: np.ndarray | None,
    options: Mapping[str, Any],
    skip: np.ndarray,
) -> Diagnosis:
    """`d` with the link side run on the same log and its events classified."""
    res, setup, found = _run_link(robot, log, link, choice, qd, d.v, options, skip)
    events, contacts, incidents = classify(robot.joint_names, d.events, d.episodes, res, found)
    return dataclasses.replace(
        d,
        events=events,
        sides=("rotor", "link"),
        link=res,
        link_setup=setup,
        link_episodes=found,
        contacts=contacts,
        incidents=incidents,
    )
