"""The paper's example end to end: figures, summary.json, summary.md."""

from __future__ import annotations

import json

import pytest

from jtfdi.cli import main


@pytest.mark.slow
def test_reproduce_writes_the_paper_example(tmp_path, capsys) -> None:
    assert main(["reproduce", "--out", str(tmp_path)]) == 0
    for name in ("fig2.png", "fig3.png", "fig4.png", "summary.md", "summary.json"):
        assert (tmp_path / name).stat().st_size > 500
    runs = json.loads((tmp_path / "summary.json").read_text())
    assert len(runs) == 4
    keys = {
        "faulty_joint",
        "isolated_joint",
        "detection_delay_s",
        "settled_residual",
        "expected_settled",
        "max_fault_free_ratio",
    }
    for run in runs:
        assert keys <= set(run)
        assert run["max_fault_free_ratio"] < 1.0
    for j, run in enumerate(runs[:3]):
        assert run["faulty_joint"] == j and run["isolated_joint"] == j
        assert run["expected_settled"] == pytest.approx(0.1)
        assert run["settled_residual"] == pytest.approx(0.1, rel=0.01)
        assert 0 < run["detection_delay_s"] < 0.5
    assert runs[3]["faulty_joint"] is None and runs[3]["isolated_joint"] is None
    out = capsys.readouterr().out
    assert "| 1 | 0 | 0 |" in out
