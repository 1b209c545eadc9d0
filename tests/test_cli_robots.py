"""CLI parity: log options on every log-reading command, --lock, named robots, the bounds cache."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

import jtfdi
from jtfdi import cli
from jtfdi.io import user_config
from jtfdi.model import robot as robot_module
from jtfdi.model.synthetic import random_chain_urdf

DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture
def home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("JTFDI_HOME", str(tmp_path / "home"))
    return tmp_path / "home"


@pytest.fixture
def urdf(tmp_path: Path) -> Path:
    path = tmp_path / "arm.urdf"
    path.write_text(random_chain_urdf(4, seed=1))
    return path


def subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = cli.build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def test_every_log_command_takes_log_options() -> None:
    reading = []
    for name, p in subparsers().items():
        dests = {a.dest for a in p._actions}
        if dests & {"log", "logs"}:
            reading.append(name)
            assert {"format", "mapping", "topic"} <= dests, name
    assert {"diagnose", "calibrate", "view", "convert"} <= set(reading)


def test_every_robot_command_takes_lock() -> None:
    for name, p in subparsers().items():
        dests = {a.dest for a in p._actions}
        if "robot" in dests or name == "robot":
            assert "lock" in dests and "rotor_inertia" in dests, name


def test_calibrate_reads_a_robot_format() -> None:
    path = DATA / "iiwa" / "joint6_7_dynamic_motion_reset.csv.gz"
    args = cli.build_parser().parse_args(
        ["calibrate", str(path), str(path), "--format", "iiwa", "--robot", "iiwa14", "--out", "x.json"]
    )
    logs, robot = cli._saved_runs(args, args.logs)
    expected = jtfdi.load_log(path, format="iiwa")
    assert robot.name == "iiwa14" and len(logs) == 2
    np.testing.assert_array_equal(logs[1].tau_J, expected.tau_J)
    np.testing.assert_array_equal(logs[0].t, expected.t)


def test_lock(urdf: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        cli.main(["info", str(urdf), "--no-bounds", "--rotor-inertia", "5e-5", "--lock", "joint4=0.3"]) == 0
    )
    assert "joint3" in capsys.readouterr().out
    args = cli.build_parser().parse_args(
        ["info", str(urdf), "--rotor-inertia", "5e-5", "--lock", "joint4=0.3"]
    )
    robot = cli.robot_from_args(args)
    assert robot.n == 3 and robot.joint_names == ("joint1", "joint2", "joint3")
    assert cli.main(["info", str(urdf), "--lock", "joint4"]) == 2
    assert "JOINT=VALUE" in capsys.readouterr().err
    assert cli.main(["info", "wrist3", "--lock", "joint1=0"]) == 2
    assert "--lock apply to a URDF file" in capsys.readouterr().err


def test_named_robot(home: Path, urdf: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = [
        "robot",
        "add",
        "myarm",
        str(urdf),
        "--rotor-inertia",
        "5e-5",
        "--lock",
        "joint4=0.3",
        "--note",
        "test",
    ]
    assert cli.main(argv) == 0
    assert (home / "robots" / "myarm.toml").is_file()
    assert "--robot myarm" in capsys.readouterr().out
    args = cli.build_parser().parse_args(["info", "myarm"])
    named = cli.robot_from_args(args)
    direct = jtfdi.from_urdf(urdf, rotor_inertia=5e-5, lock={"joint4": 0.3})
    assert named.name == "myarm" and named.joint_names == direct.joint_names
    np.testing.assert_array_equal(named.J, direct.J)
    np.testing.assert_allclose(named.axes(np.full(3, 0.2)), direct.axes(np.full(3, 0.2)))
    assert cli.main(["robot", "list"]) == 0
    assert "myarm" in capsys.readouterr().out
    # Taken names, shipped names, options on a named robot, removal.
    assert cli.main(argv) == 2
    assert "exists" in capsys.readouterr().err
    assert cli.main(["robot", "add", "panda", str(urdf), "--rotor-inertia", "5e-5"]) == 2
    assert "ships" in capsys.readouterr().err
    assert cli.main(["info", "myarm", "--tip", "tool", "--no-bounds"]) == 2
    assert "named robot 'myarm'" in capsys.readouterr().err
    assert cli.main(["robot", "add", "bad/name", str(urdf)]) == 2
    assert cli.main(["robot", "remove", "myarm"]) == 0
    assert cli.main(["robot", "remove", "myarm"]) == 2
    assert "no robot named 'myarm'" in capsys.readouterr().err


def test_a_robot_that_does_not_build_is_not_stored(home: Path, urdf: Path) -> None:
    assert cli.main(["robot", "add", "norotor", str(urdf)]) == 2  # no rotor data
    assert not (home / "robots" / "norotor.toml").exists()


def test_bounds_cache(
    home: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["info", "wrist3"]) == 0
    first = capsys.readouterr().out
    files = list((home / "cache").glob("bounds-*.npz"))
    assert len(files) == 1
    fresh = jtfdi.load("wrist3")
    cached = jtfdi.load("wrist3")
    assert user_config.load_cached_bounds(cached) >= 1
    a, b = fresh.bounds(), cached.bounds()
    assert (a.lam_lo, a.lam_hi, a.T_max, a.c_prime, a.method) == (
        b.lam_lo,
        b.lam_hi,
        b.T_max,
        b.c_prime,
        b.method,
    )
    for key in a.q_extreme:
        np.testing.assert_array_equal(a.q_extreme[key], b.q_extreme[key])

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("bounds recomputed despite the cache")

    monkeypatch.setattr(robot_module, "workspace_bounds", refuse)
    assert cli.main(["info", "wrist3"]) == 0
    assert capsys.readouterr().out == first


def test_cache_key_follows_rotor_data(urdf: Path) -> None:
    a = jtfdi.from_urdf(urdf, rotor_inertia=5e-5)
    b = jtfdi.from_urdf(urdf, rotor_inertia=5e-5)
    c = jtfdi.from_urdf(urdf, rotor_inertia=6e-5)
    d = jtfdi.from_urdf(urdf, rotor_inertia=5e-5, lock={"joint4": 0.3})
    assert user_config.bounds_key(a) == user_config.bounds_key(b)
    assert len({user_config.bounds_key(r) for r in (a, c, d)}) == 3


def test_unreadable_cache_is_ignored(home: Path) -> None:
    robot = jtfdi.load("wrist3")
    path = home / "cache" / f"bounds-{user_config.bounds_key(robot)}.npz"
    path.parent.mkdir(parents=True)
    path.write_bytes(b"not an npz")
    with pytest.warns(jtfdi.ModelWarning, match="unreadable"):
        assert user_config.load_cached_bounds(robot) == 0


def test_home_default(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv("JTFDI_HOME", raising=False)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path))
    if user_config.sys.platform.startswith("linux"):
        assert user_config.home() == tmp_path / "jtfdi"
