"""Batch diagnosis of a log: the same observer, thresholds and signatures as `Detector`, vectorised.

For a regularly sampled log the observer's recursion is linear per joint
except for the small `Td(q, v) v` term. The batch form takes the log in
blocks of `BLOCK` samples: the joint axes of every sample by vectorised
forward kinematics, then the recursion as a fixed point: filter
(scipy.signal.lfilter, exact FOH coefficients), recompute the `Td` term from
the new velocity estimates, repeat until they stop changing (to 1e-13 of
their scale); the block's last state starts the next. `Td v` and the solve
with `T` are O(n) per sample (ERRATA section 1's closed form), and memory
beyond the (T, n) results is per block. The result is the streaming
detector's, sample for sample, to rounding. An irregularly sampled log runs
through `Detector.update` sample by sample.

Beside it, on request or when the log has no motor torque, the link-side
residual (`link.LinkObserver`, driven by the measured `tau_J`) runs on the
same log, and the two are read together (`classify`): an event of the rotor
side alone is an actuator fault, an episode of the link side alone is a
contact, and both on the same joint with opposite signs and amplitudes that
agree within their error bounds are a bias of the torque sensor.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.signal import lfilter

from .._checks import describe_bound
from ..exceptions import InputError, LogError, ModelWarning
from ..io.log import check_log, missing_channels
from ..model.kinematics import AxisChain, Tdot_times, solve_T
from ..model.robot import Robot
from .calibration import ALPHA_MARGIN, DEFAULT_ALPHA, Calibration, RotorCalibration
from .classification import Incident, classify
from .classification import link_threshold as _link_threshold
from .design import Design
from .events import Episode, FaultEvent, episodes_from_arrays, events_from_arrays, settling_time, signature
from .link import (
    Contact,
    LinkCalibration,
    LinkObserver,
    LinkResidual,
    Sampling,
    difference_velocity,
)
from .observer import GAP_PERIODS, Detector, Restart, foh_matrices
from .samples import exclusion_mask, peak_speed, reader_flags, starts_at_rest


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
            (0: sample by sample).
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


def declared_options(log: Any) -> dict[str, Any]:
    """Detector settings a log declares in its metadata: noise bound, encoder resolution, timing.

    `jtfdi.simulate` records them (`noise_bound` = bounds of the torque-sensor and
    motor noise, `q_resolution` = 2 pi / encoder counts, `torque_timing`); a recorded
    log may carry the same keys. Gaussian noise has no bound: its log declares the
    bounded part only, and this warns.

    Raises:
        LogError: a declared value is not a number (or list of numbers), e.g. `noise_bound: "lots"`.
    """
    try:
        return _declared_options(log)
    except (TypeError, ValueError) as err:
        if isinstance(err, LogError):
            raise
        raise LogError(f"the log's metadata is malformed: {err}") from err


def _number(meta: Mapping, key: str, *, scalar: bool = False) -> Any:
    """`meta[key]` as a float, or a float array when a list (a per-joint value)."""
    value = meta[key]
    if isinstance(value, (list, tuple)) and not scalar:
        try:
            return np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            pass
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    raise LogError(f"the log's metadata `{key}` must be a number or a list of numbers, got {value!r}")


def _declared_options(log: Any) -> dict[str, Any]:
    meta = getattr(log, "metadata", None) or {}
    out: dict[str, Any] = {}
    if meta.get("torque_timing") is not None:
        out["torque_timing"] = meta["torque_timing"]
    noise = meta.get("noise") if isinstance(meta.get("noise"), Mapping) else {}
    if meta.get("noise_bound") is not None:
        out["noise_bound"] = _number(meta, "noise_bound")
    elif noise:
        out["noise_bound"] = _number({"torque_bound": 0.0, **noise}, "torque_bound", scalar=True) + _number(
            {"motor_bound": 0.0, **noise}, "motor_bound", scalar=True
        )
    if noise and (
        _number({"torque_std": 0.0, **noise}, "torque_std", scalar=True) > 0
        or _number({"motor_std": 0.0, **noise}, "motor_std", scalar=True) > 0
    ):
        warnings.warn(
            "the log's noise is partly Gaussian, which no bound covers: the declared noise bound is "
            f"its bounded part ({describe_bound(out.get('noise_bound', 0.0), 'N m')}); "
            "pass `noise_bound=` or calibrate",
            ModelWarning,
            stacklevel=4,
        )
    if meta.get("q_resolution") is not None:
        resolution = _number(meta, "q_resolution")  # a list stays a list, as the metadata had it
        out["q_resolution"] = resolution.tolist() if isinstance(resolution, np.ndarray) else resolution
    elif noise and noise.get("encoder_counts") is not None:
        counts = _number(noise, "encoder_counts")
        out["q_resolution"] = (
            (2.0 * math.pi / counts).tolist() if np.ndim(counts) else 2.0 * math.pi / float(counts)
        )
    return out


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
            (`samples.exclusion_mask`). Their thresholds are inf, on both sides, so they raise
            no flag and no event, as an unmonitored joint. The observer runs through them (no
            restart), so its residual after them is the same as without the mask.
        honour_flags: also leave untested the samples a reader flagged stale or repeated
            (the Kinova reader's `extra["stale_sample"]`, the Franka reader's
            `extra["repeated"]`) and, on the rotor side, `samples.STALE_HOLD` after each
            (`samples.reader_flags`). Default True.
        calibration: a `jtfdi.Calibration` (`jtfdi.calibrate`): its rotor part sets the
            rotor side's thresholds, gains, friction and `alpha` (a log that moves faster
            than the alpha in force warns, `_checked_alpha`), its link part the link side's
            observer and thresholds (when the link side runs:
            `link=True`, or a log without `tau_m`). A rotor part alone (`RotorCalibration`) is taken too.
        link: whether and how the link side runs (above).
        link_velocity: the link side's velocity: `"auto"`, `"measured"`, `"difference"` or
            `"rotor"` (the rotor observer's `v`; needs the rotor side).
        **detector_options: `k`, `L`, `alpha`, `noise_bound`, `velocity`, `q_resolution`,
            `torque_timing`, `thresholds`, `max_gap`, `sample_period`, ... of `Detector`
            (without the rotor side only `noise_bound` is read).

    Returns:
        The diagnosis.

    Raises:
        LogError: the log does not belong to the robot, is malformed, has no `tau_m` with
            `link=False`, or lacks the velocity asked for.
        InputError: bad detector or link options, `qd` or `exclude` of the wrong shape or type.
    """
    link, rotor_cal = _calibration_parts(robot, log, calibration, link)
    if rotor_cal is not None:
        detector_options = {**detector_options, "calibration": rotor_cal}
    sides = diagnosis_sides(log, link)
    qd_given = qd  # the link side may use it whatever the rotor side does with it
    n_t = len(np.asarray(log.t))
    skip = exclusion_mask(np.asarray(log.t, dtype=float), exclude, robot.n)
    link_skip = skip.copy()
    if honour_flags:
        skip |= reader_flags(log, robot.n)
        link_skip |= reader_flags(log, robot.n, hold=0.0, repeated=False)
    if "rotor" not in sides:
        return _link_only(robot, log, link, link_velocity, qd, detector_options, link_skip)
    check_log(robot, log)
    assert skip.shape == (n_t, robot.n)
    detector_options = _checked_alpha(log, detector_options)
    declared = {key: value for key, value in declared_options(log).items() if key not in detector_options}
    options = {**declared, **detector_options}
    if "monitored" not in options:
        missing = missing_channels(robot, log)
        if missing.any():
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
                stacklevel=2,
            )
            options["monitored"] = m
    t = np.asarray(log.t, dtype=float)
    steps = np.diff(t)
    if "sample_period" not in options:
        options["sample_period"] = float(np.median(steps))
    det = Detector(robot, **options)
    Q = np.asarray(log.q, dtype=float)
    tau_m = np.asarray(log.tau_m, dtype=float)
    tau_J = np.asarray(log.tau_J, dtype=float)
    K, n = Q.shape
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
    # Segments between gaps; each starts the observer afresh (v = 0 after a gap).
    cuts = (np.flatnonzero(steps > det.max_gap) + 1).tolist()
    bounds = list(zip([0, *cuts], [*cuts, K], strict=True))
    q_tilde = np.empty((K, n))
    V = np.empty((K, n))
    threshold = np.empty((K, n))
    guaranteed = np.empty((K, n))
    iterations = 0
    streamed = False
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
            det.reset(t[a], Q[a])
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
    d = Diagnosis(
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
        iterations=0 if streamed and not iterations else iterations,
        episodes=episodes,
        restarts=tuple(det.restarts),
        design=det.design,
        calibration=det.calibration,
        guaranteed=guaranteed if det.calibration is not None else threshold,
        h_guaranteed=h_g,
        declared=declared,
        monitored=None if det.monitored.all() else det.monitored.copy(),
    )
    # The link side and the classification (issue 12).
    if "link" not in sides:
        return d
    return _with_link(robot, log, d, link, link_velocity, qd_given, detector_options, link_skip)


def _calibration_parts(
    robot: Robot, log: Any, calibration: object, link: bool | LinkObserver | LinkCalibration | None
) -> tuple[bool | LinkObserver | LinkCalibration | None, RotorCalibration | None]:
    """`(link, rotor part)` of `diagnose` for its `calibration` argument (see there)."""
    if calibration is None:
        return link, None
    if isinstance(calibration, RotorCalibration):
        return link, calibration
    if not isinstance(calibration, Calibration):
        raise InputError(f"`calibration` must be a jtfdi.Calibration, got {type(calibration).__name__}")
    calibration.check(robot)
    has_tau_m = getattr(log, "tau_m", None) is not None
    if calibration.link is not None and (link is True or (link is None and not has_tau_m)):
        link = calibration.link  # the link side runs as without a calibration: on request, or alone
    rotor = calibration.rotor
    if rotor is None and has_tau_m:
        warnings.warn(
            "the calibration has no rotor part: the rotor side runs with guaranteed thresholds",
            ModelWarning,
            stacklevel=3,
        )
    return link, rotor


def _checked_alpha(log: Any, options: dict[str, Any]) -> dict[str, Any]:
    """`options`, after checking `alpha` against the log's largest speed (`samples.peak_speed`).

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


def _regular(t: np.ndarray) -> bool:
    """Every step is the mean step to 1e-12 of it, plus the rounding of the times themselves.

    (t = t0 + j dt rounded to doubles: steps jitter by an ulp of |t|.)
    """
    K = t.size
    h = float((t[-1] - t[0]) / (K - 1))
    tol = 1e-12 * h + 4.0 * float(np.spacing(max(abs(t[0]), abs(t[-1]))))
    return bool(np.all(np.abs(np.diff(t) - h) <= tol))


def _streaming(
    det: Detector, t: np.ndarray, Q: np.ndarray, tau_m: np.ndarray, tau_J: np.ndarray, qd: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(q_tilde, v, threshold, guaranteed), each (K, n), of `Detector.update` (reset done)."""
    steps = [
        det.update(float(t[j]), Q[j], tau_m[j], tau_J[j], None if qd is None else qd[j])
        for j in range(t.size)
    ]
    return (
        np.array([s.q_tilde for s in steps]),
        np.array([s.v for s in steps]),
        np.array([s.threshold for s in steps]),
        np.array([s.guaranteed for s in steps]),
    )


#: Samples per block of the batch solve: its (3, n, block) temporaries stay in cache, and
#: memory does not grow with the log.
BLOCK = 4096


def _groups(coefficients: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Joints sharing the same row of coefficients, as `(joints, row)` (one filter call each)."""
    rows, joint = np.unique(coefficients, axis=0, return_inverse=True)
    return [(np.flatnonzero(joint.reshape(-1) == g), rows[g]) for g in range(rows.shape[0])]


def _batch(
    det: Detector, t: np.ndarray, Q: np.ndarray, U: np.ndarray, max_iterations: int, TJ: np.ndarray
) -> tuple[np.ndarray, np.ndarray, int] | None:
    """The observer over a regularly sampled log, block by block, each block a fixed point.

    In a block of samples the recursion of `Detector.update` is linear once the
    `Td(q_j, v_{j-1}) v_{j-1}` term is known: the velocity estimates are
    iterated (term from the latest estimates, solve, FOH filter of w) until they
    change by at most 1e-13 of their scale; q_hat is filtered once at the end.
    The block's last state starts the next block, as the next sample would. `TJ` (K, n) is
    the measured `tau_J` a friction model's load term needs [N m].

    Returns:
        (q_tilde, v, iterations), or None if a block does not converge in `max_iterations`
        or the state becomes non-finite (the streaming loop then restarts where it must).
    """
    robot = det.robot
    K, n = Q.shape
    k = det.k
    k2 = k * k
    h = float((t[-1] - t[0]) / (K - 1))
    inv_N = 1.0 / robot.gear_ratio
    chain = AxisChain(robot.model)
    F = foh_matrices(k, det.L, h)  # (n, 2, 6): rows w, q_hat; columns w, q_hat, e0, q0, e1, q1
    w_filters = _groups(F[:, 0, [0, 2, 4]])
    q_filters = _groups(F[:, 1, [1]])
    cw, ce0, cq0, ce1, cq1 = (F[:, 1, c][:, None] for c in (0, 2, 3, 4, 5))
    state = det.state
    w_prev, qh_prev, v_prev = state["w"], state["q_hat"], state["v"]
    V_out = np.empty((K, n))
    QT_out = np.empty((K, n))
    # Sample 0, the reset: it only sets the input e.
    q_prev = Q[0].copy()
    Z = chain.axes(q_prev[:, None])
    vmax = det.velocity_clip[:, None]
    v_td = np.clip(v_prev[:, None], -vmax, vmax)
    # Friction at the estimated velocity is part of the fixed point (at the measured one, U has it).
    fric = det.friction if det.friction is not None and det.friction_velocity == "estimated" else None
    Jinv = (1.0 / robot.J)[:, None]
    u0 = U[:1].T if fric is None else U[:1].T - fric.torque(v_td.T, TJ[:1]).T * Jinv
    e_prev = solve_T(Z, u0 - Tdot_times(Z, v_td, inv_N), inv_N)[:, 0] - k2 * q_prev
    V_out[0] = v_prev
    QT_out[0] = q_prev - qh_prev
    iterations = 0
    for start in range(1, K, BLOCK):
        stop = min(start + BLOCK, K)
        m = stop - start
        Qb = np.ascontiguousarray(Q[start:stop].T)
        Ub = np.ascontiguousarray(U[start:stop].T)
        Z = chain.axes(Qb)
        V = np.zeros((n, m))  # the estimate of the first pass
        Vp = np.empty((n, m))
        Vp[:, 0] = v_prev
        W = np.empty((n, m))
        for it in range(1, max_iterations + 1):
            # The first pass leaves out the small Td term (V = 0 but for v_prev): the same
            # start as V = 0, without its cost.
            if it == 1 and fric is None:
                E = solve_T(Z, Ub, inv_N)
            else:
                Vp[:, 1:] = V[:, :-1]
                # The clip of `Detector.update` (it never acts while the thresholds hold).
                np.clip(Vp, -vmax, vmax, out=Vp)
                Ue = Ub if fric is None else Ub - fric.torque(Vp.T, TJ[start:stop]).T * Jinv
                E = solve_T(Z, Ue - Tdot_times(Z, Vp, inv_N), inv_N)
            E -= k2 * Qb
            # w_j = phi w_{j-1} + g0 e_{j-1} + g1 e_j, one call per distinct (phi, g0, g1).
            for rows, (phi, g0, g1) in w_filters:
                zi = (g0 * e_prev[rows] + phi * w_prev[rows])[:, None]
                W[rows] = lfilter([g1, g0], [1.0, -phi], E[rows], axis=1, zi=zi)[0]
            V_new = W + k * Qb
            change = float(np.max(np.abs(V_new - V)))
            V = V_new
            if change <= 1e-13 * max(1.0, float(np.max(np.abs(V)))):
                break
        else:
            return None
        iterations = max(iterations, it)
        # q_hat_j = phi_q q_hat_{j-1} + (cw w + ce0 e + cq0 q)_{j-1} + (ce1 e + cq1 q)_j
        x = ce1 * E + cq1 * Qb
        x[:, 0] += cw[:, 0] * w_prev + ce0[:, 0] * e_prev + cq0[:, 0] * q_prev
        x[:, 1:] += cw * W[:, :-1] + ce0 * E[:, :-1] + cq0 * Qb[:, :-1]
        QH = np.empty((n, m))
        for rows, (phi_q,) in q_filters:
            QH[rows] = lfilter([1.0], [1.0, -phi_q], x[rows], axis=1, zi=(phi_q * qh_prev[rows])[:, None])[0]
        V_out[start:stop] = V.T
        QT_out[start:stop] = (Qb - QH).T
        w_prev, e_prev, v_prev, qh_prev, q_prev = W[:, -1], E[:, -1], V[:, -1], QH[:, -1], Qb[:, -1]
    if not (np.all(np.isfinite(QT_out)) and np.all(np.isfinite(V_out))):
        return None
    return QT_out, V_out, iterations


# ------------------------------------------------------------------ link side and classification
#: Gain of the link-side observer `diagnose` builds [1/s] (the Franka study's choice: 1/K = 20 ms).
LINK_GAIN = 50.0
#: Relative model error of `P = M - J T`, `C` and `g` that `diagnose`'s guaranteed link thresholds
#: assume when no calibration is given (`LinkObserver`'s bound) [-].
LINK_MODEL_ERROR = 0.05
#: The link side's velocity sources `diagnose` takes (`link_velocity`).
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
    fresh = np.concatenate(
        [[True], np.any(np.diff(q, axis=0) != 0, axis=1) | np.any(np.diff(tau_J, axis=0) != 0, axis=1)]
    )
    idx = np.flatnonzero(fresh)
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
    source, velocity, window = _link_velocity(log, obs, choice, qd, rotor_v)
    # The rotor side's gap rule (its `max_gap`, GAP_PERIODS median steps): both sides restart there.
    max_gap = options.get("max_gap")
    if max_gap is None:
        period = options.get("sample_period")
        max_gap = GAP_PERIODS * float(
            np.median(np.diff(np.asarray(log.t, dtype=float))) if period is None else period
        )
    res = obs.residual(log, velocity=velocity, max_gap=float(max_gap))
    missing = missing_channels(robot, log)
    skip = skip | missing[None, :]  # a joint's missing tau_J: its row of (L) has no data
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


def _link_only(
    robot: Robot,
    log: Any,
    link: object,
    choice: str,
    qd: np.ndarray | None,
    options: Mapping[str, Any],
    skip: np.ndarray,
) -> Diagnosis:
    """The diagnosis of a log without `tau_m`: the link side alone, every episode a contact."""
    check_log(robot, log, tau_m=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ModelWarning)
        declared = {key: value for key, value in declared_options(log).items() if key not in options}
    res, setup, found = _run_link(robot, log, True if link is None else link, choice, qd, None, options, skip)
    n = robot.n
    empty = np.zeros((0, n))
    _, contacts, incidents = classify(robot.joint_names, (), (), res, found, rotor=False)
    t = np.asarray(log.t, dtype=float)
    gaps = tuple(
        Restart(
            t=x, reason="gap", detail=f"{x - t[k - 1]:.6g} s without samples after t = {float(t[k - 1])!r}"
        )
        for x, k in zip(res.restarts, np.searchsorted(t, res.restarts), strict=True)
    )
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
        restarts=gaps,
        declared=declared,
        sides=("link",),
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
