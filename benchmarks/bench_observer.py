"""Detector speed: `Detector.update` per sample and `diagnose` throughput, beside a plain per-sample observer.

The plain reference is what one writes first from ERRATA section 3: per
sample, numpy input checks, fresh Jacobians and their time variation from
Pinocchio, `T` and `Td` as dense matrices, `np.linalg.solve`, an explicit
Euler step of eq. (10) in its w form, then the threshold (eq. 40) and the
signature (eq. 27). It is checked against `Detector` (same residuals up to
Euler's O(k h) error, same signatures) before timing, and timed in the same
run, interleaved.

Logs are fault-free `jtfdi.simulate` runs at 1 kHz with bounded torque noise
at the detector's `noise_bound`, k = L = 10.
"""

from __future__ import annotations

import math
import tracemalloc
import warnings
from collections.abc import Callable
from functools import partial

import numpy as np
import pinocchio as pin
from run import measure

import jtfdi
from jtfdi.detection.observer import Detector, signature, step_map

#: Robot and its torque noise bound c_n [N m] (the wrist's is the paper's; about 0.1 max(J) else).
ROBOTS = (("wrist3", 1e-4), ("ur5", 0.07), ("panda", 0.05))
K_GAIN, L_GAIN, DT = 10.0, 10.0, 1e-3


def _check(x: object, n: int) -> np.ndarray:
    """The plain input check: a float (n,) array of finite values."""
    arr = np.asarray(x, dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError("bad input")
    return arr


class PlainObserver:
    """Eq. (10) in w form, one explicit Euler step per sample, dense linear algebra throughout."""

    def __init__(self, robot: jtfdi.Robot, constants: jtfdi.ThresholdConstants, k: float, L: float) -> None:
        self.robot, self.c, self.k, self.L = robot, constants, k, L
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
            # Explicit Euler over the step, derivatives at the previous sample.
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


def _log(robot: jtfdi.Robot, cn: float, duration: float, seed: int) -> jtfdi.Log:
    return jtfdi.simulate(robot, duration, DT, noise=jtfdi.Noise(torque_bound=cn), seed=seed)


def _feeder(update: Callable, reset: Callable, log: jtfdi.Log) -> Callable[[], object]:
    """A zero-argument call that feeds the log's next sample, starting over at its end."""
    t, q, tau_m, tau_J = log.t, log.q, log.tau_m, log.tau_J
    K = len(t)
    j = [K]  # starts with a reset

    def step() -> object:
        i = j[0]
        if i == K:
            reset()
            i = 0
        j[0] = i + 1
        return update(t[i], q[i], tau_m[i], tau_J[i])

    return step


def _verify(robot: jtfdi.Robot, cn: float) -> float:
    """Detector, diagnose and the plain observer on one faulty log; returns their largest residual gap.

    No noise here: on noise the two discretisations differ at O(1) of the noise's residual
    (Euler holds each sample, the FOH interpolates), on smooth inputs at O(k h).
    """
    det = Detector(robot, k=K_GAIN, L=L_GAIN, noise_bound=cn, sample_period=DT)
    amp = 3.0 * float(det.constants.min_detectable[1])
    log = jtfdi.simulate(robot, 2.0, DT, faults=[jtfdi.StepFault(1, amp, 1.0)], seed=2)
    plain = PlainObserver(robot, det.constants, K_GAIN, L_GAIN)
    ours = [det.update(log.t[j], log.q[j], log.tau_m[j], log.tau_J[j]) for j in range(len(log.t))]
    ref = [plain.update(log.t[j], log.q[j], log.tau_m[j], log.tau_J[j]) for j in range(len(log.t))]
    qt = np.array([s.q_tilde for s in ours])
    gap = float(np.abs(qt - np.array([r[0] for r in ref])).max() / np.abs(qt).max())
    # Timing functions that disagree would be meaningless: Euler is O(k h) off the exact FOH.
    first = [
        np.flatnonzero(np.array([s.r for s in ours])[:, 1]),
        np.flatnonzero(np.array([r[3] for r in ref])[:, 1]),
    ]
    if gap > 0.05 or not (first[0].size and first[1].size) or abs(int(first[0][0]) - int(first[1][0])) > 2:
        raise AssertionError(f"{robot.name}: the plain observer disagrees (residual gap {gap:.3g})")
    batch = jtfdi.diagnose(robot, log, k=K_GAIN, L=L_GAIN, noise_bound=cn, sample_period=DT)
    if batch.iterations == 0 or np.abs(batch.q_tilde - qt).max() > 1e-12:
        raise AssertionError(f"{robot.name}: diagnose does not agree with Detector.update")
    return gap


def update_speed(quick: bool) -> list[dict]:
    rows = []
    for name, cn in ROBOTS:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", jtfdi.ModelWarning)
            robot = jtfdi.load(name)
        log = _log(robot, cn, 2.0 if quick else 20.0, seed=1)
        gap = _verify(robot, cn)
        det = Detector(robot, k=K_GAIN, L=L_GAIN, noise_bound=cn)
        # One pass first: the step maps of every rounding of the step are then cached (below:
        # the cost of that first pass).
        _one_pass(det, log)
        plain = PlainObserver(robot, det.constants, K_GAIN, L_GAIN)

        def reset_plain(p: PlainObserver = plain) -> None:
            p.t0 = None

        def reset_det(d: Detector = det) -> None:
            d.reset_pending = True

        t = measure(
            {
                "ours": _feeder(det.update, reset_det, log),
                "plain": _feeder(plain.update, reset_plain, log),
            },
            quick=quick,
        )
        note = f"plain Euler residual within {gap:.1%} of ours on a step fault, same isolation"
        if name == "panda":
            note = "goal < 15 us (issue 4); " + note
        rows.append(
            {
                "benchmark": "Detector.update per sample",
                "case": f"{name} (n={robot.n})",
                "median_us": t["ours"].median_us,
                "iqr_us": t["ours"].iqr_us,
                "baseline": "plain per-sample observer",
                "baseline_median_us": t["plain"].median_us,
                "baseline_iqr_us": t["plain"].iqr_us,
                "unit": "sample",
                "note": note,
            }
        )

        # A pass over the log with no step map cached: one matrix exponential per distinct
        # rounding of the step (t = j dt rounded to doubles), beside the same pass cached.
        def cold(d: Detector = det, lg: jtfdi.Log = log) -> None:
            step_map.cache_clear()
            _one_pass(d, lg)

        passes = measure(
            {"cold": cold, "warm": partial(_one_pass, det, log)}, quick=quick, repeats=3 if quick else 7
        )
        K = len(log.t)
        rows.append(
            {
                "benchmark": "Detector.update per sample",
                "case": f"{name} (n={robot.n}), whole {K}-sample passes, step maps not cached",
                "median_us": passes["cold"].median_us / K,
                "iqr_us": passes["cold"].iqr_us / K,
                "baseline": "the same passes, step maps cached",
                "baseline_median_us": passes["warm"].median_us / K,
                "baseline_iqr_us": passes["warm"].iqr_us / K,
                "unit": "sample",
                "note": f"mean over a pass; {len(np.unique(np.diff(log.t)))} distinct steps in the log",
            }
        )
    return rows


def _one_pass(det: Detector, log: jtfdi.Log) -> None:
    det.reset_pending = True
    for j in range(len(log.t)):
        det.update(log.t[j], log.q[j], log.tau_m[j], log.tau_J[j])


def diagnose_speed(quick: bool) -> list[dict]:
    rows = []
    long_s, short_s = (5.0, 1.0) if quick else (120.0, 10.0)
    for name, cn in ROBOTS:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", jtfdi.ModelWarning)
            robot = jtfdi.load(name)
        long_log, short_log = _log(robot, cn, long_s, seed=3), _log(robot, cn, short_s, seed=4)
        opts = {"k": K_GAIN, "L": L_GAIN, "noise_bound": cn}
        d = jtfdi.diagnose(robot, long_log, **opts)
        det = Detector(robot, **opts)
        plain = PlainObserver(robot, det.constants, K_GAIN, L_GAIN)

        def plain_run(p: PlainObserver = plain, lg: jtfdi.Log = short_log) -> None:
            p.t0 = None
            for j in range(len(lg.t)):
                p.update(lg.t[j], lg.q[j], lg.tau_m[j], lg.tau_J[j])

        t = measure(
            {
                "batch": partial(jtfdi.diagnose, robot, long_log, **opts),
                "streaming": partial(jtfdi.diagnose, robot, short_log, batch=False, **opts),
                "plain": plain_run,
            },
            quick=quick,
            repeats=3 if quick else 7,
        )
        per = {
            "batch": len(long_log.t),
            "streaming": len(short_log.t),
            "plain": len(short_log.t),
        }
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
                    "baseline": f"plain per-sample observer, {short_s:g} s log",
                    "baseline_median_us": us["plain"],
                    "baseline_iqr_us": iqr["plain"],
                    "unit": "sample",
                    "note": note,
                }
            )
    rows.append(_memory(quick))
    return rows


def _memory(quick: bool) -> dict:
    """Peak memory of `diagnose` on the Panda against the size of its results."""
    robot = jtfdi.load("panda")
    log = _log(robot, 0.05, 5.0 if quick else 60.0, seed=5)
    jtfdi.diagnose(robot, log, noise_bound=0.05)
    tracemalloc.start()
    d = jtfdi.diagnose(robot, log, noise_bound=0.05)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    results = sum(a.nbytes for a in (d.t, d.q_tilde, d.threshold, d.h, d.r, d.v))
    K = len(log.t)
    return {
        "benchmark": "diagnose memory",
        "case": f"panda, {K} samples: peak traced bytes per sample",
        "value": round(peak / K, 1),
        "note": f"results alone {results / K:.0f} bytes per sample; {math.ceil(peak / 2**20)} MiB peak",
    }


def run(quick: bool) -> list[dict]:
    """Rows of the harness protocol (benchmarks/README.md)."""
    return update_speed(quick) + diagnose_speed(quick)
