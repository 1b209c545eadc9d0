"""Detection campaign: the small preset runs, its CSV, resumption, and what jtfdi must isolate."""

from __future__ import annotations

import csv
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

import jtfdi
from jtfdi.evaluation.campaign import COLUMNS, METHODS, CampaignConfig, preset, read_csv, run_campaign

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
    strong = [r for r in ours if r["kind"] == "step" and float(r["amplitude_x"]) >= 2.0]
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
        if r["method"] == "jtfdi" and r["kind"] != "none":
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
