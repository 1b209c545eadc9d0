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

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.linalg import expm

from .._checks import check_vector, nonnegative, positive
from ..exceptions import InputError
from ..model.bounds import Bounds
from ..model.robot import Robot
from .events import EventTracker, FaultEvent, signature
from .thresholds import ThresholdConstants, constants_for_period

VELOCITY_MODES = (None, "measured")
#: When the torque sensor of a sample is read relative to that sample's command.
TORQUE_TIMINGS = ("after", "before")
_F64 = np.dtype(np.float64)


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
    """

    t: float
    q_tilde: np.ndarray
    threshold: np.ndarray
    h: np.ndarray
    r: np.ndarray
    v: np.ndarray
    s: np.ndarray | None = None
    events: tuple[FaultEvent, ...] = ()


def _new_step(
    t: float,
    q_tilde: np.ndarray,
    threshold: np.ndarray,
    h: np.ndarray,
    r: np.ndarray,
    v: np.ndarray,
    s: np.ndarray | None,
    events: tuple[FaultEvent, ...],
) -> Step:
    """`Step(...)` without the frozen dataclass's per-field `object.__setattr__` (1 us per sample)."""
    step = object.__new__(Step)
    step.__dict__.update(t=t, q_tilde=q_tilde, threshold=threshold, h=h, r=r, v=v, s=s, events=events)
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
    """Streaming fault detector: observer (10), residuals, thresholds (40) and signatures (27).

    Args:
        robot: the robot model.
        k: observer gain k > 0 [1/s].
        L: observer gains L_i > 0, scalar or (n,) [1/s].
        alpha: joint velocity bound of the fault-free motion, ||qd|| <= alpha [rad/s].
        noise_bound: c_n >= 0, bound of the norm of every unmodelled rotor-side torque
            (sensor noise, friction left after compensation) [N m].
        velocity: None (velocity not measured: residual q_tilde, threshold eq. 40) or
            "measured" (`update` takes `qd`; residual s = qd - v, threshold eq. 39).
        sample_period: period used for the discretisation bound c_d [s]; default: the
            largest step seen so far.
        sample_torque_bound: c_d [N m], overriding the default bound from the period.
        q_resolution: encoder resolution of the measured angles, scalar or (n,) [rad]
            (e.g. 2 pi / counts); its effect on q_tilde is added to the thresholds.
        torque_timing: "after": `tau_J` of a sample is read with that sample's command
            `tau_m` already applied (`jtfdi.simulate`'s logs); "before": it is read before
            the command is applied (the usual read-compute-command loop), so it pairs with
            the previous sample's command. The torque is held over a sample and
            `tau_m - tau_J` jumps when it changes: pairing a reading with the command it
            was measured under keeps the discretisation error within `c_d`.
        bounds: workspace bounds (default `robot.bounds()`).

    Attributes:
        kinematics: the detector's own `Kinematics` (a Pinocchio Data of its own, so
            detectors of one robot may run in different threads).

    Raises:
        InputError: non-positive gains, negative noise bound, wrong shapes.
        GainError: gains too low for any beta > 0 (ERRATA section 4).
    """

    def __init__(
        self,
        robot: Robot,
        k: float = 10.0,
        L: float | np.ndarray = 10.0,
        alpha: float = 0.1,
        noise_bound: float = 0.0,
        velocity: str | None = None,
        *,
        sample_period: float | None = None,
        sample_torque_bound: float | None = None,
        q_resolution: float | np.ndarray = 0.0,
        torque_timing: str = "after",
        bounds: Bounds | None = None,
    ) -> None:
        self.robot = robot
        n = robot.n
        if velocity not in VELOCITY_MODES:
            raise InputError(f"`velocity` must be None or 'measured', got {velocity!r}")
        self.velocity = velocity
        if torque_timing not in TORQUE_TIMINGS:
            raise InputError(f"`torque_timing` must be 'after' or 'before', got {torque_timing!r}")
        self.torque_timing = torque_timing
        self._before = torque_timing == "before"
        self.k = positive(k, "k")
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
        self.noise_bound = nonnegative(noise_bound, "noise_bound")
        self.alpha = positive(alpha, "alpha")
        self._period = None if sample_period is None else positive(sample_period, "sample_period")
        self._fixed_cd = (
            None if sample_torque_bound is None else nonnegative(sample_torque_bound, "sample_torque_bound")
        )
        q_res = np.broadcast_to(np.asarray(q_resolution, dtype=float), (n,)).copy()
        if not np.all(np.isfinite(q_res) & (q_res >= 0)):
            raise InputError(
                f"`q_resolution` must be finite and >= 0, scalar or ({n},), got {q_resolution!r}"
            )
        self.q_resolution = q_res
        self.bounds = bounds if bounds is not None else robot.bounds()
        self.kinematics = robot.new_kinematics()
        self._Jinv = 1.0 / robot.J
        self._k2 = self.k**2
        self._n = n
        self._shape = (n,)
        self._ones = np.ones(n)
        self._map_dt = math.nan
        self._map = np.zeros((4 * n, 7 * n))
        self._L_key = tuple(self.L.tolist())
        # Constants with c_d of the given period (or 0 until a step is seen).
        self._use(self.constants_for(self._period))
        self._t0: float | None = None
        self.reset_pending = True

    # ---------------------------------------------------------------- constants
    def constants_for(self, dt: float | None, s0: float | None = None) -> ThresholdConstants:
        """The threshold constants of this detector for a sample period `dt` [s].

        Args:
            dt: sample period [s] for the discretisation bound c_d (ignored when
                `sample_torque_bound` was given; None or 0: c_d = 0).
            s0: bound of ||s(0)|| [rad/s] (default 2 alpha).

        Raises:
            GainError: no beta > 0 exists; the message proposes a `k` that works.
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
        )

    def _use(self, c: ThresholdConstants) -> None:
        """Put constants in force: the threshold schedule and the event amplitudes follow them."""
        self._constants = c
        self._schedule = c.schedule
        if hasattr(self, "_events"):
            self._events.constants = c

    @property
    def constants(self) -> ThresholdConstants:
        """The threshold constants in force (beta, gamma, A, settled thresholds, ...)."""
        return self._constants

    def threshold_schedule(self, t: np.ndarray) -> np.ndarray:
        """(T, n) thresholds `update` gives at sample times `t` (T,) after a reset at `t[0]`.

        Without `sample_period` and `sample_torque_bound`, `update` takes c_d from
        the largest step seen so far (and 0 at the reset sample): the constants change
        where that running maximum grows. The detector's state is not changed.

        Args:
            t: (T,) strictly increasing sample times [s].

        Returns:
            (T, n) thresholds of q_tilde (eq. 40), or of s with measured velocity (eq. 39).
        """
        t = np.asarray(t, dtype=float)
        tau = t - t[0]
        measured = self.velocity == "measured"
        s0 = self._s0 if self._t0 is not None else None
        if self._fixed_cd is not None or self._period is not None:
            return self.constants_for(self._period, s0).schedule(tau, measured=measured)
        out = np.empty((t.size, self.robot.n))
        out[:1] = self.constants_for(None, s0).schedule(tau[:1], measured=measured)
        dt_max = np.maximum.accumulate(np.diff(t))  # dt_max[j - 1]: the largest step up to sample j
        starts = np.r_[0, np.flatnonzero(dt_max[1:] > dt_max[:-1]) + 1]
        stops = np.r_[starts[1:], dt_max.size]
        for a, b in zip(starts.tolist(), stops.tolist(), strict=True):
            schedule = self.constants_for(float(dt_max[a]), s0).schedule
            out[a + 1 : b + 1] = schedule(tau[a + 1 : b + 1], measured=measured)
        return out

    # -------------------------------------------------------------------- state
    def reset(self, t0: float, q0: np.ndarray, v0: np.ndarray | None = None) -> None:
        """Start the observer at time t0 with q_hat = q0 (so q_tilde(0) = 0) and v = v0.

        Args:
            t0: start time [s].
            q0: (n,) measured joint angles at t0 [rad].
            v0: (n,) initial velocity estimate [rad/s] (default 0). The
                thresholds assume ||s(0)|| <= alpha + ||v0|| (2 alpha for ||v0|| <= alpha).
        """
        n = self.robot.n
        t0 = float(t0)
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
        self._dt_max = 0.0
        self._tau_prev: np.ndarray | None = None  # the previous command, for torque_timing="before"
        s0 = max(2.0 * self.alpha, self.alpha + float(np.linalg.norm(v0)))
        self._s0 = s0
        c = self.constants_for(self._period, s0)
        self._events = EventTracker(self.robot.joint_names, c)
        self._use(c)
        self.reset_pending = False

    def _check(
        self, t: float, q: object, tau_m: object, tau_J: object, qd: object | None
    ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """The checks of `update`, each input named in its error (the slow path of `update`)."""
        n = self.robot.n
        q = check_vector(q, n, "q")
        tau_m = check_vector(tau_m, n, "tau_m")
        tau_J = check_vector(tau_J, n, "tau_J")
        if self.velocity == "measured":
            if qd is None:
                raise InputError("`qd` is required with velocity='measured'")
            qd = check_vector(qd, n, "qd")
        elif qd is not None:
            raise InputError("`qd` given but the detector was built with velocity=None")
        t = float(t)
        if not math.isfinite(t):
            raise InputError(f"`t` must be finite, got {t!r}")
        return t, q, tau_m, tau_J, qd

    def update(
        self,
        t: float,
        q: np.ndarray,
        tau_m: np.ndarray,
        tau_J: np.ndarray,
        qd: np.ndarray | None = None,
    ) -> Step:
        """Take one sample and return the residual, threshold and signature.

        The first sample after construction (without `reset`) starts the
        observer there with v = 0.

        Args:
            t: sample time [s], strictly increasing.
            q: (n,) measured joint angles [rad].
            tau_m: (n,) commanded motor torque at the joint side [N m].
            tau_J: (n,) measured joint torque [N m].
            qd: (n,) measured joint velocity [rad/s], with velocity="measured" only.

        Returns:
            The step's results.

        Raises:
            InputError: wrong shapes, non-finite values, non-increasing time.
            GainError: at the first step, when the design value of c_d for that step (no
                `sample_period` given) leaves no beta > 0; the message gives the k that works.
        """
        # Fast path of the input checks (as in `check_vector`): float64 (n,) arrays and one
        # finiteness test over all values. A NaN or inf anywhere makes the sum non-finite; a
        # finite sum that overflows only sends valid inputs down the slow path, which decides
        # exactly and names the offending argument.
        shape = self._shape
        if (
            isinstance(t, float)
            and qd is None
            and self.velocity is None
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
        ):
            t = float(t)
        else:
            t, q, tau_m, tau_J, qd = self._check(t, q, tau_m, tau_J, qd)
        if self.reset_pending:
            self.reset(t, q)
        if self._before:
            # The reading was taken under the previous command (the first one: its own); the
            # latest command is kept once the sample is accepted.
            latest = tau_m
            tau_m = tau_m if self._tau_prev is None else self._tau_prev
        kin = self.kinematics
        if not self._has_a and t == self._t:
            # First sample at the reset time: it only sets the inputs.
            self._x_a1[...] = kin.acceleration_input(q, (tau_m - tau_J) * self._Jinv, self._x_v)
            self._x_q1[...] = q
            self._has_a = True
            if self._before:
                self._tau_prev = latest.copy()
            return self._result(t, q - self._x_qh, self._x_v.copy(), qd)
        if not t > self._t:
            raise InputError(f"`t` must increase: got {t!r} after {self._t!r}")
        if self._before:
            self._tau_prev = latest.copy()
        dt = t - self._t
        if dt > self._dt_max:
            self._dt_max = dt
            if self._fixed_cd is None and self._period is None:
                self._use(self.constants_for(dt, self._s0))
        if dt != self._map_dt:  # a regular log comes here once per rounding of its step
            self._map = step_map(self.k, self._L_key, dt)
            self._map_dt = dt
        a = kin.acceleration_input(q, (tau_m - tau_J) * self._Jinv, self._x_v)
        self._x_prev[...] = self._x_latest  # the latest inputs become the previous ones
        if not self._has_a:
            # No input at the reset sample: hold this sample's e there, a0 = a1 - k^2 (q1 - q0).
            self._x_a0[...] = a - self._k2 * (q - self._x_q0)
            self._has_a = True
        self._x_a1[...] = a
        self._x_q1[...] = q
        out = self._map.dot(self._x)  # (w, q_hat, v, q_tilde), fresh: the Step keeps views of it
        n = self._n
        self._x_state[...] = out[: 3 * n]
        self._t = t
        return self._result(t, out[3 * n :], out[2 * n : 3 * n], qd)

    def _result(self, t: float, q_tilde: np.ndarray, v: np.ndarray, qd: np.ndarray | None) -> Step:
        tau = t - self._t0  # type: ignore[operator]
        s = None
        thr: float | np.ndarray
        schedule = self._schedule
        if self.velocity == "measured":
            assert qd is not None
            s = qd - v
            thr = float(schedule.velocity(tau))
            threshold = self._ones * thr
            level = np.abs(s)
        elif schedule.uniform:
            # l(tau), eq. (40), one float for every joint (see `ThresholdSchedule`).
            thr = schedule.residual_scalar(tau)
            threshold = self._ones * thr
            level = np.abs(q_tilde)
        else:
            thr = threshold = schedule.residual(tau)
            level = np.abs(q_tilde)
        # Strict inequality: at the reset l(0) = 0 = |q_tilde(0)|, which eq. (28)'s ">=" would flag.
        h = level > thr
        if True in h.tolist():
            r = signature(h)
            new_events = self._events.update(t, r, h, q_tilde)
        else:
            r = h
            new_events = self._events.update(t, r, h, q_tilde) if self._events else ()
        return _new_step(t, q_tilde, threshold, h, r, v, s, new_events)

    # ------------------------------------------------------------------- events
    @property
    def events(self) -> list[FaultEvent]:
        """Events raised since the last reset, in time order, with current amplitude estimates."""
        return self._events.events if hasattr(self, "_events") else []

    @property
    def state(self) -> Mapping[str, np.ndarray]:
        """The observer state: `w`, `q_hat` and `v` (n,) each."""
        n = self.robot.n
        return {"w": self._x_state[:n].copy(), "q_hat": self._x_qh.copy(), "v": self._x_v.copy()}
