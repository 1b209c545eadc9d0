"""Live speed: the monitor's per-sample cost (both sides) beside the plainest observer; the batch link side.

Numbers printed (run: `python benchmarks/bench_live.py`, about a minute; `--quick`: seconds):

- per-sample cost of `Monitor.step` on the Panda at 1 kHz, both sides (rotor: designed gains,
  cascade thresholds, numba kernel; link: `calibrate_link` thresholds, slow bias, the compiled
  link pass), the samples fed from a `LogSource` without pacing (the cost is the work per
  sample, what a 1 kHz callback must fit in 1 ms); median and p99 after a warm-up;
- the same for the plainest momentum observer in the callback: per sample Pinocchio's CRBA,
  Coriolis matrix and gravity, `p = M qd`, an explicit Euler step of `r` (issue 22's 129 us
  median, 347 us p99 was such an observer);
- `LinkObserver.update` alone, compiled step (`detection/link/_pass.py`) and the reference
  path (`kernel="python"`: Pinocchio, numpy, `BiasTracker`), calibrated thresholds and slow
  bias, and with the guaranteed bound; ratios against the plainest observer of the same run;
- a 1 kHz replay at real time (`speed=1`): samples whose cost exceeded 1 ms, and gaps;
- batch, the link side alone: `LinkObserver.residual` on the long log, the compiled pass (one
  call over the log) against the reference path, calibrated and guaranteed, in M samples/s;
- batch: `diagnose` on a 60 s log (10 s with `--quick`), rotor side alone, the link side alone
  (a log without `tau_m`; calibrated, guaranteed, and the reference kernel as a baseline), both
  sides with calibrated link thresholds and with the guaranteed bound (`link=True`), in M
  samples/s (median of 3), beside the plainest momentum observer over the same log.
"""

from __future__ import annotations

import sys
import time
import warnings
from dataclasses import replace

import numpy as np
import pinocchio as pin

import jtfdi
from jtfdi.detection.link import LinkObserver, calibrate_link
from jtfdi.live import LogSource, Monitor


def quiet(fn, *args, **kwargs):  # type: ignore[no-untyped-def]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        return fn(*args, **kwargs)


def stats(costs: np.ndarray) -> str:
    us = np.asarray(costs) * 1e6
    return f"median {np.median(us):6.1f} us, p99 {np.percentile(us, 99):6.1f} us"


def plain_momentum(robot: jtfdi.Robot, log: jtfdi.Log, K: float = 50.0) -> np.ndarray:
    """The plainest link-side momentum observer, sample by sample; returns the per-sample costs [s]."""
    model = robot.model
    data = model.createData()
    r = np.zeros(robot.n)
    integral = np.zeros(robot.n)
    p0 = None
    costs = np.empty(len(log.t))
    prev = log.t[0]
    for k in range(len(log.t)):
        start = time.perf_counter()
        q, v, tau = log.q[k], log.v_true[k], log.tau_J[k]
        cfg = robot.configuration(q)
        M = pin.crba(model, data, cfg)
        M = np.triu(M) + np.triu(M, 1).T
        C = pin.computeCoriolisMatrix(model, data, cfg, v)
        g = pin.computeGeneralizedGravity(model, data, cfg)
        p = M @ v
        if p0 is None:
            p0 = p
        h = log.t[k] - prev
        integral += h * (tau + C.T @ v - g + r)
        r = K * (p - p0 - integral)
        prev = log.t[k]
        costs[k] = time.perf_counter() - start
    return costs


def main(quick: bool) -> None:
    robot = quiet(jtfdi.load, "panda")
    dt = 1e-3
    seconds = 3.0 if quick else 10.0
    free = quiet(jtfdi.simulate, robot, seconds, dt, seed=2)
    log = quiet(jtfdi.simulate, robot, seconds, dt, seed=3)
    cal = calibrate_link(
        robot, [free], observer=LinkObserver(robot, velocity="true", bias=jtfdi.detection.link.SlowBias())
    )
    warm = 500
    print(f"# Live speed, Panda, 1 kHz, {seconds:g} s logs\n")
    monitor = Monitor(robot, dt=dt, calibration=cal, noise_bound=0.05, record=5.0)
    report = monitor.run(LogSource(log))
    print(f"Monitor.step, both sides (link calibrated): {stats(report.costs[warm:])}")
    monitor = Monitor(robot, dt=dt, noise_bound=0.05, record=5.0)
    report = monitor.run(LogSource(log))
    print(f"Monitor.step, both sides (link guaranteed): {stats(report.costs[warm:])}")
    plain = plain_momentum(robot, log)[warm:]
    print(f"plainest momentum observer (link side only): {stats(plain)}")
    for label, kwargs in (
        ("calibrated, slow bias", dict(threshold=cal, bias=jtfdi.detection.link.SlowBias())),
        ("guaranteed bound", dict(model_error=0.05, tau_J_noise=0.05)),
    ):
        for kernel in ("numba", "python"):
            obs = LinkObserver(robot, 50.0, kernel=kernel, **kwargs)  # type: ignore[arg-type]
            costs = []
            for k in range(len(log.t)):
                start = time.perf_counter()
                obs.update(float(log.t[k]), log.q[k], log.v_true[k], log.tau_J[k])
                costs.append(time.perf_counter() - start)
            c = np.array(costs[warm:])
            ratio = np.median(c) / np.median(plain)
            print(f"LinkObserver.update ({kernel}, {label}): {stats(c)}, {ratio:.2f} x the plainest")
    short = quiet(jtfdi.simulate, robot, 2.0 if quick else 3.0, dt, seed=4)
    monitor = Monitor(robot, dt=dt, calibration=cal, noise_bound=0.05)
    report = monitor.run(LogSource(short, speed=1.0))
    print(
        f"real-time replay at 1 kHz, {len(short.t)} samples: {report.overruns} over 1 ms, "
        f"{len(report.gaps)} gaps, {stats(report.costs[warm:])}"
    )
    long = quiet(jtfdi.simulate, robot, 10.0 if quick else 60.0, dt, seed=5)
    quiet(jtfdi.diagnose, robot, short, noise_bound=0.05, link=cal)  # warm-up: compile, caches
    for label, kwargs in (
        ("calibrated, slow bias", dict(threshold=cal, bias=jtfdi.detection.link.SlowBias())),
        ("guaranteed bound", dict(model_error=0.05, tau_J_noise=0.05)),
    ):
        rates = {}
        for kernel in ("numba", "python"):
            obs = LinkObserver(robot, 50.0, velocity="true", kernel=kernel, **kwargs)  # type: ignore[arg-type]
            start = time.perf_counter()
            obs.residual(long)
            took = time.perf_counter() - start
            rates[kernel] = len(long.t) / took / 1e6
        print(
            f"LinkObserver.residual ({label}): compiled {rates['numba']:.3f} M samples/s, reference "
            f"{rates['python']:.3f} M samples/s ({rates['numba'] / rates['python']:.1f} x)"
        )
    batch_rates(robot, long, cal)


def batch_rates(robot: jtfdi.Robot, long: jtfdi.Log, cal: object) -> None:
    """`diagnose` on the long log in M samples/s (median of 3), against baselines of the same run.

    Baselines: the plainest momentum observer (`plain_momentum`) over the same log (every
    sample in Python, Pinocchio per sample), and the reference link pass (`kernel="python"`,
    a `LinkObserver` passed to `diagnose`) on the link side alone. Issue 22's target: both
    sides at least 0.3 M samples/s.
    """
    start = time.perf_counter()
    plain_momentum(robot, long)
    plain = long.t.size / (time.perf_counter() - start) / 1e6
    print(f"plainest momentum observer over the log (baseline): {plain:.4f} M samples/s")
    link_only = replace(long, tau_m=None)  # no rotor side: `diagnose` runs the link side alone
    reference = LinkObserver(robot, 50.0, kernel="python", model_error=0.05, tau_J_noise=0.05)
    rows = (
        ("rotor side alone", long, False),
        ("link side alone, calibrated", link_only, cal),
        ("link side alone, guaranteed", link_only, True),
        ("link side alone, guaranteed, reference kernel (baseline)", link_only, reference),
        ("both, link calibrated", long, cal),
        ("both, link guaranteed (link=True)", long, True),
    )
    for label, log, link in rows:
        took = []
        for _ in range(1 if link is reference else 3):
            start = time.perf_counter()
            quiet(jtfdi.diagnose, robot, log, noise_bound=0.05, link=link)
            took.append(time.perf_counter() - start)
        t = float(np.median(took))
        rate = len(long.t) / t / 1e6
        print(
            f"diagnose, {label}: {rate:.3f} M samples/s ({t:.2f} s, median of {len(took)}), "
            f"{rate / plain:.0f} x the plainest"
        )


if __name__ == "__main__":
    main("--quick" in sys.argv)
