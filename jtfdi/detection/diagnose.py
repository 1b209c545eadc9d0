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
from .calibration import Calibration
from .design import Design
from .events import Episode, FaultEvent, episodes_from_arrays, events_from_arrays, settling_time, signature
from .observer import Detector, Restart, foh_matrices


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
        calibration: the calibration in force, or None (the thresholds are the guaranteed ones).
        guaranteed: (T, n) the guaranteed thresholds beside the calibrated ones (without a
            calibration, `threshold` itself).
        h_guaranteed: (T, n) bool, residual above the guaranteed threshold.
        monitored: (n,) True on the joints that were tested (None: all). A missing torque
            channel on joint m leaves joints 0..m-1 monitored (`Detector`'s `monitored`);
            the others have infinite thresholds and no events.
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
    calibration: Calibration | None = None
    guaranteed: np.ndarray | None = None
    h_guaranteed: np.ndarray | None = None
    monitored: np.ndarray | None = None

    @property
    def residual(self) -> np.ndarray:
        """(T, n) the residual the thresholds apply to: q_tilde, or s with measured velocity."""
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
        """(T, n) |residual| / threshold (inf where the threshold is 0 and the residual is not)."""
        res = np.abs(self.residual)
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.where(
                self.threshold > 0,
                res / np.where(self.threshold > 0, self.threshold, 1.0),
                np.where(res > 0, np.inf, 0.0),
            )
        return out

    def plot(
        self, path: str | Path | None = None, *, title: str | None = None, fault_time: float | None = None
    ) -> Any:
        """Residuals with their +-l_i(t) band and the signatures, as the paper's Figs. 2-4.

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
    """
    meta = getattr(log, "metadata", None) or {}
    out: dict[str, Any] = {}
    if meta.get("torque_timing") is not None:
        out["torque_timing"] = meta["torque_timing"]
    noise = meta.get("noise") if isinstance(meta.get("noise"), Mapping) else {}
    if meta.get("noise_bound") is not None:
        nb = meta["noise_bound"]
        out["noise_bound"] = np.asarray(nb, dtype=float) if isinstance(nb, (list, tuple)) else float(nb)
    elif noise:
        out["noise_bound"] = float(noise.get("torque_bound", 0.0)) + float(noise.get("motor_bound", 0.0))
    if noise and (float(noise.get("torque_std", 0.0)) > 0 or float(noise.get("motor_std", 0.0)) > 0):
        warnings.warn(
            "the log's noise is partly Gaussian, which no bound covers: the declared noise bound is "
            f"its bounded part ({describe_bound(out.get('noise_bound', 0.0), 'N m')}); "
            "pass `noise_bound=` or calibrate",
            ModelWarning,
            stacklevel=3,
        )
    if meta.get("q_resolution") is not None:
        out["q_resolution"] = meta["q_resolution"]
    elif noise and noise.get("encoder_counts") is not None:
        counts = np.asarray(noise["encoder_counts"], dtype=float)
        out["q_resolution"] = (
            (2.0 * math.pi / counts).tolist() if counts.ndim else 2.0 * math.pi / float(counts)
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
    exclude: np.ndarray | None = None,
    **detector_options: Any,
) -> Diagnosis:
    """Run the detector over a whole log.

    The log's declared settings (`declared_options`: noise bound, encoder
    resolution, torque timing) are used unless given here; a log that declares no
    noise bound and no `noise_bound=` warns that zero noise is assumed. The nominal
    sample period is the median step of the log; a step longer than the detector's
    `max_gap` (default 3 periods) is a gap: the observer restarts after it, as the
    streaming `Detector` does, and `Diagnosis.gaps` lists it. Without `k`, the gains
    are designed for the log's period and noise (`jtfdi.design`).

    Args:
        robot: the robot model (its joints must match the log's).
        log: a `jtfdi.Log` (or any object with `t`, `q`, `tau_m`, `tau_J`, `joint_names`).
        qd: (T, n) measured joint velocities [rad/s], for `velocity="measured"` (default:
            the log's `qd` when it has one).
        v0: (n,) initial velocity estimate [rad/s] (default 0).
        batch: use the vectorised solve for regularly sampled stretches (False: sample by sample).
        max_iterations: limit of the batch fixed point before falling back to the streaming loop.
        exclude: (T,) or (T, n) bool, True on samples whose residual is not tested (a (T,)
            mask applies to every joint): their thresholds are inf, so they raise no flag and
            no event, as an unmonitored joint. The observer runs through them (no restart),
            so its residual after them is the same as without the mask. For samples known to
            be corrupt, e.g. a joint whose position packet was repeated (the Kinova reader's
            `extra["stale_sample"]`) and the time its residual takes to recover. Default: none.
        **detector_options: `k`, `L`, `alpha`, `noise_bound`, `velocity`, `q_resolution`,
            `torque_timing`, `thresholds`, `max_gap`, `sample_period`, ... of `Detector`.

    Returns:
        The diagnosis.

    Raises:
        LogError: the log does not belong to the robot, is malformed, or has no `tau_m`.
        InputError: bad detector options, `qd` or `exclude` of the wrong shape or type.
    """
    check_log(robot, log)
    skip = _exclude_mask(exclude, len(log.t), robot.n)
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
    elif qd is not None:
        raise InputError("`qd` given but velocity is not 'measured'")
    fric_qd = None  # the measured velocity friction is evaluated at, if it is
    if det.friction is not None and det.friction_velocity == "measured":
        fric_qd = getattr(log, "qd", None) if qd is None else qd
        if fric_qd is None:
            raise InputError("friction_velocity='measured' needs the log's `qd` (measured velocity)")
        fric_qd = np.asarray(fric_qd, dtype=float)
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
            U_obs = U - det.friction.torque(fric_qd[seg]) * (1.0 / robot.J)
        if batch and b - a > 1 and _regular(t[seg]):
            result = _batch(det, t[seg], Q[seg], U_obs, max_iterations)
        if result is None:
            qd_seg = None if qd is None else qd[seg]
            if fric_qd is not None:
                qd_seg = fric_qd[seg]
            qt, v, thr, gthr = _streaming(det, t[seg], Q[seg], tau_m[seg], tau_J[seg], qd_seg)
            streamed = True
        else:
            qt, v, iters = result
            iterations = max(iterations, iters)
            gthr = det.threshold_schedule(t[seg])
            thr = gthr
            cal = det.calibration
            if cal is not None:
                # As `Detector.update`: x_i sigma_i(||v||^2, ||du/dt||^2) + the start-up part.
                rate2 = np.zeros(b - a)
                rate2[1:] = np.sum((np.diff(U, axis=0) / np.diff(t[seg])[:, None]) ** 2, axis=1)
                thr = cal.threshold(np.sum(v**2, axis=1), rate2) + det.startup_part(t[seg] - t[a])
        q_tilde[seg], V[seg], threshold[seg], guaranteed[seg] = qt, v, thr, gthr
    c = det.constants
    if not det.monitored.all():
        threshold[:, ~det.monitored] = np.inf
        guaranteed[:, ~det.monitored] = np.inf
    if skip is not None:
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


def _exclude_mask(exclude: object, T: int, n: int) -> np.ndarray | None:
    """`exclude` of `diagnose` as a (T, n) bool array (None: nothing excluded)."""
    if exclude is None:
        return None
    mask = np.asarray(exclude)
    if mask.dtype != bool:
        raise InputError(f"`exclude` must be a bool array (True = not tested), got dtype {mask.dtype}")
    if mask.shape == (T,):
        mask = np.repeat(mask[:, None], n, axis=1)
    if mask.shape != (T, n):
        raise InputError(f"`exclude` must have shape ({T},) or ({T}, {n}), got {mask.shape}")
    return mask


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
    det: Detector, t: np.ndarray, Q: np.ndarray, U: np.ndarray, max_iterations: int
) -> tuple[np.ndarray, np.ndarray, int] | None:
    """The observer over a regularly sampled log, block by block, each block a fixed point.

    In a block of samples the recursion of `Detector.update` is linear once the
    `Td(q_j, v_{j-1}) v_{j-1}` term is known: the velocity estimates are
    iterated (term from the latest estimates, solve, FOH filter of w) until they
    change by at most 1e-13 of their scale; q_hat is filtered once at the end.
    The block's last state starts the next block, as the next sample would.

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
    u0 = U[:1].T if fric is None else U[:1].T - fric.torque(v_td.T).T * Jinv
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
                Ue = Ub if fric is None else Ub - fric.torque(Vp.T).T * Jinv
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
