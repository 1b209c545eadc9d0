"""The campaign on Dask: wall time on one worker process against two, on this machine.

    python studies/dask_speedup.py [--preset small] [--repeats 2]

Runs the same campaign (`jtfdi.evaluation.campaign.preset`) into fresh CSVs with
three executors, interleaved `repeats` times: a local `ProcessPoolExecutor` with
one worker (the baseline), a Dask `LocalCluster` with one worker process and one
with two (`jtfdi[distributed]`). Prints the median wall time of each, the
speed-up of two Dask workers over one and over the one-process pool, the
machine's load average before and after, and checks that every executor wrote
the same rows. Each call includes its own preparation (rotor bounds, thresholds
and baselines' calibration per robot) and the executor's start-up; the cluster's
own start-up is reported apart. Not a `bench_*.py` module: `run.py` does not run it
(it takes minutes).
"""

from __future__ import annotations

import argparse
import logging
import multiprocessing
import os
import statistics
import tempfile
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, ProcessPoolExecutor
from contextlib import contextmanager
from pathlib import Path

from jtfdi.evaluation import preset, read_csv, run_campaign


@contextmanager
def process_pool(workers: int) -> Iterator[Executor]:
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        yield pool


@contextmanager
def dask_cluster(workers: int) -> Iterator[Executor]:
    import distributed

    with (
        distributed.LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address="127.0.0.1:0",
            silence_logs=logging.CRITICAL,
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        yield client.get_executor()


def rows(path: Path) -> list[tuple[str, ...]]:
    """The CSV's rows, sorted (runs finish in any order)."""
    return sorted(tuple(r.values()) for r in read_csv(path))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--preset", default="small")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args(argv)
    config = preset(args.preset)
    executors: dict[str, Callable[[], object]] = {
        "process pool, 1 worker": lambda: process_pool(1),
        "dask LocalCluster, 1 worker": lambda: dask_cluster(1),
        "dask LocalCluster, 2 workers": lambda: dask_cluster(2),
    }
    times: dict[str, list[float]] = {name: [] for name in executors}
    startup: dict[str, list[float]] = {name: [] for name in executors}
    first_rows: dict[str, list[tuple[str, ...]]] = {}
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeats):
            for name, make in executors.items():
                csv = Path(tmp) / f"{rep}-{len(times[name])}-{name.replace(' ', '_')}.csv"
                t0 = time.perf_counter()
                with make() as ex:  # type: ignore[attr-defined]
                    t1 = time.perf_counter()
                    result = run_campaign(config, csv, executor=ex, progress=False)
                    t2 = time.perf_counter()
                startup[name].append(t1 - t0)
                times[name].append(t2 - t1)
                if result.failures:
                    raise RuntimeError(f"{name}: runs failed: {result.failures}")
                first_rows.setdefault(name, rows(csv))
                print(f"repeat {rep + 1}, {name}: {t2 - t1:.1f} s (+{t1 - t0:.1f} s start-up)", flush=True)
    load_after = os.getloadavg()
    same = len({tuple(r) for r in first_rows.values()}) == 1
    med = {name: statistics.median(v) for name, v in times.items()}
    base = med["process pool, 1 worker"]
    one, two = med["dask LocalCluster, 1 worker"], med["dask LocalCluster, 2 workers"]
    print()
    print(
        f"preset `{config.name}`, {result.runs} runs, {args.repeats} interleaved repeats, "
        f"{os.cpu_count()} cpus"
    )
    print("| executor | median wall time [s] | start-up [s] | speed-up over 1-process pool |")
    print("|---|---|---|---|")
    for name in executors:
        print(
            f"| {name} | {med[name]:.1f} | {statistics.median(startup[name]):.1f} | {base / med[name]:.2f}x |"
        )
    print(f"two Dask workers over one: {one / two:.2f}x; identical rows from every executor: {same}")
    print(f"load average (1, 5, 15 min) before {load_before}, after {load_after}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
