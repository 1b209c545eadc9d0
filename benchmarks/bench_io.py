"""Log reading: peak memory of `load_log` on a 1e6-row CSV against the arrays the Log holds.

A Panda log (n = 7: `t`, `q`, `tau_m`, `tau_J`, 22 columns) of 1e6 rows (1e5
with `--quick`) is written with `Log.save` to a temporary folder, then read
back by `jtfdi.load_log` in a fresh Python process, which reports its peak
resident memory (sampled every millisecond) and numpy's peak traced allocations
(`tracemalloc`; numpy reports its buffers to it) above what it held before
the call. Goal (issue 14): peak within 3x of the arrays the Log holds.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import jtfdi

ROWS = 1_000_000
QUICK_ROWS = 100_000

#: Run in a fresh process: reads the log and prints what it cost.
CHILD = r"""
import json, os, sys, threading, time, tracemalloc
import jtfdi

def rss():
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")

jtfdi.load_log(sys.argv[2])  # a small log first: imports, numpy's first allocations
peak, done = [rss()], threading.Event()

def sample():  # the resident set every millisecond while the log is read
    while not done.is_set():
        peak[0] = max(peak[0], rss())
        time.sleep(0.001)

before = rss()
watcher = threading.Thread(target=sample)
watcher.start()
tracemalloc.start()
t0 = time.perf_counter()
log = jtfdi.load_log(sys.argv[1])
seconds = time.perf_counter() - t0
_, traced = tracemalloc.get_traced_memory()
tracemalloc.stop()
done.set()
watcher.join()
held = log.t.nbytes + sum(a.nbytes for a in log.signals().values())
print(json.dumps({"seconds": seconds, "held": held, "rss_growth": max(peak[0], rss()) - before,
                  "traced_peak": traced, "rows": len(log)}))
"""


def _log(rows: int, seed: int = 0) -> jtfdi.Log:
    rng = np.random.default_rng(seed)
    n = 7
    names = tuple(f"panda_joint{i + 1}" for i in range(n))
    dt = 1e-3
    return jtfdi.Log(
        t=np.arange(rows) * dt,
        q=rng.uniform(-2, 2, (rows, n)),
        tau_m=rng.normal(size=(rows, n)),
        tau_J=rng.normal(size=(rows, n)),
        robot="panda",
        joint_names=names,
        dt=dt,
    )


def run(quick: bool) -> list[dict]:
    rows = QUICK_ROWS if quick else ROWS
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "big.csv"
        small = Path(folder) / "small.csv"
        t0 = time.perf_counter()
        _log(rows).save(path)
        write_s = time.perf_counter() - t0
        _log(10).save(small)
        size = os.path.getsize(path)
        out = subprocess.run(
            [sys.executable, "-c", CHILD, str(path), str(small)],
            capture_output=True,
            text=True,
            check=True,
        )
        r = json.loads(out.stdout.strip().splitlines()[-1])
    held = r["held"]
    common = {"benchmark": f"load_log of a {rows:.0e}-row CSV (Panda, 22 columns, {size / 1e6:.0f} MB)"}
    return [
        {
            **common,
            "case": "peak RSS growth / arrays held",
            "value": round(r["rss_growth"] / held, 2),
            "note": f"{r['rss_growth'] / 1e6:.0f} MB peak for {held / 1e6:.0f} MB held; goal <= 3 (issue 14)",
        },
        {
            **common,
            "case": "peak traced allocations / arrays held",
            "value": round(r["traced_peak"] / held, 2),
            "note": f"{r['traced_peak'] / 1e6:.0f} MB (tracemalloc: numpy's buffers and Python objects)",
        },
        {**common, "case": "read time", "median_us": r["seconds"] * 1e6, "unit": "load_log call"},
        {**common, "case": "write time (Log.save)", "median_us": write_s * 1e6, "unit": "save call"},
    ]
