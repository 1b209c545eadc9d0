"""The `jtfdi` command line, through `main([...])`."""

from __future__ import annotations

import pytest

from jtfdi.cli import main


def test_info_wrist(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", "wrist3"]) == 0
    out = capsys.readouterr().out
    assert "joint2" in out and "f(q2)" in out and "lam_lo" in out and "0.000382" in out


def test_info_urdf_with_rotor_options(capsys: pytest.CaptureFixture[str]) -> None:
    from jtfdi import load

    path = str(load("ur5").urdf_path)
    assert main(["info", path, "--rotor-inertia", "2e-5", "--gear-ratio", "101", "--no-bounds"]) == 0
    assert "shoulder_pan_joint" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["info", "r2d2"], "unknown robot 'r2d2'"),
        (["info", "/nonexistent/arm.urdf"], "URDF file not found"),
        (["info", "panda", "--tip", "panda_hand"], "apply to a URDF file"),
    ],
)
def test_info_user_errors(capsys: pytest.CaptureFixture[str], argv: list[str], message: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err
