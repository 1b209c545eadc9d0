"""No output of the command line is one of its inputs; output suffixes are checked (one-line errors)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from jtfdi.cli import main


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    log = tmp_path_factory.mktemp("run") / "in.npz"
    argv = ["simulate", "--robot", "wrist3", "--duration", "0.3", "--noise", "1e-4", "--out", str(log)]
    assert main(argv) == 0
    return log


def _one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str], message: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["calibrate", "{log}", "--out", "{log}"], "must end in .json"),
        (["calibrate", "{log}", "--out", "{json}"], "is the input"),
        (["view", "{log}", "--html", "{log}"], "must end in .html"),
        (["view", "{log}", "--html", "{hardlink}"], "is the input"),
        (["view", "--robot", "wrist3", "--html", "{json}"], "must end in .html"),
        (["convert", "{log}", "--to", "{log}"], "is the input"),
    ],
)
def test_an_output_is_never_an_input(
    tmp_path: Path, run: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    before = run.read_bytes()
    cal = tmp_path / "c.json"
    cal.write_text("{}")
    os.link(cal, tmp_path / "c.html")  # an HTML name for the calibration file itself
    if "{json}" in argv and argv[0] == "calibrate":
        os.link(run, tmp_path / "same.json")  # a .json name for the log itself
        cal = tmp_path / "same.json"
    hard = tmp_path / "alias.html"
    os.link(run, hard)
    names = {"{log}": str(run), "{json}": str(cal), "{hardlink}": str(hard)}
    _one_line_error(capsys, [names.get(a, a) for a in argv], message)
    assert run.read_bytes() == before
    assert (tmp_path / "c.json").read_text() == "{}"


def test_simulate_beyond_memory_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["simulate", "--robot", "wrist3", "--duration", "1e9", "--out", str(tmp_path / "x.npz")]
    _one_line_error(capsys, argv, "beyond this machine's")
    assert not (tmp_path / "x.npz").exists()
