"""jtfdi's own logs: `t` in other units warns, joints in another order say so, convert checks --robot."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

import jtfdi
from jtfdi.cli import main
from jtfdi.io.log import check_log

FRANKA = Path(__file__).resolve().parents[1] / "data" / "franka" / "c3_head.csv.gz"


@pytest.fixture(scope="module")
def run() -> jtfdi.Log:
    return jtfdi.simulate(jtfdi.load("wrist3"), 0.05, 1e-3, seed=1)


def headerless_csv(log: jtfdi.Log, path: Path, *, time_scale: float = 1.0, order=None) -> Path:
    """`log` as a recorded CSV (columns only), `t` times `time_scale`, joints in `order` (indices)."""
    order = list(range(log.n)) if order is None else list(order)
    names = [log.joint_names[i] for i in order]
    columns, blocks = ["t"], [log.t[:, None] * time_scale]
    for signal in ("q", "tau_m", "tau_J"):
        columns += [f"{signal}[{j}]" for j in names]
        blocks.append(getattr(log, signal)[:, order])
    rows = np.column_stack(blocks)
    path.write_text(",".join(columns) + "\n" + "".join(",".join(map(repr, r)) + "\n" for r in rows.tolist()))
    return path


@pytest.mark.parametrize(
    ("time_scale", "match"),
    [
        (1e3, r"`t` steps by 1 s \(median\).*in milliseconds\?"),
        (1e6, r"`t` steps by 1000 s \(median\).*in microseconds\?"),
        (1e5, r"`t` steps by 100 s \(median\).*is it in ms or us\?"),
        (1e-3, r"`t` steps by 1e-06 s \(median\), not a sample period"),
    ],
)
def test_a_csv_time_in_other_units_warns(run: jtfdi.Log, tmp_path: Path, time_scale: float, match: str):
    # A plain CSV with `t` in ms was read as seconds (dt = 1 s) without a word.
    path = headerless_csv(run, tmp_path / "ms.csv", time_scale=time_scale)
    with pytest.warns(jtfdi.ModelWarning, match=match):
        log = jtfdi.load_log(path)
    assert log.dt == pytest.approx(1e-3 * time_scale)  # read as written: a warning, not a guess


def test_an_npz_time_in_other_units_warns(run: jtfdi.Log, tmp_path: Path) -> None:
    slow = jtfdi.Log(**{**_fields(run), "t": run.t * 1e3, "dt": 1.0})
    with pytest.warns(jtfdi.ModelWarning, match=r"slow.npz: `t` steps by 1 s.*in milliseconds\?"):
        jtfdi.load_log(slow.save(tmp_path / "slow.npz"))


def test_a_plausible_step_reads_without_warning(run: jtfdi.Log, tmp_path: Path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error", jtfdi.ModelWarning)
        jtfdi.load_log(run.save(tmp_path / "run.npz"))
        jtfdi.load_log(headerless_csv(run, tmp_path / "run.csv"))


def _fields(log: jtfdi.Log) -> dict:
    return {
        "t": log.t,
        "q": log.q,
        "tau_m": log.tau_m,
        "tau_J": log.tau_J,
        "robot": log.robot,
        "joint_names": log.joint_names,
        "dt": log.dt,
    }


def test_joints_in_another_order_say_so(run: jtfdi.Log, tmp_path: Path) -> None:
    wrist = jtfdi.load("wrist3")
    log = jtfdi.load_log(headerless_csv(run, tmp_path / "rev.csv", order=[2, 1, 0]))
    # It said "log joints joint3, joint2, joint1 differ from robot 'wrist3' joints ...".
    with pytest.raises(
        jtfdi.LogError,
        match=r"same joints as robot 'wrist3' in another order \(joint3, joint2, joint1\): reorder its "
        r"columns to the robot's order joint1, joint2, joint3",
    ):
        check_log(wrist, log)
    with pytest.raises(jtfdi.LogError, match="same joints as robot 'wrist3' in another order"):
        jtfdi.diagnose(wrist, log)
    other = jtfdi.Log(**{**_fields(run), "joint_names": ("a", "b", "c")})
    with pytest.raises(jtfdi.LogError, match="log joints a, b, c differ from robot 'wrist3' joints"):
        check_log(wrist, other)


def test_convert_refuses_a_robot_the_log_is_not_of(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    # `--robot ur5` on a Panda log was ignored: a 7-joint Panda log was written, rc 0.
    out = tmp_path / "c3.npz"
    argv = ["convert", str(FRANKA), "--format", "franka", "--to", str(out)]
    assert main([*argv, "--robot", "ur5"]) == 2
    err = capsys.readouterr().err.strip()
    assert "has 7 joints (panda_joint1" in err and "robot 'ur5' has 6" in err and "\n" not in err
    assert not out.exists()
    assert main([*argv, "--robot", "panda"]) == 0
    assert jtfdi.load_log(out).joint_names == jtfdi.load("panda").joint_names
