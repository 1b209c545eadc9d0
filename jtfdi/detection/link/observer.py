"""Link-side residual: a generalized-momentum observer on the measured joint torque `tau_J` (issue 12).

The physics (checked numerically in `tests/detection/test_link.py`). With the
exact rotors (ERRATA 2) the arm obeys

    M(q) qdd + C(q, qd) qd + g(q) = tau_m + f + tau_ext          (links and rotors)
    J d/dt(T(q) qd)               = tau_m + f - tau_J             (rotors, eq. (5))

`M = M_links + T^T J T` and `Md = C + C^T` (Pinocchio's Coriolis matrix).
Subtracting the rotor equation from `d/dt(M qd) = tau_m + f + tau_ext + C^T qd - g`:

    d/dt[(M(q) - J T(q)) qd] = tau_J + tau_ext + C^T(q, qd) qd - g(q)            (L)

The motor torque and the actuator fault `f` cancel: (L) holds on the link
side of the torque sensors. With `p = (M - J T) qd` (not symmetric: `J T`
is lower triangular) the residual

    r(t) = K (p(t) - p(0) - integral_0^t (tau_J + C^T qd - g + r) ds)

obeys `rd = K (tau_ext - r)`: each `r_i` is `tau_ext_i` through a first-order
low-pass filter of time constant `1/K_i`. It needs `q`, a velocity and the
measured `tau_J`; no `tau_m` and no acceleration. So, side by side with the
rotor-side observer (`jtfdi.Detector`, driven by `tau_m - tau_J`):

| cause                       | rotor side     | link side (this) |
|-----------------------------|----------------|------------------|
| actuator fault `f`          | sees `f`       | blind            |
| contact `tau_ext`           | blind          | sees `tau_ext`   |
| bias `b` on measured `tau_J`| sees `+b`      | sees `-b` (same joint) |

Discretisation (`t` irregular; `h_k = t_k - t_{k-1}`): let
`y = p - p(0) - integral(tau_J + C^T qd - g)`. `C^T qd - g` is integrated by
the trapezoidal rule; `tau_J` too when it samples a continuous signal (a
real sensor, `sampling="continuous"`), or by its value at the start of the
sample when it follows a torque held over the sample (`sampling="held"`,
`jtfdi.simulate`: there `tau_J` jumps at each sample time with the command,
as `tau_m` does in `evaluation.baselines.momentum`). Then `rd = K (yd - r)`
is integrated exactly with `yd` constant over the sample:

    r_k = e^{-K h_k} r_{k-1} + (1 - e^{-K h_k}) (y_k - y_{k-1}) / h_k.

This is stable for any `K h` and needs no regular sampling. A log that
repeats a stale sample (Franka logs do) just holds `p` and `tau_J` there.

`M`, `C` and `g` come from Pinocchio's `crba`, `computeCoriolisMatrix` and
`computeGeneralizedGravity` on the exact model (`jtfdi.model.dynamics.rotor_model(robot)`:
the links with the rotor inertias folded in, ERRATA 2), `T` from the joint
axes (`model/kinematics.py`).

Bias (a torque sensor's offset, a model error of `g`): `SlowBias`, a slow
per-joint integrator frozen while any joint's residual is significant; see
`BiasTracker`. Thresholds: guaranteed from a stated model error
(`LinkObserver(model_error=...)`, the bound in `LinkObserver`) or calibrated
on data without contacts (the link part of `jtfdi.calibrate`; `calibrate_residuals`). Contact episodes and the
touched link: `LinkResidual.contacts`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import pinocchio as pin

from ..._checks import check_vector, finite, positive
from ...exceptions import InputError, LogError
from ...io.log import joints_mismatch
from ...model.dynamics import rotor_model
from ...model.robot import Robot
from ..masks import absurd_limit, beyond, difference_velocity
from . import _kernel as _link_kernel
from . import _pass as _link_pass
from .bias import BiasTracker, SlowBias, _settled, _track
from .contacts import Contact, find_contacts
from .parameters import LinkParameters, MotionScale
from .thresholds import LinkCalibration, calibrate_residuals

_NEW = object.__new__  # a frozen `LinkStep` without per-field setattr
_ND, _F64 = np.ndarray, np.dtype(np.float64)
_FROZEN, _READY, _ABSURD = _link_pass.STEP_FROZEN, _link_pass.STEP_READY, _link_pass.STEP_ABSURD
_RESTARTED, _ALARM, _MASK = _link_pass.STEP_RESTARTED, _link_pass.STEP_ALARM, _link_pass.STEP_MASK
_FLAG_BITS = (1 << _MASK) - 1  # the flags of a step's code, below the joints' alarm bits
_PATTERNS = 4096  # at most so many alarm patterns shared per observer (`LinkObserver._alarm_of`)

#: A joint speed no arm and no glitch of a difference velocity reaches [rad/s] (a 2 pi angle
#: wrap in 1 ms is 6.3e3): a velocity beyond it is refused, not run (it overflows the momentum terms).
ABSURD_SPEED = 1e6
VelocitySource = Literal["measured", "true", "difference"]
VELOCITY_SOURCES: tuple[str, ...] = ("measured", "true", "difference")
Initial = Literal["zero", "rest"]
Sampling = Literal["continuous", "held"]
Statistic = Literal["joint", "mahalanobis"]


def _joint_vector(value: object, n: int, name: str, *, low: float = 0.0, strict: bool = True) -> np.ndarray:
    """A scalar or (n,) array of finite numbers > low (>= low if not strict), as (n,)."""
    if isinstance(value, bool):
        raise InputError(f"`{name}` must be a number or {n} numbers, got {value!r}")
    arr = np.asarray(value, dtype=float) if not isinstance(value, str) else None
    if arr is None or arr.ndim > 1 or (arr.ndim == 1 and arr.shape != (n,)):
        raise InputError(f"`{name}` must be a number or an array of shape ({n},), got {value!r}")
    arr = np.broadcast_to(arr, (n,)).astype(float)
    if not np.all(np.isfinite(arr)) or np.any(arr < low) or (strict and np.any(arr == low)):
        raise InputError(f"`{name}` must be finite and {'>' if strict else '>='} {low}, got {value!r}")
    return arr


def _threshold_vector(value: object, n: int) -> np.ndarray:
    """Per-joint thresholds: a scalar or (n,) of numbers >= 0, `inf` allowed (that joint never alarms)."""
    arr = np.asarray(value, dtype=float) if not isinstance(value, (str, bool)) else np.array(np.nan)
    if arr.ndim > 1 or (arr.ndim == 1 and arr.shape != (n,)):
        raise InputError(f"`threshold` must be a number or an array of shape ({n},), got {value!r}")
    arr = np.broadcast_to(arr, (n,)).astype(float)
    if np.any(np.isnan(arr)) or np.any(arr < 0):
        raise InputError(f"`threshold` must be >= 0 (inf allowed), got {value!r}")
    return arr


# --------------------------------------------------------------------------- residual
@dataclass(frozen=True, eq=False)
class LinkResidual:
    """The link-side residual along a log (`LinkObserver.residual`).

    Attributes:
        t: (T,) sample times [s].
        r: (T, n) residual, the estimate of `tau_ext` through `K / (s + K)`, bias included [N m].
        bias: (T, n) bias estimate [N m] (zeros without a bias model).
        velocity: (T, n) joint velocity the observer used [rad/s], or None (a residual
            made from another signal, `residual_from_signal`).
        frozen: (T,) whether the bias was frozen.
        ready: (T,) whether the sample may be tested (after the start-up and initial windows).
        joint_names: (n,) joint names.
        K: (n,) observer gains [1/s].
        threshold: (n,) or (T, n) per-joint detection thresholds [N m], or None.
        calibration: the calibration the thresholds came from, or None.
        bound: (T, n) guaranteed bound of `|r - F[tau_ext]|` (`LinkObserver`), or None.
        settle_time: start-up time during which nothing is tested and the bias is not fed [s].
        releases: re-anchorings of the bias by the steady-residual rule (`SlowBias`).
        restarts: times of the samples the observer restarted at after a gap in the data [s]
            (`LinkObserver`, `max_gap`).
        settled: (T,) samples past the start-up window of the start or of the latest restart
            (the bias is fed from them), or None (every sample from `settle_time` on).
    """

    t: np.ndarray
    r: np.ndarray
    bias: np.ndarray
    velocity: np.ndarray | None
    frozen: np.ndarray
    ready: np.ndarray
    joint_names: tuple[str, ...]
    K: np.ndarray
    threshold: np.ndarray | None = None
    calibration: LinkCalibration | None = None
    bound: np.ndarray | None = None
    settle_time: float = 0.0
    releases: int = 0
    restarts: tuple[float, ...] = ()
    settled: np.ndarray | None = None

    @property
    def corrected(self) -> np.ndarray:
        """(T, n) `r - bias` [N m]."""
        return self.r - self.bias

    def statistic(self, statistic: Statistic = "joint") -> np.ndarray:
        """(T,) alarm statistic over its threshold: > 1 means alarm [-].

        `"joint"`: `max_i |r_i - b_i| / threshold_i`; `"mahalanobis"`: the Mahalanobis
        distance over the calibration's joints divided by its threshold.
        """
        x = self.corrected
        if statistic == "mahalanobis":
            cal = self.calibration
            if cal is None or cal.mahalanobis_threshold is None:
                raise InputError("`statistic='mahalanobis'` needs a calibration with `mahalanobis_joints`")
            return cal.mahalanobis(x) / cal.mahalanobis_threshold
        if statistic != "joint":
            raise InputError(f"`statistic` must be 'joint' or 'mahalanobis', got {statistic!r}")
        thr = self._threshold()
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(thr > 0, np.abs(x) / thr, np.where(x != 0, np.inf, 0.0))
        return ratio.max(axis=1)

    def _threshold(self) -> np.ndarray:
        if self.threshold is not None:
            return np.broadcast_to(self.threshold, self.r.shape)
        if self.bound is not None:
            return self.bound
        raise InputError(
            "no thresholds: build the observer with `threshold=` (e.g. a `jtfdi.calibrate` link part) "
            "or `model_error=`"
        )

    def alarm(self, statistic: Statistic = "joint") -> np.ndarray:
        """(T,) samples where the statistic exceeds its threshold (only on `ready` samples)."""
        return (self.statistic(statistic) > 1) & self.ready

    def with_thresholds(
        self, threshold: np.ndarray | LinkCalibration | None, bias: SlowBias | np.ndarray | None
    ) -> LinkResidual:
        """The same `r` with another bias model and thresholds (e.g. a new calibration).

        The bias is re-tracked on the new freeze thresholds (`SlowBias`); `r`, the
        velocity and the bound are kept. Cheap: no dynamics are evaluated.
        """
        if threshold is not None and not isinstance(threshold, LinkCalibration):
            threshold = _threshold_vector(threshold, self.r.shape[1])
        if bias is not None and not isinstance(bias, SlowBias):
            bias = _joint_vector(bias, self.r.shape[1], "bias", low=-math.inf)
        return _finish(
            self.t,
            self.r,
            self.velocity,
            self.joint_names,
            self.K,
            bias,
            threshold,
            self.bound,
            self.settle_time,
            settled=self.settled,
            restarts=self.restarts,
        )

    def contacts(self, *, statistic: Statistic = "joint", hold: float = 0.1) -> list[Contact]:
        """Contact episodes (`find_contacts`) with this residual's thresholds.

        Args:
            statistic: the alarm statistic (`"joint"` or `"mahalanobis"`); localisation
                always uses the per-joint thresholds.
            hold: an episode closes after `hold` seconds without alarm [s].
        """
        return find_contacts(
            self.t,
            self.corrected,
            self._threshold(),
            alarm=self.alarm(statistic),
            ready=self.ready,
            hold=hold,
            joint_names=self.joint_names,
        )


def residual_from_signal(
    t: np.ndarray,
    signal: np.ndarray,
    joint_names: Sequence[str],
    *,
    bias: SlowBias | np.ndarray | None = None,
    threshold: np.ndarray | LinkCalibration | None = None,
) -> LinkResidual:
    """Treat another estimate of `tau_ext` (e.g. libfranka's) as a residual: same bias, same thresholds.

    Args:
        t: (T,) sample times [s].
        signal: (T, n) estimate of the external torque [N m].
        joint_names: (n,) joint names.
        bias: as in `LinkObserver`.
        threshold: as in `LinkObserver`.

    Returns:
        A `LinkResidual` with `velocity = None` and `K = inf`.
    """
    t = np.asarray(t, dtype=float)
    r = np.asarray(signal, dtype=float)
    n = len(joint_names)
    if t.ndim != 1 or t.size < 2 or not np.all(np.diff(t) > 0):
        raise InputError("`t` must be (T,) with T >= 2, strictly increasing")
    if r.shape != (t.size, n) or not np.all(np.isfinite(r)):
        raise InputError(f"`signal` must be finite with shape ({t.size}, {n}), got {r.shape}")
    if threshold is not None and not isinstance(threshold, LinkCalibration):
        threshold = _threshold_vector(threshold, n)
    if bias is not None and not isinstance(bias, SlowBias):
        bias = _joint_vector(bias, n, "bias", low=-math.inf)
    return _finish(t, r, None, tuple(joint_names), np.full(n, np.inf), bias, threshold, None, 0.0)


def _finish(
    t: np.ndarray,
    r: np.ndarray,
    velocity: np.ndarray | None,
    joint_names: tuple[str, ...],
    K: np.ndarray,
    bias: SlowBias | np.ndarray | None,
    threshold: np.ndarray | LinkCalibration | None,
    bound: np.ndarray | None,
    settle: float,
    *,
    settled: np.ndarray | None = None,
    restarts: tuple[float, ...] = (),
) -> LinkResidual:
    """The residual with its bias, freeze flags and thresholds (the batch path of `update`).

    `settled`: (T,) the samples past the start-up windows (`LinkResidual.settled`), or None
    (those `settle` seconds after the first); `restarts`: the restart times after gaps [s].
    """
    cal = threshold if isinstance(threshold, LinkCalibration) else None
    detect = cal.threshold if cal is not None else threshold
    if cal is not None and cal.scale is not None and velocity is not None:
        detect, freeze = cal.along(t, velocity, float(np.min(K)))  # thresholds that follow the motion
    elif cal is not None:
        freeze = cal.freeze_threshold
    elif threshold is not None:
        freeze = np.asarray(threshold, dtype=float)
    elif bound is not None:
        freeze = bound
    else:
        freeze = np.zeros(r.shape[1])  # uncalibrated: the bias stays at its initial mean
    releases = 0
    if isinstance(bias, SlowBias):
        b, frozen, ready, releases = _track(t, r, bias, freeze, settle if settled is None else settled)
    else:
        b = (
            np.zeros_like(r)
            if bias is None
            else np.broadcast_to(np.asarray(bias, dtype=float), r.shape).copy()
        )
        frozen = np.zeros(t.size, bool)
        ready = _settled(t, settle if settled is None else settled).copy()
    return LinkResidual(
        t=t,
        r=r,
        bias=b,
        velocity=velocity,
        frozen=frozen,
        ready=ready,
        joint_names=joint_names,
        K=K,
        threshold=None if detect is None else np.asarray(detect, dtype=float),
        calibration=cal,
        bound=bound,
        settle_time=settle,
        releases=releases,
        restarts=restarts,
        settled=settled,
    )


@dataclass(frozen=True, eq=False)
class LinkStep:
    """One sample of the streaming link-side observer (`LinkObserver.update`).

    Attributes:
        t: sample time [s].
        r: (n,) residual, estimate of `tau_ext` [N m].
        bias: (n,) bias [N m].
        frozen: whether the bias is frozen.
        ready: whether the sample may be tested.
        alarm: (n,) joints with `|r - b|` above their thresholds (all False if not ready
            or without thresholds); from the compiled step one shared read-only array per
            pattern of joints (copy it to write into it).
        bound: (n,) guaranteed bound of the class docstring [N m], or None.
        threshold: (n,) the detection thresholds `alarm` compares with [N m] (the given or
            calibrated ones, else the bound), or None without any.
        absurd: the sample's `tau_J` was beyond `LinkObserver.absurd_torque`: its input was
            not used (the residual holds its previous value).
        restarted: the observer restarted at this sample, after a gap in the data (`max_gap`).
    """

    t: float
    r: np.ndarray
    bias: np.ndarray
    frozen: bool
    ready: bool
    alarm: np.ndarray
    bound: np.ndarray | None = None
    threshold: np.ndarray | None = None
    absurd: bool = False
    restarted: bool = False

    # The compiled step (`LinkObserver._compiled_step`) computes both below with the step and
    # keeps them in its (6, n) rows (`__dict__["_rows"]`: r, bound, bias, alarm, r - bias, ratio).
    @property
    def corrected(self) -> np.ndarray:
        """(n,) `r - bias` [N m]."""
        rows = self.__dict__.get("_rows")
        return self.r - self.bias if rows is None else rows[4]

    @property
    def ratio(self) -> np.ndarray:
        """(n,) `|r - bias| / threshold` [-], 0 where not tested (not `ready`, or no thresholds).

        Above 1 on the joints `alarm` flags (a threshold 0 exceeded gives inf). The statistic
        the live monitor's contact episodes follow (`jtfdi.live.ContactTracker`).
        """
        rows = self.__dict__.get("_rows")
        if rows is not None:
            return rows[5]
        thr = self.threshold
        if not (self.ready and thr is not None):
            return np.zeros(self.r.shape)
        x = self.r - self.bias
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(thr > 0, np.abs(x) / thr, np.where(x != 0, np.inf, 0.0))


def _new_link_step(
    t: float,
    r: np.ndarray,
    bias: np.ndarray,
    frozen: bool,
    ready: bool,
    alarm: np.ndarray,
    bound: np.ndarray | None,
    threshold: np.ndarray | None,
    absurd: bool,
    restarted: bool,
) -> LinkStep:
    """`LinkStep(...)` without the frozen dataclass's per-field `object.__setattr__` (as for `Step`)."""
    step = object.__new__(LinkStep)
    step.__dict__.update(
        t=t,
        r=r,
        bias=bias,
        frozen=frozen,
        ready=ready,
        alarm=alarm,
        bound=bound,
        threshold=threshold,
        absurd=absurd,
        restarted=restarted,
    )
    return step


class LinkObserver:
    """Generalized-momentum observer on the link side, driven by the measured `tau_J` (module docstring).

    Guaranteed bound (threshold (a)). Suppose the observer's model is off by
    at most a relative error `eps = model_error` in the spectral norm, at every
    state: `||P - P^|| <= eps ||P^||` with `P = M - J T`, `||C - C^|| <= eps ||C^||`,
    `||g - g^|| <= eps ||g^||` (hats: the observer's model), the velocity is
    exact and the measured `tau_J` is within `tau_J_noise` of the true one on
    each joint (error `n`). By (L) the observer's `yd = d/dt p^ - (tau_J + n +
    C^^T qd - g^)` is `tau_ext + wd + s`, with `w = (P^ - P) qd` and
    `s = (C - C^)^T qd + (g^ - g) - n`. With `F[x](t) = int_0^t K e^{-K (t - u)}
    x(u) du` (DC gain 1, positive kernel, so `|F[x]| <= F[|x|]`) and `r_ext` the
    filtered external torque (`r_ext = F[tau_ext]`, plus `e^{-K t} tau_ext(0)`
    when started at rest, which assumes `qd(0) = qdd(0) = 0`):

        r - r_ext = F[wd] + F[s] + e^{-K t} (r(0) - r_ext(0)),
        F[wd] = K (w(t) - e^{-K t} w(0) - F[w](t))          (integration by parts),

    and with `m = ||P^|| ||qd||` (so `|w_i| <= eps m`), `c = ||C^|| ||qd||`:

        |r_i - r_ext,i| <= eps (K (m(t) + e^{-K t} m(0) + F[m](t)) + F[c + ||g^||](t)
                                + e^{-K t} ||g^(0)||  [started at rest: r(0) - r_ext(0) = g^ - g - n])
                           + tau_J_noise.

    The same on every joint (norms do not split by joint). `LinkResidual.bound`
    and `LinkStep.bound` evaluate it along the samples, the filters taking the
    larger end of each sample interval. It bounds the continuous-time
    residual: the sums over samples add an error that vanishes with the
    sample period and is not covered, and it assumes the velocity exact (a
    noisy velocity is what calibrated thresholds are for). It grows with the
    speed (`K m`): on a fast motion it is loose, at rest it is `eps ||g||`.

    Args:
        robot: the robot.
        K: observer gain, scalar or (n,) [1/s].
        velocity: `"measured"` (the log's `qd`), `"true"` (`v_true`, a simulation),
            `"difference"` (differences of `q` between fresh samples, held on samples
            that repeat the previous `q` and `tau_J`), or a (T, n) array [rad/s]
            (e.g. the rotor-side observer's velocity estimate).
        bias: None (no bias), (n,) a known bias [N m], or `SlowBias` settings.
        threshold: (n,) per-joint thresholds [N m] or a `LinkCalibration`; the bias
            freezes on them. Without them a `SlowBias` stays at its initial mean
            (or freezes on the guaranteed bound, if `model_error` is given).
        model_error: `eps` of the guaranteed bound, or None (no bound).
        tau_J_noise: bound of the torque-sensor error per joint [N m] (in the bound).
        initial: `"zero"` (`r(0) = 0`) or `"rest"` (`r(0) = g - tau_J - C^T qd`: no
            start-up transient on a log that starts at rest).
        sampling: how `tau_J` is integrated over a sample: `"continuous"` (trapezoidal:
            samples of a continuous signal, a real sensor) or `"held"` (the value at the
            start of the sample: `jtfdi.simulate`, whose torque is held over the sample and
            read just after it changes, so `tau_J` jumps at the sample times).
        settle_time: samples before this time after the start are not tested, and the
            bias is not fed [s]; default `5 / min(K)` for `"zero"`, 0 for `"rest"`.
        model: the observer's Pinocchio model (default: the exact one,
            `jtfdi.model.dynamics.rotor_model(robot)`); e.g. `evaluation.baselines.momentum.observer_model`
            with a link model with errors.
        parameters: identified links and sensor offsets (`identify_link`): the model is
            `parameters.observer_model(robot)` and `parameters.offsets` are subtracted from
            the measured `tau_J` (not with `model`).
        absurd_torque: scalar or (n,) [N m]: a sample with `|tau_J_i|` beyond it is absurd
            (a glitch no sensor gives, e.g. 3.4e38): its input is not used and the residual
            holds its previous value (`LinkStep.absurd`), so that it neither reports a
            phantom contact while the glitch decays nor overflows. The rule and the default
            are the rotor side's (`jtfdi.Detector`'s `absurd_torque`,
            `detection.masks.default_absurd_torque`); `np.inf` turns it off.
        kernel: how the per-sample loop runs: `"auto"` (compiled, `detection/link/_pass.py`
            and `link/_kernel.py`, when numba is installed), `"numba"` (that, or an error) or
            `"python"` (Pinocchio's CRBA, Coriolis matrix and gravity, numpy and `BiasTracker`:
            the reference the compiled loop is tested against; with `model_error` the bound's
            norms by `numpy.linalg.norm`, compiled by `detection/link/_norms.py`). A
            calibration with thresholds that follow the motion (`LinkCalibration.scale`) runs
            on the reference path ("auto"; "numba" is an error): the compiled pass holds
            constant thresholds.
        dt: nominal sample period [s] (the gap rule); default: the first step seen.
        max_gap: a step longer than this is a gap in the data [s]: the residual restarts at
            the sample after it, the bias kept (`LinkStep.restarted`, `LinkResidual.restarts`).
            A gap no longer than the start-up window (`settle_time` with `initial="zero"`,
            else `5 / min(K)`) holds the residual over it: the momentum is re-anchored at
            the sample after the gap (`p_hat = p - r / K`), the residual goes on from its
            value before the gap and is tested at once (a contact that begins or ends in the
            gap then shows as one that begins or ends at that sample). A longer gap starts
            the residual from zero, with a new start-up window. Default: the rotor side's
            rule (`jtfdi.Detector`), `GAP_PERIODS` sample periods; `inf` turns the rule off.

    Raises:
        InputError: bad gains, velocity source, bias, thresholds or model.
    """

    def __init__(
        self,
        robot: Robot,
        K: float | np.ndarray = 50.0,
        *,
        velocity: VelocitySource | np.ndarray = "measured",
        bias: SlowBias | np.ndarray | None = None,
        threshold: np.ndarray | LinkCalibration | None = None,
        model_error: float | None = None,
        tau_J_noise: float = 0.0,
        initial: Initial = "zero",
        sampling: Sampling = "continuous",
        settle_time: float | None = None,
        model: pin.Model | None = None,
        parameters: LinkParameters | None = None,
        absurd_torque: float | np.ndarray | None = None,
        kernel: str = "auto",
        dt: float | None = None,
        max_gap: float | None = None,
    ) -> None:
        if not isinstance(robot, Robot):
            raise InputError(f"`robot` must be a jtfdi.Robot, got {type(robot).__name__}")
        n = robot.n
        self.robot = robot
        self.K = _joint_vector(K, n, "K")
        if isinstance(velocity, str):
            if velocity not in VELOCITY_SOURCES:
                raise InputError(
                    f"`velocity` must be one of {', '.join(VELOCITY_SOURCES)} or an array; got {velocity!r}"
                )
            self.velocity: str | np.ndarray = velocity
        else:
            v = np.asarray(velocity, dtype=float)
            if v.ndim != 2 or v.shape[1] != n or not np.all(np.isfinite(v)):
                raise InputError(f"`velocity` as an array must be finite with shape (T, {n}), got {v.shape}")
            self.velocity = v
        #: The velocity is a backward difference of q (the gap rule re-anchors one sample later).
        self._differenced = isinstance(self.velocity, str) and self.velocity == "difference"
        if bias is not None and not isinstance(bias, SlowBias):
            bias = _joint_vector(bias, n, "bias", low=-math.inf)
        self.bias = bias
        if threshold is not None and not isinstance(threshold, LinkCalibration):
            threshold = _threshold_vector(threshold, n)
        if isinstance(threshold, LinkCalibration) and threshold.threshold.shape != (n,):
            raise InputError(f"`threshold` calibration has {threshold.threshold.shape[0]} joints, robot {n}")
        self.threshold = threshold
        self.model_error = None if model_error is None else positive(model_error, "model_error", zero=True)
        self.tau_J_noise = positive(tau_J_noise, "tau_J_noise", zero=True)
        if initial not in ("zero", "rest"):
            raise InputError(f"`initial` must be 'zero' or 'rest', got {initial!r}")
        self.initial: Initial = initial
        if sampling not in ("continuous", "held"):
            raise InputError(f"`sampling` must be 'continuous' or 'held', got {sampling!r}")
        self.sampling: Sampling = sampling
        if settle_time is None:
            settle_time = 5.0 / float(self.K.min()) if initial == "zero" else 0.0
        self.settle_time = positive(settle_time, "settle_time", zero=True)
        # After a gap the start is "zero" (the arm may be moving): its start-up window.
        self.restart_settle = self.settle_time if initial == "zero" else 5.0 / float(self.K.min())
        self.dt = None if dt is None else positive(dt, "dt")
        self._max_gap = None if max_gap is None else _gap_length(max_gap)
        # The rotor side's gap rule (`jtfdi.Detector`); imported here: observer.py imports this module's
        # wing siblings (calibration) at module level.
        from ..masks import GAP_PERIODS

        self.gap_periods = GAP_PERIODS
        self._offsets = np.zeros(n)
        if parameters is not None:
            if not isinstance(parameters, LinkParameters):
                raise InputError(f"`parameters` must be LinkParameters (identify_link), got {parameters!r}")
            if model is not None:
                raise InputError("give `model` or `parameters`, not both: the parameters make the model")
            model = parameters.observer_model(robot)
            self._offsets = np.array(parameters.offsets, dtype=float)
        if model is None:
            model = rotor_model(robot, "exact")  # the exact rotor model (ERRATA 2), as the plant's
        elif not isinstance(model, pin.Model) or model.nv != n or model.njoints != robot.model.njoints:
            raise InputError(f"`model` must be a pinocchio.Model of the robot's {n} joints, got {model!r}")
        self.model = model
        limit = np.asarray(robot.model.effortLimit, dtype=float)[:n] if robot.model.nv == n else None
        self.absurd_torque = absurd_limit(absurd_torque, limit, n)
        self.data = model.createData()
        self._kin = robot.new_kinematics()
        self._lower = np.tril_indices(n, -1)
        self._J = robot.J.copy()
        if kernel not in ("auto", "numba", "python"):
            raise InputError(f"`kernel` must be 'auto', 'numba' or 'python', got {kernel!r}")
        if kernel == "numba" and not _link_kernel.AVAILABLE:
            raise InputError(
                "kernel='numba' needs numba installed (`pip install numba`); use 'auto' or 'python'"
            )
        scaled = isinstance(threshold, LinkCalibration) and threshold.scale is not None
        if kernel == "numba" and scaled:
            raise InputError(
                "kernel='numba' runs constant link thresholds; a calibration whose thresholds follow "
                "the motion (`calibrate(link_scale=True)`) runs on kernel 'auto' or 'python'"
            )
        # Thresholds that follow the motion (LinkCalibration.scale) run on the reference path:
        # the compiled pass holds constant ones.
        self.kernel = "numba" if kernel != "python" and _link_kernel.AVAILABLE and not scaled else "python"
        self._chain: tuple[np.ndarray, ...] = ()
        self._fast = self.kernel == "numba"  # `update`'s fast path: the compiled step
        self._shape = (n,)
        self._detect: np.ndarray | None = None
        self._bounded = self.model_error is not None
        if self.kernel == "numba":
            self._chain = (*_link_kernel.chain_arrays(model), self._J, 1.0 / robot.gear_ratio)
            self._P1, self._B1 = np.empty((1, n)), np.empty((1, n))
            self._terms = _link_kernel.compiled()
            self._pass = _link_pass.compiled()
            self._step_fn = _link_pass.compiled_step()
            self._cfg, self._jc = self._pass_constants()
            zeros = np.zeros((1, n))
            self._terms(*self._chain, zeros, zeros, self._P1, self._B1)  # compile (or load) now
        self.reset()
        if self.kernel == "numba":  # constant there (no thresholds that follow the motion)
            self._shared_step_values()

    def __setstate__(self, state: dict[str, Any]) -> None:
        """A copy or an unpickled observer: the compiled step's views made again on its own workspace.

        (`copy.deepcopy` and pickle copy a view as an array of its own: the copy's steps would read
        the original's rows.) The shared read-only arrays of the steps are made again, read-only.
        """
        self.__dict__.update(state)
        if self.kernel == "numba":
            self._workspace_views(_link_pass.workspace_views(self._ws))
            self._shared_step_values()

    def _shared_step_values(self) -> None:
        """What the compiled steps share: the detection threshold, read-only alarms, the flags' fields."""
        self._detect = self._detect_threshold(None)
        self._no_alarm = np.zeros(self.robot.n, bool)  # `alarm` when no joint alarms
        self._no_alarm.flags.writeable = False
        self._alarms: dict[int, np.ndarray] = {}  # read-only alarm arrays by pattern (`_alarm_of`)
        self._step_fields = self._fields_of_codes()

    def __repr__(self) -> str:
        v = self.velocity if isinstance(self.velocity, str) else "array"
        K = self.K.tolist()
        return f"LinkObserver({self.robot.name!r}, K={K}, velocity={v!r}, initial={self.initial!r})"

    # ------------------------------------------------------------------ per sample
    def terms(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float, float]:
        """`p = (M - J T) qd`, `beta = C^T qd - g` and the norms of the bound; unchecked.

        Args:
            q: (n,) joint angles [rad].
            v: (n,) joint velocities [rad/s].

        Returns:
            `(p, beta, m, c, g)`: (n,) momentum [N m s], (n,) torque [N m], and the scalars
            `||P|| ||qd||` [N m s], `||C|| ||qd||` [N m], `||g||` [N m] (zeros without
            `model_error`).
        """
        if self.model_error is None and self.kernel == "numba":
            P1, B1 = self._P1, self._B1
            self._terms(*self._chain, q.reshape(1, -1), v.reshape(1, -1), P1, B1)
            return P1[0].copy(), B1[0].copy(), 0.0, 0.0, 0.0
        cfg = self._kin.configuration(q)
        M = pin.crba(self.model, self.data, cfg).copy()
        M[self._lower] = M.T[self._lower]  # CRBA fills the upper triangle only
        P = M - self._J[:, None] * self._kin.T(q)
        C = pin.computeCoriolisMatrix(self.model, self.data, cfg, v)
        g = pin.computeGeneralizedGravity(self.model, self.data, cfg)
        p = P @ v
        beta = C.T @ v - g
        if self.model_error is None:
            return p, beta, 0.0, 0.0, 0.0
        speed = float(np.linalg.norm(v))
        return (
            p,
            beta,
            float(np.linalg.norm(P, 2)) * speed,
            float(np.linalg.norm(C, 2)) * speed,
            float(np.linalg.norm(g)),
        )

    @property
    def max_gap(self) -> float:
        """Steps longer than this restart the residual [s] (inf until the period is known)."""
        if self._max_gap is not None:
            return self._max_gap
        period = self.dt if self.dt is not None else self._period
        if period is None and self.kernel == "numba":
            seen = float(self._w_st[_link_pass.S_PERIOD])  # the compiled stream's first step
            period = None if math.isnan(seen) else seen
        return self.gap_periods * period if period is not None else math.inf

    def reset(self) -> None:
        """Forget the stream (the next `update` is the first sample)."""
        n = self.robot.n
        self._prev: tuple[float, np.ndarray, np.ndarray, np.ndarray, float, float] | None = None
        self._t0 = 0.0
        self._r = np.zeros(n)
        self._Fm = np.zeros(n)
        self._Fs = np.zeros(n)
        self._start = np.zeros(n)
        self._last_bound: np.ndarray | None = None if self.model_error is None else np.zeros(n)
        self._h, self._a = math.nan, np.ones(n)
        self._tracker = BiasTracker(n, self.bias) if isinstance(self.bias, SlowBias) else None
        cal = self.threshold
        scale = cal.scale if isinstance(cal, LinkCalibration) else None
        self._motion = None if scale is None else MotionScale(scale, float(np.min(self.K)))
        self._sigma = np.ones(n)
        self._t_last: float | None = None  # the latest sample (absurd or not; reference path, `_latest`)
        self._t_start = 0.0  # the first sample, or the one the observer restarted at
        self._settle = self.settle_time
        self._rest: bool | str = self.initial == "rest"
        self._period: float | None = None  # inferred from the first step without `dt`
        if self.kernel == "numba":
            # One workspace array for the compiled step (`_link_pass.link_step`), and views of it.
            self._ws, views = _link_pass.new_workspace(n)
            for name, value in zip(_link_pass.BLOCKS, self._chain, strict=False):
                views[name][...] = value
            st, js = _link_pass.new_state(n, self.initial == "rest")
            views["cfg"][...], views["jc"][...] = self._cfg, self._jc
            views["st"][...], views["js"][...] = st, js
            self._workspace_views(views)

    def _workspace_views(self, views: dict[str, np.ndarray]) -> None:
        """Keep the views of the compiled step's workspace that the Python side reads."""
        self._w_st = views["st"]
        self._w_rows = views["rows"]  # (6, n): "out" then "more" (`_compiled_step`)

    def _latest(self) -> float | None:
        """The time of the latest sample taken (absurd or not), or None."""
        if self.kernel != "numba":
            return self._t_last
        seen = float(self._w_st[_link_pass.S_T_LAST])  # the compiled stream's (NaN: none yet)
        return None if math.isnan(seen) else seen

    def _gap(self, t: float) -> bool:
        """The gap rule at sample `t` (reference path): whether the residual restarts here."""
        if self._t_last is None:
            self._t_last, self._t_start, self._settle = t, t, self.settle_time
            return False
        dt = t - self._t_last
        self._t_last = t
        if self._max_gap is None and self.dt is None and self._period is None:
            self._period = dt  # the first step is the nominal period, as on the rotor side
        if not dt > self.max_gap:
            return False
        self._prev = None
        if dt <= self.restart_settle:  # held over a short gap, tested at once (`max_gap`)
            # A differenced velocity here spans the gap: re-anchor at the next sample ("wait").
            self._rest = "wait" if self._differenced else "held"
        else:
            self._rest = False
            self._t_start, self._settle = t, self.restart_settle
        return True

    def _waits(self) -> bool:
        """Whether this sample follows a short gap over which the velocity was differenced (reference path).

        Its velocity spans the gap, so its input is not used (r and the bound hold) and the
        momentum is re-anchored at the next sample (`_gap`, "wait" then "held").
        """
        if self._rest == "wait" and self._prev is None:
            self._rest = "held"
            return True
        return False

    def _advance(
        self, t: float, p: np.ndarray, tau_J: np.ndarray, beta: np.ndarray, m: float, s: float
    ) -> np.ndarray | None:
        """One step of the residual recursion (and of the bound's filters); returns the bound or None.

        `p`, `tau_J`, `beta = C^T qd - g`, `m = ||P|| ||qd||`, `s = ||C|| ||qd|| + ||g||` of this sample.
        """
        K = self.K
        if self._prev is None:
            self._t0 = t
            rest = self._rest is True
            if self._rest != "held":  # after a short gap r and the filters hold (`_gap`)
                self._r = -(tau_J + beta) if rest else np.zeros(self.robot.n)
                self._Fm = np.zeros(self.robot.n)
                self._Fs = np.zeros(self.robot.n)
            # Initial terms of the bound: K m(0), plus ||g(0)|| when started at rest (s(0) = ||g(0)||).
            self._start = K * m + (s if rest else 0.0)
        else:
            t_prev, p_prev, tau_prev, beta_prev, m_prev, s_prev = self._prev
            h = t - t_prev
            if h != self._h:  # a regular stream computes the factors once per rounding of its step
                self._h, self._a = h, np.exp(-K * h)
            a = self._a
            torque = tau_prev if self.sampling == "held" else 0.5 * (tau_J + tau_prev)
            self._r = a * self._r + (1.0 - a) * ((p - p_prev) / h - torque - 0.5 * (beta + beta_prev))
            if self.model_error is not None:
                # The larger end of the interval: the filters bound F[m], F[s] from above.
                self._Fm = a * self._Fm + (1.0 - a) * max(m, m_prev)
                self._Fs = a * self._Fs + (1.0 - a) * max(s, s_prev)
        self._prev = (t, p, tau_J, beta, m, s)
        if self.model_error is None:
            return None
        decay = np.exp(-K * (t - self._t0))
        return self.model_error * (K * (m + self._Fm) + self._Fs + decay * self._start) + self.tau_J_noise

    def update(self, t: float, q: np.ndarray, qd: np.ndarray, tau_J: np.ndarray) -> LinkStep:
        """Take one sample and return the residual (the arithmetic of `residual`, sample by sample).

        Args:
            t: sample time [s], increasing.
            q: (n,) joint angles [rad].
            qd: (n,) joint velocities [rad/s] (measured or estimated).
            tau_J: (n,) measured joint torques [N m].

        Returns:
            The step.

        Raises:
            InputError: bad shapes, non-finite values, or `t` not after the previous sample.
        """
        if (
            self._fast
            and type(t) is float
            and type(q) is _ND
            and type(qd) is _ND
            and type(tau_J) is _ND
            and q.dtype is _F64  # (identity: cheaper than ==; another float64 dtype object only
            and qd.dtype is _F64  # takes the checks below)
            and tau_J.dtype is _F64
        ):
            # The compiled step takes only float64 vectors (else TypeError: e.g. 2-D) and checks
            # their length, finiteness and that `t` increases itself (-1: nothing done); otherwise
            # the checks below decide.
            try:
                code = self._step_fn(self._ws, q, qd, tau_J, t)
            except TypeError:
                code = -1
            if code > 0:
                return self._compiled_step(t, code)
            if code == 0:
                return self._update_compiled(t, q, qd, tau_J)
        n = self.robot.n
        if not (
            type(t) is float
            and type(q) is np.ndarray
            and type(qd) is np.ndarray
            and type(tau_J) is np.ndarray
            and q.shape == qd.shape == tau_J.shape == (n,)
            and q.dtype == qd.dtype == tau_J.dtype == np.float64
            and math.isfinite(t + sum(q.tolist()) + sum(qd.tolist()) + sum(tau_J.tolist()))
        ):
            t = finite(t, "t")
            q = check_vector(q, n, "q")
            qd = check_vector(qd, n, "qd")
            tau_J = check_vector(tau_J, n, "tau_J")
        last = self._latest()
        if last is not None and not t > last:
            raise InputError(f"`t` must increase: got {t!r} after {last!r}")
        if self.kernel == "numba":
            return self._update_compiled(t, q, qd, tau_J)
        restarted = self._gap(t)
        absurd = beyond(self.absurd_torque, tau_J)
        if self._waits():
            bound = self._last_bound
        elif absurd:
            bound = self._last_bound  # its input is not used: the residual and the bound hold
        else:
            tau_J = tau_J - self._offsets
            p, beta, m, c, g = self.terms(q, qd)
            bound = self._last_bound = self._advance(t, p, tau_J, beta, m, c + g)
        r = self._r.copy()
        if self._motion is not None:  # thresholds that follow the motion (LinkCalibration.scale)
            self._sigma = self._motion.step(t, qd)
        settled = t - self._t_start >= self._settle
        if isinstance(self.bias, SlowBias):
            assert self._tracker is not None
            if settled:
                b = self._tracker.update(t, r, self._freeze_threshold(bound))
                frozen, ready = self._tracker.frozen, self._tracker.ready
            else:
                b, frozen, ready = r.copy(), False, False
        else:
            b = np.zeros(n) if self.bias is None else np.array(self.bias, dtype=float)
            frozen, ready = False, settled
        detect = self._detect_threshold(bound)
        alarm = (np.abs(r - b) > detect) if (ready and detect is not None) else np.zeros(n, bool)
        return LinkStep(
            t=t,
            r=r,
            bias=b,
            frozen=frozen,
            ready=ready,
            alarm=alarm,
            bound=bound,
            threshold=detect,
            absurd=absurd,
            restarted=restarted,
        )

    def _update_compiled(self, t: float, q: np.ndarray, qd: np.ndarray, tau_J: np.ndarray) -> LinkStep:
        """`update` by the compiled pass over one row (its state kept in the arrays of `reset`)."""
        while (done := self._step_fn(self._ws, q, qd, tau_J, t)) == 0:
            self._ws, views = _link_pass.grown_workspace(self._ws)  # the bias window, twice as long
            self._workspace_views(views)
        if done < 0:  # cannot happen after `update`'s checks; kept so that nothing is skipped silently
            raise InputError(f"non-finite sample at t={t!r}")
        return self._compiled_step(t, done)

    def _compiled_step(self, t: float, code: int) -> LinkStep:
        """The `LinkStep` of the row the compiled step just wrote (one copy of its rows).

        `code`: the step's return value, its flags as bits (`_link_pass.STEP_FROZEN`, ...). The
        arrays are rows of that fresh copy, or read-only constants (`threshold` when fixed, `alarm`
        when no joint alarms): none changes with later steps. The fields that follow from `code`
        alone come from `_step_fields` (one dict update instead of a dict built per sample).
        """
        o = self._w_rows.copy()  # (6, n): r, bound, bias, alarm, r - bias, ratio (`LinkStep.ratio`)
        step = _NEW(LinkStep)
        fields = step.__dict__
        fields.update(self._step_fields[code & _FLAG_BITS])
        fields["t"] = t
        fields["r"] = o[0]
        fields["bias"] = o[2]
        fields["_rows"] = o
        if self._bounded:
            fields["bound"] = o[1]
            if self._detect is None:
                fields["threshold"] = o[1]
        if code & _ALARM:
            fields["alarm"] = self._alarm_of(code >> _MASK, o)
        return step

    def _alarm_of(self, mask: int, o: np.ndarray) -> np.ndarray:
        """The compiled step's `alarm`: one read-only array per pattern of alarming joints, else a fresh one.

        `mask`: bit i for joint i (0: not given, more joints than `_link_pass.MASK_JOINTS`).
        """
        alarm = self._alarms.get(mask)
        if alarm is None:
            alarm = o[3] != 0.0
            if mask and len(self._alarms) < _PATTERNS:
                alarm.flags.writeable = False
                self._alarms[mask] = alarm
        return alarm

    def _fields_of_codes(self) -> tuple[dict[str, Any], ...]:
        """Per flags of the compiled step (its code below `_link_pass.STEP_MASK`), the fields they fix.

        In the dataclass's field order, the others as placeholders (`_compiled_step` sets them).
        """
        return tuple(
            {
                "t": 0.0,
                "r": None,
                "bias": None,
                "frozen": code & _FROZEN != 0,
                "ready": code & _READY != 0,
                "alarm": self._no_alarm,
                "bound": None,
                "threshold": self._detect,
                "absurd": code & _ABSURD != 0,
                "restarted": code & _RESTARTED != 0,
                "_rows": None,
            }
            for code in range(2 * _ALARM)
        )

    def _pass_constants(self) -> tuple[np.ndarray, np.ndarray]:
        """`(cfg, jc)` of the compiled pass (`_link_pass`) for this observer's settings."""
        P = _link_pass
        n = self.robot.n
        cfg = np.zeros(P.CFG_SIZE)
        jc = np.zeros((P.JC_ROWS, n))
        cfg[P.G_HELD] = 1.0 if self.sampling == "held" else 0.0
        cfg[P.G_SETTLE] = self.settle_time
        cfg[P.G_SETTLE_GAP] = self.restart_settle
        cfg[P.G_DIFFERENCE] = 1.0 if isinstance(self.velocity, str) and self.velocity == "difference" else 0.0
        period = self.dt
        cfg[P.G_MAX_GAP] = (
            self._max_gap
            if self._max_gap is not None
            else (math.nan if period is None else self.gap_periods * period)
        )
        cfg[P.G_GAP_PERIODS] = self.gap_periods
        cfg[P.G_MODEL_ERROR] = math.nan if self.model_error is None else self.model_error
        cfg[P.G_SHARED] = 1.0
        cfg[P.G_NOISE] = self.tau_J_noise
        jc[P.C_K] = self.K
        jc[P.C_OFFSET] = self._offsets
        jc[P.C_ABSURD] = self.absurd_torque
        if isinstance(self.threshold, LinkCalibration):
            cfg[P.G_DETECT], cfg[P.G_FREEZE] = P.FIXED, P.FIXED
            jc[P.C_DETECT] = self.threshold.threshold
            jc[P.C_FREEZE] = self.threshold.freeze_threshold
        elif self.threshold is not None:
            cfg[P.G_DETECT], cfg[P.G_FREEZE] = P.FIXED, P.FIXED
            jc[P.C_DETECT] = jc[P.C_FREEZE] = self.threshold
        elif self.model_error is not None:
            cfg[P.G_DETECT], cfg[P.G_FREEZE] = P.BOUND, P.BOUND
        else:
            cfg[P.G_DETECT], cfg[P.G_FREEZE] = P.NONE, P.NONE
        if isinstance(self.bias, SlowBias):
            b = self.bias
            cfg[P.G_BIAS] = P.SLOW
            cfg[P.G_TB], cfg[P.G_HOLD], cfg[P.G_INIT] = b.time_constant, b.hold, b.init_time
            cfg[P.G_STEADY] = math.nan if b.steady_time is None else b.steady_time
            cfg[P.G_BAND] = b.steady_band
        elif self.bias is not None:
            jc[P.C_BIAS] = self.bias
        return cfg, jc

    def _freeze_threshold(self, bound: np.ndarray | None) -> np.ndarray:
        if isinstance(self.threshold, LinkCalibration):
            if self._motion is not None:
                return self.threshold.freeze_level * self._sigma  # type: ignore[operator]
            return self.threshold.freeze_threshold
        if self.threshold is not None:
            return self.threshold
        return bound if bound is not None else np.zeros(self.robot.n)

    def _detect_threshold(self, bound: np.ndarray | None) -> np.ndarray | None:
        if isinstance(self.threshold, LinkCalibration):
            if self._motion is not None:
                return self.threshold.level * self._sigma  # type: ignore[operator]
            return self.threshold.threshold
        return self.threshold if self.threshold is not None else bound

    # ------------------------------------------------------------------ batch
    def _velocity(self, log: Any, velocity: str | np.ndarray, t: np.ndarray) -> np.ndarray:
        n = self.robot.n
        if not isinstance(velocity, str):
            v = np.asarray(velocity, dtype=float)
            if v.shape != (t.size, n) or not np.all(np.isfinite(v)):
                raise InputError(f"`velocity` must be finite with shape ({t.size}, {n}), got {v.shape}")
            return v
        if velocity == "difference":
            return difference_velocity(t, np.asarray(log.q, dtype=float), np.asarray(log.tau_J, dtype=float))
        name = "qd" if velocity == "measured" else "v_true"
        given = getattr(log, name, None)
        if given is None:
            hint = (
                "'difference', 'true' or an array" if velocity == "measured" else "'difference' or 'measured'"
            )
            raise LogError(f"velocity={velocity!r} needs the log's `{name}`, which it lacks; use {hint}")
        v = np.asarray(given, dtype=float)
        if v.shape != (t.size, n) or not np.all(np.isfinite(v)):
            raise LogError(f"log `{name}` must be finite with shape ({t.size}, {n})")
        return v

    def residual(
        self,
        log: Any,
        velocity: VelocitySource | np.ndarray | None = None,
        *,
        max_gap: float | None = None,
    ) -> LinkResidual:
        """The residual along a log: `r`, the bias, the thresholds and the guaranteed bound.

        The same arithmetic as `update` sample by sample (the stream is not touched): with
        the compiled kernel, the same pass over all rows in one call.

        Args:
            log: a `jtfdi.Log` of this robot (`q`, `tau_J`; `tau_m` is not needed).
            velocity: overrides the observer's velocity source for this log.
            max_gap: overrides the observer's gap rule for this log [s] (`jtfdi.diagnose` gives
                its rotor side's, so that both sides restart at the same samples).

        Returns:
            The residual.

        Raises:
            LogError: another robot's log, non-increasing time, or a missing velocity.
        """
        robot = self.robot
        names = tuple(getattr(log, "joint_names", ()))
        if names != robot.joint_names and sorted(names) == sorted(robot.joint_names):
            raise LogError(joints_mismatch(robot, names))  # the same joints, reordered
        if names != robot.joint_names:
            raise LogError(
                f"log joints {', '.join(names)} differ from robot '{robot.name}' joints "
                f"{', '.join(robot.joint_names)}"
            )
        t = np.asarray(log.t, dtype=float)
        if t.ndim != 1 or t.size < 2 or not np.all(np.diff(t) > 0):
            raise LogError("log `t` must be (T,) with T >= 2, strictly increasing")
        Q = np.asarray(log.q, dtype=float)
        raw = np.asarray(log.tau_J, dtype=float)
        V = self._velocity(log, self.velocity if velocity is None else velocity, t)
        gap = None if max_gap is None else _gap_length(max_gap)
        if not np.all(np.isfinite(V)) or float(np.max(np.abs(V), initial=0.0)) > ABSURD_SPEED:
            k, j = np.unravel_index(int(np.argmax(np.where(np.isfinite(V), np.abs(V), np.inf))), V.shape)
            raise LogError(
                f"velocity {float(V[k, j])!r} rad/s of {robot.joint_names[j]} at t = {float(t[k])!r} s: "
                f"no arm moves so (|qd| <= {ABSURD_SPEED:g} rad/s); the link residual would overflow"
            )
        source = self.velocity if velocity is None else velocity
        differenced = isinstance(source, str) and source == "difference"
        if self.kernel == "numba":
            return self._residual_compiled(t, Q, V, raw, gap, differenced)
        saved = self._max_gap, self._differenced
        self._max_gap = gap if gap is not None else saved[0]
        self._differenced = differenced
        try:
            return self._residual_reference(t, Q, V, raw)
        finally:
            self._max_gap, self._differenced = saved

    def _residual_compiled(
        self,
        t: np.ndarray,
        Q: np.ndarray,
        V: np.ndarray,
        raw: np.ndarray,
        max_gap: float | None,
        differenced: bool,
    ) -> LinkResidual:
        """`residual` by one call of the compiled pass over the whole log (`_link_pass`)."""
        n = self.robot.n
        cfg = self._cfg.copy()
        cfg[_link_pass.G_DIFFERENCE] = 1.0 if differenced else 0.0
        if max_gap is not None:
            cfg[_link_pass.G_MAX_GAP] = max_gap
        st, js = _link_pass.new_state(n, self.initial == "rest")
        wt, wx = np.empty(256), np.empty((256, n))
        out, flags = np.empty((t.size, 4, n)), np.empty((t.size, _link_pass.FLAGS))
        Qc, Vc, TJc = (np.ascontiguousarray(x, dtype=float) for x in (Q, V, raw))
        norms = np.zeros((t.size, 2))
        work = np.empty(_link_pass.work_size(n))
        done = 0
        while done < t.size:
            done += self._pass(
                *self._chain,
                t[done:],
                Qc[done:],
                Vc[done:],
                TJc[done:],
                norms[done:],
                cfg,
                self._jc,
                st,
                js,
                wt,
                wx,
                out[done:],
                flags[done:],
                work,
            )
            if done < t.size:
                wt, wx = _grown(wt, wx)
        cal = self.threshold if isinstance(self.threshold, LinkCalibration) else None
        detect = cal.threshold if cal is not None else self.threshold
        bound = out[:, 1].copy() if self.model_error is not None else None
        return LinkResidual(
            t=t,
            r=out[:, 0].copy(),
            bias=out[:, 2].copy(),
            velocity=V,
            frozen=flags[:, 0] != 0.0,
            ready=flags[:, 1] != 0.0,
            joint_names=self.robot.joint_names,
            K=self.K,
            threshold=None if detect is None else np.asarray(detect, dtype=float),
            calibration=cal,
            bound=bound,
            settle_time=self.settle_time,
            releases=int(st[_link_pass.S_B_RELEASES]),
            restarts=tuple(float(x) for x in t[flags[:, 3] != 0.0]),
            settled=flags[:, 4] != 0.0,
        )

    def _residual_reference(
        self, t: np.ndarray, Q: np.ndarray, V: np.ndarray, raw: np.ndarray
    ) -> LinkResidual:
        """`residual` by the reference path: Pinocchio per sample, then `_finish` (numpy, `track_bias`)."""
        n = self.robot.n
        TJ = raw - self._offsets  # absurd samples are judged on the raw reading, as per sample
        names = ("_prev", "_t0", "_r", "_Fm", "_Fs", "_start", "_h", "_a", "_t_last", "_t_start")
        saved = {name: getattr(self, name) for name in (*names, "_settle", "_rest", "_period")}
        self._prev, self._t_last, self._rest, self._period = None, None, self.initial == "rest", None
        self._r = np.zeros(n)
        r = np.empty((t.size, n))
        settled = np.zeros(t.size, bool)
        restarts = []
        bound = None if self.model_error is None else np.empty((t.size, n))
        absurd = beyond(self.absurd_torque, raw, rows=True)
        last = None if bound is None else np.zeros(n)
        try:
            for k in range(t.size):
                tk = float(t[k])
                if self._gap(tk):
                    restarts.append(tk)
                if self._waits():
                    pass  # r and the bound hold; the momentum is re-anchored at the next sample
                elif not absurd[k]:  # an absurd sample's input is not used: r and the bound hold
                    p, beta, m, c, g = self.terms(Q[k], V[k])
                    last = self._advance(tk, p, TJ[k], beta, m, c + g)
                r[k] = self._r
                settled[k] = tk - self._t_start >= self._settle
                if bound is not None:
                    bound[k] = last
        finally:
            for name, value in saved.items():
                setattr(self, name, value)
        return _finish(
            t,
            r,
            V,
            self.robot.joint_names,
            self.K,
            self.bias,
            self.threshold,
            bound,
            self.settle_time,
            settled=settled,
            restarts=tuple(restarts),
        )


def _gap_length(value: object) -> float:
    """`max_gap` checked: a number > 0 [s], `inf` allowed (no gap rule)."""
    if isinstance(value, (int, float)) and not isinstance(value, bool) and value == math.inf:
        return math.inf
    return positive(value, "max_gap")


def _grown(wt: np.ndarray, wx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The bias window's buffers, twice as long (the live samples kept where they were)."""
    return np.concatenate([wt, np.empty(wt.size)]), np.concatenate([wx, np.empty(wx.shape)])


def calibrate_link(
    robot: Robot,
    logs: Sequence[Any],
    exclude: Sequence[object] | None = None,
    *,
    observer: LinkObserver | None = None,
    margin: float = 1.2,
    mahalanobis_joints: Sequence[int] | None = None,
) -> LinkCalibration:
    """Per-joint thresholds of the link-side residual from runs without contacts (threshold (b)).

    Not public: `jtfdi.calibrate` learns the link part (with the readers' flags, missing
    channels and the guard around exclusions); this runs one given observer, for tests.

    `threshold_i = margin * max |r_i - b_i|` over the samples kept (after the
    start-up and initial windows, outside `exclude`), with the bias of
    `observer` (re-tracked in two passes, see `calibrate_residuals`); with
    `mahalanobis_joints` also the covariance of `r - b` on those joints and
    `margin` times the largest Mahalanobis distance. A simple rule, with no
    stated false-alarm rate.

    Args:
        robot: the robot.
        logs: runs without contacts, or with their contacts in `exclude`.
        exclude: per log, samples to leave out: a (T,) mask or `(start, end)` intervals [s].
        observer: the observer (its gains, velocity, bias settings and start); its
            thresholds are ignored. Default: `LinkObserver(robot, bias=SlowBias())`.
        margin: factor over the largest value seen.
        mahalanobis_joints: joints of a Mahalanobis statistic, or None.

    Returns:
        The calibration; pass it as `LinkObserver(..., threshold=calibration)`.
    """
    if observer is None:
        observer = LinkObserver(robot, bias=SlowBias())
    elif not isinstance(observer, LinkObserver) or observer.robot is not robot:
        raise InputError("`observer` must be a LinkObserver of this robot")
    residuals = [observer.residual(log) for log in logs]
    bias = observer.bias if isinstance(observer.bias, SlowBias) else None
    return calibrate_residuals(
        residuals, exclude, margin=margin, bias=bias, mahalanobis_joints=mahalanobis_joints
    )
