"""Jittered time stamps: `Detector.update` per sample at +-1 % and +-10 % jitter against a constant step.

Real time stamps jitter; each distinct step needs its own first-order-hold
discretisation of the observer. Before issue 21 that was a matrix exponential
(scipy `expm`, some 100 us) per new step, so any jitter cost 264-995 us per
sample against 16 us at a constant step. The compiled step now takes the
closed form (`jtfdi.detection.rotor._foh`, within 1e-12 of `expm`, tested against
it). Measured here in one run: the Panda's default detector (designed gains,
1 kHz, numba kernel) fed the fault-free periodic motion of `bench_streaming`
with stamps `t_i = t_{i-1} + dt (1 + j u_i)`, `u_i` uniform in [-1, 1]
(seeded), j = 0, 1 %, 10 %; each update timed alone (`perf_counter`), the
median and IQR over the samples after a warm-up. The row "expm per step"
is the same 10 % stream with the closed form switched off (the old path),
for the cost it replaced. The ratio is each median over the constant-step
median of the same run (goal: at most 2).

    python benchmarks/bench_jitter.py [--quick]
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from bench_streaming import NOISE_BOUND, periodic

import jtfdi
from jtfdi.detection.rotor.detector import _foh_cached

DT = 1e-3


def _times(jitter: float, samples: int, *, closed_form: bool = True) -> np.ndarray:
    """Per-update wall times [us] of a fresh detector fed `samples` jittered samples."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        robot = jtfdi.load("panda")
        det = jtfdi.Detector(robot, dt=DT, noise_bound=NOISE_BOUND)
    if not closed_form:
        det._fill = lambda *args: False  # the old path: expm (lru-cached) for every new step
        _foh_cached.cache_clear()
    Q, TM, TJ = (list(np.array(a, dtype=float, order="C")) for a in periodic(robot, DT))
    rng = np.random.default_rng(21)
    steps = DT * (1.0 + jitter * rng.uniform(-1.0, 1.0, samples))
    t = np.cumsum(steps) - steps[0]
    out = np.empty(samples)
    update = det.update
    clock = time.perf_counter
    P = len(Q)
    for i in range(samples):
        j = i % P
        ti = float(t[i])
        a = clock()
        update(ti, Q[j], TM[j], TJ[j])
        out[i] = clock() - a
    assert not det.restarts and not det.events, "the fault-free stream must stay fault-free"
    return out[min(200, samples // 5) :] * 1e6


def run(quick: bool) -> list[dict]:
    """Rows for `benchmarks/run.py`: median per update at each jitter, and the ratio to the constant step."""
    samples = 2000 if quick else 20000
    base = _times(0.0, samples)
    rows = []
    cases = [("constant step", 0.0, True), ("+-1 % jitter", 0.01, True), ("+-10 % jitter", 0.1, True)]
    cases.append(("+-10 % jitter, expm per step (before)", 0.1, False))
    for name, jitter, closed in cases:
        x = (
            base
            if jitter == 0.0
            else _times(jitter, samples // (10 if not closed else 1), closed_form=closed)
        )
        q1, med, q3 = np.percentile(x, [25, 50, 75])
        rows.append(
            {
                "benchmark": "Detector.update per sample, jittered stamps (panda, 1 kHz, numba)",
                "case": name,
                "median_us": float(med),
                "iqr_us": float(q3 - q1),
                "baseline": "constant step, same run",
                "baseline_median_us": float(np.median(base)),
                "samples": len(x),
                "unit": "update",
            }
        )
    return rows


if __name__ == "__main__":
    for row in run("--quick" in sys.argv):
        ratio = row["median_us"] / row["baseline_median_us"]
        med, iqr = row["median_us"], row["iqr_us"]
        print(f"{row['case']:<40} median {med:8.1f} us  IQR {iqr:6.1f} us  ratio {ratio:5.2f}")
