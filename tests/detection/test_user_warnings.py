"""Warnings where a default cannot hold: faults in calibration logs, guaranteed link bounds on real logs."""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest

import jtfdi

DATA = Path(__file__).parents[1] / "data"


def _messages(call) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", jtfdi.ModelWarning)
        call()
    return [str(w.message) for w in caught]


def test_calibrating_on_a_log_that_declares_a_fault_warns_unless_it_is_excluded() -> None:
    r = jtfdi.load("wrist3")
    faulty = jtfdi.simulate(r, 2.0, 1e-3, faults=[jtfdi.StepFault(1, 0.5, 1.0)], seed=3)
    assert faulty.fault_labels
    said = _messages(lambda: jtfdi.calibrate(r, [faulty]))
    assert any("declares faults" in m and "exclude" in m for m in said)
    said = _messages(lambda: jtfdi.calibrate(r, [faulty], exclude=[[(1.0, 2.0)]]))
    assert not any("declares faults" in m for m in said)


def test_guaranteed_link_thresholds_on_a_real_log_warn_and_not_on_a_simulated_one() -> None:
    panda = jtfdi.load("panda")
    real = jtfdi.load_log(DATA / "franka" / "c3_head.csv.gz", format="franka")
    said = _messages(lambda: jtfdi.diagnose(panda, real))
    assert any("guaranteed thresholds assume the URDF's dynamics right to 5 %" in m for m in said)
    simulated = jtfdi.simulate(panda, 0.3, 1e-3, seed=1)
    said = _messages(lambda: jtfdi.diagnose(panda, simulated, link=True, noise_bound=0.05))
    assert not any("guaranteed thresholds assume" in m for m in said)


@pytest.mark.parametrize("link", [False])
def test_the_rotor_side_alone_says_nothing_about_the_link_side(link: bool) -> None:
    panda = jtfdi.load("panda")
    simulated = jtfdi.simulate(panda, 0.3, 1e-3, seed=1)
    said = _messages(lambda: jtfdi.diagnose(panda, simulated, link=link, noise_bound=0.05))
    assert not any("link side" in m for m in said)


def test_the_cli_says_when_the_link_side_tested_nothing(tmp_path: Path, capsys) -> None:
    """A log shorter than the link side's start-up: not 'no contact detected'."""
    from jtfdi.cli import main

    jtfdi.simulate(jtfdi.load("panda"), 0.05, 1e-3, seed=1).save(tmp_path / "short.npz")
    assert main(["diagnose", str(tmp_path / "short.npz"), "--link", "--noise-bound", "0.05"]) == 0
    out = capsys.readouterr().out
    assert "link side tested no sample: the log (0.049 s) ends within its start-up" in out
    assert "no contact detected" not in out
