"""The campaign on a Dask cluster gives the rows of a local process pool (extra `jtfdi[distributed]`)."""

from __future__ import annotations

import logging
import multiprocessing
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import pytest

from jtfdi.evaluation.campaign import LOW, METHODS, CampaignConfig, read_csv, run_campaign

distributed = pytest.importorskip("dask.distributed")

#: A cluster start, two campaigns of three runs each: about 15 s on 2 cores.
pytestmark = pytest.mark.slow

TINY = CampaignConfig(
    name="tiny",
    robots=("wrist3",),
    joints=((0, 2),),
    amplitudes=(2.0,),
    noise_levels=(LOW,),
    model_errors=(0.0, 0.1),
    kinds=("step",),
    fault_free_runs=1,
    calibration_runs=1,
    duration=1.5,
    t_fault=0.5,
    calibrated_amplitudes=(),
    false_alarms_per_hour=20.0,
    calibrated_runs=2,
    calibrated_run_duration=10.0,
)


@pytest.fixture(scope="session")
def dask_client() -> Iterator[Any]:
    """A LocalCluster of two worker processes on the loopback, no dashboard, quiet."""
    with (
        distributed.LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address="127.0.0.1:0",
            silence_logs=logging.CRITICAL,
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        yield client


def rows(path: Path) -> list[dict[str, str]]:
    return sorted(read_csv(path), key=lambda r: (r["run_id"], r["method"], float(r["model_error"])))


def test_a_campaign_on_a_local_cluster_gives_the_rows_of_a_process_pool(
    dask_client: Any, tmp_path: Path
) -> None:
    with distributed.get_task_stream(client=dask_client) as stream:
        on_dask = run_campaign(
            TINY, tmp_path / "dask.csv", executor=dask_client.get_executor(), progress=False
        )
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        local = run_campaign(TINY, tmp_path / "local.csv", executor=pool, progress=False)
    assert on_dask.failures == local.failures == ()
    assert on_dask.completed == local.completed == on_dask.runs == 3
    expected = rows(tmp_path / "local.csv")
    assert len(expected) == 3 * len(METHODS) * len(TINY.model_errors)
    assert rows(tmp_path / "dask.csv") == expected
    assert len({task["worker"] for task in stream.data}) == 2  # both worker processes ran runs
