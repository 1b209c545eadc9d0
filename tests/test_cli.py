"""The `jtfdi` command line, through `main([...])`."""

from __future__ import annotations

from pathlib import Path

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


def test_simulate_then_diagnose(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "w.npz"
    argv = [
        "simulate",
        "--robot",
        "wrist3",
        "--fault",
        "joint2:0.01@1.0",
        "--noise",
        "1e-4",
        "--duration",
        "3",
        "--out",
        str(log),
    ]
    assert main(argv) == 0
    assert log.is_file()
    assert main(["diagnose", str(log), "--out", str(tmp_path / "d")]) == 0
    out = capsys.readouterr().out
    assert "fault on joint 1 (joint2)" in out and (tmp_path / "d" / "diagnosis.png").is_file()
    csv = tmp_path / "w.csv"
    assert main(["simulate", "--duration", "1", "--fault", "0:0.02@0.5:ramp", "--out", str(csv)]) == 0
    assert main(["diagnose", str(csv), "--noise-bound", "1e-5"]) == 0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["simulate", "--fault", "joint9:1@1", "--duration", "1"], "joint9"),
        (["simulate", "--fault", "garbage", "--duration", "1"], "expected JOINT:AMPLITUDE@TIME"),
        (["simulate", "--fault", "0:1@1:wobble", "--duration", "1"], "unknown kind 'wobble'"),
        (["simulate", "--fault", "0:x@1", "--duration", "1"], "must be numbers"),
        (["simulate", "--duration", "0.0005"], "duration"),
        (["simulate", "--dt", "-1"], "dt"),
        (["diagnose", "/nonexistent.npz"], "nonexistent"),
        (["diagnose", "LOG", "--k", "0"], "`k` must be finite and > 0"),
        (["diagnose", "LOG", "--noise-bound", "-1"], "`noise_bound` must be finite and >= 0"),
        (["diagnose", "LOG", "--robot", "ur5"], "log has 3 joints"),
    ],
)
def test_user_errors_exit_2(tmp_path, capsys: pytest.CaptureFixture[str], argv, message) -> None:
    if "LOG" in argv:
        log = tmp_path / "w.npz"
        assert main(["simulate", "--duration", "0.2", "--out", str(log)]) == 0
        capsys.readouterr()
        argv = [str(log) if a == "LOG" else a for a in argv]
    argv = [*argv, "--out", str(tmp_path / "o.npz")] if argv[0] == "simulate" else argv
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_verbose_shows_traceback(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--verbose", "info", "r2d2"]) == 2
    assert "Traceback" in capsys.readouterr().err


def test_help_has_an_example_per_subcommand(capsys: pytest.CaptureFixture[str]) -> None:
    from jtfdi.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, p in sub.choices.items():
        assert p.epilog and "example: jtfdi " + name in p.epilog, name


def test_view_html_from_simulation_and_from_log(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    page = tmp_path / "w.html"
    argv = ["view", "--robot", "wrist3", "--fault", "1:0.01@0.5", "--duration", "1.5", "--html", str(page)]
    assert main(argv) == 0
    assert page.stat().st_size > 100_000 and "fault on joint 1" in capsys.readouterr().out
    log = tmp_path / "w.npz"
    assert main(["simulate", "--fault", "0:0.01@0.5", "--duration", "1.5", "--out", str(log)]) == 0
    assert main(["view", str(log), "--html", str(tmp_path / "l.html")]) == 0
    assert (tmp_path / "l.html").is_file()


def test_view_live_starts_and_stops(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["view", "--robot", "wrist3", "--duration", "0.5", "--open", "--hold", "0"]) == 0
    assert "MeshCat at http://" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["view", "--duration", "0.5"], "view needs --html FILE"),
        (["view", "--fault", "7:1@0.1", "--duration", "0.5", "--html", "x.html"], "joint index 7"),
    ],
)
def test_view_user_errors(tmp_path, capsys: pytest.CaptureFixture[str], argv, message) -> None:
    assert main([a if a != "x.html" else str(tmp_path / a) for a in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_progress_bar_draws_on_a_terminal(monkeypatch, capsys: pytest.CaptureFixture[str]) -> None:
    import sys

    from jtfdi.cli import Progress

    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    bar = Progress("work", True)
    bar.start -= 2.0  # pretend a second has passed
    with bar:
        bar(0.5)
        bar(1.0)
    err = capsys.readouterr().err
    assert "[###############---------------]  50%" in err and "work: done in" in err


def test_simulate_reports_progress() -> None:
    import jtfdi

    seen: list[float] = []
    jtfdi.simulate(jtfdi.load("wrist3"), 0.5, 1e-3, progress=seen.append)
    assert seen[0] == 0.0 and seen[-1] == 1.0 and seen == sorted(seen) and len(seen) >= 50


FRANKA = Path(__file__).resolve().parent / "data" / "franka"


def test_diagnose_a_franka_log_runs_the_link_side(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    """`jtfdi diagnose FILE --robot panda --format franka`: no tau_m, the link side finds each touch."""
    import re

    import numpy as np

    from jtfdi import load_log

    path = FRANKA / "c3_head.csv.gz"
    argv = ["diagnose", str(path), "--robot", "panda", "--format", "franka", "--out", str(tmp_path / "d")]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "rotor side not run" in out and "link side: K = 50 1/s, velocity measured" in out
    found = [tuple(map(float, m)) for m in re.findall(r"contact from t = ([\d.]+) s to ([\d.]+) s", out)]
    # The labels of the recording (the person's glove), read here from the file's own column.
    log = load_log(path, format="franka")
    label = np.asarray(log.extra["label"]) > 0.5
    edges = np.diff(np.concatenate([[0], label.astype(int), [0]]))
    on, off = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    touches = [(log.t[a], log.t[b]) for a, b in zip(on, off, strict=True)]
    assert len(found) == len(touches) == 2
    for (start, end), (on, off) in zip(found, touches, strict=True):
        assert on <= start <= off and start < end <= off + 0.3
    assert out.count("incident: contact on joint") == 2 and (tmp_path / "d" / "diagnosis.png").is_file()


def test_diagnose_link_classifies_a_sensor_fault(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "p.npz"
    argv = ["simulate", "--robot", "panda", "--fault", "1:8@1.0:sensor", "--noise", "1e-3", "--duration", "2"]
    assert main([*argv, "--out", str(log)]) == 0
    assert main(["diagnose", str(log), "--link"]) == 0
    out = capsys.readouterr().out
    assert "fault on joint 1 (panda_joint2)" in out and "no contact detected" in out
    assert "incident: torque_sensor on joint 1 (panda_joint2)" in out


def test_diagnose_unknown_format(capsys: pytest.CaptureFixture[str]) -> None:
    path = FRANKA / "c3_head.csv.gz"
    assert main(["diagnose", str(path), "--robot", "panda", "--format", "kuka"]) == 2
    assert "unknown log format 'kuka'" in capsys.readouterr().err
