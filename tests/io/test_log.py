"""Logs: bit-for-bit NPZ and CSV round trips, recorded CSVs, and malformed files."""

from __future__ import annotations

import json
import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest

import jtfdi
from jtfdi.io.log import Log, load_log, logs_equal


@cache
def noisy_log(panda: jtfdi.Robot) -> Log:
    noise = jtfdi.Noise(torque_bound=1e-3, torque_std=1e-4, encoder_counts=2**14, motor_bound=1e-3)
    faults = [jtfdi.StepFault("panda_joint2", 0.5, 0.05), jtfdi.SineFault(5, 0.1, 3.0, 0.02, kind="sensor")]
    return jtfdi.simulate(panda, 0.1, noise=noise, faults=faults, seed=3)


def assert_bitwise_equal(a: Log, b: Log) -> None:
    """Every array byte for byte (so -0.0 and 0.0 differ), every other field equal."""
    for name in (
        "t",
        "q",
        "tau_m",
        "tau_J",
        "q_true",
        "v_true",
        "tau_J_true",
        "f",
        "f_sensor",
        "tau_m_noise",
    ):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert x.dtype == y.dtype == np.float64 and x.shape == y.shape, name
            assert x.tobytes() == y.tobytes(), name
    assert (a.robot, a.joint_names, a.dt, a.fault_labels) == (b.robot, b.joint_names, b.dt, b.fault_labels)
    assert a.metadata == b.metadata


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_round_trip_bit_for_bit(robot, tmp_path: Path, suffix: str) -> None:
    log = noisy_log(robot("panda"))
    path = log.save(tmp_path / f"run{suffix}")
    back = load_log(path)
    assert_bitwise_equal(log, back)
    assert logs_equal(log, back)
    # Awkward doubles too: subnormals, -0.0, extremes, values repr writes with 17 digits.
    t = np.arange(4) * 0.1
    odd = np.array(
        [
            [5e-324, -0.0],
            [1.7976931348623157e308, 0.1 + 0.2],
            [1 / 3, -2.2250738585072014e-308],
            [np.pi, 1e-300],
        ]
    )
    special = Log(t=t, q=odd, tau_m=-odd, tau_J=odd[::-1], robot="x", joint_names=("a", "b"), dt=0.1)
    assert_bitwise_equal(special, load_log(special.save(tmp_path / f"odd{suffix}")))


def test_csv_layout(robot, tmp_path: Path) -> None:
    log = noisy_log(robot("panda"))
    lines = log.save(tmp_path / "run.csv").read_text().splitlines()
    assert lines[0] == "# jtfdi-log 2"
    header = json.loads(lines[1][2:])
    assert header["robot"] == "panda" and header["dt"] == 1e-3 and len(header["fault_labels"]) == 2
    columns = lines[2].split(",")
    assert columns[:3] == ["t", "q[panda_joint1]", "q[panda_joint2]"]
    assert "tau_J_true[panda_joint7]" in columns and columns[-1] == "tau_m_noise[panda_joint7]"
    assert len(columns) == 1 + 9 * 7
    assert len(lines) == 3 + len(log)


def test_recorded_csv_without_header_or_truth(tmp_path: Path) -> None:
    """A robot's own log: only t and the measured columns, in any column order."""
    rng = np.random.default_rng(0)
    t = 0.002 * np.arange(50)
    data = {
        "q": rng.normal(size=(50, 2)),
        "tau_m": rng.normal(size=(50, 2)),
        "tau_J": rng.normal(size=(50, 2)),
    }
    cols = ["t", "tau_J[j1]", "q[j1]", "tau_m[j1]", "q[j2]", "tau_J[j2]", "tau_m[j2]"]
    rows = [",".join(cols)]
    for k in range(50):
        vals = [t[k]] + [data[c.split("[")[0]][k, int(c[-2]) - 1] for c in cols[1:]]
        rows.append(",".join(repr(float(v)) for v in vals))
    path = tmp_path / "robot.csv"
    path.write_text("\n".join(rows) + "\n")
    log = load_log(path)
    assert log.joint_names == ("j1", "j2") and log.robot == "" and not log.has_truth
    assert log.dt == pytest.approx(0.002, rel=1e-12)
    for name, x in data.items():
        np.testing.assert_array_equal(getattr(log, name), x)
    np.testing.assert_array_equal(log.t, t)


def test_arrays_are_read_only_copies() -> None:
    q = np.zeros((3, 1))
    log = Log(t=np.arange(3.0), q=q, tau_m=q, tau_J=q, robot="r", joint_names=["j"], dt=1.0)
    q[0, 0] = 1.0
    assert log.q[0, 0] == 0.0
    with pytest.raises(ValueError, match="read-only"):
        log.q[0, 0] = 2.0


def _base(**kw: object) -> dict:
    z = np.zeros((3, 2))
    args = {
        "t": [0.0, 0.1, 0.2],
        "q": z,
        "tau_m": z,
        "tau_J": z,
        "robot": "r",
        "joint_names": ("a", "b"),
        "dt": 0.1,
    }
    args.update(kw)
    return args


BAD_LOGS = [
    ({"q": np.zeros((3, 3))}, r"`q` must have shape \(3, 2\) \(T, n\), got \(3, 3\)"),
    ({"tau_J": None}, r"`tau_J` is required"),
    ({"tau_m": np.full((3, 2), np.nan)}, r"`tau_m` has a non-finite value at index \(0, 0\)"),
    ({"t": [0.0, 0.2, 0.1]}, r"`t` must be strictly increasing; t\[1\] = 0.2 >= t\[2\] = 0.1"),
    ({"t": np.zeros((3, 1))}, r"`t` must have shape \(T,\)"),
    ({"dt": 0.0}, r"`dt` must be finite and > 0"),
    ({"joint_names": ("a", "a")}, r"`joint_names` has duplicates"),
    ({"joint_names": "ab"}, r"`joint_names` must be a non-empty sequence"),
    ({"v_true": np.zeros((2, 2))}, r"`v_true` must have shape \(3, 2\)"),
    ({"metadata": {"x": math.nan}}, r"`metadata` must be JSON-serialisable"),
    ({"metadata": {"x": object()}}, r"`metadata` must be JSON-serialisable"),
]


@pytest.mark.parametrize(("kw", "match"), BAD_LOGS)
def test_log_rejects_malformed_fields(kw: dict, match: str) -> None:
    with pytest.raises(jtfdi.LogError, match=match):
        Log(**_base(**kw))


GOOD_CSV = "t,q[a],tau_m[a],tau_J[a]\n0.0,1.0,2.0,3.0\n0.1,1.0,2.0,3.0\n"

BAD_FILES = [
    ("x.csv", "q[a],tau_m[a],tau_J[a]\n1,2,3\n", r"first column must be `t`"),
    ("x.csv", "t,q[a],tau_m[a]\n0,1,2\n0.1,1,2\n", r"missing columns for tau_J"),
    ("x.csv", "t,q[a],tau_m[a],tau_J[a],w[a]\n0,1,2,3,4\n", r"unknown signal 'w' in column 'w\[a\]'"),
    ("x.csv", "t,q[a],tau_m[a],tau_J(a)\n0,1,2,3\n", r"column 'tau_J\(a\)' is not `signal\[joint\]`"),
    (
        "x.csv",
        "t,q[a],tau_m[b],tau_J[a]\n0,1,2,3\n",
        r"columns of tau_m name joints \['b'\], those of q name \['a'\]",
    ),
    ("x.csv", GOOD_CSV + "0.2,1.0,2.0\n", r"line 4 has 3 fields, expected 4"),
    ("x.csv", GOOD_CSV + "0.2,1.0,two,3.0\n", r"line 4: could not convert string to float"),
    ("x.csv", GOOD_CSV + "0.2,1.0,nan,3.0\n", r"`tau_m` has a non-finite value"),
    ("x.csv", "t,q[a],tau_m[a],tau_J[a]\n0,1,2,3\n", r"needs at least 2 samples to infer dt"),
    ("x.csv", "# {not json\n" + GOOD_CSV, r"malformed JSON header line"),
    ("x.csv", '# {"format": "jtfdi-log", "version": 9}\n' + GOOD_CSV, r"version 9 not supported"),
    ("x.csv", '# {"format": "other", "version": 1}\n' + GOOD_CSV, r"not a jtfdi-log file"),
    (
        "x.csv",
        '# {"format": "jtfdi-log", "version": 1, "robot": "r", "dt": 0.1}\n' + GOOD_CSV,
        r"header misses joint_names",
    ),
    (
        "x.csv",
        '# {"format": "jtfdi-log", "version": 1, "robot": "r", "dt": 0.1, "joint_names": ["z"]}\n' + GOOD_CSV,
        r"header joint_names \['z'\] differ from the columns \['a'\]",
    ),
    ("x.csv", "", r"no column header row"),
    ("x.npz", "not a zip", r"not a readable .npz file"),
    ("x.txt", GOOD_CSV, r"log file must end in .npz or .csv, got 'x.txt'"),
]


@pytest.mark.parametrize(("name", "text", "match"), BAD_FILES)
def test_load_log_rejects_malformed_files(tmp_path: Path, name: str, text: str, match: str) -> None:
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(jtfdi.LogError, match=match):
        load_log(path)


def test_load_log_rejects_bad_npz(tmp_path: Path) -> None:
    z = np.zeros((2, 1))
    np.savez(tmp_path / "a.npz", t=[0.0, 1.0], q=z, tau_m=z, tau_J=z)
    with pytest.raises(jtfdi.LogError, match=r"no `header` entry"):
        load_log(tmp_path / "a.npz")
    header = json.dumps({"format": "jtfdi-log", "version": 1, "robot": "r", "joint_names": ["j"], "dt": 1.0})
    np.savez(tmp_path / "b.npz", header=header, t=[0.0, 1.0], q=z, tau_m=z)
    with pytest.raises(jtfdi.LogError, match=r"missing arrays tau_J"):
        load_log(tmp_path / "b.npz")
    np.savez(tmp_path / "c.npz", header=header, t=[0.0, 1.0], q=z, tau_m=z, tau_J=z, extra=z)
    with pytest.raises(jtfdi.LogError, match=r"unknown arrays \['extra'\]"):
        load_log(tmp_path / "c.npz")
    np.savez(tmp_path / "d.npz", header=header, t=[0.0, 1.0], q=z, tau_m=z[:1], tau_J=z)
    with pytest.raises(jtfdi.LogError, match=r"d.npz: `tau_m` must have shape \(2, 1\)"):
        load_log(tmp_path / "d.npz")
    with pytest.raises(jtfdi.LogError, match=r"log file not found"):
        load_log(tmp_path / "missing.npz")


def test_save_rejects_bad_suffix_and_csv_unsafe_names(tmp_path: Path) -> None:
    z = np.zeros((1, 1))
    log = Log(t=[0.0], q=z, tau_m=z, tau_J=z, robot="r", joint_names=["a,b"], dt=1.0)
    with pytest.raises(jtfdi.LogError, match=r"joint names \['a,b'\] contain one of"):
        log.save(tmp_path / "x.csv")
    with pytest.raises(jtfdi.LogError, match=r"must end in .npz or .csv"):
        log.save(tmp_path / "x.json")
    assert_bitwise_equal(log, load_log(log.save(tmp_path / "x.npz")))


# ------------------------------------------------------------------ schema version 2
def test_measured_velocity_extra_columns_and_no_motor_torque_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    t = 0.005 * np.arange(20)
    z = rng.normal(size=(20, 2))
    log = Log(
        t=t,
        q=z,
        tau_m=None,
        tau_J=-z,
        qd=2 * z,
        robot="r",
        joint_names=("a", "b"),
        dt=0.005,
        extra={"label": (np.arange(20) % 3 == 0).astype(float), "tau_ext": 3 * z},
    )
    assert not log.has_tau_m and log.qd is not None
    for suffix in (".npz", ".csv"):
        back = load_log(log.save(tmp_path / f"r{suffix}"))
        assert logs_equal(log, back), suffix
        assert back.tau_m is None and sorted(back.extra) == ["label", "tau_ext"]
        np.testing.assert_array_equal(back.extra["tau_ext"], 3 * z)
        np.testing.assert_array_equal(back.qd, 2 * z)
    lines = (tmp_path / "r.csv").read_text().splitlines()
    assert lines[2].split(",") == [
        "t",
        "q[a]",
        "q[b]",
        "tau_J[a]",
        "tau_J[b]",
        "qd[a]",
        "qd[b]",
        "extra.label",
        "extra.tau_ext[a]",
        "extra.tau_ext[b]",
    ]


def test_version_1_files_still_read(tmp_path: Path) -> None:
    header = {"format": "jtfdi-log", "version": 1, "robot": "r", "joint_names": ["j"], "dt": 1.0}
    z = np.zeros((2, 1))
    np.savez(tmp_path / "v1.npz", header=json.dumps(header), t=[0.0, 1.0], q=z, tau_m=z, tau_J=z)
    assert load_log(tmp_path / "v1.npz").tau_m is not None
    np.savez(tmp_path / "v1b.npz", header=json.dumps(header), t=[0.0, 1.0], q=z, tau_J=z)
    with pytest.raises(jtfdi.LogError, match=r"missing arrays tau_m \(required in version 1\)"):
        load_log(tmp_path / "v1b.npz")


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        ({"a.b": np.zeros(3)}, r"`extra` names must be non-empty strings"),
        ({"": np.zeros(3)}, r"`extra` names must be non-empty strings"),
        ({"x": np.zeros(4)}, r"`extra\['x'\]` must have shape \(3,\) or \(3, 2\), got \(4,\)"),
        ({"x": ["a", "b", "c"]}, r"`extra\['x'\]` must be numeric"),
        ([1, 2], r"`extra` must be a mapping"),
    ],
)
def test_bad_extra_columns(extra: object, match: str) -> None:
    with pytest.raises(jtfdi.LogError, match=match):
        Log(**_base(extra=extra))


def test_truncated_npz_and_headers_of_wrong_types(robot, tmp_path: Path) -> None:
    good = noisy_log(robot("panda")).save(tmp_path / "good.npz")
    data = good.read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(jtfdi.LogError, match=r"cut.npz: not a readable .npz file"):
        load_log(tmp_path / "cut.npz")
    z = np.zeros((2, 1))
    for header, match in [
        ({"format": "jtfdi-log", "version": 2, "robot": 3, "joint_names": ["j"], "dt": 1.0}, r"`robot`"),
        (
            {"format": "jtfdi-log", "version": 2, "robot": "r", "joint_names": "j", "dt": 1.0},
            r"`joint_names`",
        ),
        ({"format": "jtfdi-log", "version": 2, "robot": "r", "joint_names": ["j"], "dt": "1"}, r"`dt`"),
        (
            {
                "format": "jtfdi-log",
                "version": 2,
                "robot": "r",
                "joint_names": ["j"],
                "dt": 1,
                "metadata": [],
            },
            "`metadata`",
        ),
    ]:
        np.savez(tmp_path / "h.npz", header=json.dumps(header), t=[0.0, 1.0], q=z, tau_J=z)
        with pytest.raises(jtfdi.LogError, match=match):
            load_log(tmp_path / "h.npz")
    np.savez(tmp_path / "n.npz", header=np.array([1, 2]), t=[0.0, 1.0], q=z, tau_J=z)
    with pytest.raises(jtfdi.LogError, match=r"malformed header \(expected a JSON string\)"):
        load_log(tmp_path / "n.npz")
    np.savez(
        tmp_path / "s.npz",
        header=json.dumps({**header, "metadata": {}}),
        t=[0.0, 1.0],
        q=np.array([["a"], ["b"]]),
        tau_J=z,
    )
    with pytest.raises(jtfdi.LogError, match=r"array `q` is not numeric"):
        load_log(tmp_path / "s.npz")


def test_save_is_atomic(robot, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A save that dies half way leaves the previous file intact and no temporary file."""
    log = noisy_log(robot("panda"))
    for suffix in (".npz", ".csv"):
        path = log.save(tmp_path / f"run{suffix}")
        before = path.read_bytes()
        real_repr = repr

        def boom(*args: object, **kwargs: object) -> None:
            raise KeyboardInterrupt

        with monkeypatch.context() as m:
            if suffix == ".npz":
                m.setattr(np, "savez", boom)
            else:
                m.setattr(Log, "_write_csv", lambda self, fh: (fh.write("t,q[a]\n0.0"), boom()))
            with pytest.raises(KeyboardInterrupt):
                log.save(path)
        assert path.read_bytes() == before
        assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []
        assert real_repr(1.0) == "1.0"


def test_save_into_missing_or_read_only_folder(
    robot, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import os

    log = noisy_log(robot("panda"))
    with pytest.raises(jtfdi.InputError, match=r"folder .*nodir does not exist"):
        log.save(tmp_path / "nodir" / "x.npz")
    ro = tmp_path / "ro"
    ro.mkdir()
    # The permission test of the check itself (root ignores mode bits, so they cannot be used here).
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if Path(p) == ro else real_access(p, mode))
    with pytest.raises(jtfdi.InputError, match=r"folder .*ro is not writable"):
        log.save(ro / "x.csv")
    (tmp_path / "d.npz").mkdir()
    with pytest.raises(jtfdi.InputError, match=r"d.npz is a folder"):
        log.save(tmp_path / "d.npz")


def test_unknown_log_format(tmp_path: Path) -> None:
    (tmp_path / "x.csv").write_text(GOOD_CSV)
    with pytest.raises(jtfdi.LogError, match=r"unknown log format 'ros3'; formats are jtfdi"):
        load_log(tmp_path / "x.csv", format="ros3")
    with pytest.raises(jtfdi.LogError, match=r"take no reader options"):
        load_log(tmp_path / "x.csv", topics=["/a"])
