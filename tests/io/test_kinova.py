"""Kinova Gen3 logs: column mapping, missing channels, stale samples, options and bad files.

The excerpts in tests/data/kinova/ are unchanged rows of two recordings (README there);
every expected value is read from the raw text here, independently of the reader.
"""

from __future__ import annotations

import gzip
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

import jtfdi
from jtfdi.io import kinova
from jtfdi.io.log import load_log

DATA = Path(__file__).resolve().parents[1] / "data" / "kinova"
OPTI = DATA / "opti_traj_testing1.csv.gz"
RUN = DATA / "RunTrajectory1.csv.gz"
JOINTS = [f"joint_{i}" for i in range(1, 8)]


def raw(path: Path) -> tuple[list[str], list[list[float]]]:
    """Header and rows of a Kinova CSV, parsed with plain Python."""
    lines = gzip.decompress(path.read_bytes()).decode().splitlines()
    header = lines[0].split(",")
    return header, [[float(x) for x in line.split(",")] for line in lines[1:] if line]


def column(path: Path, name: str) -> np.ndarray:
    header, rows = raw(path)
    k = header.index(name)
    return np.array([r[k] for r in rows])


def group(path: Path, name: str) -> np.ndarray:
    return np.column_stack([column(path, f"{name}{i}") for i in range(1, 8)])


def write(path: Path, header: list[str], rows: list[list[float]]) -> Path:
    path.write_text(",".join(header) + "\n" + "".join(",".join(repr(x) for x in r) + "\n" for r in rows))
    return path


def read(path: Path, **options: object) -> jtfdi.Log:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        return load_log(path, format="kinova", **options)


def test_data_is_small_and_licensed() -> None:
    files = list(DATA.iterdir())
    assert sum(f.stat().st_size for f in files) < 200_000
    assert (DATA / "LICENSE").read_text().startswith("MIT License")
    assert "dynamic-identification" in (DATA / "README.md").read_text()


def test_columns_map_as_documented() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error", jtfdi.ModelWarning)
        log = load_log(OPTI, format="kinova")
    keep = 300 - kinova.DEFAULT_TRIM_END
    assert len(log) == keep and log.joint_names == tuple(JOINTS) and log.robot == "gen3"
    assert log.dt == 1e-3
    np.testing.assert_array_equal(log.t, column(OPTI, "Time")[:keep] * 1e-3)
    np.testing.assert_array_equal(log.q, group(OPTI, "Position")[:keep])  # no jump to unwrap here
    np.testing.assert_array_equal(log.qd, group(OPTI, "Velocity")[:keep])
    np.testing.assert_array_equal(log.tau_m, group(OPTI, "TorqueCur")[:keep])
    np.testing.assert_array_equal(log.tau_J, group(OPTI, "TorqueSm")[:keep])
    # `Torque` is the model torque, kept by name, never tau_J.
    np.testing.assert_array_equal(log.extra["torque_model"], group(OPTI, "Torque")[:keep])
    np.testing.assert_array_equal(log.extra["current"], group(OPTI, "Cur")[:keep])
    np.testing.assert_array_equal(log.extra["temperature"], group(OPTI, "Temp")[:keep])
    assert log.extra["position_reference"].shape == (keep, 7)
    assert log.metadata["missing_channels"] == {}
    imp = log.metadata["import"]
    assert imp["rows_in_file"] == 300 and imp["rows_kept"] == keep and imp["trimmed_end"] == 30


def test_motor_torque_is_current_times_torque_constant() -> None:
    # The notes' finding, checked on the excerpt: TorqueCur = Cur * k to 1e-4 N m.
    k = np.array(kinova.TORQUE_CONSTANT)
    np.testing.assert_allclose(group(OPTI, "TorqueCur"), group(OPTI, "Cur") * k, atol=1e-4)
    log = read(OPTI)
    assert log.metadata["import"]["tau_m_vs_current_max_deviation"] < 1e-4


def test_tau_m_from_current_when_torquecur_is_absent(tmp_path: Path) -> None:
    header, rows = raw(OPTI)
    drop = {header.index(f"TorqueCur{i}") for i in range(1, 8)}
    keep = [k for k in range(len(header)) if k not in drop]
    path = write(
        tmp_path / "no_torquecur.csv", [header[k] for k in keep], [[r[k] for k in keep] for r in rows]
    )
    log = read(path)
    np.testing.assert_allclose(
        log.tau_m, (group(OPTI, "Cur") * kinova.TORQUE_CONSTANT)[:270], rtol=0, atol=1e-12
    )
    assert log.metadata["import"]["tau_m_from_current"] == JOINTS
    with pytest.raises(jtfdi.InputError, match="torque_constant"):
        read(path, torque_constant=[1.0, 2.0])


def test_missing_channel_is_reported_and_kept() -> None:
    with pytest.warns(jtfdi.ModelWarning, match=r"tau_J: joint_1"):
        log = load_log(RUN, format="kinova")
    assert log.metadata["missing_channels"] == {"tau_J": ["joint_1"]}
    assert np.all(log.tau_J[:, 0] == 0.0)
    # The model torque is there, but is not used in its place.
    assert np.any(log.extra["torque_model"][:, 0] != 0.0)
    np.testing.assert_array_equal(log.tau_J[:, 1:], group(RUN, "TorqueSm")[:270, 1:])


def test_stale_rows_follow_the_rule_of_the_notes() -> None:
    _, rows = raw(OPTI)
    q, v = group(OPTI, "Position"), group(OPTI, "Velocity")
    T = len(rows)
    events = np.zeros(T, dtype=bool)
    for k in range(1, T):
        for i in range(7):
            stale = q[k, i] == q[k - 1, i] and v[k, i] == v[k - 1, i] and abs(v[k, i]) > 0.05
            vb = 0.5 * (v[k, i] + v[k - 1, i])
            skipped = abs(vb) > 0.1 and (q[k, i] - q[k - 1, i]) / (vb * 1e-3) > 1.6
            events[k] |= stale or skipped
    mask = np.zeros(T, dtype=bool)
    for k in np.flatnonzero(events):
        mask[max(0, k - 2) : k + 16] = True
    log = read(OPTI)
    keep = len(log)
    assert events[:keep].sum() >= 5  # the excerpt holds stale rows (Time 1222, 1229, 1246, ...)
    assert events[1246 - 1200]
    np.testing.assert_array_equal(log.extra["stale"], mask[:keep].astype(float))
    np.testing.assert_array_equal(log.extra["stale_sample"].any(axis=1), events[:keep])
    assert log.metadata["import"]["stale_rows_masked"] == int(mask[:keep].sum())


def test_plain_csv_reads_like_gzip(tmp_path: Path) -> None:
    plain = tmp_path / "opti.csv"
    plain.write_bytes(gzip.decompress(OPTI.read_bytes()))
    a, b = read(OPTI), read(plain)
    for name in ("t", "q", "qd", "tau_m", "tau_J"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.extra.keys() == b.extra.keys()


def test_options_dt_trim_and_round_trip(tmp_path: Path) -> None:
    log = read(OPTI, dt=1.008e-3, trim_end=0)
    assert len(log) == 300 and log.dt == 1.008e-3
    np.testing.assert_array_equal(log.t, column(OPTI, "Time") * 1.008e-3)
    back = jtfdi.load_log(log.save(tmp_path / "opti.npz"))
    np.testing.assert_array_equal(back.tau_J, log.tau_J)
    assert back.metadata == log.metadata
    np.testing.assert_array_equal(back.extra["stale"], log.extra["stale"])


def test_continuous_joints_are_unwrapped(tmp_path: Path) -> None:
    header, rows = raw(OPTI)
    p1, p2 = header.index("Position1"), header.index("Position2")
    T = len(rows)
    angle = np.linspace(3.0, 3.3, T)  # crosses pi
    wrapped = (angle + math.pi) % (2 * math.pi) - math.pi
    for k, r in enumerate(rows):
        r[p1] = float(wrapped[k])
        r[p2] = float(wrapped[k])
    log = read(write(tmp_path / "wrap.csv", header, rows), trim_end=0)
    np.testing.assert_allclose(log.q[:, 0], angle, atol=1e-12)
    np.testing.assert_array_equal(log.q[:, 1], wrapped)  # joint_2 is not continuous
    assert log.metadata["import"]["unwrapped"] == ["joint_1"]
    assert not np.any(read(write(tmp_path / "wrap.csv", header, rows), unwrap=False).q[:, 0] > math.pi)


def test_format_is_registered() -> None:
    assert "kinova" in jtfdi.io.log_formats()


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        ("no_velocity", "Velocity"),
        ("partial", "Velocity3 are missing"),
        ("time_back", "`Time` must increase"),
        ("nan_position", "non-finite Position"),
        ("not_kinova", "first column must be `Time`"),
        ("ragged", "malformed|fields"),
    ],
)
def test_bad_files(tmp_path: Path, edit: str, match: str) -> None:
    header, rows = raw(OPTI)
    rows = [list(r) for r in rows[:60]]
    if edit in ("no_velocity", "partial"):
        names = {f"Velocity{i}" for i in range(1, 8)} if edit == "no_velocity" else {"Velocity3"}
        keep = [k for k, h in enumerate(header) if h not in names]
        header, rows = [header[k] for k in keep], [[r[k] for k in keep] for r in rows]
    elif edit == "time_back":
        rows[10][0] = rows[9][0]
    elif edit == "nan_position":
        rows[5][header.index("Position4")] = math.nan
    elif edit == "not_kinova":
        header = ["t", *header[1:]]
    path = write(tmp_path / "bad.csv", header, rows)
    if edit == "ragged":
        path.write_text(path.read_text() + "1,2,3\n")
    with pytest.raises(jtfdi.LogError, match=match):
        read(path, trim_end=0)


def test_bad_options_and_paths(tmp_path: Path) -> None:
    with pytest.raises(jtfdi.LogError, match="unknown option"):
        load_log(OPTI, format="kinova", period=1e-3)
    with pytest.raises(jtfdi.InputError, match="`dt`"):
        load_log(OPTI, format="kinova", dt=0)
    with pytest.raises(jtfdi.InputError, match="`trim_end`"):
        load_log(OPTI, format="kinova", trim_end=-1)
    with pytest.raises(jtfdi.LogError, match="need >= 2"):
        read(OPTI, trim_end=299)
    with pytest.raises(jtfdi.LogError, match="not found"):
        load_log(tmp_path / "none.csv.gz", format="kinova")
    with pytest.raises(jtfdi.LogError, match="folder"):
        load_log(tmp_path, format="kinova")
    broken = tmp_path / "broken.csv.gz"
    broken.write_bytes(OPTI.read_bytes()[:500])
    with pytest.raises(jtfdi.LogError, match="cannot read"):
        load_log(broken, format="kinova")


def test_logs_fit_the_shipped_gen3(capsys: pytest.CaptureFixture[str]) -> None:
    from jtfdi.cli import main

    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        gen3 = jtfdi.load("gen3")
    # No spurious warning (joints 1, 3, 5, 7 are continuous, not unlimited revolute). The one
    # kept is true: Kinova's URDF gives the shoulder and first wrist links principal moments
    # that no rigid body has (I1 + I2 < I3); they are used as given (the rotor side never uses
    # them, the link side and simulation do).
    messages = [str(w.message) for w in seen]
    assert all("triangle inequality" in m for m in messages), messages
    assert {m.split("'")[1] for m in messages} <= {"shoulder_link", "spherical_wrist_1_link"}
    assert gen3.joint_names == tuple(JOINTS) and gen3.continuous.tolist() == [True, False] * 3 + [True]
    assert gen3.limits.effort.tolist() == [39.0] * 4 + [9.0] * 3
    assert all(s == "robots/rotors.toml[gen3]" for s in gen3.rotor.inertia_source)
    jtfdi.io.check_log(gen3, read(OPTI))
    license_file = jtfdi.model.rotors.robots_dir() / "LICENSE.kinova-gen3"
    assert license_file.read_text().startswith("MIT License")
    assert "LICENSE.kinova-gen3" in gen3.urdf_path.read_text()
    assert main(["info", "gen3", "--no-bounds"]) == 0
    out = capsys.readouterr().out
    assert "joint_7" in out and "continuous" in out
