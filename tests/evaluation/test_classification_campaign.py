"""Classification campaign: contact vs actuator vs torque-sensor fault, scored from simulated causes."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

import jtfdi
from jtfdi.evaluation.campaign import (
    COLUMNS,
    COLUMNS_V1,
    EXPECTED_KIND,
    ClassificationConfig,
    classification_preset,
    read_csv,
    run_classification,
)


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict[str, str]], object]:
    path = tmp_path_factory.mktemp("classification") / "small.csv"
    result = run_classification(classification_preset("small"), path, progress=False)
    return path, read_csv(path), result


@pytest.mark.slow
def test_small_classification_campaign_names_every_cause(small: tuple) -> None:
    path, rows, result = small
    config = classification_preset("small")
    with path.open() as fh:
        assert tuple(next(csv.reader(fh))) == COLUMNS
    assert result.failures == () and result.completed == result.runs == len(rows)
    assert {r["kind"] for r in rows} == {"actuator", "contact", "sensor", "none"}
    assert {r["config"] for r in rows} == {config.fingerprint}
    ambiguous = 0
    for r in rows:
        # Never confidently wrong (issue 23): an actuator fault or a sensor bias may be called
        # "actuator_or_torque_sensor" when the link side cannot tell them apart; counted below.
        if r["classified_kind"] == "actuator_or_torque_sensor" and r["kind"] in ("actuator", "sensor"):
            ambiguous += 1
        else:
            assert r["classified_kind"] == EXPECTED_KIND[r["kind"]], r["run_id"]
        assert r["false_alarms"] == "0", r["run_id"]
        if r["kind"] != "none":
            assert r["detected"] == "true" and 0.0 <= float(r["delay_s"]) < 3.0
            # Twice each side's minimum detectable: the side's residual peaks near 2x its threshold.
            assert float(r["peak_ratio"]) > 1.0
            assert float(r["amplitude_x"]) == config.amplitude_x
    faults = sum(r["kind"] in ("actuator", "sensor") for r in rows)
    assert ambiguous <= faults // 2, f"{ambiguous} of {faults} rotor-side causes ambiguous"
    # Resumed: nothing to do.
    again = run_classification(config, path, progress=False)
    assert again.completed == 0 and again.skipped == again.runs


def test_csv_of_the_previous_columns_is_read_with_an_empty_classified_kind(tmp_path: Path) -> None:
    old = tmp_path / "old.csv"
    values = [str(i) for i in range(len(COLUMNS_V1))]
    old.write_text(",".join(COLUMNS_V1) + "\n" + ",".join(values) + "\n")
    (row,) = read_csv(old)
    assert row["classified_kind"] == "" and [row[c] for c in COLUMNS_V1] == values


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"joints": ((0,),)}, "one entry per robot"),
        ({"causes": ("gremlin",)}, "`causes`"),
        ({"amplitude_x": 0.0}, "`amplitude_x`"),
        ({"t_onset": 2.8}, "must lie inside"),
        ({"replicates": 0}, "`replicates`"),
        ({"noise_levels": ()}, "`noise_levels`"),
    ],
)
def test_bad_classification_campaigns_are_refused(change: dict, match: str) -> None:
    base = classification_preset("small").__dict__
    with pytest.raises(jtfdi.InputError, match=match):
        ClassificationConfig(**{**base, **change})


def test_unknown_classification_preset() -> None:
    with pytest.raises(jtfdi.InputError, match="unknown classification preset"):
        classification_preset("huge")


def test_a_second_writer_of_a_classification_csv_is_refused(tmp_path: Path) -> None:
    """One writer per classification CSV, as for the detection campaign (the merge had lost it)."""
    from jtfdi.io import exclusive_lock

    path = tmp_path / "c.csv"
    with (
        exclusive_lock(path, what="classification CSV"),
        pytest.raises(jtfdi.exceptions.LockError, match="is being written by another writer"),
    ):
        run_classification(classification_preset("small"), path, progress=False)
    assert not path.exists()
