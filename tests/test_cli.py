"""The `jtfdi` command line, through `main([...])`."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

import jtfdi
from jtfdi.cli import main


def test_info_wrist(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", "wrist3"]) == 0
    out = capsys.readouterr().out
    # 0-based: T's entry (2, 0) depends on the middle joint, index 1 (the paper's q_2).
    assert "joint2" in out and "f(q1)" in out and "lam_lo" in out and "0.000382" in out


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


def test_info_states_the_0_based_convention(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", "panda", "--no-bounds"]) == 0
    out = capsys.readouterr().out
    assert "joints by 0-based index" in out
    # The Panda's joints are panda_joint1 .. panda_joint7: row k names panda_joint{k + 1}.
    for k in range(7):
        assert re.search(rf"^\s+{k} panda_joint{k + 1}\s", out, flags=re.M)
    assert "f(q1,q2,q3,q4,q5)" in out and "q7" not in out


def test_diagnose_names_every_joint_by_index_and_name(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    """A revised isolation (the double pendulum of tests/detection/test_isolation.py: joint 1
    crosses first, joint 0 takes the episode): each joint the output names is `joint k (name)`."""
    import jtfdi

    urdf = jtfdi.model.example_robot_data_dir() / "double_pendulum_description/urdf/double_pendulum.urdf"
    rotor = ["--rotor-inertia", "1e-3", "--gear-ratio", "1"]
    opts = ["--k", "10", "--L", "10", "--thresholds", "paper"]
    with pytest.warns(jtfdi.ModelWarning):
        robot = jtfdi.from_urdf(urdf, rotor_inertia=1e-3, gear_ratio=1)
    md = jtfdi.Detector(
        robot, k=10.0, L=10.0, thresholds="paper", noise_bound=1e-4, dt=1e-3
    ).constants.min_detectable
    log = tmp_path / "dp.npz"
    fault = f"0:{float(md[0])!r}@2.0"
    argv = ["simulate", "--robot", str(urdf), *rotor, "--fault", fault, "--noise", "1e-4", "--duration", "4"]
    with pytest.warns(jtfdi.ModelWarning):
        assert main([*argv, "--seed", "3", "--out", str(log)]) == 0
        assert main(["diagnose", str(log), "--robot", str(urdf), *rotor, *opts]) == 0
    out = capsys.readouterr().out
    names = {0: "joint1", 1: "joint2"}
    assert "fault on joint 1 (joint2)" in out and "fault on joint 0 (joint1)" in out
    assert "revises joint 1 (joint2)" in out
    assert "isolated to joint 0 (joint1): joint 1 (joint2) crossed first" in out
    mentions = re.findall(r"\bjoint (\d+)( \((\w+)\))?", out)
    assert mentions and all(name == names[int(k)] for k, _, name in mentions)


# ---------------------------------------------------------------- issue 14: one line, exit 2
def one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err and err.startswith("jtfdi: error: "), err
    return err


# ------------------------------------------------------------------ ROS bags: convert, diagnose
def write_wrist_bag(path, log, *, tau_m: bool = True):
    """An MCAP bag of a wrist log, written with rosbags: /joint_states (q, tau_J) and /cmd (tau_m)."""
    import numpy as np

    pytest.importorskip("rosbags")
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    stamps = 1_700_000_000_000_000_000 + np.round(log.t * 1e9).astype(np.int64)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        js = w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=ts)
        cmd = w.add_connection("/cmd", "std_msgs/msg/Float64MultiArray", typestore=ts)
        for k, t in enumerate(stamps.tolist()):
            stamp = ts.types["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
            msg = ts.types["sensor_msgs/msg/JointState"](
                header=ts.types["std_msgs/msg/Header"](stamp=stamp, frame_id=""),
                name=list(log.joint_names),
                position=log.q[k].copy(),
                velocity=np.array([], dtype=np.float64),
                effort=log.tau_J[k].copy(),
            )
            w.write(js, t, ts.serialize_cdr(msg, "sensor_msgs/msg/JointState"))
            if tau_m:
                layout = ts.types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
                arr = ts.types["std_msgs/msg/Float64MultiArray"](layout=layout, data=log.tau_m[k].copy())
                w.write(cmd, t, ts.serialize_cdr(arr, "std_msgs/msg/Float64MultiArray"))
    return path


@pytest.fixture(scope="module")
def wrist_run():
    import jtfdi

    return jtfdi.simulate(jtfdi.load("wrist3"), 1.0, 1e-3, faults=[jtfdi.StepFault(0, 1e-2, 0.5)])


def test_convert_a_bag_to_npz_and_csv(tmp_path, capsys: pytest.CaptureFixture[str], wrist_run) -> None:
    import numpy as np

    import jtfdi

    bag = write_wrist_bag(tmp_path / "run", wrist_run)
    for out in (tmp_path / "run.npz", tmp_path / "run.csv"):
        argv = ["convert", str(bag), "--to", str(out), "--robot", "wrist3", "--topic", "tau_m=/cmd:data"]
        assert main(argv) == 0
        assert (
            f"wrote {out} (1000 samples of 3 joints, dt 0.001 s, q, tau_J, tau_m)" in capsys.readouterr().out
        )
        log = jtfdi.load_log(out)
        assert log.robot == "wrist3" and log.joint_names == wrist_run.joint_names
        for signal in ("q", "tau_J", "tau_m"):
            assert np.array_equal(getattr(log, signal), getattr(wrist_run, signal)), signal
        assert log.metadata["import"]["signals"]["tau_m"] == "/cmd:data"
    # No mapping: /joint_states only, and the log says it has no motor torque.
    assert main(["convert", str(bag), "--to", str(tmp_path / "plain.npz")]) == 0
    out = capsys.readouterr().out
    assert "(1000 samples of 3 joints, dt 0.001 s, q, tau_J)" in out and "note: no tau_m" in out
    assert jtfdi.load_log(tmp_path / "plain.npz").tau_m is None


def test_diagnose_a_bag_as_its_log(tmp_path, capsys: pytest.CaptureFixture[str], wrist_run) -> None:
    bag = write_wrist_bag(tmp_path / "run", wrist_run)
    npz = wrist_run.save(tmp_path / "run.npz")
    assert main(["diagnose", str(npz)]) == 0
    expected = capsys.readouterr().out
    assert "fault on joint 0 (joint1)" in expected
    mapping = tmp_path / "wrist.toml"
    mapping.write_text(
        'name = "wrist bag"\n[signals]\nq = "/joint_states:position"\ntau_J = "/joint_states:effort"\n'
        'tau_m = { topic = "/cmd", field = "data" }\n'
    )
    assert main(["diagnose", str(bag), "--robot", "wrist3", "--mapping", str(mapping)]) == 0
    assert capsys.readouterr().out == expected
    assert (
        main(["diagnose", str(bag), "--format", "rosbag", "--robot", "wrist3", "--topic", "tau_m=/cmd:data"])
        == 0
    )
    assert capsys.readouterr().out == expected


def test_diagnose_a_bag_without_motor_torque_runs_the_link_side_alone(
    tmp_path, capsys: pytest.CaptureFixture[str], wrist_run
) -> None:
    bag = write_wrist_bag(tmp_path / "run", wrist_run, tau_m=False)
    assert main(["diagnose", str(bag), "--robot", "wrist3"]) == 0
    out = capsys.readouterr().out
    assert "rotor side not run: the log has no motor torque (tau_m)" in out and "link side: K = " in out
    assert main(["diagnose", str(bag)]) == 2  # a bag names no robot
    (err,) = capsys.readouterr().err.strip().splitlines()
    assert err.startswith("jtfdi: error: ") and "names no robot: pass --robot NAME" in err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["simulate", "--duration", "x"], "argument --duration: invalid float value: 'x'"),
        ([], "the following arguments are required: command"),
        (["bogus"], "invalid choice: 'bogus'"),
        (["info"], "the following arguments are required: URDF|NAME"),
        (["view", "--speed", "fast"], "argument --speed: invalid float value"),
        (["diagnose"], "the following arguments are required: log"),
        (["--nope", "info", "wrist3"], "unrecognized arguments: --nope"),
        (["simulate", "--fault"], "argument --fault: expected one argument"),
    ],
)
def test_argparse_errors_are_one_line(capsys: pytest.CaptureFixture[str], argv, message) -> None:
    assert main(argv) == 2
    err = one_line_error(capsys)
    assert message in err and "--help" in err


def test_help_still_exits_0(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--help"])
    assert exc.value.code == 0 and "usage: jtfdi simulate" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("out", "message"),
    [
        ("nodir/x.npz", "folder .*nodir does not exist"),
        ("x.txt", "log file must end in .npz or .csv, got 'x.txt'"),
        (".", "is a folder; give a file name"),
    ],
)
def test_simulate_checks_out_before_simulating(
    tmp_path, capsys: pytest.CaptureFixture[str], within, out: str, message: str
) -> None:
    import re

    # 1e4 s of simulation would take hours: the error must come first.
    with within(60.0):
        assert main(["simulate", "--duration", "10000", "--out", str(tmp_path / out)]) == 2
    assert re.search(message, one_line_error(capsys))


def test_simulate_into_a_read_only_folder(tmp_path, capsys: pytest.CaptureFixture[str], within) -> None:
    import os

    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        if os.access(folder, os.W_OK):
            pytest.skip("running as root: a read-only folder is still writable")
        with within(60.0):
            assert main(["simulate", "--duration", "10000", "--out", str(folder / "x.npz")]) == 2
        assert "is not writable" in one_line_error(capsys)
    finally:
        folder.chmod(0o700)


def saved_log(tmp_path, capsys: pytest.CaptureFixture[str]):
    log = tmp_path / "w.npz"
    assert main(["simulate", "--duration", "0.2", "--out", str(log)]) == 0
    capsys.readouterr()
    return log


def test_diagnose_out_that_is_a_file(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    log = saved_log(tmp_path, capsys)
    existing = tmp_path / "taken"
    existing.write_text("not a folder")
    assert main(["diagnose", str(log), "--out", str(existing)]) == 2
    assert "is a file, not a folder" in one_line_error(capsys)
    assert existing.read_text() == "not a folder"


def test_reproduce_out_that_is_a_file(tmp_path, capsys: pytest.CaptureFixture[str], within) -> None:
    existing = tmp_path / "taken"
    existing.write_text("x")
    with within(30.0):  # before the runs
        assert main(["reproduce", "--out", str(existing)]) == 2
    assert "is a file, not a folder" in one_line_error(capsys)


def test_truncated_and_mistyped_npz_logs(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    import numpy as np

    log = saved_log(tmp_path, capsys)
    cut = tmp_path / "cut.npz"
    cut.write_bytes(log.read_bytes()[: log.stat().st_size // 2])
    assert main(["diagnose", str(cut)]) == 2
    assert "not a readable .npz file" in one_line_error(capsys)
    with np.load(log) as data:
        arrays = {k: data[k] for k in data.files}
    header = json.loads(str(arrays.pop("header")))
    for field, value in (("dt", "fast"), ("joint_names", 3), ("metadata", [1])):
        bad = tmp_path / f"bad_{field}.npz"
        np.savez(bad, header=np.array(json.dumps({**header, field: value})), **arrays)
        assert main(["diagnose", str(bad)]) == 2
        assert f"header field `{field}` has the wrong type" in one_line_error(capsys)


def test_view_with_a_missing_mesh_names_the_file(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    """A missing mesh is a warning naming it, and the view draws simple shapes (issue 22), not an error."""
    limit = '<limit lower="-3" upper="3" effort="10" velocity="2"/>'
    inertial = '<inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01"/></inertial>'
    (tmp_path / "arm.urdf").write_text(
        f"""<robot name="meshy">
  <link name="base"><visual><geometry><mesh filename="meshes/missing_base.stl"/></geometry></visual></link>
  <link name="l1">{inertial}</link><link name="l2">{inertial}</link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>{limit}</joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><axis xyz="0 1 0"/>{limit}</joint>
</robot>"""
    )
    argv = ["view", "--robot", str(tmp_path / "arm.urdf"), "--rotor-inertia", "1e-5", "--gear-ratio", "50"]
    with pytest.warns(jtfdi.ModelWarning, match="missing_base.stl"):
        assert main([*argv, "--duration", "0.2", "--html", str(tmp_path / "o.html")]) == 0
    assert (tmp_path / "o.html").stat().st_size > 10_000


def test_view_html_checked_before_simulating(tmp_path, capsys: pytest.CaptureFixture[str], within) -> None:
    with within(60.0):
        assert main(["view", "--duration", "10000", "--html", str(tmp_path / "nodir" / "o.html")]) == 2
    assert "does not exist" in one_line_error(capsys)


@pytest.mark.parametrize(
    ("axis", "joints", "message"),
    [
        ("0 0 0", "", "joint 'j2' on the chain has axis"),
        (
            "0 1 0",
            '<joint name="j3" type="revolute"><parent link="l2"/><child link="l1"/></joint>',
            "child of two joints",
        ),
    ],
)
def test_info_on_implausible_urdfs(
    tmp_path, capsys: pytest.CaptureFixture[str], within, axis, joints, message
):
    limit = '<limit lower="-3" upper="3" effort="10" velocity="2"/>'
    (tmp_path / "arm.urdf").write_text(
        f"""<robot name="bad"><link name="base"/><link name="l1"/><link name="l2"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>{limit}</joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><axis xyz="{axis}"/>{limit}</joint>
  {joints}</robot>"""
    )
    argv = [
        "info",
        str(tmp_path / "arm.urdf"),
        "--rotor-inertia",
        "1e-5",
        "--gear-ratio",
        "50",
        "--tip",
        "l2",
    ]
    with within(30.0):
        assert main(argv) == 2
    assert message in one_line_error(capsys)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["diagnose", "LOG", "--format", "nope"], "unknown log format 'nope'; formats are jtfdi, franka"),
        (["diagnose", "LOG", "--mapping", "franka_ros2"], "--mapping and --topic apply to ROS bags"),
        (
            ["diagnose", "LOG", "--format", "franka", "--topic", "tau_m=/x:data"],
            "--mapping and --topic apply to ROS bags only, not to the franka log",
        ),
        (["diagnose", "BAG", "--topic", "tau_m"], "--topic 'tau_m': expected SIGNAL=TOPIC[:FIELD]"),
        (["diagnose", "BAG", "--robot", "wrist3", "--mapping", "kuka"], "mapping 'kuka' is neither a file"),
        (["diagnose", "BAG", "--robot", "ur5"], "lacks joints shoulder_pan_joint"),
        (["diagnose", "BAG", "--topic", "tau_m=/cmd:data"], "names no robot: pass --robot NAME"),
        (["convert", "BAG", "--to", "out.txt"], "--to must end in .npz or .csv, got 'out.txt'"),
        (["convert", "notes.log", "--to", "out.npz"], "cannot tell the format of"),
        (["view", "--mapping", "franka_ros2", "--html", "x.html"], "apply to a saved log"),
    ],
)
def test_log_option_errors_exit_2(tmp_path, capsys, wrist_run, argv, message) -> None:
    (tmp_path / "notes.log").write_text("x")
    subs = {"LOG": str(wrist_run.save(tmp_path / "w.npz")), "notes.log": str(tmp_path / "notes.log")}
    if "BAG" in argv:
        subs["BAG"] = str(write_wrist_bag(tmp_path / "run", wrist_run))
    subs |= {"out.txt": str(tmp_path / "out.txt"), "out.npz": str(tmp_path / "out.npz")}
    assert main([subs.get(a, a) for a in argv]) == 2
    (err,) = capsys.readouterr().err.strip().splitlines()
    assert message in err and err.startswith("jtfdi: error: ")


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
