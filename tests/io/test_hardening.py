"""Bad files give one-line errors, not tracebacks; logs in other units are refused or warned about."""

from __future__ import annotations

import gzip
import io
import json
import math
import os
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

import jtfdi
from jtfdi.detection.metadata import declared_options
from jtfdi.io.log import MAX_DEPTH
from jtfdi.io.rosbag import BagMapping, Source, load_mapping, mapping_from_dict, read_rosbag

FRANKA = Path(__file__).resolve().parents[1] / "data" / "franka" / "c3_head.csv.gz"
KINOVA = Path(__file__).resolve().parents[1] / "data" / "kinova" / "opti_traj_testing1.csv.gz"
DEEP = sys.getrecursionlimit() * 4


def _wrist_log(tmp_path: Path) -> Path:
    log = jtfdi.simulate(jtfdi.load("wrist3"), 0.05, 1e-3, seed=1)
    return log.save(tmp_path / "w.npz")


def test_deeply_nested_npz_header_is_a_log_error(tmp_path: Path) -> None:
    good = _wrist_log(tmp_path)
    with np.load(good) as data:
        arrays = {k: data[k] for k in data.files}
    header = json.loads(str(arrays["header"]))
    text = json.dumps(header)[:-1] + ', "deep": ' + "[" * DEEP + "]" * DEEP + "}"
    arrays["header"] = np.array(text)
    bad = tmp_path / "deep.npz"
    np.savez(bad, **arrays)
    with pytest.raises(jtfdi.LogError, match=r"malformed header: nested deeper than"):
        jtfdi.load_log(bad)
    # Nested within the recursion limit but past MAX_DEPTH: refused too (a copy would recurse).
    arrays["header"] = np.array(json.dumps(header)[:-1] + ', "deep": ' + "[" * 100 + "]" * 100 + "}")
    np.savez(bad, **arrays)
    with pytest.raises(jtfdi.LogError, match=f"nested deeper than {MAX_DEPTH} levels"):
        jtfdi.load_log(bad)


def test_deeply_nested_csv_header_is_a_log_error(tmp_path: Path) -> None:
    path = tmp_path / "deep.csv"
    path.write_text('# {"a": ' + "[" * DEEP + "]" * DEEP + "}\nt,q[j],tau_J[j]\n0,0,0\n0.001,0,0\n")
    with pytest.raises(jtfdi.LogError, match=r"malformed JSON header line: nested deeper than"):
        jtfdi.load_log(path)


def test_deeply_nested_mapping_is_a_log_error(tmp_path: Path) -> None:
    path = tmp_path / "deep.toml"
    path.write_text("x = " + "[" * DEEP + "]" * DEEP + "\n")
    with pytest.raises(jtfdi.LogError, match=r"mapping file .*deep.toml: nested deeper than"):
        load_mapping(path)


def test_an_npz_header_claiming_1e14_elements_is_refused_before_allocating(tmp_path: Path) -> None:
    good = _wrist_log(tmp_path)
    bad = tmp_path / "huge.npz"
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(bad, "w") as dst:
        for info in src.infolist():
            if info.filename == "q.npy":
                buf = io.BytesIO()
                np.lib.format.write_array_header_1_0(
                    buf, {"descr": "<f8", "fortran_order": False, "shape": (10**14, 3)}
                )
                dst.writestr("q.npy", buf.getvalue() + b"\0" * 64)
            else:
                dst.writestr(info, src.read(info))
    with pytest.raises(jtfdi.LogError, match=r"entry 'q' claims shape \(100000000000000, 3\)"):
        jtfdi.load_log(bad)


def test_simulating_more_than_memory_holds_is_refused_at_once() -> None:
    with pytest.raises(jtfdi.InputError, match=r"1e\+12 samples .* beyond this machine's"):
        jtfdi.simulate(jtfdi.load("wrist3"), 1e9, 1e-3)


@pytest.mark.parametrize(
    ("metadata", "match"),
    [
        (
            {"noise_bound": "lots"},
            r"metadata `noise_bound` must be a number or a list of numbers, got 'lots'",
        ),
        ({"noise_bound": [0.1, "x"]}, r"`noise_bound` must be a number or a list"),
        ({"noise": {"torque_bound": "big"}}, r"`torque_bound` must be a number"),
        ({"q_resolution": {"a": 1}}, r"`q_resolution` must be a number"),
    ],
)
def test_malformed_metadata_values_are_log_errors(metadata: dict, match: str) -> None:
    class Carrier:
        pass

    log = Carrier()
    log.metadata = metadata  # type: ignore[attr-defined]
    with pytest.raises(jtfdi.LogError, match=match):
        declared_options(log)


def test_a_bad_unwrap_in_a_mapping_is_a_log_error() -> None:
    table = {"signals": {"q": "/joint_states:position", "tau_J": "/joint_states:effort"}, "unwrap": 5}
    with pytest.raises(jtfdi.LogError, match=r"`unwrap` must be one of .* got 5"):
        mapping_from_dict(table)
    sources = {"q": Source("/js", "position"), "tau_J": Source("/js", "effort")}
    with pytest.raises(jtfdi.LogError, match=r"`unwrap`"):
        BagMapping(name="m", signals=sources, unwrap=5)  # type: ignore[arg-type]


def test_a_rename_of_two_joints_onto_one_is_refused() -> None:
    table = {
        "signals": {"q": "/joint_states:position", "tau_J": "/joint_states:effort"},
        "joints": {"rename": {"a": "joint1", "b": "joint1"}},
    }
    with pytest.raises(jtfdi.LogError, match=r"`rename` maps a, b onto the same name joint1"):
        mapping_from_dict(table)


def test_unknown_reader_options_are_log_errors() -> None:
    with pytest.raises(jtfdi.LogError, match=r"the franka reader takes the options repeats, robot; .*bogus"):
        jtfdi.load_log(FRANKA, format="franka", bogus=1)


def test_random_bytes_named_bag_and_a_fifo_are_log_errors(tmp_path: Path) -> None:
    pytest.importorskip("rosbags")
    rng = np.random.default_rng(21)
    for seed in range(5):
        path = tmp_path / f"junk{seed}.bag"
        path.write_bytes(b"#ROSBAG V2.0\n" + rng.bytes(2000) if seed % 2 else rng.bytes(4000))
        with pytest.raises(jtfdi.LogError, match=r"junk\d.bag"):
            read_rosbag(path)
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(jtfdi.LogError, match="FIFO"):
        read_rosbag(fifo)
    with pytest.raises(jtfdi.LogError, match="FIFO"):
        jtfdi.load_log(fifo)


def _franka_text(
    time_scale: float = 1.0, q_scale: float = 1.0, scales: dict[str, float] | None = None
) -> str:
    with gzip.open(FRANKA, "rt") as fh:
        lines = fh.read().splitlines()
    columns = lines[0].split(",")
    rows = np.array([[float(x) for x in line.split(",")] for line in lines[1:]])
    rows[:, columns.index("time")] *= time_scale
    for j in range(7):
        rows[:, columns.index(f"q{j}")] *= q_scale
        for base, k in (scales or {}).items():
            rows[:, columns.index(f"{base}{j}")] *= k
    return "\n".join([lines[0], *(",".join(repr(float(x)) for x in r) for r in rows)]) + "\n"


@pytest.mark.parametrize(
    ("time_scale", "q_scale", "match"),
    [
        (1e3, 1.0, r"`time` steps by .* s \(median\).*in milliseconds\?"),
        (1e9, 1.0, r"`time` steps by .*in nanoseconds\?"),
        (
            1.0,
            180.0 / math.pi,
            r"`q`: joint \d \(panda_joint\d\) reaches .* not radians; the angles fit the limits as degrees",
        ),
    ],
)
def test_franka_logs_in_other_units_are_refused(
    tmp_path: Path, time_scale: float, q_scale: float, match: str
) -> None:
    jtfdi.load_log(FRANKA, format="franka")  # the real excerpt passes the checks
    path = tmp_path / "other_units.csv"
    path.write_text(_franka_text(time_scale, q_scale))
    with pytest.raises(jtfdi.LogError, match=match):
        jtfdi.load_log(path, format="franka")


def test_a_kinova_time_in_seconds_is_refused(tmp_path: Path) -> None:
    with gzip.open(KINOVA, "rt") as fh:
        lines = fh.read().splitlines()
    out = [lines[0]]
    for line in lines[1:]:
        head, sep, rest = line.partition(",")
        out.append(f"{float(head) * 1e-3!r}{sep}{rest}")
    path = tmp_path / "seconds.csv"
    path.write_text("\n".join(out) + "\n")
    with pytest.raises(
        jtfdi.LogError, match=r"`Time` steps by 0\.001 \(median\): a sample counter steps by 1; in seconds\?"
    ):
        jtfdi.load_log(path, format="kinova")


@pytest.mark.parametrize(
    ("base", "scale", "match"),
    [
        ("dq", 180.0 / math.pi * 50, r"`dq`: joint \d \(panda_joint\d\) reaches .* rad/s, .* x its limit"),
        ("tau_J", 1000.0, r"`tau_J`: joint \d \(panda_joint\d\) reaches .* N m, .* x its limit"),
    ],
)
def test_franka_rates_and_torques_far_beyond_the_limits_warn(
    tmp_path: Path, base: str, scale: float, match: str
) -> None:
    path = tmp_path / "units.csv"
    path.write_text(_franka_text(scales={base: scale}))
    with pytest.warns(jtfdi.ModelWarning, match=match):
        jtfdi.load_log(path, format="franka")
