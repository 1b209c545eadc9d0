"""Detector speed: `Detector.update` per sample by state, beside the plainest correct observer; `diagnose`.

Issue 22's table first: each call timed alone, median and p99 per state (typical running,
every joint latched, the restart sample right after a gap, the samples after it) on the
Panda and the UR5 at 1 kHz, beside the plain Euler observer fed the same samples, the
repeats of the two interleaved (`percall_speed`).

States (ERRATA's observer, the cascade thresholds, gains designed for the rate):

- fault-free: past the thresholds' start-up, no event;
- one joint latched: a step fault on joint 0, its event open (its residual above its
  threshold at every sample);
- every joint latched: step faults on every joint, from the last down to the first,
  staggered by two settling times, so that each opens its event (a fault on a lower joint
  first would mask the signatures of the later ones); all n events open in one episode;
- after a gap (every joint latched): a stretch of samples missing (longer than `max_gap`),
  so the observer restarts; timed are the restart sample itself (single calls) and the
  samples right after it (the start-up of the thresholds, the faults still on).

How a state is timed: the state's log is fed to a detector up to the window's first sample;
the detector is then snapshotted (`snapshot`: every array of its state copied, lists and
dicts deep-copied, the event tracker likewise); each timed loop of `measure` first puts the
snapshot back (outside the timing) and then replays the window's recorded samples, so
every timed call is the real per-sample work in that state. Replaying a window twice from
the snapshot is checked to give the same residuals and events bit for bit, and the state
(events open, restarts) is checked at both ends of the window. Inputs are fed as a float
`t` and float64 (n,) arrays (the fast path of the input checks).

The baseline, `PlainEulerObserver`, is the plainest correct observer (issue 16): per sample
one `pin.computeJointJacobiansTimeVariation` (it fills `data.J` and `data.dJ`), T and Td as
dense matrices from the axes, one `np.linalg.solve`, an explicit Euler step of eq. (10) in
w form, the residual `q_tilde` against a constant threshold and the signature. It is
checked against `Detector` (residual within O(k dt), same isolation on a step fault)
before timing, and timed in the same `measure` call as the detectors (interleaved). The
heavier plain observer of the earlier benchmark (input checks, two Pinocchio calls, the
threshold schedule) is kept as a second, labelled baseline in the fault-free state.
"""

from __future__ import annotations

import copy
import math
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np
import pinocchio as pin
from run import Timing, measure

import jtfdi
from jtfdi.detection.events import EventTracker, settling_time, signature
from jtfdi.detection.rotor.detector import Detector

#: Robot and its torque noise bound c_n [N m] (the wrist's is the paper's; about 0.1 max(J) else).
ROBOTS = (("panda", 0.05), ("ur5", 0.07), ("wrist3", 1e-4))
#: Sample periods: 1 kHz and 250 Hz.
RATES = (1e-3, 4e-3)
KERNELS = ("numba", "python")
STATES = ("fault-free", "one joint latched", "every joint latched", "after a gap, every joint latched")
#: Step faults of this many times each joint's guaranteed minimum detectable amplitude.
FAULT_SIZE = 5.0
#: Samples missing in the gap (the default `max_gap` is 3 periods).
GAP_SAMPLES = 10


def _quiet_load(name: str) -> jtfdi.Robot:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        return jtfdi.load(name)


def _rate(dt: float) -> str:
    return f"{1.0 / dt / 1000:g} kHz" if dt <= 1e-3 else f"{1.0 / dt:g} Hz"


# ------------------------------------------------------------------------------------------ baselines
class PlainEulerObserver:
    """The plainest correct observer, written from ERRATA section 3 alone: one explicit Euler step per sample.

    Independent of jtfdi's detection code: it takes from the robot only its data (the
    Pinocchio model, the rotor inertias `J`, the gear ratios `N`) and uses numpy and
    Pinocchio directly. Eq. (10) in w form,

        J T(q) wd + J Td(q, v) v + J T k w + J T k^2 q = tau_m - tau_J,   v = w + k q
        d(q_hat)/dt = L q_tilde + v,                                       q_tilde = q - q_hat

    Per sample: `pin.computeJointJacobiansTimeVariation(model, data, q, v)`, which computes
    the Jacobians and their time variation in one pass (`data.J` and `data.dJ`; a separate
    `computeJointJacobians` first would compute J twice); the axes `Z = J[3:6]`,
    `Zd = dJ[3:6]`; `T = I + tril(Z^T Z, -1) / N` and `Td = tril(Zd^T Z + Z^T Zd, -1) / N`
    dense; one `np.linalg.solve`; the Euler step; the threshold test `h = |q_tilde| > l`
    against a constant per-joint threshold `l` (the detector's settled guaranteed one) and
    the signature (eq. 27: the lowest joint with `h`). No input checks. A step longer than
    `max_gap` restarts it (q_hat = q, v = 0): an Euler step over a gap would be meaningless.
    """

    def __init__(
        self, robot: jtfdi.Robot, k: float, L: np.ndarray, threshold: np.ndarray, max_gap: float
    ) -> None:
        self.model = robot.model
        self.data = robot.model.createData()
        self.n = robot.n
        if self.model.nq == self.model.nv:
            self.configuration: Callable[[np.ndarray], np.ndarray] = _identity
        else:  # continuous joints: (cos, sin) in the configuration
            self.configuration = partial(_continuous_configuration, self.model)
        self.eye = np.eye(robot.n)
        self.inv_N = (1.0 / robot.gear_ratio)[:, None]
        self.Jinv = 1.0 / robot.J
        self.k, self.L = float(k), np.asarray(L, dtype=float)
        self.threshold = np.asarray(threshold, dtype=float)
        self.max_gap = max_gap
        self.t: float | None = None

    def update(
        self, t: float, q: np.ndarray, tau_m: np.ndarray, tau_J: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q_tilde, h, r) of one sample."""
        k = self.k
        if self.t is None or t - self.t > self.max_gap:
            self.w = -k * q  # v = w + k q = 0
            self.qh = q.copy()
            self.v = np.zeros(self.n)
        else:
            h = t - self.t  # derivatives of the previous sample over the step
            self.w = self.w + h * self.wd
            self.qh = self.qh + h * self.qhd
            self.v = self.w + k * q
        self.t = t
        data = self.data
        pin.computeJointJacobiansTimeVariation(self.model, data, self.configuration(q), self.v)
        Z = data.J[3:6]
        Zd = data.dJ[3:6]
        T = self.eye + np.tril(Z.T @ Z, -1) * self.inv_N
        Td = np.tril(Zd.T @ Z + Z.T @ Zd, -1) * self.inv_N
        a = np.linalg.solve(T, (tau_m - tau_J) * self.Jinv - Td @ self.v)
        self.wd = a - k * k * q - k * self.w  # wd = -k w + e, e = a - k^2 q
        q_tilde = q - self.qh
        self.qhd = self.L * q_tilde + self.v  # q_hat' = L q_tilde + v
        h_ = np.abs(q_tilde) > self.threshold
        r = np.zeros(self.n, dtype=bool)
        if h_.any():
            r[int(np.argmax(h_))] = True  # eq. (27): h_i and no h_j, j < i
        return q_tilde, h_, r


def _identity(q: np.ndarray) -> np.ndarray:
    return q


def _continuous_configuration(model: Any, q: np.ndarray) -> np.ndarray:
    """Pinocchio's configuration of joint angles: (cos, sin) for a continuous joint."""
    out = np.empty(model.nq)
    for j in range(1, model.njoints):
        iq, iv, nq = model.idx_qs[j], model.idx_vs[j], model.nqs[j]
        if nq == 2:
            out[iq], out[iq + 1] = math.cos(q[iv]), math.sin(q[iv])
        else:
            out[iq] = q[iv]
    return out


def _check(x: object, n: int) -> np.ndarray:
    """The plain input check: a float (n,) array of finite values."""
    arr = np.asarray(x, dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError("bad input")
    return arr


class HeavyPlainObserver:
    """The earlier benchmark's plain observer, heavier: input checks, two Pinocchio calls, the schedule.

    Eq. (10) in w form, explicit Euler, dense algebra as `PlainEulerObserver`, plus numpy
    input checks, `computeJointJacobians` then `computeJointJacobiansTimeVariation`, the
    time-varying threshold `constants.residual_threshold(t - t0)` and a copy of v.
    """

    def __init__(self, robot: jtfdi.Robot, constants: Any, k: float, L: np.ndarray) -> None:
        self.robot, self.c, self.k, self.L = robot, constants, float(k), np.asarray(L, dtype=float)
        self.model = robot.model
        self.data = robot.model.createData()
        self.n, self.N, self.J = robot.n, robot.gear_ratio.copy(), robot.J.copy()
        self.t0: float | None = None

    def update(self, t: float, q: np.ndarray, tau_m: np.ndarray, tau_J: np.ndarray) -> tuple:
        n, k = self.n, self.k
        q, tau_m, tau_J = _check(q, n), _check(tau_m, n), _check(tau_J, n)
        if self.t0 is None:
            self.t0, self.t, self.v = t, t, np.zeros(n)
            self.w, self.qh = self.v - k * q, q.copy()
        else:
            h = t - self.t
            self.w = self.w + h * self.wd
            self.qh = self.qh + h * (self.L * (self.q - self.qh) + self.v)
            self.t = t
            self.v = self.w + k * q
        cfg = self.robot.configuration(q)
        Z = pin.computeJointJacobians(self.model, self.data, cfg)[3:6].reshape(3, n).copy()
        pin.computeJointJacobiansTimeVariation(self.model, self.data, cfg, self.v)
        Zd = self.data.dJ[3:6].reshape(3, n)
        T = np.eye(n) + np.tril(Z.T @ Z, -1) / self.N[:, None]
        Td = np.tril(Zd.T @ Z + Z.T @ Zd, -1) / self.N[:, None]
        self.wd = np.linalg.solve(T, (tau_m - tau_J) / self.J - Td @ self.v) - k * self.w - k * k * q
        self.q = q
        q_tilde = q - self.qh
        threshold = self.c.residual_threshold(t - self.t0)
        h_ = np.abs(q_tilde) > threshold
        return q_tilde, threshold, h_, signature(h_), self.v.copy()


# ----------------------------------------------------------------------------------- snapshot, replay
def snapshot(obj: object) -> Callable[[], None]:
    """A call that puts `obj` back, in place, into the state it has now.

    Every attribute is rebound to the object it holds now; arrays get their current values
    written back into them (so views into a detector's workspace stay views), lists, dicts
    and sets are deep-copied (the caches of `CACHES` shallow-copied: their values are
    immutable and shared), and an `EventTracker` is snapshotted likewise. Attributes
    added later are removed. Read-only arrays (cached, shared) are left alone.
    """
    saved = _save(obj)
    return partial(_restore, obj, saved)


#: A detector's caches of immutable values (constants in force per period and initial error,
#: FOH maps per step): restored as shallow copies, so the snapshot's entries stay the same
#: objects, as in a real stream (deep copies would make the first restart after every rewind
#: put freshly copied constants in force, which a stream never does: measured 0.4-38 ms).
CACHES = {"_cache", "_fm_seen"}


def _save(obj: object) -> dict[str, tuple[Any, Any]]:
    out: dict[str, tuple[Any, Any]] = {}
    for name, value in vars(obj).items():
        if name in CACHES and isinstance(value, dict):
            out[name] = (value, ("cache", dict(value)))
        elif isinstance(value, np.ndarray):
            out[name] = (value, value.copy())
        elif isinstance(value, (list, dict, set)):
            out[name] = (value, copy.deepcopy(value))
        elif isinstance(value, EventTracker):
            out[name] = (value, _save(value))
        else:
            out[name] = (value, None)
    return out


def _restore(obj: object, saved: dict[str, tuple[Any, Any]]) -> None:
    attrs = vars(obj)
    for name in [name for name in attrs if name not in saved]:
        del attrs[name]
    for name, (ref, kept) in saved.items():
        if isinstance(kept, tuple) and len(kept) == 2 and kept[0] == "cache":
            ref = dict(kept[1])
        elif isinstance(ref, np.ndarray):
            if ref.flags.writeable:
                ref[...] = kept
        elif isinstance(ref, (list, dict, set)):
            ref = copy.deepcopy(kept)
        elif isinstance(ref, EventTracker):
            _restore(ref, kept)
        attrs[name] = ref


@dataclass
class Samples:
    """A log's inputs as `update` takes them: float times, float64 (n,) rows."""

    t: list[float]
    q: list[np.ndarray]
    tau_m: list[np.ndarray]
    tau_J: list[np.ndarray]

    @classmethod
    def of(cls, t: np.ndarray, q: np.ndarray, tau_m: np.ndarray, tau_J: np.ndarray) -> Samples:
        # Writable C-ordered copies (a log's arrays are read-only: numba compiles the step per layout).
        rows = [list(np.array(a, dtype=float, order="C")) for a in (q, tau_m, tau_J)]
        return cls(np.asarray(t, dtype=float).tolist(), *rows)

    def __len__(self) -> int:
        return len(self.t)

    def feed(self, update: Callable, start: int, stop: int) -> list:
        return [update(self.t[j], self.q[j], self.tau_m[j], self.tau_J[j]) for j in range(start, stop)]


@dataclass
class Replay:
    """A window `[start, stop)` of samples replayed through a stateful object from its snapshot.

    `rewind()` (the `setup` of `measure`) restores the snapshot; `step()` (the timed call)
    feeds the next sample of the window. More calls than the window holds raise IndexError.
    """

    obj: Any
    samples: Samples
    start: int
    stop: int
    restore: Callable[[], None] = field(init=False)

    def __post_init__(self) -> None:
        self.restore = snapshot(self.obj)
        s, a, b = self.samples, self.start, self.stop
        t, q, tm, tJ = s.t[a:b], s.q[a:b], s.tau_m[a:b], s.tau_J[a:b]
        update = self.obj.update
        at = [0]

        def step() -> object:
            j = at[0]
            at[0] = j + 1
            return update(t[j], q[j], tm[j], tJ[j])

        def rewind() -> None:
            self.restore()
            at[0] = 0

        self.step, self.rewind = step, rewind

    @property
    def size(self) -> int:
        return self.stop - self.start

    def outputs(self) -> list:
        """The window's outputs from the snapshot (the object is left at the window's end)."""
        self.rewind()
        return [self.step() for _ in range(self.size)]


# ---------------------------------------------------------------------------------------- scenarios
@dataclass
class Scenario:
    """The logs of one robot at one rate and where each state's window lies in them."""

    robot: jtfdi.Robot
    cn: float
    dt: float
    logs: dict[str, Samples]  # "fault-free", "one", "all", "gap"
    start: int  # first sample of the state windows (fault-free, one, all)
    restart: int  # index of the restart sample in the gap log
    window: int
    faults_all: list[jtfdi.StepFault]


def _scenario(robot: jtfdi.Robot, cn: float, dt: float, window: int, seed: int = 1) -> Scenario:
    det = Detector(robot, noise_bound=cn, dt=dt)
    n = robot.n
    c = det.constants
    settle = settling_time(det.k, float(np.min(det.L)))
    t_fault = c.schedule.horizon + 2.0 * settle  # after the thresholds' start-up
    stagger = 2.0 * settle
    amp = FAULT_SIZE * c.min_detectable
    # Last joint first: a fault on a lower joint would mask the signatures of the later ones.
    faults_all = [jtfdi.StepFault(j, float(amp[j]), t_fault + (n - 1 - j) * stagger) for j in range(n)]
    t_start = t_fault + (n - 1) * stagger + 2.0 * settle  # every event open and settled
    start = math.ceil(t_start / dt)
    K = start + GAP_SAMPLES + 2 * window + 2
    noise = jtfdi.Noise(torque_bound=cn)
    logs = {}
    for key, faults in (
        ("fault-free", []),
        ("one", [jtfdi.StepFault(0, float(amp[0]), t_fault)]),
        ("all", faults_all),
    ):
        lg = jtfdi.simulate(robot, K * dt, dt, faults=faults, noise=noise, seed=seed)
        logs[key] = Samples.of(lg.t, lg.q, lg.tau_m, lg.tau_J)
        if key == "all":
            # The gap: samples start+1 .. start+GAP_SAMPLES missing; sample `start + 1` of the
            # gap log is the restart.
            keep = np.r_[0 : start + 1, start + 1 + GAP_SAMPLES : K]
            logs["gap"] = Samples.of(lg.t[keep], lg.q[keep], lg.tau_m[keep], lg.tau_J[keep])
    return Scenario(robot, cn, dt, logs, start, start + 1, window, faults_all)


def _latched(det: Any) -> int:
    """Joints with an event in the latest episode (0 if none)."""
    eps = det.episodes
    return len(set(eps[-1].joints)) if eps else 0


def _expect(det: Any, state: str, n: int, where: str) -> None:
    """The guaranteed detector is in `state`: its events (`det.events`) are its faults', in one episode."""
    joints = sorted(e.joint for e in det.events)
    want = {"fault-free": [], "one": [0], "all": list(range(n))}[state]
    if joints != want or len(det.episodes) > 1:
        raise AssertionError(
            f"{where}: expected events on {want} in one episode, found {joints} in {len(det.episodes)}"
        )


def _detector(sc: Scenario, kernel: str, calibration: Any = None) -> Detector:
    if calibration is not None:
        return Detector(sc.robot, kernel=kernel, calibration=calibration)
    return Detector(sc.robot, noise_bound=sc.cn, dt=sc.dt, kernel=kernel)


def _plain(robot: jtfdi.Robot, det: Detector) -> PlainEulerObserver:
    """The plain Euler observer with the detector's gains, settled thresholds and `max_gap`."""
    return PlainEulerObserver(robot, det.k, det.L, det.constants.settled, det.max_gap)


def _replays(sc: Scenario, make: Callable[[], Any], check: bool) -> dict[str, Replay]:
    """Replays of the four state windows (and the restart sample) for fresh objects from `make`."""
    out = {}
    n = sc.robot.n
    W = sc.window
    for state, key, start in (
        ("fault-free", "fault-free", sc.start),
        ("one", "one", sc.start),
        ("all", "all", sc.start),
        ("restart", "gap", sc.restart),
        ("after gap", "gap", sc.restart + 1),
        ("single", "fault-free", sc.start),
    ):
        obj = make()
        samples = sc.logs[key]
        samples.feed(obj.update, 0, start)
        stop = start + (1 if state in ("restart", "single") else W)
        if check and state in ("fault-free", "one", "all"):
            _expect(obj, state, n, f"{sc.robot.name} {_rate(sc.dt)} {state}, window start")
        rp = Replay(obj, samples, start, stop)
        first = rp.outputs()
        if check and state in ("fault-free", "one", "all", "after gap"):
            # After the gap the events stay open: the residuals cross again within the episode's hold.
            want = "all" if state == "after gap" else state
            _expect(obj, want, n, f"{sc.robot.name} {_rate(sc.dt)} {state}, window end")
        if state == "after gap" and isinstance(obj, Detector):
            gaps = [r for r in obj.restarts if r.reason == "gap"]
            if len(gaps) != 1:
                raise AssertionError(f"{sc.robot.name}: expected one restart at the gap, got {obj.restarts}")
        again = rp.outputs()
        if not _same(first, again) or (isinstance(obj, Detector) and not _same_events(rp, obj)):
            raise AssertionError(f"{sc.robot.name} {state}: replaying the window from its snapshot differs")
        out[state] = rp
    return out


def _residuals(outputs: list) -> np.ndarray:
    return np.array([o.q_tilde if hasattr(o, "q_tilde") else o[0] for o in outputs])


def _same(a: list, b: list) -> bool:
    return bool(np.array_equal(_residuals(a), _residuals(b)))


def _same_events(rp: Replay, det: Detector) -> bool:
    end = repr(det.events), repr(det.restarts)
    rp.outputs()
    return (repr(det.events), repr(det.restarts)) == end


# ------------------------------------------------------------------------------------ verification
def _verify(robot: jtfdi.Robot, cn: float, dt: float) -> dict[str, float]:
    """Detector (both kernels) and the plain Euler observer on one faulty noise-free log.

    No noise here: on noise the two discretisations differ at O(1) of the noise's residual
    (Euler holds each sample, the FOH interpolates), on smooth inputs at O(k dt).
    Returns the largest residual gap (relative), the kernels' gap and the detection delays.
    """
    det = Detector(robot, noise_bound=cn, dt=dt)
    py = Detector(robot, noise_bound=cn, dt=dt, kernel="python")
    c = det.constants
    t_f = c.schedule.horizon + 0.2
    amp = 3.0 * float(c.min_detectable[1])
    K = math.ceil((t_f + 1.0) / dt)
    log = jtfdi.simulate(robot, K * dt, dt, faults=[jtfdi.StepFault(1, amp, t_f)], seed=2)
    s = Samples.of(log.t, log.q, log.tau_m, log.tau_J)
    plain = _plain(robot, det)
    ours = s.feed(det.update, 0, len(s))
    ref = s.feed(plain.update, 0, len(s))
    other = s.feed(py.update, 0, len(s))
    qt = _residuals(ours)
    scale = float(np.abs(qt).max())
    gap = float(np.abs(qt - _residuals(ref)).max() / scale)
    kernels = float(np.abs(qt - _residuals(other)).max() / scale)
    # Pinocchio: the J that computeJointJacobiansTimeVariation leaves is computeJointJacobians'.
    data = robot.model.createData()
    cfg = robot.kinematics.configuration(s.q[K // 2])
    J = pin.computeJointJacobians(robot.model, data, cfg).copy()
    pin.computeJointJacobiansTimeVariation(robot.model, plain.data, cfg, np.ones(robot.n))
    if not np.allclose(plain.data.J, J, rtol=0, atol=1e-12):
        raise AssertionError(f"{robot.name}: computeJointJacobiansTimeVariation leaves another J")
    r_ours = np.array([o.r for o in ours])
    r_ref = np.array([o[2] for o in ref])
    first = []
    for r in (r_ours, r_ref):
        rows, cols = np.nonzero(r)
        if not rows.size or int(cols[np.argmin(rows)]) != 1:
            raise AssertionError(f"{robot.name}: a signature other than joint 1's fires first")
        first.append(float(s.t[int(rows.min())]) - t_f)
    # Timing functions that disagree would be meaningless: Euler is O(k dt) off the exact FOH.
    if gap > max(0.05, 2.0 * det.k * dt) or kernels > 1e-9:
        raise AssertionError(
            f"{robot.name} {_rate(dt)}: the observers disagree (plain {gap:.3g}, kernels {kernels:.3g})"
        )
    return {"gap": gap, "kdt": det.k * dt, "kernels": kernels, "delay": first[0], "delay_plain": first[1]}


# ---------------------------------------------------------------------------------------- update rows
#: Repeats of the per-state `measure` in a full run (the default is 21 x 20 ms).
_FULL = {"repeats": 41, "target_s": 0.01}


def update_speed(quick: bool) -> tuple[list[dict], list[dict]]:
    """Rows of the per-state tables and the goals."""
    window = 300 if quick else 2000
    rows: list[dict] = []
    goals: list[dict] = []
    cal = _calibration(quick)
    for name, cn in ROBOTS:
        robot = _quiet_load(name)
        for dt in RATES:
            if quick and name != "panda":
                continue  # the quick run: the Panda only
            with_cal = cal if name == "panda" and dt == 1e-3 else None
            rows_, goals_ = _one_case(robot, cn, dt, window, quick, with_cal)
            rows += rows_
            goals += goals_
    return rows, goals


def _calibration(quick: bool) -> Any:
    """A calibration of the Panda at 1 kHz from fault-free runs (other seeds than the timed logs)."""
    robot = _quiet_load("panda")
    noise = jtfdi.Noise(torque_bound=0.05)
    seconds, count, lam = (20.0, 1, 100.0) if quick else (30.0, 2, 10.0)
    logs = [jtfdi.simulate(robot, seconds, 1e-3, noise=noise, seed=100 + s) for s in range(count)]
    return jtfdi.calibrate(robot, logs, false_alarms_per_hour=lam, noise_bound=0.05, link=False)


def _one_case(
    robot: jtfdi.Robot, cn: float, dt: float, window: int, quick: bool, cal: Any
) -> tuple[list[dict], list[dict]]:
    sc = _scenario(robot, cn, dt, window)
    check = _verify(robot, cn, dt)
    label = f"{robot.name} (n={robot.n}) {_rate(dt)}"
    impls: dict[str, Callable[[], Any]] = {k: partial(_detector, sc, k) for k in KERNELS}
    ref = _detector(sc, "numba")
    impls["plain"] = partial(_plain, robot, ref)
    if cal is not None:
        for k in KERNELS:
            impls[f"calibrated {k}"] = partial(_detector, sc, k, cal)
    replays = {
        impl: _replays(sc, make, check=not impl.startswith("calibrated") and impl != "plain")
        for impl, make in impls.items()
    }
    heavy = HeavyPlainObserver(robot, ref.constants, ref.k, ref.L)
    sc.logs["fault-free"].feed(heavy.update, 0, sc.start)
    heavy_rp = Replay(heavy, sc.logs["fault-free"], sc.start, sc.start + window)
    # The harness alone: the same replay around an update that does nothing.
    noop_rp = Replay(_Noop(), sc.logs["fault-free"], sc.start, sc.start + window)

    states = ("fault-free", "one", "all", "after gap")
    fns, setup = {}, {}
    for impl, by_state in replays.items():
        for state in states:
            key = f"{impl}|{state}"
            fns[key], setup[key] = by_state[state].step, by_state[state].rewind
    fns["heavy|fault-free"], setup["heavy|fault-free"] = heavy_rp.step, heavy_rp.rewind
    fns["noop|fault-free"], setup["noop|fault-free"] = noop_rp.step, noop_rp.rewind
    # Many short repeats: on a loaded machine more of them run uncontended (`min_us`).
    t = measure(fns, quick=quick, setup=setup, max_number=window, **({} if quick else _FULL))
    # The restart sample, and the first sample of the fault-free window beside it: single calls
    # (each right after a restore, as a restart comes after a normal sample), many repeats.
    single = {f"{impl}|{s}": by_state[s] for impl, by_state in replays.items() for s in ("restart", "single")}
    r1 = measure(
        {key: rp.step for key, rp in single.items()},
        setup={key: rp.rewind for key, rp in single.items()},
        max_number=1,
        repeats=11 if quick else 101,
    )

    rows: list[dict] = []
    goals: list[dict] = []
    names = {"fault-free": STATES[0], "one": STATES[1], "all": STATES[2], "after gap": STATES[3]}
    bench = f"Detector.update per sample by state: {robot.name}"
    for impl in replays:
        for state in states:
            key = f"{impl}|{state}"
            if impl == "plain":
                continue
            base = t[f"plain|{state}"]
            rp = replays[impl][state]
            rp.outputs()  # leaves the detector at the window's end: its events there
            ff = t[f"{impl}|fault-free"].median_us
            note = ""
            if state == "after gap":
                note = f"the {window} samples after the restart sample ({GAP_SAMPLES} samples missing)"
            rows.append(
                {
                    "benchmark": bench,
                    "case": f"{label}, {names[state]}, {_kernel_label(impl)}",
                    "median_us": t[key].median_us,
                    "iqr_us": t[key].iqr_us,
                    "baseline": "plain Euler observer, same samples",
                    "baseline_median_us": base.median_us,
                    "baseline_iqr_us": base.iqr_us,
                    "unit": "sample",
                    "x_fault_free": t[key].median_us / ff,
                    "min_us": min(t[key].samples_us),
                    "latched": _latched(rp.obj),
                    "note": note,
                }
            )
        if impl == "plain":
            continue
        # The restart sample, against a single fault-free call timed the same way.
        one = r1[f"{impl}|single"].median_us
        rs = r1[f"{impl}|restart"]
        rows.append(
            {
                "benchmark": bench,
                "case": f"{label}, the restart sample after a gap, all latched, {_kernel_label(impl)}",
                "median_us": rs.median_us,
                "iqr_us": rs.iqr_us,
                "baseline": "plain Euler observer, its restart sample",
                "baseline_median_us": r1["plain|restart"].median_us,
                "baseline_iqr_us": r1["plain|restart"].iqr_us,
                "unit": "sample",
                "x_fault_free": rs.median_us / one,
                "min_us": min(rs.samples_us),
                "note": (
                    f"single calls, {len(rs.samples_us)} repeats; x_fault_free against one fault-free "
                    f"call timed alike ({one:.1f} us; plain {r1['plain|single'].median_us:.1f} us)"
                ),
            }
        )
    hv = t["heavy|fault-free"]
    rows.append(
        {
            "benchmark": bench,
            "case": f"{label}, fault-free: the heavier plain observer",
            "median_us": hv.median_us,
            "iqr_us": hv.iqr_us,
            "baseline": "plain Euler observer, same samples",
            "baseline_median_us": t["plain|fault-free"].median_us,
            "baseline_iqr_us": t["plain|fault-free"].iqr_us,
            "unit": "sample",
            "note": "input checks, computeJointJacobians + ...TimeVariation, the threshold schedule",
        }
    )
    rows.append(
        {
            "benchmark": bench,
            "case": f"{label}: the replay harness alone (an update that does nothing)",
            "median_us": t["noop|fault-free"].median_us,
            "iqr_us": t["noop|fault-free"].iqr_us,
            "unit": "sample",
            "note": "included in every time above",
        }
    )
    rows.append(
        {
            "benchmark": "agreement before timing",
            "case": label,
            "value": round(check["gap"], 4),
            "note": (
                f"plain Euler residual within {check['gap']:.1%} of Detector's on a step fault "
                f"(k dt = {check['kdt']:.3g}); numba vs python kernel {check['kernels']:.1e}; "
                f"joint 1 isolated by both, {1e3 * check['delay']:.0f} ms / "
                f"{1e3 * check['delay_plain']:.0f} ms after the onset"
            ),
        }
    )
    if robot.name == "panda":
        goals += _goals(label, t, r1, cal is not None)
    return rows, goals


def _kernel_label(impl: str) -> str:
    """`numba` -> `numba`, `calibrated python` -> `python, calibrated`."""
    return f"{impl.split()[-1]}, calibrated" if impl.startswith("calibrated") else impl


class _Noop:
    def update(self, t: float, q: np.ndarray, tau_m: np.ndarray, tau_J: np.ndarray) -> None:
        return None


def _goal(
    case: str, value: float, ok: bool, goal: str, bench: str = "goals (Panda, default kernel numba)"
) -> dict:
    return {
        "benchmark": bench,
        "case": case,
        "value": round(value, 3),
        "note": f"{'met' if ok else 'NOT met'}: {goal}",
    }


def _goals(label: str, t: dict[str, Timing], r1: dict[str, Timing], calibrated: bool) -> list[dict]:
    out = []
    ff = t["numba|fault-free"].median_us
    for state, name in (
        ("fault-free", "fault-free"),
        ("one", "one joint latched"),
        ("all", "every joint latched"),
    ):
        ratio = t["plain|" + state].median_us / t["numba|" + state].median_us
        case = f"{label}, {name}: plain Euler / Detector.update"
        out.append(_goal(case, ratio, ratio >= 3.0, ">= 3 (issue 16)"))
    out.append(_goal(f"{label}, fault-free [us]", ff, ff <= 6.0, "<= 6 us (issue 16 goal)"))
    for state, name in (
        ("one", "one joint latched"),
        ("all", "every joint latched"),
        ("after gap", "samples after a gap, every joint latched"),
    ):
        x = t["numba|" + state].median_us / ff
        out.append(_goal(f"{label}, {name} / fault-free", x, x <= 1.3, "<= 1.3 (issues 14, 16)"))
    x = r1["numba|restart"].median_us / r1["numba|single"].median_us
    out.append(
        _goal(
            f"{label}, the restart sample after a gap / fault-free",
            x,
            x <= 1.3,
            "<= 1.3 (the house rule: a real-time path is judged by its worst case)",
        )
    )
    if calibrated:
        for state, name in (("fault-free", "fault-free"), ("all", "every joint latched")):
            us = t[f"calibrated numba|{state}"].median_us
            out.append(_goal(f"{label}, calibrated, {name} [us]", us, us <= 15.0, "<= 15 us (issue 11)"))
    return out


# --------------------------------------------------------------------- per-call median and p99 (issue 22)
#: Robots of the per-call table (the Panda and one 6-dof arm), at 1 kHz.
PERCALL_ROBOTS = (("panda", 0.05), ("ur5", 0.07))
#: The gappy stream: after every `GAP_EVERY` samples kept, `GAP_SAMPLES` are missing.
GAP_EVERY = 50
PERCALL_STATES = (
    ("fault-free", "typical running (fault-free)"),
    ("all", "every joint latched"),
    ("restart", "the restart sample right after a gap (all latched)"),
    ("after gap", "the samples after a restart (all latched)"),
)


def _gappy(sc: Scenario) -> Samples:
    """The every-joint-latched log up to the window, then `GAP_SAMPLES` missing after every `GAP_EVERY`."""
    s = sc.logs["all"]
    tail = [j for j in range(sc.start, len(s)) if (j - sc.start) % (GAP_EVERY + GAP_SAMPLES) < GAP_EVERY]
    keep = list(range(sc.start)) + tail
    return Samples(
        [s.t[j] for j in keep], [s.q[j] for j in keep], [s.tau_m[j] for j in keep], [s.tau_J[j] for j in keep]
    )


def _timed(rp: Replay) -> list[int]:
    """Per-call times [ns] of one replay of the window, from its snapshot (the GC left on, as live)."""
    rp.rewind()
    clock = time.perf_counter_ns
    step = rp.step
    out = []
    for _ in range(rp.size):
        a = clock()
        step()
        out.append(clock() - a)
    return out


def _percall_case(robot: jtfdi.Robot, cn: float, dt: float, quick: bool) -> tuple[list[dict], list[dict]]:
    window = 1200 if quick else 3000
    repeats = 5 if quick else 15
    sc = _scenario(robot, cn, dt, window)
    gappy = _gappy(sc)
    label = f"{robot.name} (n={robot.n}) {_rate(dt)}"
    makers: dict[str, Callable[[], Any]] = {
        "detector": partial(_detector, sc, "numba"),
        "plain": partial(_plain, robot, _detector(sc, "numba")),
        "noop": _Noop,
    }
    replays: dict[tuple[str, str], Replay] = {}
    restart_at: list[int] = []
    for impl, make in makers.items():
        for key, samples in (
            ("fault-free", sc.logs["fault-free"]),
            ("all", sc.logs["all"]),
            ("gappy", gappy),
        ):
            obj = make()
            samples.feed(obj.update, 0, sc.start)
            rp = Replay(obj, samples, sc.start, min(sc.start + window, len(samples)))
            replays[impl, key] = rp
            if impl == "detector":
                if key in ("fault-free", "all"):
                    _expect(obj, key, robot.n, f"{label} {key}, window start")
                outs = rp.outputs()
                if key == "gappy":
                    restart_at = [i for i, o in enumerate(outs) if o.restarted]
                    if not restart_at or any(r.reason != "gap" for r in obj.restarts):
                        raise AssertionError(f"{label}: the gappy stream must restart at its gaps only")
                elif key == "all":
                    _expect(obj, "all", robot.n, f"{label} all, window end")
    # Interleaved: every repeat replays each window once per implementation, in turn.
    times: dict[tuple[str, str], list[int]] = {k: [] for k in replays}
    for _ in range(repeats):
        for k, rp in replays.items():
            times[k].append(_timed(rp))
    after = sorted(set(range(len(times["detector", "gappy"][0]))) - set(restart_at))
    # Per state: every call (R repeats x W samples), and each sample's fastest repeat (the
    # repeats replay the same samples: the minimum drops the calls the scheduler preempted).
    calls: dict[tuple[str, str], np.ndarray] = {}
    fastest: dict[tuple[str, str], np.ndarray] = {}
    for impl in makers:
        for state, key, cols in (
            ("fault-free", "fault-free", None),
            ("all", "all", None),
            ("restart", "gappy", restart_at),
            ("after gap", "gappy", after),
        ):
            x = np.asarray(times[impl, key], dtype=float) / 1e3  # (R, W) [us]
            if cols is not None:
                x = x[:, cols]
            calls[impl, state] = x.ravel()
            fastest[impl, state] = x.min(axis=0)
    rows, goals = [], []
    bench = "Detector.update per call by state: median and p99 (issue 22)"
    for state, name in PERCALL_STATES:
        d, b, z = calls["detector", state], calls["plain", state], calls["noop", state]
        med, bmed = float(np.median(d)), float(np.median(b))
        p99, bp99 = float(np.percentile(d, 99)), float(np.percentile(b, 99))
        q99 = float(np.percentile(fastest["detector", state], 99))
        bq99 = float(np.percentile(fastest["plain", state], 99))
        rows.append(
            {
                "benchmark": bench,
                "case": f"{label}, {name}",
                "median_us": med,
                "baseline": "independent plain Euler observer, same samples",
                "baseline_median_us": bmed,
                "x_faster_median": round(bmed / med, 2),
                "p99_us": round(p99, 2),
                "baseline_p99_us": round(bp99, 2),
                "x_faster_p99": round(bp99 / p99, 2),
                "p99_fastest_us": round(q99, 2),
                "baseline_p99_fastest_us": round(bq99, 2),
                "x_faster_p99_fastest": round(bq99 / q99, 2),
                "calls": d.size,
                "unit": "call",
                "note": f"{repeats} repeats x {d.size // repeats} calls; harness alone "
                f"{float(np.median(z)):.2f} us (included); p99: of every call; p99_fastest: of each "
                "sample's fastest repeat",
            }
        )
        for what, x in (
            ("median", bmed / med),
            ("p99 of every call", bp99 / p99),
            ("p99 of each sample's fastest repeat", bq99 / q99),
        ):
            goals.append(
                _goal(
                    f"{label}, {name}: plain Euler / Detector.update, {what}",
                    x,
                    x >= 3.0,
                    ">= 3 (issue 22)",
                    bench="goals: issue 22 (default detector, numba)",
                )
            )
    return rows, goals


def percall_speed(quick: bool) -> list[dict]:
    """Per-call median and p99 of `Detector.update` by state beside the plain Euler observer."""
    rows, goals = [], []
    for name, cn in PERCALL_ROBOTS:
        r, g = _percall_case(_quiet_load(name), cn, 1e-3, quick)
        rows += r
        goals += g
    return rows + goals


# -------------------------------------------------------------------------------------- diagnose rows
def diagnose_speed(quick: bool) -> list[dict]:
    rows = []
    long_s, short_s = (5.0, 1.0) if quick else (120.0, 10.0)
    dt = 1e-3
    for name, cn in ROBOTS[:1] if quick else ROBOTS:
        robot = _quiet_load(name)
        noise = jtfdi.Noise(torque_bound=cn)
        long_log = jtfdi.simulate(robot, long_s, dt, noise=noise, seed=3)
        short_log = jtfdi.simulate(robot, short_s, dt, noise=noise, seed=4)
        opts = {"noise_bound": cn, "dt": dt}
        d = jtfdi.diagnose(robot, long_log, **opts)
        det = Detector(robot, **opts)
        streamed = [det.update(float(t), q, tm, tJ) for t, q, tm, tJ in _rows(long_log)]
        if d.iterations == 0 or np.abs(d.q_tilde - _residuals(streamed)).max() > 1e-12:
            raise AssertionError(f"{name}: diagnose does not agree with Detector.update")
        short = Samples.of(short_log.t, short_log.q, short_log.tau_m, short_log.tau_J)

        def plain_run(r: jtfdi.Robot = robot, d_: Detector = det, s: Samples = short) -> None:
            p = PlainEulerObserver(r, d_.k, d_.L, d_.constants.settled, d_.max_gap)
            s.feed(p.update, 0, len(s))

        t = measure(
            {
                "batch": partial(jtfdi.diagnose, robot, long_log, **opts),
                "streaming": partial(jtfdi.diagnose, robot, short_log, batch=False, **opts),
                "plain": plain_run,
            },
            quick=quick,
            repeats=3 if quick else 7,
        )
        per = {"batch": len(long_log.t), "streaming": len(short_log.t), "plain": len(short_log.t)}
        us = {key: t[key].median_us / per[key] for key in per}
        iqr = {key: t[key].iqr_us / per[key] for key in per}
        hour = 3.6e6 * us["batch"] * 1e-6
        for key, label, note in (
            (
                "batch",
                f"diagnose, {long_s:g} s log",
                f"{1e6 / us['batch']:,.0f} samples/s; an hour at 1 kHz in {hour:.1f} s; "
                f"{d.iterations} fixed-point iterations"
                + ("; goal > 200,000 samples/s (issue 4)" if name == "panda" else ""),
            ),
            (
                "streaming",
                f"diagnose(batch=False), {short_s:g} s log",
                f"{1e6 / us['streaming']:,.0f} samples/s (Detector.update per sample)",
            ),
        ):
            rows.append(
                {
                    "benchmark": "diagnose per sample",
                    "case": f"{name} (n={robot.n}) {label}",
                    "median_us": us[key],
                    "iqr_us": iqr[key],
                    "baseline": f"plain Euler observer, {short_s:g} s log",
                    "baseline_median_us": us["plain"],
                    "baseline_iqr_us": iqr["plain"],
                    "unit": "sample",
                    "note": note,
                }
            )
    return rows


def _rows(log: jtfdi.Log) -> Sequence[tuple]:
    return list(zip(log.t, log.q, log.tau_m, log.tau_J, strict=True))


def run(quick: bool) -> list[dict]:
    """Rows of the harness protocol (benchmarks/README.md)."""
    per_call = percall_speed(quick)
    rows, goals = update_speed(quick)
    return per_call + rows + goals + diagnose_speed(quick) + diagnose_sides(quick)


# ------------------------------------------------------------------------------- diagnose, both sides
def diagnose_sides(quick: bool) -> list[dict]:
    """`diagnose` on a Panda log (60 s at 1 kHz, 5 s with `quick`) by side, per sample (issue 22).

    Rows: the rotor side alone (`link=False`), the link side alone (the log without `tau_m`;
    calibrated thresholds of `calibrate_link`, and the guaranteed bound), both sides (calibrated
    link thresholds, and `link=True`, the guaranteed bound). Each the median of 3 calls, the
    calls of all rows and of the baseline interleaved (`measure`). Baseline: the plainest
    momentum observer over the same log (`bench_live.plain_momentum`: Pinocchio's CRBA,
    Coriolis and gravity per sample in Python). Issue 22's target: both sides at least
    0.3 M samples/s. Before timing: the sides of a two-sided diagnosis are those of the
    one-sided ones, bit for bit.
    """
    from dataclasses import replace

    from bench_live import plain_momentum

    from jtfdi.detection.link import LinkObserver, SlowBias, calibrate_link

    robot = _quiet_load("panda")
    seconds, free_s = (5.0, 10.0) if quick else (60.0, 10.0)  # (from 3 s the link side alarms often)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        log = jtfdi.simulate(robot, seconds, 1e-3, seed=0)
        free = jtfdi.simulate(robot, free_s, 1e-3, seed=2)
    cal = calibrate_link(robot, [free], observer=LinkObserver(robot, velocity="true", bias=SlowBias()))
    link_only = replace(log, tau_m=None)

    def run_one(lg: jtfdi.Log, link: object) -> jtfdi.Diagnosis:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", jtfdi.ModelWarning)
            return jtfdi.diagnose(robot, lg, noise_bound=0.05, link=link)

    cases = {
        "rotor side alone": (log, False),
        "link side alone, calibrated": (link_only, cal),
        "link side alone, guaranteed": (link_only, True),
        "both, link calibrated": (log, cal),
        "both, link guaranteed (link=True)": (log, True),
    }
    out = {label: run_one(lg, link) for label, (lg, link) in cases.items()}  # warm-up and check
    for side, both in (
        ("calibrated", "both, link calibrated"),
        ("guaranteed", "both, link guaranteed (link=True)"),
    ):
        one, two = out[f"link side alone, {side}"].link, out[both].link
        if not (one is not None and two is not None and np.array_equal(one.r, two.r)):
            raise AssertionError(f"the link side ({side}) differs with and without the rotor side")
    if not np.array_equal(out["rotor side alone"].q_tilde, out["both, link calibrated"].q_tilde):
        raise AssertionError("the rotor side differs with and without the link side")
    fns: dict[str, Callable[[], object]] = {
        label: partial(run_one, lg, link) for label, (lg, link) in cases.items()
    }
    fns["plain"] = partial(plain_momentum, robot, log)
    t = measure(fns, repeats=3, target_s=1e-3, max_number=1)
    K = len(log.t)
    plain = t["plain"].median_us / K
    rows = []
    for label in cases:
        us = t[label].median_us / K
        rows.append(
            {
                "benchmark": "diagnose by side (issue 22)",
                "case": f"panda {seconds:g} s log, {label}",
                "median_us": us,
                "iqr_us": t[label].iqr_us / K,
                "baseline": "plainest momentum observer over the log",
                "baseline_median_us": plain,
                "baseline_iqr_us": t["plain"].iqr_us / K,
                "unit": "sample",
                "note": f"{1.0 / us:.3f} M samples/s, median of 3 (baseline {1.0 / plain:.4f} M samples/s)"
                + ("; goal >= 0.3 M samples/s" if label.startswith("both") else ""),
            }
        )
    return rows


if __name__ == "__main__":
    import sys

    for row in diagnose_sides("--quick" in sys.argv):
        print(f"diagnose, {row['case']}: {row['note']}")
