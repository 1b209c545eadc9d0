"""Batch diagnosis of a log: `diagnose`, the driver, and `Diagnosis`, what it returns.

The driver reads the log's declared settings (`metadata.declared_options`), the samples
not to test (`masks`), builds the rotor-side `Detector` and runs it over the log: the
vectorised solve of `rotor.batch` on each regularly sampled stretch between gaps, else
`Detector.update` sample by sample; the result is the streaming detector's, sample for
sample, to rounding. Its events and episodes follow the one rule of `events`.

Beside it, on request or when the log has no motor torque, the link-side
residual (`link.setup`: a `link.observer.LinkObserver`, driven by the measured `tau_J`)
runs on the same log, and the two are read together (`classification.classify`): an event
of the rotor side alone is an actuator fault, an episode of the link side alone is a
contact, and both on the same joint with opposite signs and amplitudes that
agree within their error bounds are a bias of the torque sensor.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..exceptions import InputError, LogError, ModelWarning
from ..io.log import check_log, missing_channels
from ..model.robot import Robot
from .calibration import ALPHA_MARGIN, DEFAULT_ALPHA, Calibration, RotorCalibration
from .classification import Incident
from .events import Episode, FaultEvent, episodes_from_arrays, events_from_arrays, settling_time, signature
from .link.contacts import Contact
from .link.observer import LinkObserver, LinkResidual
from .link.setup import LinkSetup, _link_only, _with_link, diagnosis_sides, link_ratio
from .link.thresholds import LinkCalibration
from .masks import exclusion_mask, peak_speed, reader_flags
from .metadata import declared_options
from .rotor.batch import _batch, _regular, _streaming
from .rotor.design import Design
from .rotor.detector import Detector, Restart


@dataclass(frozen=True)
class Diagnosis:
    """Residuals, thresholds, signatures and events of one log.

    Attributes:
        robot: robot name.
        joint_names: (n,) joint names.
        t: (T,) sample times [s].
        q_tilde: (T, n) residuals q - q_hat [rad].
        threshold: (T, n) thresholds l_i(t) (eq. 40; eq. 39 with measured velocity); inf on
            joints not monitored and on the samples `diagnose` was told to `exclude`.
        h: (T, n) bool, residual above threshold.
        r: (T, n) bool, signatures (eq. 27).
        v: (T, n) observer velocity estimates [rad/s].
        s: (T, n) composite error qd - v with measured velocity, else None [rad/s].
        events: first sample of each joint's signature, with amplitude estimates; an event
            that revised the isolation of its episode names the joints it `supersedes`.
        constants: the threshold constants (`CascadeConstants` or the paper's `ThresholdConstants`).
        iterations: fixed-point iterations of the batch solve, the most any block took
            (1: the compiled sweep, one pass; 0: sample by sample).
        episodes: events grouped in time, each isolated to the lowest joint that fired in it.
        restarts: where the observer restarted (after gaps in the data or an overflow).
        design: the gain design when the gains were designed, else None.
        declared: the detector settings taken from the log's metadata (noise bound,
            encoder resolution, torque timing).
        calibration: the rotor part of the calibration in force (`Calibration.rotor`), or None
            (the thresholds are the guaranteed ones).
        guaranteed: (T, n) the guaranteed thresholds beside the calibrated ones (without a
            calibration, `threshold` itself).
        h_guaranteed: (T, n) bool, residual above the guaranteed threshold.
        monitored: (n,) True on the joints that were tested (None: all). A missing torque
            channel on joint m leaves joints 0..m-1 monitored (`Detector`'s `monitored`);
            the others have infinite thresholds and no events.
        sides: which observers ran: `("rotor",)`, `("rotor", "link")` or `("link",)` (a log
            without `tau_m`). When the rotor side did not run, its arrays (`q_tilde`,
            `threshold`, `h`, `r`, `v`) have shape (0, n), `events` and `episodes` are empty,
            `constants` is None, and `residual`, `ratio` raise.
        link: the link-side residual (`LinkResidual`), or None if the link side did not run.
        link_setup: how the link side was set up (velocity source, sampling, thresholds), or None.
        link_episodes: every episode of the link side (`Contact`: start, end, peak, joints), in
            time order, including those a torque-sensor fault explains.
        contacts: the link episodes classified as contacts (`classify`), in time order.
        incidents: everything found, classified, in time order (`Incident`: kind, joint,
            start, end, evidence): one per rotor-side episode and one per contact.
    """

    @property
    def threshold_kind(self) -> str:
        """Which thresholds drive the events: `"calibrated"` (a calibration's) or `"guaranteed"`."""
        return "guaranteed" if self.calibration is None else "calibrated"

    robot: str
    joint_names: tuple[str, ...]
    t: np.ndarray
    q_tilde: np.ndarray
    threshold: np.ndarray
    h: np.ndarray
    r: np.ndarray
    v: np.ndarray
    s: np.ndarray | None
    events: tuple[FaultEvent, ...]
    constants: Any
    iterations: int
    episodes: tuple[Episode, ...] = ()
    restarts: tuple[Restart, ...] = ()
    design: Design | None = None
    declared: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    calibration: RotorCalibration | None = None
    guaranteed: np.ndarray | None = None
    h_guaranteed: np.ndarray | None = None
    monitored: np.ndarray | None = None
    sides: tuple[str, ...] = ("rotor",)
    link: LinkResidual | None = None
    link_setup: LinkSetup | None = None
    link_episodes: tuple[Contact, ...] = ()
    contacts: tuple[Contact, ...] = ()
    incidents: tuple[Incident, ...] = ()

    def _rotor(self, what: str) -> None:
        if "rotor" not in self.sides:
            raise LogError(
                f"`{what}` is a rotor-side array, and the rotor side did not run on this log (it has no "
                "`tau_m`): Diagnosis.sides is ('link',); the link side's residual is `Diagnosis.link`"
            )

    @property
    def residual(self) -> np.ndarray:
        """(T, n) the residual the thresholds apply to: q_tilde, or s with measured velocity.

        Raises:
            LogError: the rotor side did not run.
        """
        self._rotor("residual")
        return self.q_tilde if self.s is None else self.s

    @property
    def isolated_joint(self) -> int | None:
        """0-based joint the first episode is isolated to (the lowest that fired in it), or None."""
        return self.episodes[0].joint if self.episodes else None

    @property
    def gaps(self) -> tuple[Restart, ...]:
        """The restarts after gaps in the data (steps longer than the detector's `max_gap`)."""
        return tuple(r for r in self.restarts if r.reason == "gap")

    @property
    def ratio(self) -> np.ndarray:
        """(T, n) |residual| / threshold (inf where the threshold is 0 and the residual is not).

        Raises:
            LogError: the rotor side did not run (`link_ratio` is the link side's).
        """
        self._rotor("ratio")
        res = np.abs(self.residual)
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.where(
                self.threshold > 0,
                res / np.where(self.threshold > 0, self.threshold, 1.0),
                np.where(res > 0, np.inf, 0.0),
            )
        return out

    @property
    def link_ratio(self) -> np.ndarray:
        """(T, n) the link side's |r_i - b_i| / threshold_i [-].

        Raises:
            LogError: the link side did not run.
        """
        if self.link is None:
            raise LogError("the link side did not run: pass `link=True` (or a LinkObserver) to diagnose")
        return link_ratio(self.link)

    def plot(
        self, path: str | Path | None = None, *, title: str | None = None, fault_time: float | None = None
    ) -> Any:
        """Residuals with their +-l_i(t) band and the signatures, as the paper's Figs. 2-4.

        With the link side, a column of its residual `r - b` and thresholds, contacts
        shaded; without the rotor side, that column alone.

        Args:
            path: where to save the figure (PNG, PDF, ...); not saved if None.
            title: figure title.
            fault_time: draw a vertical line at the fault's onset [s].

        Returns:
            The matplotlib Figure.
        """
        from ..views.plots import plot_diagnosis

        return plot_diagnosis(self, path=path, title=title, fault_time=fault_time)


def diagnose(
    robot: Robot,
    log: Any,
    *,
    qd: np.ndarray | None = None,
    v0: np.ndarray | None = None,
    batch: bool = True,
    max_iterations: int = 60,
    exclude: object = None,
    link: bool | LinkObserver | LinkCalibration | None = None,
    link_velocity: str = "auto",
    calibration: Calibration | RotorCalibration | None = None,
    honour_flags: bool = True,
    **detector_options: Any,
) -> Diagnosis:
    """Run the detector over a whole log, and the link-side residual beside it (`link`).

    The log's declared settings (`declared_options`: noise bound, encoder
    resolution, torque timing) are used unless given here; a log that declares no
    noise bound and no `noise_bound=` warns that zero noise is assumed. The nominal
    sample period is the median step of the log; a step longer than the detector's
    `max_gap` (default 3 periods) is a gap: the observer restarts after it, as the
    streaming `Detector` does, and `Diagnosis.gaps` lists it. Without `k`, the gains
    are designed for the log's period and noise (`jtfdi.design`).

    Link side (`link`; `Diagnosis.sides` says which sides ran). None: the rotor
    side alone when the log has `tau_m`, the link side alone when it has not
    (many robots do not expose the motor torque). True, a `LinkObserver` or a
    `LinkCalibration`: both sides (the link side alone without `tau_m`). False:
    the rotor side only. Its settings (`link_setup`; see `link_observer`):

    - velocity (`link_velocity="auto"`): the measured one (`qd`, or the log's `qd`),
      else differences of `q` between fresh samples (`difference_velocity`; centred
      over `+-velocity_window` when the log declares an encoder resolution). Not the
      rotor observer's estimate `v`, which a rotor-side fault biases by about
      `T^-1 f / (J k)` (a 1 N m actuator fault on the Panda fires the link side
      through it, a torque-sensor bias ends the link episode early); ask for it with
      `link_velocity="rotor"`. `"measured"` and `"difference"` force the others.
    - thresholds: a `LinkCalibration`'s (the observer then has `SlowBias()`), a given
      observer's, else the guaranteed bound of `LinkObserver` with the model error
      `LINK_MODEL_ERROR` (5 %) and `tau_J_noise` = the noise bound (`noise_bound=`,
      else the log's declared one, else 0).
    - sampling: `"held"` for a log of `jtfdi.simulate` (`metadata["source"]`), whose
      torques are held over each sample; `"continuous"` for every other log.
    - gain `LINK_GAIN` (50 1/s), `initial="zero"`; a given `LinkObserver` keeps its own
      settings (its velocity too, unless it is `"measured"` and there is no `qd`).

    Events are then classified (`classify`): `FaultEvent.kind` and `evidence`,
    `Diagnosis.contacts`, `Diagnosis.incidents`.

    Args:
        robot: the robot model (its joints must match the log's).
        log: a `jtfdi.Log` (or any object with `t`, `q`, `tau_m`, `tau_J`, `joint_names`).
        qd: (T, n) measured joint velocities [rad/s], for `velocity="measured"` (default:
            the log's `qd` when it has one).
        v0: (n,) initial velocity estimate [rad/s] (default 0).
        batch: use the vectorised solve for regularly sampled stretches (False: sample by sample).
        max_iterations: limit of the batch fixed point before falling back to the streaming loop.
        exclude: samples whose residual is not tested: a (T,) or (T, n) mask (bool or 0/1;
            a (T,) mask applies to every joint) or `(start, stop)` intervals [s]
            (`masks.exclusion_mask`). Their thresholds are inf, on both sides, so they raise
            no flag and no event, as an unmonitored joint. The observer runs through them (no
            restart), so its residual after them is the same as without the mask.
        honour_flags: also leave untested the samples a reader flagged stale or repeated
            (the Kinova reader's `extra["stale_sample"]`, the Franka reader's
            `extra["repeated"]`) and, on the rotor side, `masks.STALE_HOLD` after each
            (`masks.reader_flags`). Default True.
        calibration: a `jtfdi.Calibration` (`jtfdi.calibrate`): its rotor part sets the
            rotor side's thresholds, gains, friction and `alpha` (a log that moves faster
            than the alpha in force warns, `_checked_alpha`), its link part the link side's
            observer and thresholds (when the link side runs:
            `link=True`, or a log without `tau_m`). A rotor part alone (`RotorCalibration`) is taken too.
        link: whether and how the link side runs (above).
        link_velocity: the link side's velocity: `"auto"`, `"measured"`, `"difference"` or
            `"rotor"` (the rotor observer's `v`; needs the rotor side).
        **detector_options: `k`, `L`, `alpha`, `noise_bound`, `velocity`, `q_resolution`,
            `torque_timing`, `thresholds`, `max_gap`, `dt` (or `sample_period`), ... of `Detector`
            (without the rotor side only `noise_bound` is read).

    Returns:
        The diagnosis.

    Raises:
        LogError: the log does not belong to the robot, is malformed, has no `tau_m` with
            `link=False`, or lacks the velocity asked for.
        InputError: bad detector or link options, `qd` or `exclude` of the wrong shape or type.
    """
    blind = link is not False and getattr(log, "tau_m", None) is not None and _rotor_blind(robot, log)
    link, rotor_cal = _calibration_parts(robot, log, calibration, link, rotor=not blind)
    if rotor_cal is not None:
        detector_options = {**detector_options, "calibration": rotor_cal}
    sides = ("link",) if blind else diagnosis_sides(log, link)
    qd_given = qd  # the link side may use it whatever the rotor side does with it
    n_t = len(np.asarray(log.t))
    skip = exclusion_mask(np.asarray(log.t, dtype=float), exclude, robot.n)
    link_skip = skip.copy()
    if honour_flags:
        skip |= reader_flags(log, robot.n)
        link_skip |= reader_flags(log, robot.n, hold=0.0, repeated=False)
    if "rotor" not in sides:
        empty = _rotorless(robot, log, detector_options)
        return _link_only(robot, log, empty, link, link_velocity, qd, detector_options, link_skip)
    check_log(robot, log)
    assert skip.shape == (n_t, robot.n)
    detector_options = _checked_alpha(log, detector_options)
    declared = {key: value for key, value in declared_options(log).items() if key not in detector_options}
    det = _detector(robot, log, {**declared, **detector_options})
    qd, fric_qd = _velocities(det, log, qd)
    arrays = _rotor_side(det, log, qd, fric_qd, v0, batch, max_iterations)
    d = _rotor_diagnosis(det, log, arrays, qd, skip, declared)
    # The link side and the classification (issue 12).
    if "link" not in sides:
        return d
    return _with_link(robot, log, d, link, link_velocity, qd_given, detector_options, link_skip)


def _detector(robot: Robot, log: Any, options: dict[str, Any]) -> Detector:
    """The rotor side's `Detector` for a log: the options, its monitored joints and its period."""
    if "monitored" not in options:
        monitored = _monitored_joints(robot, log)
        if monitored is not None:
            options["monitored"] = monitored
    if "sample_period" in options:  # diagnose's older name of the period, the Detector's `dt`
        options["dt"] = options.pop("sample_period")
    if "dt" not in options:
        options["dt"] = float(np.median(np.diff(np.asarray(log.t, dtype=float))))
    return Detector(robot, **options)


def _rotor_diagnosis(
    det: Detector,
    log: Any,
    arrays: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int],
    qd: np.ndarray | None,
    skip: np.ndarray,
    declared: Mapping[str, Any],
) -> Diagnosis:
    """The diagnosis of the rotor side from its arrays (`_rotor_side`): thresholds, signatures, events.

    Joints not monitored and samples `skip`ped get infinite thresholds; the events and
    episodes follow the one rule of `events`.
    """
    robot = det.robot
    q_tilde, V, threshold, guaranteed, iterations = arrays
    t = np.asarray(log.t, dtype=float)
    c = det.constants
    if not det.monitored.all():
        threshold[:, ~det.monitored] = np.inf
        guaranteed[:, ~det.monitored] = np.inf
    if skip.any():
        threshold[skip] = np.inf
        guaranteed[skip] = np.inf
    if qd is None:
        s = None
        level = np.abs(q_tilde)
    else:
        s = qd - V
        level = np.abs(s)
    hmat = level > threshold
    h_g = hmat if det.calibration is None else level > guaranteed
    r = signature(hmat)
    hold = max(settling_time(det.k, float(Li)) for Li in det.L)
    found = events_from_arrays(robot.joint_names, c, t, r, hmat, q_tilde, hold, h_g)
    events, episodes = episodes_from_arrays(robot.joint_names, hold, t, hmat, found)
    return Diagnosis(
        robot=robot.name,
        joint_names=robot.joint_names,
        t=t.copy(),
        q_tilde=q_tilde,
        threshold=threshold,
        h=hmat,
        r=r,
        v=V,
        s=s,
        events=events,
        constants=c,
        iterations=iterations,
        episodes=episodes,
        restarts=tuple(det.restarts),
        design=det.design,
        calibration=det.calibration,
        guaranteed=guaranteed if det.calibration is not None else threshold,
        h_guaranteed=h_g,
        declared=declared,
        monitored=None if det.monitored.all() else det.monitored.copy(),
    )


def _rotor_blind(robot: Robot, log: Any) -> bool:
    """Whether the first joint's torque channel is missing: the rotor side cannot run, the link side can.

    Every row of the rotor-side observer needs the first joint's channels, the link side's
    row i only joint i's `tau_J`; so `diagnose` runs the link side alone on such a log (on
    the joints whose sensor reads) and a `ModelWarning` says why (`link=False` refuses).
    """
    missing = missing_channels(robot, log)
    if not missing[0]:
        return False
    sensors = missing_channels(robot, log, signals=("tau_J",))
    if sensors.all():
        return False  # nothing for the link side either: the rotor side's error says it
    names = ", ".join(robot.joint_names[i] for i in np.flatnonzero(missing))
    unread = ", ".join(robot.joint_names[i] for i in np.flatnonzero(sensors)) or "none"
    warnings.warn(
        f"the rotor side cannot run: the torque channels of {names} are missing, among them the "
        f"first joint's ({robot.joint_names[0]}), and every row of its observer needs it; the link "
        f"side runs alone (joints without a torque sensor reading, not monitored: {unread})",
        ModelWarning,
        stacklevel=3,
    )
    return True


def _monitored_joints(robot: Robot, log: Any) -> int | None:
    """The leading joints the rotor side can monitor when torque channels are missing (None: all).

    A missing channel on joint m leaves joints 0..m-1 (every row of the observer needs the
    first missing channel): a `ModelWarning` names them.

    Raises:
        LogError: the first joint's channel is missing (no joint can be monitored).
    """
    missing = missing_channels(robot, log)
    if not missing.any():
        return None
    m = int(np.argmax(missing))
    names = ", ".join(robot.joint_names[i] for i in np.flatnonzero(missing))
    if m == 0:
        raise LogError(
            f"no joint can be monitored: the torque channels of {names} are missing, among them "
            f"the first joint's ({robot.joint_names[0]}), and every row of the observer needs it"
        )
    warnings.warn(
        f"missing torque channels on {names}: joints 0-{m - 1} "
        f"({', '.join(robot.joint_names[:m])}) are monitored, the others are not (their rows "
        "of the observer need the first missing channel)",
        ModelWarning,
        stacklevel=3,
    )
    return m


def _velocities(
    det: Detector, log: Any, qd: np.ndarray | None
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """`(qd, fric_qd)`: the measured velocities of the residual and of the friction [rad/s].

    `qd` is the one the residual uses (velocity "measured", else None), `fric_qd` the one
    friction is evaluated at (friction_velocity "measured", else None).

    Raises:
        InputError: a velocity needed and missing, of the wrong shape, or given and not needed.
    """
    K, n = np.shape(log.q)
    if det.velocity == "measured":
        if qd is None:
            qd = getattr(log, "qd", None)
        if qd is None:
            raise InputError("`qd` (T, n) is required with velocity='measured' (the log has no `qd`)")
        qd = np.asarray(qd, dtype=float)
        if qd.shape != (K, n) or not np.all(np.isfinite(qd)):
            raise InputError(f"`qd` must be finite with shape ({K}, {n}), got {qd.shape}")
    fric_measured = det.friction is not None and det.friction_velocity == "measured"
    fric_qd = None  # the measured velocity friction is evaluated at, if it is
    if fric_measured:
        fric_qd = getattr(log, "qd", None) if qd is None else qd
        if fric_qd is None:
            raise InputError("friction_velocity='measured' needs `qd` or the log's `qd` (measured velocity)")
        fric_qd = np.asarray(fric_qd, dtype=float)
        if fric_qd.shape != (K, n) or not np.all(np.isfinite(fric_qd)):
            raise InputError(f"`qd` must be finite with shape ({K}, {n}), got {fric_qd.shape}")
    if det.velocity != "measured":
        if qd is not None and not fric_measured:
            raise InputError("`qd` given but neither velocity nor friction_velocity is 'measured'")
        qd = None  # the residual is q_tilde: a `qd` given serves the friction only
    return qd, fric_qd


def _rotor_side(
    det: Detector,
    log: Any,
    qd: np.ndarray | None,
    fric_qd: np.ndarray | None,
    v0: np.ndarray | None,
    batch: bool,
    max_iterations: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """The rotor-side observer over the log: `(q_tilde, v, threshold, guaranteed, iterations)`.

    Each stretch between gaps restarts the observer (as `Detector.update` does, with a
    `Restart` in `det.restarts`) and runs by the batch solve (`rotor.batch`) when it is
    regular, else sample by sample; `iterations` is 0 when every stretch ran sample by sample.
    """
    robot = det.robot
    t = np.asarray(log.t, dtype=float)
    steps = np.diff(t)
    Q = np.asarray(log.q, dtype=float)
    tau_m = np.asarray(log.tau_m, dtype=float)
    tau_J = np.asarray(log.tau_J, dtype=float)
    K, n = Q.shape
    # Segments between gaps; each starts the observer afresh (v = qd or 0 after a gap).
    cuts = (np.flatnonzero(steps > det.max_gap) + 1).tolist()
    bounds = list(zip([0, *cuts], [*cuts, K], strict=True))
    q_tilde = np.empty((K, n))
    V = np.empty((K, n))
    threshold = np.empty((K, n))
    guaranteed = np.empty((K, n))
    iterations = 0
    streamed = False
    # Where the log measures the velocity, the observer restarts after a gap at v = qd, as
    # `Detector.update` does when given `qd`: a gap while the arm moves faster than alpha
    # then raises no false alarm. (The start is the paper's, v(0) = v0 or 0.)
    measured = qd if qd is not None else getattr(log, "qd", None)
    measured = None if measured is None else np.asarray(measured, dtype=float)
    for a, b in bounds:
        if a == 0:
            det.reset(t[0], Q[0], v0)
        else:
            det.restarts.append(
                Restart(
                    t=float(t[a]),
                    reason="gap",
                    detail=f"{steps[a - 1]:.6g} s without samples after t = {float(t[a - 1])!r}",
                )
            )
            if measured is None or not np.all(np.isfinite(measured[a])):
                det.reset(t[a], Q[a])
            else:
                det.reset(t[a], Q[a], measured[a], measured=True)
        seg = slice(a, b)
        result = None
        # As `Detector.update` computes it (times 1/J), so that batch and streaming see the same
        # input; with torque_timing="before" each reading pairs with the previous command (the
        # first one of a segment with its own).
        tm = tau_m[seg]
        if det.torque_timing == "before":
            tm = np.vstack([tm[:1], tm[:-1]])
        U = (tm - tau_J[seg]) * (1.0 / robot.J)
        U_obs = U
        if fric_qd is not None and det.friction is not None:
            U_obs = U - det.friction.torque(fric_qd[seg], tau_J[seg]) * (1.0 / robot.J)
        # A segment with an absurd sample runs sample by sample: the observer restarts there.
        if batch and b - a > 1 and not det.is_absurd(tau_m[seg], tau_J[seg]) and _regular(t[seg]):
            result = _batch(det, t[seg], Q[seg], U_obs, max_iterations, tau_J[seg])
        if result is None:
            qd_seg = None if qd is None else qd[seg]
            if fric_qd is not None:
                qd_seg = fric_qd[seg]
            qt, v, thr, gthr = _streaming(det, t[seg], Q[seg], tau_m[seg], tau_J[seg], qd_seg)
            streamed = True
        else:
            qt, v, iters = result
            iterations = max(iterations, iters)
            jump = det.jump_part(t[seg], U)  # input jumps inside a sample (`JumpBound`)
            gthr = det.threshold_schedule(t[seg]) + jump
            thr = gthr
            cal = det.calibration
            if cal is not None:
                # As `Detector.update`: x_i sigma_i(||v||^2, ||du/dt||^2) + the start-up part.
                rate2 = np.zeros(b - a)
                rate2[1:] = np.sum((np.diff(U, axis=0) / np.diff(t[seg])[:, None]) ** 2, axis=1)
                thr = cal.threshold(np.sum(v**2, axis=1), rate2) + det.startup_part(t[seg] - t[a]) + jump
        q_tilde[seg], V[seg], threshold[seg], guaranteed[seg] = qt, v, thr, gthr
    return q_tilde, V, threshold, guaranteed, 0 if streamed and not iterations else iterations


def _calibration_parts(
    robot: Robot,
    log: Any,
    calibration: object,
    link: bool | LinkObserver | LinkCalibration | None,
    rotor: bool = True,
) -> tuple[bool | LinkObserver | LinkCalibration | None, RotorCalibration | None]:
    """`(link, rotor part)` of `diagnose` for its `calibration` argument (see there).

    `rotor=False`: the rotor side cannot run on this log (`_rotor_blind`), as without `tau_m`.
    """
    if calibration is None:
        return link, None
    if isinstance(calibration, RotorCalibration):
        return link, calibration if rotor else None
    if not isinstance(calibration, Calibration):
        raise InputError(f"`calibration` must be a jtfdi.Calibration, got {type(calibration).__name__}")
    calibration.check(robot)
    has_tau_m = rotor and getattr(log, "tau_m", None) is not None
    if calibration.link is not None and (link is True or (link is None and not has_tau_m)):
        link = calibration.link  # the link side runs as without a calibration: on request, or alone
    part = calibration.rotor if has_tau_m else None
    if part is None and has_tau_m:
        warnings.warn(
            "the calibration has no rotor part: the rotor side runs with guaranteed thresholds",
            ModelWarning,
            stacklevel=3,
        )
    return link, part


def _checked_alpha(log: Any, options: dict[str, Any]) -> dict[str, Any]:
    """`options`, after checking `alpha` against the log's largest speed (`masks.peak_speed`).

    The start-up part of the thresholds and the velocity clip of the `Td` term rest on
    `||qd|| <= alpha` for the fault-free motion. A log that moves faster than the alpha in
    force (given, the default 0.1 rad/s, or a calibration's) gets a `ModelWarning` naming
    both speeds and the alpha that would cover it. Not an error, and alpha is not changed:
    after a fault the arm may rightly move faster than the fault-free bound, and the batch
    result stays the streaming `Detector`'s with the same settings (`jtfdi diagnose` widens
    the default itself, and `jtfdi.calibrate` takes alpha from the data).
    """
    speed, source = peak_speed(log)
    cal = options.get("calibration")
    given = options.get("alpha")
    alpha, what = (
        (cal.alpha, "the calibration's")
        if cal is not None
        else ((float(given), "the given") if given is not None else (DEFAULT_ALPHA, "the default"))
    )
    if speed > alpha:
        warnings.warn(
            f"the log moves at up to {speed:.3g} rad/s ({source} velocity), faster than {what} alpha = "
            f"{alpha:.3g} rad/s: the thresholds hold only while the fault-free motion stays within alpha; "
            f"pass alpha >= {speed:.3g} (e.g. {ALPHA_MARGIN * speed:.3g}) or calibrate on such motion",
            ModelWarning,
            stacklevel=3,
        )
    return options


def _rotorless(robot: Robot, log: Any, options: Mapping[str, Any]) -> Diagnosis:
    """The diagnosis of a log without `tau_m` before its link side runs: no rotor part (`Diagnosis.sides`)."""
    check_log(robot, log, tau_m=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ModelWarning)
        declared = {key: value for key, value in declared_options(log).items() if key not in options}
    n = robot.n
    empty = np.zeros((0, n))
    return Diagnosis(
        robot=robot.name,
        joint_names=robot.joint_names,
        t=np.asarray(log.t, dtype=float).copy(),
        q_tilde=empty,
        threshold=empty.copy(),
        h=np.zeros((0, n), dtype=bool),
        r=np.zeros((0, n), dtype=bool),
        v=empty.copy(),
        s=None,
        events=(),
        constants=None,
        iterations=0,
        declared=declared,
        sides=("link",),
    )
