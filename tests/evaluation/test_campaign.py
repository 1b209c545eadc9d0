"""Detection campaign: the small preset runs, its CSV, resumption, and what jtfdi must isolate."""

from __future__ import annotations

import csv
import multiprocessing
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest

import jtfdi
from jtfdi.evaluation.campaign import COLUMNS, LOW, METHODS, CampaignConfig, preset, read_csv, run_campaign
from jtfdi.io import exclusive_lock

#: Every test here shares the module fixture `small`, a campaign of about 10 s.
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict[str, str]], object]:
    path = tmp_path_factory.mktemp("campaign") / "small.csv"
    messages: list[str] = []
    result = run_campaign(preset("small"), path, progress=messages.append)
    assert messages and "runs" in messages[-1]
    return path, read_csv(path), result


def test_small_preset_writes_the_documented_columns(small: tuple) -> None:
    path, rows, result = small
    config = preset("small")
    with path.open() as fh:
        header = next(csv.reader(fh))
    assert tuple(header) == COLUMNS
    for column in COLUMNS:  # every column is documented in the module docstring
        assert f"`{column}`" in (jtfdi.evaluation.campaign.__doc__ or "")
    assert result.failures == ()
    assert result.completed == result.runs == len({r["run_id"] for r in rows})
    assert len(rows) == result.runs * len(METHODS) * len(config.model_errors)
    assert {r["method"] for r in rows} == set(METHODS)
    assert {r["robot"] for r in rows} == set(config.robots)
    assert {r["config"] for r in rows} == {config.fingerprint}


def test_jtfdi_isolates_its_step_faults_and_raises_no_false_alarm(small: tuple) -> None:
    _, rows, _ = small
    ours = [r for r in rows if r["method"] == "jtfdi"]
    assert all(r["false_alarms"] == "0" for r in ours)
    strong = [
        r
        for r in ours
        if r["kind"] == "step" and r["amplitude_basis"] == "jtfdi" and float(r["amplitude_x"]) >= 2.0
    ]
    assert strong
    for r in strong:
        assert r["detected"] == "true" and r["isolation_correct"] == "true", r["run_id"]
        assert r["isolated_joint"] == r["faulty_joint"]
        assert 0.0 <= float(r["delay_s"]) < float(r["duration"]) - float(r["t_fault"])
    fault_free = [r for r in ours if r["kind"] == "none"]
    assert fault_free and all(r["detected"] == "false" and r["alarm_t"] == "" for r in fault_free)


def test_jtfdi_does_not_depend_on_the_link_model(small: tuple) -> None:
    _, rows, _ = small
    skip = {"model_error"}
    by_run: dict[str, set] = {}
    for r in rows:
        if r["method"] == "jtfdi":
            by_run.setdefault(r["run_id"], set()).add(tuple(v for k, v in r.items() if k not in skip))
    assert all(len(v) == 1 for v in by_run.values())


def test_amplitudes_are_multiples_of_the_minimum_detectable(small: tuple) -> None:
    _, rows, _ = small
    for r in rows:
        # Each run's amplitude multiplies the minimum detectable of its basis (the
        # guaranteed one, or the calibrated method's own on `@cal` runs).
        if r["kind"] != "none" and r["method"] == r["amplitude_basis"]:
            expected = float(r["amplitude_x"]) * float(r["min_detectable"])
            assert float(r["amplitude"]) == pytest.approx(expected)


def test_resume_adds_nothing_then_redoes_only_a_lost_run(small: tuple, tmp_path: Path) -> None:
    path, rows, _ = small
    config = preset("small")
    again = run_campaign(config, path, progress=False)
    assert again.completed == 0 and again.rows == 0 and again.skipped == again.runs
    assert read_csv(path) == rows
    # An interrupted campaign: the last run lost two rows and a line was cut in the middle.
    lines = path.read_text().splitlines(keepends=True)
    lost = rows[-1]["run_id"]
    cut = tmp_path / "cut.csv"
    cut.write_text("".join(lines[:-2]) + lines[-2][:20])
    with ThreadPoolExecutor(max_workers=1) as pool:
        redo = run_campaign(config, cut, executor=pool, progress=False)
    assert redo.completed == 1 and redo.skipped == redo.runs - 1
    redone = [r for r in read_csv(cut) if r["run_id"] == lost]
    # Seeded by its parameters: the redone run has exactly the rows it had.
    assert sorted(redone, key=str) == sorted([r for r in rows if r["run_id"] == lost], key=str)
    assert len(read_csv(cut)) == len(rows)


def test_bad_campaigns_are_refused(small: tuple, tmp_path: Path) -> None:
    path, _, _ = small
    other = CampaignConfig(**{**preset("small").__dict__, "seed": 1})
    with pytest.raises(jtfdi.InputError, match="another campaign configuration"):
        run_campaign(other, path, progress=False)
    wrong = tmp_path / "wrong.csv"
    wrong.write_text("a,b\n1,2\n")
    with pytest.raises(jtfdi.InputError, match="not a campaign CSV"):
        run_campaign(preset("small"), wrong, progress=False)
    with pytest.raises(jtfdi.InputError, match="unknown campaign preset"):
        preset("huge")
    base = preset("small").__dict__
    for change, match in [
        ({"joints": ((0,),)}, "one entry per robot"),
        ({"kinds": ("sine",)}, "`kinds`"),
        ({"model_errors": (-1.0,)}, "`model_errors`"),
        ({"t_fault": 5.0}, "`t_fault`"),
        ({"amplitudes": (0.0,)}, "`amplitudes`"),
    ]:
        with pytest.raises(jtfdi.InputError, match=match):
            CampaignConfig(**{**base, **change})
    with pytest.raises(jtfdi.InputError, match="Executor"):
        run_campaign(preset("small"), tmp_path / "x.csv", executor="pool", progress=False)  # type: ignore[arg-type]


# ---------------------------------------------------------------- issue 14: one writer, no lost rows
def test_every_run_written_twice_resumes_without_redoing_or_deleting(small: tuple, tmp_path: Path) -> None:
    path, rows, result = small
    lines = path.read_text().splitlines(keepends=True)
    twice = tmp_path / "twice.csv"
    twice.write_text(lines[0] + "".join(lines[1:]) + "".join(lines[1:]))  # two writers' worth
    with ThreadPoolExecutor(max_workers=1) as pool:
        again = run_campaign(preset("small"), twice, executor=pool, progress=False)
    assert again.completed == 0 and again.skipped == again.runs == result.runs
    assert read_csv(twice) == rows  # deduplicated, first copies kept, nothing deleted


def test_duplicates_and_a_cut_run_redo_only_the_cut_run(small: tuple, tmp_path: Path) -> None:
    path, rows, _ = small
    lines = path.read_text().splitlines(keepends=True)
    lost = rows[-1]["run_id"]
    mixed = tmp_path / "mixed.csv"
    mixed.write_text(lines[0] + "".join(lines[1:-2]) + "".join(lines[1:3]) + lines[-2][:15])
    with ThreadPoolExecutor(max_workers=1) as pool:
        redo = run_campaign(preset("small"), mixed, executor=pool, progress=False)
    assert redo.completed == 1 and redo.skipped == redo.runs - 1
    assert sorted(read_csv(mixed), key=str) == sorted(rows, key=str)
    assert [r for r in read_csv(mixed) if r["run_id"] != lost] == [r for r in rows if r["run_id"] != lost]


#: Two runs of the wrist (a step and a fault-free run), seconds in all.
TINY = CampaignConfig(
    name="tiny",
    robots=("wrist3",),
    joints=((1,),),
    amplitudes=(2.0,),
    noise_levels=(LOW,),
    model_errors=(0.0,),
    kinds=("step",),
    fault_free_runs=1,
    calibration_runs=1,
    duration=1.0,
    t_fault=0.5,
    # Two runs (no calibrated-basis runs); the calibrated method learns on 20 s at 20/h.
    calibrated_amplitudes=(),
    false_alarms_per_hour=20.0,
    calibrated_runs=2,
    calibrated_run_duration=10.0,
)


def test_a_second_writer_is_refused_naming_the_lock_holder(tmp_path: Path) -> None:
    path = tmp_path / "held.csv"
    with exclusive_lock(path, what="campaign CSV") as lock:
        assert f"pid {os.getpid()}" in lock.read_text()
        with pytest.raises(
            jtfdi.exceptions.LockError,
            match=rf"held.csv is being written by .*pid {os.getpid()}.*held.csv.lock",
        ):
            run_campaign(TINY, path, progress=False)
    assert not path.exists()  # refused before anything was written


def test_runs_are_fsynced_one_by_one(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import jtfdi.evaluation.campaign as campaign

    synced: list[int] = []
    real = campaign.os.fsync
    monkeypatch.setattr(campaign.os, "fsync", lambda fd: (synced.append(fd), real(fd))[1])
    with ThreadPoolExecutor(max_workers=1) as pool:
        result = run_campaign(TINY, tmp_path / "tiny.csv", executor=pool, progress=False)
    assert result.completed == 2 and len(synced) >= 2


def _writer(path: str, start: Any, release: Any, results: Any) -> None:
    """One campaign writer (in a child process); the one that gets the lock waits for `release`."""
    start.wait()

    def progress(_message: str) -> None:
        release.wait(120)  # hold the lock until the parent has heard from the other writer

    try:
        with ThreadPoolExecutor(max_workers=1) as pool:
            r = run_campaign(TINY, path, executor=pool, progress=progress)
        results.put(("ok", os.getpid(), r.completed))
    except jtfdi.JtfdiError as err:
        results.put((type(err).__name__, os.getpid(), str(err)))


def test_two_concurrent_writers_one_fails_clearly_and_the_csv_stays_whole(tmp_path: Path) -> None:
    ctx = multiprocessing.get_context("fork")
    path = tmp_path / "shared.csv"
    start, release, results = ctx.Barrier(2), ctx.Event(), ctx.Queue()
    procs = [ctx.Process(target=_writer, args=(str(path), start, release, results)) for _ in range(2)]
    for p in procs:
        p.start()
    try:
        kind, loser, message = results.get(timeout=120)  # the winner waits for `release`
        winner = next(p.pid for p in procs if p.pid != loser)
        assert kind == "LockError", message
        assert f"pid {winner}" in message and "shared.csv.lock" in message
        release.set()
        kind, pid, completed = results.get(timeout=300)
        assert (kind, pid, completed) == ("ok", winner, 2)
    finally:
        release.set()
        for p in procs:
            p.join(timeout=60)
    rows = read_csv(path)
    keys = [(r["run_id"], r["model_error"], r["method"]) for r in rows]
    assert len(keys) == len(set(keys)) == 2 * len(METHODS)


def test_an_interrupted_resume_rewrite_leaves_the_csv_as_it_was(
    small: tuple, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import jtfdi.io.files as files

    path, _, _ = small
    lines = path.read_text().splitlines(keepends=True)
    cut = tmp_path / "cut.csv"
    cut.write_text("".join(lines[:-1]))  # the last run lost a row: resume rewrites the file

    def power_cut(src: object, dst: object) -> None:
        raise OSError("power cut before the rename")

    monkeypatch.setattr(files.os, "replace", power_cut)
    with pytest.raises(OSError, match="power cut"):
        run_campaign(preset("small"), cut, progress=False)
    assert cut.read_text() == "".join(lines[:-1])  # temporary file, flush, rename: old content kept
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.csv", "cut.csv.lock"]
