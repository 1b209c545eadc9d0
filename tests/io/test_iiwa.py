"""KUKA iiwa logs: sign of tau_J, dq kept aside, plan resets, gaps, static files and bad input.

The excerpts in tests/data/iiwa/ are unchanged rows of the shared recordings (README
there); expected values are read from the raw text with plain Python, and the sign of
`tau_J` is checked against Pinocchio's gravity torque of the shipped URDF.
"""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import jtfdi
from jtfdi.io import iiwa
from jtfdi.io.log import load_log

DATA = Path(__file__).resolve().parents[1] / "data" / "iiwa"
MOTION = DATA / "joint6_7_dynamic_motion_reset.csv.gz"
CHIRP = DATA / "J5toJ7_chirp_reset.csv.gz"
GAP = DATA / "J2_chirp_gap.csv.gz"
STATIC = DATA / "static_J2toJ7.csv.gz"
HEAD = ",".join(iiwa.COLUMNS) + "\n"


def raw(path: Path) -> tuple[list[str], np.ndarray]:
    lines = gzip.decompress(path.read_bytes()).decode().splitlines()
    return lines[0].split(","), np.array([[float(x) for x in line.split(",")] for line in lines[1:] if line])


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_data_is_small_and_licensed() -> None:
    files = list(DATA.iterdir())
    assert sum(f.stat().st_size for f in files) < 100_000
    assert "BSD 3-Clause" in (DATA / "LICENSE").read_text()
    assert "HarvardAgileRoboticsLab" in (DATA / "README.md").read_text()


def test_columns_and_sign() -> None:
    header, rows = raw(MOTION)
    log = load_log(MOTION, format="iiwa")
    assert header[0] == "t" and log.joint_names == iiwa.JOINT_NAMES and log.robot == "iiwa14"
    np.testing.assert_array_equal(log.q, rows[:, 1:8])
    np.testing.assert_array_equal(log.tau_J, -rows[:, 15:22])
    np.testing.assert_array_equal(log.extra["tau_J_logged"], rows[:, 15:22])
    np.testing.assert_array_equal(log.extra["dq_estimated"], rows[:, 8:15])
    assert log.qd is None and log.tau_m is None and log.dt == 0.005
    # The flipped sign is Pinocchio's: on the static snapshots (rows after the epoch row, the
    # arm at rest in varied poses) -tau_J_logged is the gravity torque g(q) of the URDF.
    robot = jtfdi.load("iiwa14")
    data = robot.model.createData()
    _, snap = raw(STATIC)
    g = np.array([pin.computeGeneralizedGravity(robot.model, data, q) for q in snap[1:, 1:8]])
    flipped = -snap[1:, 15:22]
    assert np.abs(g[:, 1]).max() > 20.0  # poses that load joint 2
    assert np.abs(flipped - g)[:, 1:6].max() < 2.0
    assert np.abs(-flipped - g)[:, 1].max() > 20.0


def test_use_dq_makes_it_qd() -> None:
    _, rows = raw(MOTION)
    log = load_log(MOTION, format="iiwa", use_dq=True)
    assert log.qd is not None
    np.testing.assert_array_equal(log.qd, rows[:, 8:15])


def test_continuous_reset_is_one_period_later() -> None:
    _, rows = raw(MOTION)
    t_plan = rows[:, 0]
    k = int(np.flatnonzero(np.diff(t_plan) <= 0)[0]) + 1
    log = load_log(MOTION, format="iiwa")
    assert np.all(np.diff(log.t) > 0)
    np.testing.assert_allclose(np.diff(log.t), 0.005, atol=1e-9)  # q continuous: no gap
    assert np.flatnonzero(log.extra["restart"]).tolist() == [k]
    assert not log.extra["gap"].any()
    np.testing.assert_array_equal(log.extra["plan_time"], t_plan)
    assert log.metadata["import"]["resets"] == 1 and log.metadata["import"]["resets_with_jump"] == 0


def test_reset_with_a_jump_is_a_gap() -> None:
    _, rows = raw(CHIRP)
    t_plan = rows[:, 0]
    k = int(np.flatnonzero(np.diff(t_plan) <= 0)[0]) + 1
    log = load_log(CHIRP, format="iiwa", reset_gap=2.0)
    assert np.flatnonzero(log.extra["restart"]).tolist() == [k]
    assert log.extra["gap"][k] == 1.0
    # Times within a plan are the logged ones, shifted; the new plan starts reset_gap later.
    np.testing.assert_allclose(np.diff(log.t[:k]), np.diff(t_plan[:k]), atol=1e-9)
    np.testing.assert_allclose(log.t[k] - log.t[k - 1], 2.0 + t_plan[k], atol=1e-9)
    assert log.metadata["import"]["resets_with_jump"] == 1
    # Across the long step the link observer forgets the state before the jump (e^{-K h} ~ 0):
    # its peak is far below that of the same rows glued one period apart.
    robot = jtfdi.load("iiwa14")
    glued = load_log(CHIRP, format="iiwa", reset_gap=0.001)
    peak = np.abs(jtfdi.diagnose(robot, log, noise_bound=0.5).link.r).max()
    assert np.abs(jtfdi.diagnose(robot, glued, noise_bound=0.5).link.r).max() > 3 * peak


def test_gap_flagged() -> None:
    _, rows = raw(GAP)
    log = load_log(GAP, format="iiwa")
    steps = np.diff(rows[:, 0])
    expected = np.flatnonzero(steps > 0.003) + 1
    assert expected.size == 1
    assert np.flatnonzero(log.extra["gap"]).tolist() == expected.tolist()
    assert log.metadata["import"]["gaps"] == 1
    assert log.metadata["import"]["largest_gap_s"] == pytest.approx(steps.max())


def test_static_file_refused() -> None:
    with pytest.raises(jtfdi.LogError, match="Unix-epoch"):
        load_log(STATIC, format="iiwa")


def test_snapshot_rows_refused(tmp_path: Path) -> None:
    header = ",".join(iiwa.COLUMNS)
    row = ",".join(["0"] * 21)
    text = header + "\n" + "".join(f"{6.0 * k},{row}\n" for k in range(4))
    with pytest.raises(jtfdi.LogError, match="snapshots"):
        load_log(write(tmp_path / "s.csv", text), format="iiwa")


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("a,b\n1,2\n", "not a KUKA iiwa log"),
        (",".join(iiwa.COLUMNS) + "\n", "no data rows"),
        (",".join(iiwa.COLUMNS) + "\n" + ",".join(["0"] * 22) + "\n", "a log needs >= 2"),
        (
            ",".join(iiwa.COLUMNS) + "\n" + ",".join(["0"] * 21) + ",nan\n" + ",".join(["1"] * 22) + "\n",
            "non-finite",
        ),
        (",".join(iiwa.COLUMNS) + "\n" + ",".join(["0"] * 21) + "\n", "fields"),
        (",".join(iiwa.COLUMNS) + "\n" + ",".join(["0"] * 21) + ",x\n", "malformed"),
    ],
)
def test_bad_files(tmp_path: Path, text: str, match: str) -> None:
    with pytest.raises(jtfdi.LogError, match=match):
        load_log(write(tmp_path / "bad.csv", text), format="iiwa")


def test_bad_options() -> None:
    with pytest.raises(jtfdi.LogError, match="unknown option"):
        load_log(MOTION, format="iiwa", dt=0.001)
    with pytest.raises(jtfdi.InputError, match="use_dq"):
        load_log(MOTION, format="iiwa", use_dq="yes")
    with pytest.raises(jtfdi.InputError, match="reset_gap"):
        load_log(MOTION, format="iiwa", reset_gap=-1.0)
    with pytest.raises(jtfdi.InputError, match="joint_names"):
        load_log(MOTION, format="iiwa", joint_names=["a"])


def test_robot_loads() -> None:
    robot = jtfdi.load("iiwa14")
    assert robot.n == 7 and robot.joint_names == iiwa.JOINT_NAMES
    assert jtfdi.load("iiwa").name == "iiwa14"
    masses = [robot.model.inertias[i].mass for i in range(1, 8)]
    np.testing.assert_allclose(masses, [5.76, 6.35, 3.5, 3.5, 3.5, 1.8, 1.2])


def test_tau_lag_pairs_torque_with_earlier_position() -> None:
    _, rows = raw(CHIRP)
    plain = load_log(CHIRP, format="iiwa")
    lagged = load_log(CHIRP, format="iiwa", tau_lag=0.01)  # 10 rows at 1 kHz
    k = int(np.flatnonzero(np.diff(rows[:, 0]) <= 0)[0]) + 1  # the reset row
    # Kept: rows 10..k-1 and k+10..end; each pairs its own torque with q 10 rows before.
    kept = np.r_[np.arange(10, k), np.arange(k + 10, len(rows))]
    assert len(lagged) == kept.size and lagged.metadata["import"]["rows_dropped_for_tau_lag"] == 20
    np.testing.assert_array_equal(lagged.t, plain.t[kept])
    np.testing.assert_array_equal(lagged.tau_J, -rows[kept, 15:22])
    np.testing.assert_array_equal(lagged.q, rows[kept - 10, 1:8])
    assert np.flatnonzero(lagged.extra["restart"]).tolist() == [k - 10]
    with pytest.raises(jtfdi.InputError, match="tau_lag"):
        load_log(CHIRP, format="iiwa", tau_lag=-0.01)
    with pytest.raises(jtfdi.LogError, match="fewer than 2 rows"):
        load_log(CHIRP, format="iiwa", tau_lag=0.2)
