"""The campaign's calibrated jtfdi: its rows, its own amplitude basis, its held-out calibration, resume.

One `tiny` campaign (wrist3, 5 runs, a 20 s calibration) in threads, so that the
logs `jtfdi.calibrate` receives can be recorded: about 10 s on 2 cores.
"""

from __future__ import annotations

import dataclasses
import importlib.util
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import jtfdi
from jtfdi.detection.rotor.design import HALF_RISE
from jtfdi.evaluation import campaign
from jtfdi.evaluation.campaign import (
    COLUMNS_V2,
    METHODS,
    CampaignConfig,
    calibrate_jtfdi,
    calibration_seeds,
    derived_seed,
    preset,
    read_csv,
    run_campaign,
)

TINY = preset("tiny")
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The tiny campaign's CSV and rows, and the logs its calibration learned from."""
    path = tmp_path_factory.mktemp("calibrated") / "tiny.csv"
    seen: list[dict[str, Any]] = []
    real = campaign.calibrate

    def recording(robot: Any, logs: Any, **options: Any) -> Any:
        seen.extend(
            {"seed": log.metadata["seed"], "faults": log.metadata["faults"], "t_end": float(log.t[-1])}
            for log in logs
        )
        return real(robot, logs, **options)

    with pytest.MonkeyPatch.context() as mp, ThreadPoolExecutor(2) as pool:
        mp.setattr(campaign, "calibrate", recording)
        result = run_campaign(TINY, path, executor=pool, progress=False)
    return {"path": path, "rows": read_csv(path), "result": result, "calibration_logs": seen}


def test_every_run_has_a_calibrated_row_per_model_error(tiny: dict[str, Any]) -> None:
    rows, result = tiny["rows"], tiny["result"]
    assert result.failures == ()
    assert "jtfdi_calibrated" in METHODS
    assert len(rows) == result.runs * len(METHODS) * len(TINY.model_errors)
    ours = [r for r in rows if r["method"] == "jtfdi_calibrated"]
    assert {(r["run_id"], r["model_error"]) for r in ours} == {(r["run_id"], r["model_error"]) for r in rows}
    # k from the delay target (20 ms at 1 kHz: 1.68 / 0.02), not a fixed value.
    assert TINY.calibrated_k is None
    ks = {float(r["jtfdi_k"]) for r in ours}
    assert len(ks) == 1 and ks.pop() == pytest.approx(HALF_RISE / TINY.calibrated_max_delay)
    # It does not use the link model: its rows are the same at every model error.
    by_run: dict[str, set] = {}
    for r in ours:
        by_run.setdefault(r["run_id"], set()).add(tuple(v for k, v in r.items() if k != "model_error"))
    assert all(len(v) == 1 for v in by_run.values())


def test_calibrated_basis_amplitudes_are_multiples_of_its_own_minimum_detectable(
    tiny: dict[str, Any],
) -> None:
    rows = [r for r in tiny["rows"] if r["model_error"] == "0.0"]
    by = {(r["run_id"], r["method"]): r for r in rows}
    faulty = sorted({r["run_id"] for r in rows if r["kind"] != "none"})
    bases = {by[(run, "jtfdi")]["amplitude_basis"] for run in faulty}
    assert bases == {"jtfdi", "jtfdi_calibrated"}
    # An independent recomputation of the calibrated minimum detectable step (same seeds).
    setup = calibrate_jtfdi(TINY, "wrist3", "low")
    for run in faulty:
        guaranteed, own = by[(run, "jtfdi")], by[(run, "jtfdi_calibrated")]
        j, x = int(own["faulty_joint"]), float(own["amplitude_x"])
        assert float(own["min_detectable"]) == pytest.approx(setup.min_detectable[j], rel=1e-9)
        basis = own if own["amplitude_basis"] == "jtfdi_calibrated" else guaranteed
        assert run.endswith("@cal|0") == (basis is own)
        assert float(own["amplitude"]) == pytest.approx(x * float(basis["min_detectable"]), rel=1e-12)
        # Its own basis is far below the guaranteed one, and it finds 2x of it; the
        # guaranteed thresholds do not.
        if basis is own:
            assert float(own["amplitude"]) < 0.1 * float(guaranteed["min_detectable"])
            assert own["isolation_correct"] == "true" and float(own["delay_s"]) < 0.1
            assert guaranteed["detected"] == "false"
    assert all(r["false_alarms"] == "0" for r in rows if r["method"] == "jtfdi_calibrated")


def test_the_calibration_never_sees_a_scored_run(tiny: dict[str, Any]) -> None:
    logs, rows = tiny["calibration_logs"], tiny["rows"]
    expected = calibration_seeds(TINY, "wrist3", "low")
    assert [log["seed"] for log in logs] == expected
    assert all(log["faults"] == [] for log in logs)
    assert all(log["t_end"] == pytest.approx(TINY.calibrated_run_duration, abs=2 * TINY.dt) for log in logs)
    scored = {int(r["seed"]) for r in rows}
    assert scored.isdisjoint(expected)
    assert {derived_seed(TINY.seed, r["run_id"]) for r in rows} == scored
    baseline = {derived_seed(TINY.seed, f"wrist3|low|calibration|{c}") for c in range(TINY.calibration_runs)}
    assert baseline.isdisjoint(expected)
    assert not any("calibration" in r["run_id"] for r in rows)


def test_resume_skips_everything_then_redoes_only_a_lost_calibrated_run(
    tiny: dict[str, Any], tmp_path: Path
) -> None:
    text = tiny["path"].read_text()
    path = tmp_path / "resume.csv"
    path.write_text(text)
    again = run_campaign(TINY, path, executor=ThreadPoolExecutor(1), progress=False)
    assert (again.completed, again.skipped) == (0, again.runs)
    assert path.read_text() == text
    lost = "wrist3|low|step|2|2@cal|0"
    lines = text.splitlines(keepends=True)
    path.write_text("".join(line for line in lines if f",{lost}," not in line))
    with ThreadPoolExecutor(2) as pool:
        redo = run_campaign(TINY, path, executor=pool, progress=False)
    assert (redo.completed, redo.skipped) == (1, redo.runs - 1)
    key = ("run_id", "method", "model_error")
    before = {tuple(r[k] for k in key): r for r in tiny["rows"]}
    after = {tuple(r[k] for k in key): r for r in read_csv(path)}
    assert after == before  # deterministic: the redone run (and its calibration) is the same


def test_bad_calibrated_settings_and_too_little_data_are_refused() -> None:
    with pytest.raises(jtfdi.InputError, match="calibrated_k"):
        dataclasses.replace(TINY, calibrated_k=0.0)
    with pytest.raises(jtfdi.InputError, match="false_alarms_per_hour"):
        dataclasses.replace(TINY, false_alarms_per_hour=float("nan"))
    with pytest.raises(jtfdi.InputError, match="calibrated_amplitudes"):
        dataclasses.replace(TINY, calibrated_amplitudes=(-1.0,))
    with pytest.raises(jtfdi.InputError, match="calibrated_runs"):
        dataclasses.replace(TINY, calibrated_runs=0)
    assert dataclasses.replace(TINY, false_alarms_per_hour=10.0).fingerprint != TINY.fingerprint
    short = dataclasses.replace(TINY, calibrated_runs=1, calibrated_run_duration=3.0)
    with pytest.raises(jtfdi.CalibrationError, match=r"record .* more"):
        calibrate_jtfdi(short, "wrist3", "low")


def test_the_calibrated_minimum_detectable_is_the_settled_residual_at_its_threshold() -> None:
    """f / (J k L) at the median threshold: a step of it settles at that threshold (ERRATA 5)."""
    config: CampaignConfig = TINY
    setup = calibrate_jtfdi(config, "wrist3", "low")
    robot = jtfdi.load("wrist3")
    cal = setup.calibration
    j = 1
    f = setup.min_detectable[j]
    log = jtfdi.simulate(
        robot, 2.0, config.dt, faults=[jtfdi.StepFault(j, f, 0.5)], seed=5, alpha=config.alpha
    )
    d = jtfdi.diagnose(robot, log, calibration=cal)
    settled = d.t > 1.0  # ten time constants of k = 100 1/s after the onset
    # Without noise or motion the residual would settle at f / (J k L) exactly; here the
    # median settled residual on joint j is within the noise of the median threshold.
    ratio = np.median(np.abs(d.q_tilde[settled, j])) / np.median(d.threshold[settled, j])
    assert 0.7 < ratio < 1.3


def test_a_csv_of_the_previous_columns_is_read_with_an_empty_basis(tmp_path: Path) -> None:
    old = tmp_path / "v2.csv"
    values = [str(i) for i in range(len(COLUMNS_V2))]
    old.write_text(",".join(COLUMNS_V2) + "\n" + ",".join(values) + "\n")
    (row,) = read_csv(old)
    assert row["amplitude_basis"] == "" and [row[c] for c in COLUMNS_V2] == values


def test_the_benchmark_summary_reports_the_calibrated_row(tiny: dict[str, Any]) -> None:
    spec = importlib.util.spec_from_file_location("campaign_bench", ROOT / "studies" / "campaign.py")
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    rows = tiny["rows"]
    for basis in ("jtfdi", "jtfdi_calibrated"):
        table = bench.detection_table(rows, "step", basis)
        (line,) = [x for x in table.splitlines() if x.startswith("| jtfdi calibrated (any model error) |")]
        assert line.split(" | ")[1] == "100 %"  # 2x of either basis, isolated
    goals = bench.goals_table(rows).splitlines()
    assert goals[2].startswith("| all | all |") and goals[3].startswith("| wrist3 | low |")
    own = [
        r for r in rows if r["method"] == "jtfdi_calibrated" and r["amplitude_basis"] == "jtfdi_calibrated"
    ]
    delay_ms = 1e3 * float(np.median([float(r["delay_s"]) for r in own]))
    assert f"| {delay_ms:.0f} / - |" in goals[2]
