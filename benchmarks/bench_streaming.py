"""Memory: an hour of 1 kHz samples streamed through `Detector.update`, and `diagnose` on a 1e6-row CSV.

The samples are a synthetic, exactly periodic, fault-free motion of the Panda (`periodic`):
`q_i(t) = q0_i + A sin(2 pi t / 10 s + i)` with `||qd|| <= 0.08 rad/s`, `tau_J` the gravity
torque plus bounded noise, and `tau_m = tau_J + J (T(q) qdd + Td(q, qd) qd)`, the rotor-side
model the observer assumes, so the detector sees no fault. One 10 s period is computed
once; the stream repeats it with the time running on (`t = i dt`), without the jump a
repeated simulated log would make at each wrap (a residual spike, events, restarts).

- Streaming (issue 14): 3.6e6 updates (one hour at 1 kHz; 60 s with `--quick`) through
  one `Detector` (the default: designed gains, cascade thresholds, numba kernel). Every
  minute: the resident set size (`/proc/self/statm`: numpy, numba and Pinocchio memory
  too) and the blocks Python's allocator holds (`sys.getallocatedblocks()`), the cheap
  leak indicators (tracemalloc costs about 5x per update, too much for an hour); then
  a shorter run under tracemalloc (5 minutes; 10 s with `--quick`) for the traced bytes.
  Reported: start (after the first minute) and end values, the least-squares slope over
  the run, and the wall time against real time.
- `diagnose` memory (issue 14): a 1e6-row CSV (1e5 with `--quick`) written by `Log.save`
  from the periodic samples tiled (`t = j dt`, strictly increasing), then `load_log` and
  `diagnose` under tracemalloc (after a warm-up `diagnose` on a short log, so that caches
  do not count). The peak traced bytes are set against the arrays held at the end: the
  log's `t`, `q`, `tau_m`, `tau_J` and the diagnosis's arrays (each counted once). A second
  pass with a line tracer attributes the peak to the line of jtfdi that was running
  (`tracemalloc.reset_peak` at every line): where the memory goes.
"""

from __future__ import annotations

import linecache
import math
import os
import resource
import sys
import tempfile
import time
import tracemalloc
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

import jtfdi
from jtfdi.detection.rotor.detector import Detector

NOISE_BOUND = 0.05
PERIOD_S = 10.0


def _panda() -> jtfdi.Robot:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        return jtfdi.load("panda")


def periodic(robot: jtfdi.Robot, dt: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q, tau_m, tau_J), each (P, n), of one period (`PERIOD_S`) of the fault-free periodic motion."""
    P = round(PERIOD_S / dt)
    n = robot.n
    t = np.arange(P) * dt
    w = 2.0 * math.pi / PERIOD_S
    A = 0.08 / (w * math.sqrt(n))
    phase = w * t[:, None] + np.arange(n)
    q = robot.neutral() + A * np.sin(phase)
    qd = A * w * np.cos(phase)
    qdd = -A * w * w * np.sin(phase)
    data = robot.model.createData()
    rng = np.random.default_rng(seed)
    tau_J = np.empty((P, n))
    u = np.empty((P, n))
    for j in range(P):
        u[j] = robot.J * (robot.T(q[j]) @ qdd[j] + robot.Tdot(q[j], qd[j]) @ qd[j])
        tau_J[j] = pin.computeGeneralizedGravity(robot.model, data, robot.configuration(q[j]))
    tau_J += rng.uniform(-0.5 * NOISE_BOUND, 0.5 * NOISE_BOUND, (P, n))
    return q, tau_J + u, tau_J


# ------------------------------------------------------------------------------------------ streaming
def _rss() -> int:
    """Resident set size of this process [bytes]."""
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _slope(x: list[float], y: list[float]) -> float:
    """Least-squares slope of y on x."""
    if len(x) < 2:
        return math.nan
    return float(np.polyfit(np.asarray(x), np.asarray(y, dtype=float), 1)[0])


def stream(
    det: Detector,
    table: tuple[np.ndarray, np.ndarray, np.ndarray],
    dt: float,
    updates: int,
    every: int,
    probe: Callable[[], dict[str, float]],
    first: int = 0,
) -> tuple[list[dict[str, float]], float]:
    """Feed `updates` samples of the periodic table (time `t = i dt`, i from `first`), probing every `every`.

    Returns the probes (each with the samples fed so far) and the wall time of the feeding [s].
    """
    Q, TM, TJ = (list(np.array(a, dtype=float, order="C")) for a in table)
    P = len(Q)
    marks = []
    wall = 0.0
    update = det.update
    for lo in range(first, first + updates, every):
        hi = min(lo + every, first + updates)
        t0 = time.perf_counter()
        for i in range(lo, hi):
            j = i % P
            update(i * dt, Q[j], TM[j], TJ[j])
        wall += time.perf_counter() - t0
        marks.append({"samples": float(hi - first), **probe()})
    return marks, wall


def _untraced() -> dict[str, float]:
    return {"rss": float(_rss()), "blocks": float(sys.getallocatedblocks())}


def _traced() -> dict[str, float]:
    return {"traced": float(tracemalloc.get_traced_memory()[0]), "rss": float(_rss())}


def streaming_rows(quick: bool) -> list[dict]:
    robot = _panda()
    dt = 1e-3
    table = periodic(robot, dt)
    det = Detector(robot, noise_bound=NOISE_BOUND, dt=dt)
    minute = round(60.0 / dt)
    seconds = 60.0 if quick else 3600.0
    every = round(10.0 / dt) if quick else minute
    updates = round(seconds / dt)
    marks, wall = stream(det, table, dt, updates, every, _untraced)
    events, restarts = len(det.events), len(det.restarts)
    if events or restarts:
        raise AssertionError(f"the fault-free stream raised {events} events and {restarts} restarts")
    x = [m["samples"] * dt / 60.0 for m in marks]  # minutes
    rows = []
    label = f"panda, {updates:,} updates at 1 kHz ({seconds / 60:g} min)"
    for key, name, unit in (
        ("rss", "resident set size", "MiB"),
        ("blocks", "Python allocator blocks", "blocks"),
    ):
        ys = [m[key] for m in marks]
        scale = 2**20 if unit == "MiB" else 1.0
        start, end = ys[0] / scale, ys[-1] / scale
        rows.append(
            {
                "benchmark": "streaming: memory over a long run",
                "case": f"{label}: {name}",
                "value": round(end - start, 3),
                "unit": f"{unit}, last - first",
                "first": round(start, 3),
                "last": round(end, 3),
                "slope_per_hour": round(_slope(x[1:], ys[1:]) * 60.0 / scale, 3) if len(x) > 2 else math.nan,
                "note": f"probed every {every * dt:g} s; first = after the first {every * dt:g} s; "
                "slope: least squares after the first probe, per hour",
            }
        )
    rows.append(
        {
            "benchmark": "streaming: memory over a long run",
            "case": f"{label}: wall time",
            "value": round(wall, 2),
            "unit": "s",
            "note": f"x{seconds / wall:.0f} real time; {wall / updates * 1e6:.2f} us per update, "
            f"feeding loop included; {events} events, {restarts} restarts",
        }
    )
    # A shorter run under tracemalloc, on the same detector (its caches warm), time running on.
    traced_s = 10.0 if quick else 300.0
    tracemalloc.start()
    try:
        tmarks, twall = stream(
            det, table, dt, round(traced_s / dt), round((5.0 if quick else 60.0) / dt), _traced, first=updates
        )
    finally:
        tracemalloc.stop()
    ys = [m["traced"] for m in tmarks]
    tx = [m["samples"] * dt / 60.0 for m in tmarks]
    rows.append(
        {
            "benchmark": "streaming: memory over a long run",
            "case": f"panda, {traced_s / 60:g} min more under tracemalloc: traced bytes",
            "value": round((ys[-1] - ys[0]) / 1024, 3),
            "unit": "KiB, last - first",
            "first": round(ys[0] / 1024, 3),
            "last": round(ys[-1] / 1024, 3),
            "slope_per_hour": round(_slope(tx, ys) * 60.0 / 1024, 3),
            "note": f"KiB; traced from the start of this run; {twall / (traced_s / dt) * 1e6:.1f} us per "
            "update under tracemalloc",
        }
    )
    return rows


# ------------------------------------------------------------------------------------ diagnose memory
def _write_csv(robot: jtfdi.Robot, path: Path, rows: int, dt: float) -> None:
    q, tm, tJ = periodic(robot, dt)
    reps = math.ceil(rows / q.shape[0])
    log = jtfdi.Log(
        t=np.arange(rows) * dt,
        q=np.tile(q, (reps, 1))[:rows],
        tau_m=np.tile(tm, (reps, 1))[:rows],
        tau_J=np.tile(tJ, (reps, 1))[:rows],
        robot=robot.name,
        joint_names=robot.joint_names,
        dt=dt,
        metadata={"noise_bound": NOISE_BOUND},
    )
    log.save(path)


def _held(log: jtfdi.Log, d: Any) -> tuple[int, int]:
    """Bytes of the log's arrays and of the diagnosis's arrays (each array once)."""
    log_bytes = sum(a.nbytes for a in (log.t, log.q, log.tau_m, log.tau_J))
    arrays = {id(a): a for a in vars(d).values() if isinstance(a, np.ndarray)}
    return log_bytes, sum(a.nbytes for a in arrays.values())


def _line_peaks(fn: Callable[[list[str]], Any], root: str) -> list[tuple[int, int, str, str, int]]:
    """Run `fn(phase)` under tracemalloc with a line tracer on the files under `root`.

    The peak traced bytes while each line ran (its callees outside `root` included) are
    attributed to it (`tracemalloc.reset_peak()` at every line event), with the bytes live
    when that line began; `fn` names its phase in `phase[0]`. Returns (peak, live at the
    line's start, phase, file, line) of the lines, largest peak first.
    """
    peaks: dict[tuple[str, str, int], tuple[int, int]] = {}
    last: list[Any] = [None, 0]
    phase = ["start"]

    def local(frame: Any, event: str, arg: Any) -> Any:
        if event in ("line", "return"):
            live, peak = tracemalloc.get_traced_memory()
            where = last[0]
            if where is not None and peak > peaks.get(where, (0, 0))[0]:
                peaks[where] = (peak, last[1])
            tracemalloc.reset_peak()
            last[0] = (phase[0], frame.f_code.co_filename, frame.f_lineno) if event == "line" else None
            last[1] = live
        return local

    def calls(frame: Any, event: str, arg: Any) -> Any:
        return local if frame.f_code.co_filename.startswith(root) else None

    tracemalloc.start()
    sys.settrace(calls)
    try:
        fn(phase)
    finally:
        sys.settrace(None)
        tracemalloc.stop()
    return sorted(((p, live, ph, f, ln) for (ph, f, ln), (p, live) in peaks.items()), reverse=True)


def diagnose_memory_rows(quick: bool) -> list[dict]:
    robot = _panda()
    dt = 1e-3
    rows_n = 100_000 if quick else 1_000_000
    out: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "panda.csv"
        t0 = time.perf_counter()
        _write_csv(robot, path, rows_n, dt)
        write_s = time.perf_counter() - t0
        size = path.stat().st_size
        # Warm-up: the gain design, the constants and the step maps are cached per process.
        short = jtfdi.load_log(path)
        jtfdi.diagnose(robot, _head(short, 5000), sample_period=dt)
        del short

        tracemalloc.start()
        try:
            t0 = time.perf_counter()
            log = jtfdi.load_log(path)
            load_s = time.perf_counter() - t0
            load_peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.reset_peak()
            after_load = tracemalloc.get_traced_memory()[0]
            t0 = time.perf_counter()
            d = jtfdi.diagnose(robot, log, sample_period=dt)
            diag_s = time.perf_counter() - t0
            diag_peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        log_bytes, out_bytes = _held(log, d)
        held = log_bytes + out_bytes
        peak = max(load_peak, diag_peak)
        ratio = peak / held
        mib = 2**20
        bench = f"diagnose memory: {rows_n:,}-row CSV of the Panda"
        out += [
            {
                "benchmark": bench,
                "case": "load_log + diagnose: peak traced / arrays held",
                "value": round(ratio, 3),
                "note": f"{'met' if ratio <= 3.0 else 'NOT met'}: goal <= 3 (issue 14); "
                f"peak {peak / mib:.0f} MiB, held {held / mib:.0f} MiB = log {log_bytes / mib:.0f} "
                f"+ diagnosis {out_bytes / mib:.0f}",
            },
            {
                "benchmark": bench,
                "case": "load_log: peak traced / the log's arrays",
                "value": round(load_peak / log_bytes, 3),
                "note": f"peak {load_peak / mib:.0f} MiB, log {log_bytes / mib:.0f} MiB, "
                f"{after_load / mib:.0f} MiB held after; {load_s:.1f} s for {size / mib:.0f} MiB of CSV "
                f"(written in {write_s:.0f} s)",
            },
            {
                "benchmark": bench,
                "case": "diagnose, the log loaded: peak traced / (log + diagnosis)",
                "value": round(diag_peak / held, 3),
                "note": f"peak {diag_peak / mib:.0f} MiB (traced from before load_log); "
                f"{diag_s:.1f} s, {diag_s / rows_n * 1e6:.2f} us per sample, {len(d.events)} events",
            },
        ]
        del d
        # Where the peak goes: the lines of jtfdi running at the largest peaks, per phase.
        root = str(Path(jtfdi.__file__).resolve().parent)

        def both(phase: list[str]) -> None:
            phase[0] = "load_log"
            lg = jtfdi.load_log(path)
            phase[0] = "diagnose"
            jtfdi.diagnose(robot, lg, sample_period=dt)

        ranked = _line_peaks(both, root)
    for name in ("load_log", "diagnose"):
        seen: set[str] = set()
        for p, live, ph, f, ln in ranked:
            if ph != name or len(seen) >= 3:
                continue
            where = f"{os.path.relpath(f, root)}:{ln}"
            file_ = where.rsplit(":", 1)[0]
            if file_ in seen:  # the top line of each file: the lines around a peak share it
                continue
            seen.add(file_)
            out.append(
                {
                    "benchmark": bench,
                    "case": f"{name}: peak while jtfdi/{where} ran",
                    "value": round(p / held, 3),
                    "unit": "x arrays held",
                    "note": f"{p / mib:.0f} MiB, {(p - live) / mib:.0f} MiB more than when the line began: "
                    f"`{linecache.getline(f, ln).strip()[:70]}`",
                }
            )
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    out.append(
        {
            "benchmark": bench,
            "case": "peak resident set size of the benchmark process",
            "value": round(rss / mib, 1),
            "unit": "MiB",
            "note": "the whole process so far (interpreter, libraries, other benchmarks), for scale",
        }
    )
    return out


def _head(log: jtfdi.Log, k: int) -> jtfdi.Log:
    return jtfdi.Log(
        t=log.t[:k],
        q=log.q[:k],
        tau_m=None if log.tau_m is None else log.tau_m[:k],
        tau_J=log.tau_J[:k],
        robot=log.robot,
        joint_names=log.joint_names,
        dt=log.dt,
        metadata=log.metadata,
    )


def run(quick: bool) -> list[dict]:
    """Rows of the harness protocol (benchmarks/README.md)."""
    return streaming_rows(quick) + diagnose_memory_rows(quick)
