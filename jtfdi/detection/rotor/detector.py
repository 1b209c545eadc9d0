"""The 2n-order velocity observer of eq. (10), its residuals, thresholds and signatures (streaming).

Observer, ERRATA section 3 (w form, no joint velocity used):

    J T(q) wd + J Td(q, v) v + J T k w + J T k^2 q = tau_m - tau_J,   v = w + k q
    d(q_hat)/dt = L q_tilde + v,                                       q_tilde = q - q_hat

Solved for `wd` with `a = T(q)^-1 (J^-1 (tau_m - tau_J) - Td(q, v) v)`, each
joint is a linear system driven by `e = a - k^2 q` and `q`:

    wd     = -k w + e
    q_hat' = w - L q_hat + (k + L) q

Discretisation: between two samples the inputs `e` and `q` are taken linear
(first-order hold) and the linear system is integrated exactly (matrix
exponential of the augmented system). `a_j` is evaluated at sample j with
the velocity estimate of the previous sample in the small `Td(q, v) v` term
(its value at sample j is what the step computes). The time step comes from
`t`, so irregular sampling is handled exactly.

Signatures, eqs. (27)-(30) corrected: `h_i = |q_tilde_i| > l_i(t)` (or
`|s_i| > ||s|| bound` with measured velocity), `r_i = h_i AND NOT h_j, j < i`;
strict, because at the reset `l(0) = 0 = |q_tilde(0)|`.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from scipy.linalg import expm

from ..._checks import check_vector, finite, integer, nonnegative, per_joint, positive
from ...exceptions import ConcurrentUseError, InputError, ModelWarning
from ...model.kinematics import AxisChain
from ...model.robot import Robot
from ..calibration import Calibration, CalibrationError, RotorCalibration
from ..events import Episode, EventTracker, FaultEvent, signature
from ..friction import FrictionModel
from ..masks import GAP_PERIODS, Restart, absurd_limit, beyond
from ..settings import DetectorSettings
from . import _foh, _kernel
from .design import Design, design
from .thresholds import JumpBound, MonitoredSchedule, constants_for_period

#: This many gaps in a row (each right after the previous restart) say the sample period is wrong
#: (a few in a row happen in real logs: a publisher that stalls and sends stray messages).
GAP_RUN = 20
_F64 = np.dtype(np.float64)
_BOOL = np.dtype(bool)


#: How many distinct sample steps keep their FOH map in a Detector (a regular log has a few).
FOH_KEPT = 64


@dataclass(frozen=True)
class Step:
    """What the detector computed at one sample.

    Attributes:
        t: sample time [s].
        q_tilde: (n,) residual q - q_hat [rad].
        threshold: (n,) threshold l_i(t) of the residual used (eq. 40, or eq. 39 with
            measured velocity) [rad or rad/s].
        h: (n,) bool, residual at or above its threshold (eq. 28/30).
        r: (n,) bool, signature (eq. 27).
        v: (n,) observer velocity estimate [rad/s].
        s: (n,) composite error qd - v with measured velocity, else None [rad/s].
        events: events first raised at this sample.
        restarted: the observer restarted at this sample (after a gap or an overflow).
        guaranteed: (n,) the guaranteed threshold; with a calibration `threshold` is the
            calibrated one and this runs beside it (without, the same array).
        h_guaranteed: (n,) bool, residual above the guaranteed threshold (without a
            calibration, the same array as `h`).
    """

    t: float
    q_tilde: np.ndarray
    threshold: np.ndarray
    h: np.ndarray
    r: np.ndarray
    v: np.ndarray
    s: np.ndarray | None = None
    events: tuple[FaultEvent, ...] = ()
    restarted: bool = False
    guaranteed: np.ndarray | None = None
    h_guaranteed: np.ndarray | None = None


def _new_step(
    t: float,
    q_tilde: np.ndarray,
    threshold: np.ndarray,
    h: np.ndarray,
    r: np.ndarray,
    v: np.ndarray,
    s: np.ndarray | None,
    events: tuple[FaultEvent, ...],
    restarted: bool = False,
    guaranteed: np.ndarray | None = None,
    h_guaranteed: np.ndarray | None = None,
) -> Step:
    """`Step(...)` without the frozen dataclass's per-field `object.__setattr__` (1 us per sample)."""
    step = object.__new__(Step)
    step.__dict__.update(
        t=t,
        q_tilde=q_tilde,
        threshold=threshold,
        h=h,
        r=r,
        v=v,
        s=s,
        events=events,
        restarted=restarted,
        guaranteed=threshold if guaranteed is None else guaranteed,
        h_guaranteed=h if h_guaranteed is None else h_guaranteed,
    )
    return step


def foh_matrices(k: float, L: np.ndarray, dt: float) -> np.ndarray:
    """Exact first-order-hold discretisation of each joint's observer, for a step dt.

    Per joint, state x = (w, q_hat), inputs p = (e, q), `x' = A x + B p` with
    `A = [[-k, 0], [1, -L]]`, `B = [[1, 0], [0, k + L]]`, and `p` linear over
    the step: `x1 = Phi x0 + Ga p0 + Gb (p1 - p0)`.

    Args:
        k: observer gain [1/s].
        L: (n,) gains [1/s].
        dt: step [s] (> 0).

    Returns:
        (n, 2, 6) array `[Phi, Ga - Gb, Gb]`, so that `x1 = M @ (x0, p0, p1)`.
    """
    # One matrix exponential per distinct gain (scipy's expm treats a stack one matrix at a
    # time, so joints sharing a gain get the same bits either way).
    L_unique, joint = np.unique(L, return_inverse=True)
    n = L_unique.shape[0]
    M = np.zeros((n, 6, 6))
    M[:, 0, 0] = -k
    M[:, 1, 0] = 1.0
    M[:, 1, 1] = -L_unique
    M[:, 0, 2] = 1.0
    M[:, 1, 3] = k + L_unique
    M[:, 2, 4] = 1.0 / dt
    M[:, 3, 5] = 1.0 / dt
    E = expm(M * dt)
    Phi, Ga, Gb = E[:, :2, :2], E[:, :2, 2:4], E[:, :2, 4:6]
    return np.concatenate([Phi, Ga - Gb, Gb], axis=2)[joint.reshape(-1)]


class _StartupPart:
    """`with_s0(tau) - without_s0(tau)` of two cascade schedules on one grid, clipped at 0."""

    def __init__(self, with_s0: Any, without_s0: Any) -> None:
        self._a, self._b = with_s0, without_s0
        self.table = np.maximum(with_s0.table - without_s0.table, 0.0)

    def __call__(self, tau: np.ndarray | float) -> np.ndarray:
        return np.maximum(self._a.residual(tau) - self._b.residual(tau), 0.0)


@lru_cache(maxsize=256)
def _foh_cached(k: float, L: tuple[float, ...], dt: float) -> np.ndarray:
    """`foh_matrices` for a step, cached (a regular log needs a few, the compiled step reads them)."""
    return foh_matrices(k, np.array(L), dt)


@lru_cache(maxsize=256)
def step_map(k: float, L: tuple[float, ...], dt: float) -> np.ndarray:
    """The linear part of one observer step of `dt` as a single (4n, 7n) matrix (cached).

    It maps `x = (a0, q0, a1, q1, w, q_hat, v)` (the inputs `a` and `q` at the
    previous and the new sample, then the state at the previous sample) to
    `(w, q_hat, v, q_tilde)` at the new sample: the FOH map of `foh_matrices`
    with `e = a - k^2 q` folded into the input columns, then `v = w + k q` and
    `q_tilde = q - q_hat` as extra rows (the v columns are zero: v enters the
    step only through `a`).
    """
    F = foh_matrices(k, np.array(L), dt)
    n = len(L)
    k2 = k * k
    M = np.zeros((4 * n, 7 * n))
    idx = np.arange(n)
    for row in range(2):
        c = F[:, row]  # (n, 6): columns w, q_hat, e0, q0, e1, q1
        r = row * n + idx
        M[r, 4 * n + idx] = c[:, 0]
        M[r, 5 * n + idx] = c[:, 1]
        M[r, idx] = c[:, 2]
        M[r, n + idx] = c[:, 3] - k2 * c[:, 2]
        M[r, 2 * n + idx] = c[:, 4]
        M[r, 3 * n + idx] = c[:, 5] - k2 * c[:, 4]
    M[2 * n : 3 * n] = M[:n]
    M[2 * n + idx, 3 * n + idx] += k
    M[3 * n :] = -M[n : 2 * n]
    M[3 * n + idx, 3 * n + idx] += 1.0
    return M


class Detector:
    """Streaming fault detector: observer (10), residuals, thresholds and signatures (27).

    `Detector(robot, settings)` with a `DetectorSettings` (`jtfdi.detection.settings`:
    every option, validated, with its units), or `Detector(robot, k=..., L=..., dt=...)`
    with the same options as keywords (they build the settings), or both: the keywords
    replace those fields of `settings`. `Detector.settings` is the object in force as
    given (a calibration's gains, period and friction are applied on top of it).

    Args:
        robot: the robot model.
        settings: the detector's settings (default `DetectorSettings()`: designed gains,
            cascade thresholds, the sample period from the first step).
        **options: fields of `DetectorSettings` (`k`, `L`, `alpha`, `noise_bound`,
            `velocity`, `dt`, `sample_torque_bound`, `q_resolution`, `torque_timing`,
            `bounds`, `thresholds`, `max_gap`, `kernel`, `calibration`, `friction`,
            `friction_velocity`, `monitored`, `absurd_torque`, `max_delay`), keyword-only.

    Attributes:
        settings: the `DetectorSettings` given (with the keyword options applied).
        kinematics: the detector's own `Kinematics` (a Pinocchio Data of its own, so
            detectors of one robot may run in different threads).
        design: the gain design when the gains were designed, else None.
        monitored: (n,) True on the joints that are tested.

    Raises:
        InputError: an unknown option, non-positive gains, negative noise bound, wrong
            shapes; designed gains without a sample period (`dt`).
        GainError: paper thresholds with gains too low for any beta > 0 (ERRATA section 4).
        CalibrationError: a calibration of another robot, rate or gains, or without a rotor part.
    """

    def __init__(self, robot: Robot, settings: DetectorSettings | None = None, **options: Any) -> None:
        settings = DetectorSettings.from_options(options, settings)
        self.settings = settings
        self.robot = robot
        s = self._calibrated(robot, settings)
        self._options(robot, s)
        self._gains(robot, s)
        self._buffers(robot, s)

    @staticmethod
    def _calibrated(robot: Robot, s: DetectorSettings) -> DetectorSettings:
        """`s` with a calibration's gains, period, velocity bound, noise bound and friction in force."""
        calibration = s.calibration
        if isinstance(calibration, Calibration):
            # The rotor part drives this detector; the link part is the link side's (`diagnose`).
            calibration.check(robot, s.dt)
            if calibration.rotor is None:
                raise CalibrationError(
                    "the calibration has no rotor part (it was learned from logs without tau_m): "
                    "the rotor-side detector cannot use it; the link side can (`jtfdi.diagnose`)"
                )
            calibration = calibration.rotor
        if calibration is None:
            return s
        if not isinstance(calibration, RotorCalibration):
            raise InputError(f"`calibration` must be a jtfdi.Calibration, got {type(calibration).__name__}")
        calibration.check(robot, s.dt)
        if s.k is not None and (
            s.k != calibration.k or (s.L is not None and np.any(np.asarray(s.L) != calibration.L))
        ):
            raise CalibrationError(
                f"the calibration was learned with k = {calibration.k:g} and L = "
                f"{calibration.L.tolist()}: give no gains, or those"
            )
        friction, friction_velocity = s.friction, s.friction_velocity
        if friction is None and calibration.friction is not None:
            friction = FrictionModel.from_dict(calibration.friction)
            friction_velocity = calibration.friction_velocity
        return dataclasses.replace(
            s,
            calibration=calibration,
            k=calibration.k,
            L=calibration.L,
            dt=calibration.dt,
            alpha=calibration.alpha,
            noise_bound=calibration.noise_bound if s.noise_bound is None else s.noise_bound,
            torque_timing=calibration.torque_timing if s.torque_timing == "after" else s.torque_timing,
            friction=friction,
            friction_velocity=friction_velocity,
        )

    def _options(self, robot: Robot, s: DetectorSettings) -> None:
        """The options that need the robot (shapes, the friction's joints), and the period."""
        n = robot.n
        self.calibration = s.calibration
        friction = s.friction
        if friction is not None and not isinstance(friction, FrictionModel):
            raise InputError(f"`friction` must be a jtfdi.FrictionModel, got {type(friction).__name__}")
        if friction is not None and friction.n != n:
            raise InputError(f"`friction` has {friction.n} joints, the robot {n}")
        self.friction = friction
        self.friction_velocity = s.friction_velocity
        self._fric_measured = friction is not None and s.friction_velocity == "measured"
        self.velocity = s.velocity
        self.thresholds = s.thresholds
        if s.monitored is None:
            self.monitored = np.ones(n, dtype=bool)
        else:
            m = integer(s.monitored, "monitored", 1)
            if m > n:
                raise InputError(f"`monitored` must be at most the {n} joints, got {m}")
            self.monitored = np.arange(n) < m
        self._all_monitored = bool(self.monitored.all())
        self._unmonitored = np.where(self.monitored, 0.0, math.inf)
        self.torque_timing = s.torque_timing
        self._before = s.torque_timing == "before"
        noise_bound = s.noise_bound
        if noise_bound is None:
            warnings.warn(
                "no noise bound declared: the guaranteed thresholds assume zero unmodelled "
                "rotor-side torque (sensor noise, friction); pass `noise_bound=` [N m]",
                ModelWarning,
                stacklevel=3,
            )
            noise_bound = 0.0
        self.noise_bound = per_joint(noise_bound, n, "noise_bound")
        self.alpha = positive(s.alpha, "alpha")
        self._period = None if s.dt is None else positive(s.dt, "dt")
        self._period_inferred = s.dt is None
        self._busy = threading.Lock()  # `update` from two threads at once raises
        self._gap_run = 0  # gaps in a row, each right after the previous restart
        self._before_gap: float | None = None  # the time before the gap the observer restarted after
        self._fixed_cd = (
            None
            if s.sample_torque_bound is None
            else nonnegative(s.sample_torque_bound, "sample_torque_bound")
        )
        self._max_gap = None if s.max_gap is None else positive(s.max_gap, "max_gap")
        #: Steps up to this are regular [s] (`max_gap`; -1 until the period is known: the first
        #: step sets it).
        self._gap_limit = -1.0 if self._period is None else self.max_gap
        q_res = np.broadcast_to(np.asarray(s.q_resolution, dtype=float), (n,)).copy()
        if not np.all(np.isfinite(q_res) & (q_res >= 0)):
            raise InputError(
                f"`q_resolution` must be finite and >= 0, scalar or ({n},), got {s.q_resolution!r}"
            )
        self.q_resolution = q_res
        self.bounds = s.bounds if s.bounds is not None else robot.bounds()

    def _gains(self, robot: Robot, s: DetectorSettings) -> None:
        """The gains `k`, `L`: given, or designed for the period and the noise bound (`jtfdi.design`)."""
        n = robot.n
        self.design: Design | None = None
        k, L = s.k, s.L
        if k is None:
            if self._period is None:
                raise InputError(
                    "the gains are designed for the sample period: pass `dt=` [s], or the gains `k=` and `L=`"
                )
            friction = self.friction
            self.design = design(
                robot,
                self._period,
                noise_bound=self.noise_bound,
                q_resolution=self.q_resolution,
                alpha=self.alpha,
                thresholds=self.thresholds,
                bounds=self.bounds,
                friction_lipschitz=(
                    friction.lipschitz
                    if friction is not None and self.friction_velocity == "estimated"
                    else None
                ),
                max_delay=s.max_delay,
            )
            k, L = self.design.k, self.design.L
        self.k = positive(k, "k")
        L = self.k if L is None else L
        L_arr = (
            np.broadcast_to(np.asarray(L, dtype=float), (n,)).copy()
            if np.ndim(L) == 0
            else np.asarray(L, dtype=float)
        )
        if L_arr.shape != (n,):
            raise InputError(f"`L` must be a scalar or have shape ({n},), got {L_arr.shape}")
        if not np.all(np.isfinite(L_arr) & (L_arr > 0)):
            raise InputError(f"`L` must be finite and > 0, got {L_arr}")
        self.L = L_arr

    def _buffers(self, robot: Robot, s: DetectorSettings) -> None:
        """The per-sample machinery: kernel, workspace, events, FOH maps, constants in force."""
        n = robot.n
        self.kinematics = robot.new_kinematics()
        self._Jinv = 1.0 / robot.J
        self._k2 = self.k**2
        self._n = n
        self._shape = (n,)
        self._ones = np.ones(n)
        self._map_dt = math.nan
        self._map = np.zeros((4 * n, 7 * n))
        self._L_key = tuple(self.L.tolist())
        self._vbuf = np.empty(n)
        self._zeros = np.zeros(n)
        self._restarts: list[Restart] = []
        #: Gaps not yet written as `Restart`s, (t, step, t before): the sample that restarts
        #: after a gap appends a tuple; `restarts` formats them when read.
        self._gaps: list[tuple[float, float, float]] = []
        #: The observer restarts at the next compiled step (`_restart`, numba kernel).
        self._fresh = False
        #: Constants and period in force after the last in-place restart (`_restart`).
        self._fresh_in_force: tuple[Any, float | None] | None = None
        compiled = self.thresholds == "cascade" and self.velocity is None
        if s.kernel == "numba" and not (compiled and _kernel.AVAILABLE):
            raise InputError(
                "kernel='numba' needs numba installed (`pip install numba`), the cascade thresholds "
                "and velocity=None; use kernel='python' or 'auto'"
            )
        self.kernel = "numba" if s.kernel != "python" and compiled and _kernel.AVAILABLE else "python"
        # One workspace for the compiled step; the event state lives in it for both paths.
        self._ws = _kernel.workspace(n)
        self._sc = _kernel.W_BLOCKS * n  # offset of its scalars
        self._events = EventTracker(
            robot.joint_names,
            self.constants_for(self._period),
            state=self._ws[_kernel.W_EVENTS * n : _kernel.W_PREV * n].reshape(_kernel.EV_ROWS, n),
            chain_end=self._ws[self._sc + _kernel.S_CHAIN : self._sc + _kernel.S_CHAIN + 1],
        )
        numba = self.kernel == "numba"
        self._chain = AxisChain(robot.model).matrices() if numba else None
        self._step: Any = _kernel.compiled_step() if numba else None
        self._restart_ws: Any = _kernel.compiled_restart() if numba else None
        self._fm = np.zeros((n, 2, 6))
        self._fm_buf = np.zeros((n, 2, 6))
        #: FOH maps of the steps seen so far (a regular log's step rounds to a few values:
        #: those are computed once; a jittered one fills the cache, then uses the closed form).
        self._fm_seen: dict[float, np.ndarray] = {}
        self._fill: Any = _foh.compiled_fill() if numba else _foh.fill
        self._cache: dict[tuple, Any] = {}
        first = self.constants_for(self._period)
        limit = np.asarray(robot.model.effortLimit, dtype=float)[:n] if robot.model.nv == n else None
        self._jump = JumpBound(first, limit) if first.kind == "cascade" else None
        self.absurd_torque = absurd_limit(s.absurd_torque, limit, n)
        self._schedule: Any = None
        self._in_force: Any = None
        self._use(first)
        #: The initial error bound of an in-place restart (v0 = 0), one array for every restart.
        self._fresh_v = np.zeros(n)  # v at the next compiled restart (`_restart`)
        self._s0_fresh: float | np.ndarray = (
            np.full(n, self.alpha) if self.thresholds == "cascade" else 2.0 * self.alpha
        )
        self._t0: float | None = None
        self.reset_pending = True
        if numba:
            # Compile (or load from numba's cache) the step and the restart now, on scratch
            # copies: neither the first sample nor the first gap pays for it in the loop.
            zeros = np.zeros(n)
            step, restart = _kernel.compiled_step(), _kernel.compiled_restart()
            step(
                self._ws.copy(),
                self._kc,
                self._fm,
                self._table,
                zeros,
                zeros,
                zeros,
                zeros,
                0.0,
                False,
                zeros,
            )
            restart(self._ws.copy(), zeros, zeros, self.k, 0.0)
            self._fill(np.zeros((n, 2, 6)), self.k, self.L, 1e-3)  # the closed-form FOH step too

    # ---------------------------------------------------------------- constants
    def constants_for(self, dt: float | None, s0: float | np.ndarray | None = None) -> Any:
        """The threshold constants of this detector for a sample period `dt` [s].

        Args:
            dt: sample period [s] for the discretisation bound c_d (ignored when
                `sample_torque_bound` was given; None or 0: c_d = 0).
            s0: bound of the initial composite error (see `constants_for_period`).

        Returns:
            `CascadeConstants` or `ThresholdConstants` (paper).

        Raises:
            GainError: paper thresholds and no beta > 0 exists; the message proposes a `k`.
        """
        return constants_for_period(
            self.bounds,
            self.robot.J,
            k=self.k,
            L=self.L,
            alpha=self.alpha,
            noise_bound=self.noise_bound,
            dt=dt,
            c_d=self._fixed_cd,
            s0=s0,
            q_resolution=self.q_resolution,
            method=self.thresholds,
            coupling=self.robot.coupling() if self.thresholds == "cascade" else None,
            gear_ratio=self.robot.gear_ratio,
            friction_lipschitz=(
                self.friction.lipschitz
                if self.friction is not None and self.friction_velocity == "estimated"
                else None
            ),
        )

    def _constants_cached(self, dt: float | None, s0: float | np.ndarray | None) -> Any:
        """Put `constants_for(dt, s0)` in force, remembered per (period, initial error).

        A restart after a gap starts from v = 0 (the same s0 every time): its constants,
        schedule and kernel tables are those of the previous restart, so the sample that
        restarts costs about what any other costs (the real-time worst case).
        """
        key = (dt, None if s0 is None else tuple(np.atleast_1d(np.asarray(s0, dtype=float)).tolist()))
        hit = self._cache.get(key)
        if hit is not None:
            c, derived = hit
            if self._in_force is not c:
                self._in_force = c
                self._constants = c
                self._events.constants = c
                self._schedule, self._vmax, self._startup, self._kc, self._table = derived
            return
        c = self.constants_for(dt, s0)
        self._use(c)
        if len(self._cache) < 8:
            self._cache[key] = (
                c,
                (
                    self._schedule,
                    self._vmax,
                    getattr(self, "_startup", None),
                    getattr(self, "_kc", None),
                    getattr(self, "_table", None),
                ),
            )

    def _use(self, c: Any) -> None:
        """Put constants in force: the threshold schedule, the velocity clip and the events follow them."""
        self._in_force = c
        self._constants = c
        self._schedule = c.schedule if self._all_monitored else MonitoredSchedule(c.schedule, self.monitored)
        # The largest |v_i| of any fault-free run, |qd_i| + |s_i| (see `update`); an
        # unmonitored row is clipped as if it were fault-free too.
        if c.kind == "cascade":
            self._vmax = self.alpha + c.schedule.velocity_peak
        else:
            self._vmax = self._ones * (self.alpha + max(c.rho * c.s0, c.A))
        events = self._events
        events.constants = c
        if self.calibration is not None:
            self._startup = _StartupPart(c.schedule, self.constants_for(self._period, 0.0).schedule)
        if self.kernel == "numba":
            sched = self._schedule
            self._kc = _kernel.constants(
                n=self._n,
                k=self.k,
                grid=sched.h,
                last=sched.last,
                hold=events.hold,
                inv_N=1.0 / self.robot.gear_ratio,
                Jinv=self._Jinv,
                vmax=self._vmax,
                settled=c.settled + self._unmonitored,
                gain=events.gain,
                limit=events.limit,
                settle=events.settle,
                chain=self._chain,  # type: ignore[arg-type]
                level=None if self.calibration is None else self.calibration.level + self._unmonitored,
                scale=None if self.calibration is None else self.calibration.scale,
                friction=self.friction,
                friction_measured=self._fric_measured,
                jump=self._jump,
                absurd=self.absurd_torque,
            )
            table = sched.table
            if self.calibration is not None:
                table = np.hstack([table, self._startup.table])
            self._table = np.ascontiguousarray(table)

    @property
    def constants(self) -> Any:
        """The threshold constants in force (`CascadeConstants` or `ThresholdConstants`).

        Before the sample period is known (no `dt`, fewer than two samples)
        they hold c_d = 0 and `constants.complete` is False.
        """
        return self._constants

    def startup_part(self, tau: np.ndarray | float) -> np.ndarray:
        """(n,) or (T, n) start-up part of the guaranteed bound a time `tau` after the reset [rad].

        The bound with the initial error `s0` minus the bound without it: what the observer's
        initial error can add to the residual (it vanishes after the start-up). A calibrated
        threshold adds it to its level (`calibration.py`); zero without a calibration.
        """
        if self.calibration is None:
            return np.zeros((*np.shape(tau), self._n))
        return self._startup(tau)

    @property
    def velocity_clip(self) -> np.ndarray:
        """(n,) the largest |v_i| a fault-free run can have: `alpha` plus the peak bound of |s_i| [rad/s].

        `update` clips the velocity estimate to it in the `Td(q, v) v` term only.
        """
        return self._vmax

    @property
    def dt(self) -> float | None:
        """The nominal sample period [s]: given, or the first step seen (None before it)."""
        return self._period

    @property
    def max_gap(self) -> float:
        """Steps longer than this restart the observer [s] (inf until the period is known)."""
        if self._max_gap is not None:
            return self._max_gap
        return GAP_PERIODS * self._period if self._period else math.inf

    def threshold_schedule(self, t: np.ndarray) -> np.ndarray:
        """(T, n) time part of the thresholds `update` gives at sample times `t` (T,) after a reset at `t[0]`.

        `update` adds the bound of the input jumps it sees (`JumpBound`, from the data;
        cascade thresholds only). Without a sample period the first step of `t` is taken
        as the nominal one, as `update` does. The detector's state is not changed. No gap
        may lie inside `t`.

        Args:
            t: (T,) strictly increasing sample times [s].

        Returns:
            (T, n) thresholds of q_tilde, or of s with measured velocity.
        """
        t = np.asarray(t, dtype=float)
        period = self._period if self._period else (float(t[1] - t[0]) if t.size > 1 else None)
        s0 = self._s0 if self._t0 is not None else None
        c = self.constants_for(period, s0)
        return c.schedule(t - t[0], measured=self.velocity == "measured") + self._unmonitored

    def jump_part(self, t: np.ndarray, U: np.ndarray) -> np.ndarray:
        """(T, n) the part of the thresholds `update` adds for input jumps (`JumpBound`).

        For a regularly sampled segment from a reset at `t[0]` with inputs
        `U = J^-1 (tau_m - tau_J)` (T, n) paired as `update` pairs them; zero with the
        paper's thresholds. Of `s` with measured velocity, else of `q_tilde`. The
        detector's state is not changed.
        """
        t = np.asarray(t, dtype=float)
        U = np.asarray(U, dtype=float)
        if self._jump is None or t.size < 2:
            return np.zeros(U.shape)
        S, Q = JumpBound(self.constants, self._jump.cap_limit).batch(U, float((t[-1] - t[0]) / (t.size - 1)))
        return S if self.velocity == "measured" else Q

    # -------------------------------------------------------------------- state
    def reset(
        self, t0: float, q0: np.ndarray, v0: np.ndarray | None = None, *, measured: bool = False
    ) -> None:
        """Start the observer at time t0 with q_hat = q0 (so q_tilde(0) = 0) and v = v0.

        Events and restarts found so far are kept.

        Args:
            t0: start time [s].
            q0: (n,) measured joint angles at t0 [rad].
            v0: (n,) initial velocity estimate [rad/s] (default 0). The thresholds
                assume |qd_i(0)| <= alpha, so |s_i(0)| <= alpha + |v0_i|.
            measured: `v0` is the measured joint velocity at t0, whose error is taken
                within alpha: |s_i(0)| = |qd_i(0) - v0_i| <= alpha, the initial error of a
                start at rest (what `update` does where it restarts after a gap with `qd`).
        """
        n = self.robot.n
        t0 = float(t0)
        self._before_gap = None
        self._gap_run = 0
        if not math.isfinite(t0):
            raise InputError(f"`t0` must be finite, got {t0!r}")
        q0 = check_vector(q0, n, "q0")
        v0 = np.zeros(n) if v0 is None else check_vector(v0, n, "v0")
        self._t0 = t0
        self._t = t0
        # x = (a0, q0, a1, q1, w, q_hat, v), what `step_map` multiplies: the inputs at the
        # previous and the latest sample, then the state. `a` is unknown until the first sample.
        x = np.zeros(7 * n)
        x[3 * n : 4 * n] = q0
        x[4 * n : 5 * n] = v0 - self.k * q0
        x[5 * n : 6 * n] = q0
        x[6 * n :] = v0
        self._x = x
        # Views of x, each assigned through `[...]` (a third of the cost of a slice assignment).
        self._x_prev, self._x_latest = x[: 2 * n], x[2 * n : 4 * n]
        self._x_a0, self._x_q0 = x[:n], x[n : 2 * n]
        self._x_a1, self._x_q1 = x[2 * n : 3 * n], x[3 * n : 4 * n]
        self._x_state, self._x_qh, self._x_v = x[4 * n :], x[5 * n : 6 * n], x[6 * n :]
        self._has_a = False
        self._tau_prev: np.ndarray | None = None  # the previous command, for torque_timing="before"
        self._u_prev: np.ndarray | None = None  # the previous input, for the calibrated torque rate
        if self._jump is not None:
            self._jump.reset()
        if measured:
            s0: float | np.ndarray = self._s0_fresh
        elif self.thresholds == "cascade":
            s0 = self.alpha + np.abs(v0)
        else:
            s0 = max(2.0 * self.alpha, self.alpha + float(np.linalg.norm(v0)))
        self._s0 = s0
        restart = _kernel.restart if self._restart_ws is None else self._restart_ws
        restart(self._ws, q0, v0, self.k, t0)  # the workspace of the compiled step
        self._fresh = False
        self._constants_cached(self._period, s0)
        if measured or not v0.any():  # the constants an in-place restart puts in force
            self._fresh_in_force = (self._in_force, self._period)
        self.reset_pending = False

    def _restart(self, t: float, q: np.ndarray, qd: np.ndarray | None) -> None:
        """`reset(t, q, qd, measured=True)` in place, for a restart inside `update` (checked inputs).

        With a measured velocity `qd` the observer starts at v = qd, else at v = 0; either
        way the initial error is bounded by alpha (`_s0_fresh`): the arm's speed within
        alpha (v = 0), or the velocity measurement's error within alpha (v = qd).

        The same state as `reset` (tested), without building the state vector and its
        views again: with the compiled step the workspace is restarted by the step of
        this sample itself (`_kernel.step(..., fresh=True)`), and the constants in force
        after the previous restart are those of this one (checked by identity): the
        sample that restarts after a gap is the real-time worst case.
        """
        self._t0 = t
        self._t = t
        v0 = self._zeros if qd is None else qd
        if self._restart_ws is None:  # the reference path's state vector
            n = self._n
            self._x[...] = 0.0
            self._x_q1[...] = q
            np.multiply(q, -self.k, out=self._x_state[:n])
            self._x_state[:n] += v0
            self._x_qh[...] = q
            self._x_v[...] = v0
            _kernel.restart(self._ws, q, v0, self.k, t)
            if self._jump is not None:
                self._jump.reset()
        else:
            # The compiled path never steps `self._jump` (its state lives in the workspace).
            self._fresh = True
            self._fresh_v[...] = v0
        self._has_a = False
        self._tau_prev = None
        self._u_prev = None
        self._s0 = self._s0_fresh
        kept = self._fresh_in_force
        if kept is None or kept[0] is not self._in_force or kept[1] != self._period:
            self._constants_cached(self._period, self._s0)
            self._fresh_in_force = (self._in_force, self._period)
        self.reset_pending = False

    def _check(
        self, t: object, q: object, tau_m: object, tau_J: object, qd: object | None
    ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """The checks of `update`, each input named in its error (the slow path of `update`)."""
        n = self.robot.n
        q = check_vector(q, n, "q")
        tau_m = check_vector(tau_m, n, "tau_m")
        tau_J = check_vector(tau_J, n, "tau_J")
        if qd is None and (self.velocity == "measured" or self._fric_measured):
            why = "velocity='measured'" if self.velocity == "measured" else "friction_velocity='measured'"
            raise InputError(f"`qd` is required with {why}")
        if qd is not None:  # otherwise used only where the observer restarts (`update`)
            qd = check_vector(qd, n, "qd")
        return finite(t, "t"), q, tau_m, tau_J, qd

    def update(
        self,
        t: float,
        q: np.ndarray,
        tau_m: np.ndarray,
        tau_J: np.ndarray,
        qd: np.ndarray | None = None,
        *,
        exclude: np.ndarray | bool | None = None,
    ) -> Step:
        """Take one sample and return the residual, threshold and signature (see `_update`).

        A detector is fed by one thread at a time: a call while another thread's call
        is running raises `ConcurrentUseError` (a non-blocking lock, some 0.1 us) instead
        of mixing the two samples into one state. Feed each stream its own detector.

        Raises:
            InputError: wrong shapes or types, non-finite values, non-increasing time, or
                every step a gap (a wrong `dt`).
            ConcurrentUseError: another thread is inside `update` of this detector.
        """
        if not self._busy.acquire(False):
            raise ConcurrentUseError(
                "Detector.update called from two threads at once: a detector holds one stream's "
                "state; give each thread its own Detector (or serialise the calls)"
            )
        try:
            return self._update(t, q, tau_m, tau_J, qd, exclude)
        finally:
            self._busy.release()

    def __getstate__(self) -> dict:
        """The state without the thread guard (a lock does not copy or pickle; a copy gets its own)."""
        state = self.__dict__.copy()
        del state["_busy"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._busy = threading.Lock()

    def _update(
        self,
        t: float,
        q: np.ndarray,
        tau_m: np.ndarray,
        tau_J: np.ndarray,
        qd: np.ndarray | None = None,
        exclude: np.ndarray | bool | None = None,
    ) -> Step:
        """Take one sample and return the residual, threshold and signature.

        The first sample after construction (without `reset`) starts the observer there
        with v = 0 (the paper's v(0)); a restart after a gap starts at v = qd when `qd` is
        given. A refused sample (wrong shape, non-finite, time not after the previous one)
        raises and leaves the detector as it was, so the next sample carries on.

        In the `Td(q, v) v` term the velocity estimate is clipped to the largest |v_i|
        that a fault-free run can have (`alpha` plus the peak of the bound of |s_i|): the
        clip never acts while the thresholds hold, and keeps a large sample from driving
        the quadratic term to overflow; a torque beyond `absurd_torque` restarts the
        observer at its sample without its input (`Restart(reason="absurd")`). A state that still becomes
        non-finite restarts the observer at that sample (`restarts`).

        Args:
            t: sample time [s], strictly increasing.
            q: (n,) measured joint angles [rad].
            tau_m: (n,) commanded motor torque at the joint side [N m].
            tau_J: (n,) measured joint torque [N m].
            qd: (n,) measured joint velocity [rad/s]: required with velocity="measured" or
                friction_velocity="measured"; otherwise optional, and used only where the
                observer restarts (after a gap), which then starts at v = qd rather than
                v = 0: a restart while the arm moves faster than alpha starts within the
                thresholds' initial error (that of the velocity measurement, taken within
                alpha) instead of raising a false alarm.
            exclude: (n,) bool (or 0/1), the joints not tested at this sample, or one bool
                for every joint; None: every joint is tested. Their thresholds are inf at
                this sample, so they flag nothing and open no event, as `diagnose(...,
                exclude=)` on a log; the observer runs through (the stream's form of the
                readers' flags, `jtfdi.live.Monitor`).

        Returns:
            The step's results. Its arrays are fresh or read-only; a caller may keep it.

        Raises:
            InputError: wrong shapes or types, non-finite values, non-increasing time.
        """
        # Fast path of the input checks (as in `check_vector`): float64 (n,) arrays and one
        # finiteness test over all values. A NaN or inf anywhere makes the sum non-finite; a
        # finite sum that overflows only sends valid inputs down the slow path, which decides
        # exactly and names the offending argument.
        shape = self._shape
        if (
            type(t) is float
            and self.velocity is None
            and not self._fric_measured
            and (qd is None or (type(qd) is np.ndarray and qd.dtype == _F64 and qd.shape == shape))
            and type(q) is np.ndarray
            and type(tau_m) is np.ndarray
            and type(tau_J) is np.ndarray
            and q.dtype == _F64
            and tau_m.dtype == _F64
            and tau_J.dtype == _F64
            and q.shape == shape
            and tau_m.shape == shape
            and tau_J.shape == shape
            and math.isfinite(t + sum(q.tolist()) + sum(tau_m.tolist()) + sum(tau_J.tolist()))
            and (qd is None or math.isfinite(sum(qd.tolist())))
        ):
            pass
        else:
            t, q, tau_m, tau_J, qd = self._check(t, q, tau_m, tau_J, qd)
        if exclude is not None:
            exclude = self._excluded(exclude)
        if self.reset_pending:
            self.reset(t, q)
        restarted = False
        if self._has_a or t != self._t:
            if t > self._t and t - self._t <= self._gap_limit:  # a regular step
                self._before_gap = None
                self._gap_run = 0
            else:
                restarted = self._irregular(t, q, qd)
        latest = tau_m
        if self._before:
            # The reading was taken under the previous command (the first one: its own); the
            # latest command is kept once the sample is accepted.
            tau_m = tau_m if self._tau_prev is None else self._tau_prev
            self._tau_prev = latest.copy()
        if self.kernel == "numba":
            if exclude is not None:  # read and cleared by this sample's compiled step
                ws, sc, n = self._ws, self._sc, self._n
                ws[sc + _kernel.S_COUNT : sc + _kernel.S_COUNT + n] = exclude
                ws[sc + _kernel.S_EXCLUDE] = 1.0
            return self._step_compiled(t, q, tau_m, tau_J, restarted, qd, exclude)
        return self._step_reference(t, q, tau_m, tau_J, qd, restarted, latest, exclude)

    def _excluded(self, exclude: object) -> np.ndarray | None:
        """`update`'s `exclude` as an (n,) bool mask, None when it excludes no joint.

        Raises:
            InputError: not one bool or (n,) bools (or numbers 0/1).
        """
        if type(exclude) is np.ndarray and exclude.dtype == _BOOL and exclude.shape == self._shape:
            return exclude if True in exclude.tolist() else None  # the stream's own mask: no copy
        n = self._n
        arr = np.asarray(exclude)
        if arr.dtype != bool:
            if arr.dtype.kind not in "iuf" or not np.all((arr == 0) | (arr == 1)):
                raise InputError(f"`exclude` must be one bool or {n} bools (or 0/1), got {exclude!r}")
            arr = arr == 1
        if arr.ndim == 0:
            arr = np.full(n, bool(arr))
        if arr.shape != (n,):
            raise InputError(f"`exclude` must be one bool or {n} bools (or 0/1), got shape {arr.shape}")
        return arr if arr.any() else None

    def _irregular(self, t: float, q: np.ndarray, qd: np.ndarray | None) -> bool:
        """The time logic of a step that is not a regular one; True if the observer restarted here.

        The first step (it sets the period when none was given), a gap (a step beyond
        `max_gap`: restart here), or a time that does not increase: refused, unless the
        sample that opened the last gap had a wrong stamp (far in the future) and this one
        follows the sample before that gap (restart here).
        """
        if not t > self._t:
            before = self._before_gap
            if before is None or not t > before:
                raise InputError(f"`t` must increase: got {t!r} after {self._t!r}")
            # The stream went on before the stamp of the sample that opened a gap: that
            # stamp was wrong (far in the future). Restart here rather than refuse every
            # later sample.
            self.restarts.append(
                Restart(
                    t=t,
                    reason="time",
                    detail=f"the sample at t = {self._t!r} was {self._t - t:.6g} s ahead of the "
                    f"stream, which went on at t = {t!r} (after {before!r}): its time stamp is wrong",
                )
            )
            self._restart(t, q, qd)
            self._gap_run = 0
            self._before_gap = None
            return True
        dt = t - self._t
        if self._period is None:
            # The first step is the nominal period: c_d and max_gap follow it.
            self._set_period(dt)
        if dt > self.max_gap and self._is_gap(dt):
            before = self._t
            self._gaps.append((t, dt, before))  # a `Restart` when `restarts` is read
            self._restart(t, q, qd)
            self._before_gap = before
            self._gap_run += 1
            return True
        self._before_gap = None
        self._gap_run = 0
        return False

    def _set_period(self, dt: float) -> None:
        """Put the nominal period `dt` [s] in force: c_d, `max_gap` and the regular-step test follow it."""
        self._period = dt
        self._gap_limit = self.max_gap
        self._constants_cached(dt, self._s0)

    def _step_reference(
        self,
        t: float,
        q: np.ndarray,
        tau_m: np.ndarray,
        tau_J: np.ndarray,
        qd: np.ndarray | None,
        restarted: bool,
        latest: np.ndarray,
        exclude: np.ndarray | None = None,
    ) -> Step:
        """`update` through the reference step (Pinocchio kinematics, numpy), after the time logic."""
        if self.is_absurd(tau_m, tau_J):
            # As the compiled step: restart here without this sample's input.
            self.restarts.append(Restart(t=t, reason="absurd", detail=self._absurd_detail(tau_m, tau_J)))
            self.reset(t, q)
            if self._before:
                self._tau_prev = latest.copy()
            if self.velocity != "measured":
                return self._restart_step(t, exclude)
            return self._result(t, q - self._x_qh, self._x_v.copy(), qd, True, None, exclude=exclude)
        kin = self.kinematics
        u = (tau_m - tau_J) * self._Jinv
        v_td = np.minimum(self._x_v, self._vmax, out=self._vbuf)
        np.maximum(v_td, -self._vmax, out=v_td)
        u_obs = u
        if self.friction is not None:
            # f_fric enters eq. (5) as a known input, at the measured or the (clipped) estimated velocity.
            v_f = qd if self._fric_measured and qd is not None else v_td
            u_obs = u - self.friction.torque(v_f, tau_J) * self._Jinv
        if not self._has_a and t == self._t:
            # First sample at the reset time: it only sets the inputs.
            self._x_a1[...] = kin.acceleration_input(q, u_obs, v_td)
            self._x_q1[...] = q
            self._has_a = True
            return self._result(t, q - self._x_qh, self._x_v.copy(), qd, restarted, u, exclude=exclude)
        dt = t - self._t
        if dt != self._map_dt:  # a regular log comes here once per rounding of its step
            self._map = step_map(self.k, self._L_key, dt)
            self._map_dt = dt
        a = kin.acceleration_input(q, u_obs, v_td)
        self._x_prev[...] = self._x_latest  # the latest inputs become the previous ones
        if not self._has_a:
            # No input at the reset sample: hold this sample's e there, a0 = a1 - k^2 (q1 - q0).
            self._x_a0[...] = a - self._k2 * (q - self._x_q0)
            self._has_a = True
        self._x_a1[...] = a
        self._x_q1[...] = q
        out = self._map.dot(self._x)  # (w, q_hat, v, q_tilde), fresh: the Step keeps views of it
        if not math.isfinite(sum(out.tolist())):
            # An absurd sample (finite, but beyond what the arithmetic holds): restart here,
            # without its input; the next sample holds its own input over the interval.
            worst = float(np.max(np.abs(np.concatenate([tau_m, tau_J]))))
            self.restarts.append(
                Restart(
                    t=t,
                    reason="non-finite",
                    detail=f"the state overflowed (largest |torque| {worst:.3g} N m)",
                )
            )
            self.reset(t, q)
            if self._before:
                self._tau_prev = latest.copy()
            if self.velocity != "measured":
                return self._restart_step(t, exclude)
            return self._result(t, q - self._x_qh, self._x_v.copy(), qd, True, None, exclude=exclude)
        n = self._n
        self._x_state[...] = out[: 3 * n]
        self._t = t
        return self._result(t, out[3 * n :], out[2 * n : 3 * n], qd, restarted, u, dt, exclude)

    @property
    def restarts(self) -> list[Restart]:
        """The (re)starts of the observer after the first one, in time order (`Restart`)."""
        gaps = self._gaps
        if gaps:
            for t, dt, before in gaps:
                restart = object.__new__(Restart)  # frozen: no per-field `object.__setattr__`
                restart.__dict__.update(
                    t=t, reason="gap", detail=f"{dt:.6g} s without samples after t = {before!r}"
                )
                self._restarts.append(restart)
            gaps.clear()
        return self._restarts

    def _is_gap(self, dt: float) -> bool:
        """Whether a step beyond `max_gap` is a gap, or a run of them says the period is wrong.

        `GAP_RUN` gaps in a row, each right after the restart of the one before, mean
        every step restarts the observer: with a period inferred from a short first
        step, the period becomes this step (with a `ModelWarning`) and the sample is a
        regular one (False); with a given period (or `max_gap`), an `InputError`, the
        detector left as it was.
        """
        if self._gap_run + 1 < GAP_RUN:
            return True
        if self._period_inferred and self._max_gap is None:
            warnings.warn(
                f"the sample period inferred from the first step ({self._period:.6g} s) is too short: "
                f"{GAP_RUN} steps in a row of about {dt:.6g} s were gaps; the period is now {dt:.6g} s "
                "(pass `dt=` [s] to fix it)",
                ModelWarning,
                stacklevel=3,
            )
            self._set_period(dt)
            return False
        raise InputError(
            f"every step is a gap: {GAP_RUN} steps in a row of about {dt:.6g} s, beyond `max_gap` = "
            f"{self.max_gap:.6g} s (dt {self._period:.6g} s): is `dt` right? "
            f"The data's step is about {dt:.6g} s"
        )

    def _restart_step(self, t: float, exclude: np.ndarray | None = None) -> Step:
        """The step of a sample the observer restarted at without its input (absurd or overflow).

        The residual is 0 (q_hat = q), the threshold the guaranteed one at the restart,
        and no event is updated: the sample says nothing about a fault, so it enters no
        amplitude window (the same in both kernels and in `diagnose`).
        """
        zeros = np.zeros(self._n)
        threshold = self._schedule.residual(0.0) + self._unmonitored
        if exclude is not None:
            threshold = np.where(exclude, math.inf, threshold)
        h = zeros > threshold
        return _new_step(t, zeros, threshold, h, h.copy(), np.zeros(self._n), None, (), True)

    def is_absurd(self, tau_m: np.ndarray, tau_J: np.ndarray) -> bool:
        """Whether any torque of `(n,)` samples, or of `(T, n)` rows, is beyond `absurd_torque`."""
        lim = self.absurd_torque
        return beyond(lim, tau_m) or beyond(lim, tau_J)

    def _absurd_detail(self, tau_m: np.ndarray, tau_J: np.ndarray) -> str:
        """Which torque of a sample is absurd, for its `Restart`."""
        names = self.robot.joint_names
        for label, tau in (("tau_m", tau_m), ("tau_J", tau_J)):
            over = np.flatnonzero(np.abs(tau) > self.absurd_torque)
            if over.size:
                i = int(over[0])
                return (
                    f"{label} on joint {i} ({names[i]}) is {float(tau[i]):.3g} N m, beyond "
                    f"{float(self.absurd_torque[i]):.3g} N m (absurd_torque): its input is not used"
                )
        return "absurd torque"

    def _step_compiled(
        self,
        t: float,
        q: np.ndarray,
        tau_m: np.ndarray,
        tau_J: np.ndarray,
        restarted: bool,
        qd: np.ndarray | None,
        exclude: np.ndarray | None = None,
    ) -> Step:
        """`update` through the compiled step (`_kernel.step`), after the checks and the gap logic."""
        if self._has_a or t != self._t:
            dt = t - self._t
            if (
                dt != self._map_dt
            ):  # a regular log comes here once per rounding of its step, a jittered one each sample
                # Closed form (`_foh`, within 1e-12 of the matrix exponential), else the
                # exponential, cached; the maps of the first steps seen are kept.
                fm = self._fm_seen.get(dt)
                if fm is None:
                    if not self._fill(self._fm_buf, self.k, self.L, dt):
                        fm = _foh_cached(self.k, self._L_key, dt)
                    elif len(self._fm_seen) < FOH_KEPT:
                        fm = self._fm_buf.copy()
                    else:
                        fm = self._fm_buf
                    if len(self._fm_seen) < FOH_KEPT:
                        self._fm_seen[dt] = fm
                self._fm = fm
                self._map_dt = dt
        qf = qd if self._fric_measured else self._zeros
        fresh = self._fresh
        if fresh:
            self._fresh = False
        out, flags, code = self._step(
            self._ws, self._kc, self._fm, self._table, q, tau_m, tau_J, qf, t, fresh, self._fresh_v
        )
        n = self._n
        if code <= -2:
            if code == -3:
                self.restarts.append(Restart(t=t, reason="absurd", detail=self._absurd_detail(tau_m, tau_J)))
            else:
                worst = float(np.max(np.abs(np.concatenate([tau_m, tau_J]))))
                detail = f"the state overflowed (largest |torque| {worst:.3g} N m)"
                self.restarts.append(Restart(t=t, reason="non-finite", detail=detail))
            latest = self._tau_prev  # torque_timing="before": the command of this sample stays
            self.reset(t, q)
            self._tau_prev = latest
            return self._restart_step(t, exclude)
        self._t = t
        self._has_a = True
        new: tuple[FaultEvent, ...] = ()
        if code >= 0:
            events = self._events
            if self._ws[self._sc + _kernel.S_NEWCHAIN]:
                prev = self._ws[_kernel.W_PREV * n : _kernel.W_JUMP * n]
                events.archive(prev.reshape(_kernel.EV_ROWS, n))
            events.place(code, t)
            new = (events.event(code),)
        step = object.__new__(Step)  # as `_new_step`, inline: the hot path
        step.__dict__.update(
            t=t,
            q_tilde=out[:n],
            threshold=out[2 * n : 3 * n],
            h=flags[:n],
            r=flags[n : 2 * n],
            v=out[n : 2 * n],
            s=None,
            events=new,
            restarted=restarted,
            guaranteed=out[3 * n :],
            h_guaranteed=flags[2 * n :],
        )
        return step

    def _result(
        self,
        t: float,
        q_tilde: np.ndarray,
        v: np.ndarray,
        qd: np.ndarray | None,
        restarted: bool,
        u: np.ndarray | None = None,
        dt: float = 0.0,
        exclude: np.ndarray | None = None,
    ) -> Step:
        tau = t - self._t0  # type: ignore[operator]
        s = None
        thr: float | np.ndarray
        schedule = self._schedule
        cal = self.calibration
        jump = self._jump
        if jump is not None and u is not None:
            # Input jumps inside a sample (`JumpBound`): their first-order-hold error, bounded from the data.
            j_S, j_Q = jump.step(u, dt)
        else:
            j_S = j_Q = self._zeros
        if cal is not None:
            # Calibrated threshold (calibration.py): x_i sigma_i(||v||^2, ||du/dt||^2) plus the
            # start-up part of the guaranteed bound; the guaranteed one runs beside it.
            rate2 = (
                0.0 if dt == 0.0 or self._u_prev is None else float(np.sum(((u - self._u_prev) / dt) ** 2))
            )
            self._u_prev = u
            guaranteed = schedule.residual(tau) + j_Q
            threshold = cal.threshold(float(v @ v), rate2) + self._startup(tau) + self._unmonitored + j_Q
            if exclude is not None:  # not tested at this sample (`update`'s `exclude`)
                threshold = np.where(exclude, math.inf, threshold)
                guaranteed = np.where(exclude, math.inf, guaranteed)
            level = np.abs(q_tilde)
            h = level > threshold
            h_g = level > guaranteed
            events = self._events
            if True in h.tolist():
                r = signature(h)
                events.fired(t)
                new_events = events.update(t, r, h, q_tilde, h_g)
            else:
                r = h
                new_events = events.update(t, r, h, q_tilde, h_g) if events else ()
            return _new_step(t, q_tilde, threshold, h, r, v, None, new_events, restarted, guaranteed, h_g)
        if self.velocity == "measured":
            assert qd is not None
            s = qd - v
            thr = schedule.velocity(tau) + j_S
            threshold = self._ones * thr
            level = np.abs(s)
        elif schedule.uniform:
            # l(tau), eq. (40), one float for every joint (see `ThresholdSchedule`).
            thr = schedule.residual_scalar(tau)
            threshold = self._ones * thr
            level = np.abs(q_tilde)
        else:
            thr = threshold = schedule.residual(tau) + j_Q
            level = np.abs(q_tilde)
        if exclude is not None:  # not tested at this sample (`update`'s `exclude`)
            thr = threshold = np.where(exclude, math.inf, threshold)
        # Strict inequality: at the reset l(0) = 0 = |q_tilde(0)|, which eq. (28)'s ">=" would flag.
        h = level > thr
        events = self._events
        if True in h.tolist():
            r = signature(h)
            events.fired(t)
            new_events = events.update(t, r, h, q_tilde)
        else:
            r = h
            new_events = events.update(t, r, h, q_tilde) if events else ()
        return _new_step(t, q_tilde, threshold, h, r, v, s, new_events, restarted)

    # ------------------------------------------------------------------- events
    @property
    def events(self) -> list[FaultEvent]:
        """Events raised since construction, in time order, with current amplitude estimates."""
        return self._events.events if hasattr(self, "_events") else []

    @property
    def episodes(self) -> list[Episode]:
        """Episodes of events, each isolated to the lowest joint that fired in it (`events.py`)."""
        return self._events.episodes if hasattr(self, "_events") else []

    @property
    def isolated_joint(self) -> int | None:
        """0-based joint of the first episode (revised if a lower joint fired in it), or None."""
        eps = self.episodes
        return eps[0].joint if eps else None

    @property
    def state(self) -> Mapping[str, np.ndarray]:
        """The observer state: `w`, `q_hat` and `v` (n,) each (zeros before the first sample)."""
        n = self.robot.n
        if self._t0 is None:
            return {"w": np.zeros(n), "q_hat": np.zeros(n), "v": np.zeros(n)}
        if self.kernel == "numba":
            ws = self._ws
            return {"w": ws[:n].copy(), "q_hat": ws[n : 2 * n].copy(), "v": ws[2 * n : 3 * n].copy()}
        return {"w": self._x_state[:n].copy(), "q_hat": self._x_qh.copy(), "v": self._x_v.copy()}
