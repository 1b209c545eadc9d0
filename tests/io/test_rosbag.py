"""ROS bags read into logs: bags written with rosbags' own writer, read back and compared."""

from __future__ import annotations

import sqlite3
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import jtfdi
from jtfdi.io.rosbag import (
    DEFAULT_MAPPING,
    BagImport,
    bag_import,
    load_mapping,
    mapping_from_dict,
    read_rosbag,
    shipped_mappings,
)

pytest.importorskip("rosbags")

from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

JS = "sensor_msgs/msg/JointState"
F64 = "std_msgs/msg/Float64MultiArray"
KINDS = ("mcap", "sqlite3", "ros1")
T0 = 1_700_000_000_000_000_000  # a stamp of 2023 [ns]
MS = 1_000_000
WRIST = ("joint1", "joint2", "joint3")


def js(t: int, names: Sequence[str], position=(), velocity=(), effort=(), recv: int | None = None) -> dict:
    """One JointState message: header stamp `t` [ns], received at `recv` (default t + 0.5 ms)."""
    return {
        "t": int(t),
        "recv": int(t + MS // 2 if recv is None else recv),
        "name": list(names),
        "position": position,
        "velocity": velocity,
        "effort": effort,
    }


def write_bag(
    path: Path, kind: str, topics: dict[str, Any], typestore: Any = None, compression: str | None = None
) -> Path:
    """Write a bag with rosbags' writer: `{topic: [js(...), ...]}`, `{topic: (F64, [(recv, data)])}`,
    or `{topic: (msgtype, [(recv, message)])}` with prebuilt messages; `[]` is an empty JointState topic.
    `compression`: a ROS 2 CompressionMode name (zstd).
    """
    ros1 = kind == "ros1"
    ts = typestore or get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if ros1:
        writer: Any = Writer1(path)
    else:
        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=plugin)
        if compression:
            writer.set_compression(getattr(CompressionMode, compression), CompressionFormat.ZSTD)
    f64 = lambda v: np.asarray(v, dtype=np.float64)  # noqa: E731
    events = []
    with writer:
        for topic, spec in topics.items():
            msgtype, msgs = (JS, spec) if isinstance(spec, list) else spec
            conn = writer.add_connection(topic, msgtype, typestore=ts)
            for seq, m in enumerate(msgs):
                if msgtype == JS:
                    stamp = ts.types["builtin_interfaces/msg/Time"](
                        sec=m["t"] // 10**9, nanosec=m["t"] % 10**9
                    )
                    header = ts.types["std_msgs/msg/Header"]
                    h = (
                        header(seq=seq, stamp=stamp, frame_id="")
                        if ros1
                        else header(stamp=stamp, frame_id="")
                    )
                    msg = ts.types[JS](
                        header=h,
                        name=m["name"],
                        position=f64(m["position"]),
                        velocity=f64(m["velocity"]),
                        effort=f64(m["effort"]),
                    )
                    events.append((m["recv"], topic, seq, conn, msgtype, msg))
                elif msgtype == F64:
                    layout = ts.types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
                    msg = ts.types[F64](layout=layout, data=f64(m[1]))
                    events.append((int(m[0]), topic, seq, conn, msgtype, msg))
                else:
                    events.append((int(m[0]), topic, seq, conn, msgtype, m[1]))
        events.sort(key=lambda e: (e[0], e[1], e[2]))  # a recorder writes in receive order
        for recv, _topic, _seq, conn, msgtype, msg in events:
            raw = ts.serialize_ros1(msg, msgtype) if ros1 else ts.serialize_cdr(msg, msgtype)
            writer.write(conn, recv, raw)
    return path


def bag_path(tmp_path: Path, kind: str, name: str = "run") -> Path:
    return tmp_path / (f"{name}.bag" if kind == "ros1" else name)


def series(n: int, names: Sequence[str], seed: int, dt_ns: int = MS, t0: int = T0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "t": t0 + dt_ns * np.arange(n, dtype=np.int64),
        "position": rng.normal(size=(n, len(names))),
        "velocity": rng.normal(size=(n, len(names))),
        "effort": rng.normal(size=(n, len(names))),
    }


def messages(s: dict[str, np.ndarray], names: Sequence[str], fields=("position", "velocity", "effort")):
    return [js(int(s["t"][k]), names, **{f: s[f][k] for f in fields}) for k in range(len(s["t"]))]


def expected_t(stamps: np.ndarray) -> np.ndarray:
    return np.array([(int(s) - int(stamps[0])) / 1e9 for s in stamps])


@pytest.fixture(scope="module")
def wrist() -> jtfdi.Robot:
    return jtfdi.load("wrist3")


# ------------------------------------------------------------------ round trips
@pytest.mark.parametrize("kind", KINDS)
def test_every_storage_reads_back_the_arrays_written(tmp_path: Path, kind: str) -> None:
    state = series(40, WRIST, seed=1)
    motor = series(40, WRIST[::-1], seed=2)  # the same stamps, joints in another order
    path = write_bag(
        bag_path(tmp_path, kind),
        kind,
        {"/joint_states": messages(state, WRIST), "/motor": messages(motor, WRIST[::-1], ("effort",))},
    )
    topics = {"q": "/joint_states:position", "qd": "/joint_states:velocity", "tau_J": "/joint_states:effort"}
    log = jtfdi.load_log(path, format="rosbag", topics={**topics, "tau_m": "/motor:effort"})
    assert log.joint_names == WRIST and log.robot == ""
    assert np.array_equal(log.q, state["position"]) and np.array_equal(log.qd, state["velocity"])
    assert np.array_equal(log.tau_J, state["effort"])
    assert np.array_equal(log.tau_m, motor["effort"][:, ::-1])  # matched by name, not by column
    assert np.array_equal(log.t, expected_t(state["t"]))
    assert log.dt == 1e-3  # the median step of the integer stamps
    report = bag_import(log)
    assert report.storage == kind and report.samples == 40 and report.t0_ns == T0
    assert report.absent == () and report.cut_start == 0 and report.gaps == 0
    motor_report = next(t for t in report.topics if t.topic == "/motor")
    assert (motor_report.held, motor_report.unused, motor_report.before_first) == (0, 0, 0)


def test_default_mapping_reads_joint_states_as_q_and_tau_J_and_says_there_is_no_tau_m(
    tmp_path: Path,
) -> None:
    state = series(10, WRIST, seed=3)
    path = write_bag(tmp_path / "run", "mcap", {"/joint_states": messages(state, WRIST)})
    log = jtfdi.load_log(path, format="rosbag")
    assert np.array_equal(log.q, state["position"]) and np.array_equal(log.tau_J, state["effort"])
    assert log.tau_m is None and log.qd is None and not log.has_tau_m
    report = bag_import(log)
    assert report.mapping == DEFAULT_MAPPING.name == "default" and report.absent == ("tau_m", "qd")
    assert report.signals == {"q": "/joint_states:position", "tau_J": "/joint_states:effort"}
    assert any(n.startswith("no tau_m") for n in report.notes)
    assert log.metadata["source"] == "rosbag" and log.metadata["import"]["absent"] == ["tau_m", "qd"]
    # The report survives a save as jtfdi's own log.
    saved = jtfdi.load_log(log.save(tmp_path / "run.npz"))
    assert bag_import(saved) == report == BagImport.from_dict(report.as_dict())
    with pytest.raises(jtfdi.LogError, match="not read from a ROS bag"):
        bag_import(jtfdi.simulate(jtfdi.load("wrist3"), 0.01, 1e-3))


@pytest.mark.parametrize("mode", ["STORAGE", "FILE", "MESSAGE"])
def test_compressed_mcap_bags(tmp_path: Path, mode: str) -> None:
    state = series(12, WRIST, seed=31)
    path = write_bag(tmp_path / "run", "mcap", {"/joint_states": messages(state, WRIST)}, compression=mode)
    log = read_rosbag(path)
    assert np.array_equal(log.q, state["position"]) and bag_import(log).storage == "mcap"


def test_a_bag_file_without_its_folder_reads_too(tmp_path: Path) -> None:
    state = series(5, WRIST, seed=4)
    folder = write_bag(tmp_path / "run", "mcap", {"/joint_states": messages(state, WRIST)})
    (mcap,) = folder.glob("*.mcap")
    log = read_rosbag(mcap)
    assert np.array_equal(log.q, state["position"]) and bag_import(log).storage == "mcap"


# ------------------------------------------------------------------ the topics of a bag
def test_two_joint_state_topics_need_a_mapping(tmp_path: Path) -> None:
    arm = tuple(f"fr3_joint{i}" for i in range(1, 8))
    fast = series(30, arm, seed=5)  # franka/joint_states at 1 kHz
    slow = series(3, (*arm, "fr3_finger_joint1"), seed=6, dt_ns=10 * MS)  # merged /joint_states
    path = write_bag(
        tmp_path / "run",
        "mcap",
        {
            "/franka/joint_states": messages(fast, arm),
            "/joint_states": messages(slow, (*arm, "fr3_finger_joint1")),
        },
    )
    with pytest.raises(
        jtfdi.LogError,
        match=r"2 JointState topics \(/franka/joint_states \(30 messages\), "
        r"/joint_states \(3 messages\)\)",
    ):
        read_rosbag(path)
    log = read_rosbag(path, mapping="franka_ros2")
    assert log.joint_names == arm and np.array_equal(log.q, fast["position"])
    assert np.array_equal(log.qd, fast["velocity"]) and np.array_equal(log.tau_J, fast["effort"])
    assert log.tau_m is None and bag_import(log).mapping == "franka_ros2"
    # topics= picks one as well, and may take the slow one on purpose.
    log = read_rosbag(path, topics={"q": "/joint_states", "tau_J": "/joint_states"})
    assert log.joint_names == (*arm, "fr3_finger_joint1") and len(log) == 3


def test_missing_joints_are_an_error_naming_them(tmp_path: Path, wrist: jtfdi.Robot) -> None:
    state = series(5, WRIST[:2], seed=7)
    path = write_bag(tmp_path / "run", "mcap", {"/joint_states": messages(state, WRIST[:2])})
    with pytest.raises(
        jtfdi.LogError, match=r"lacks joints joint3 of robot 'wrist3'; it names joint1, joint2"
    ):
        read_rosbag(path, robot=wrist)


def test_extra_joints_are_dropped_and_reported_and_order_follows_the_robot(
    tmp_path: Path, wrist: jtfdi.Robot
) -> None:
    names = ("finger", "joint3", "joint1", "joint2")
    state = series(6, names, seed=8)
    path = write_bag(tmp_path / "run", "sqlite3", {"/joint_states": messages(state, names)})
    log = read_rosbag(path, robot=wrist)
    assert log.joint_names == WRIST and log.robot == "wrist3"
    assert np.array_equal(log.q, state["position"][:, [2, 3, 1]])
    (topic,) = bag_import(log).topics
    assert topic.dropped_joints == ("finger",)
    assert any("dropped joints finger" in n for n in bag_import(log).notes)
    by_name = read_rosbag(path, robot="wrist3")
    assert np.array_equal(by_name.q, log.q)


def test_rename_matches_bag_names_to_the_robot(tmp_path: Path, wrist: jtfdi.Robot) -> None:
    names = ("a", "b", "c")
    state = series(4, names, seed=9)
    path = write_bag(tmp_path / "run", "mcap", {"/joint_states": messages(state, names)})
    table = {
        "signals": {"q": {"topic": "/joint_states", "field": "position"}, "tau_J": "/joint_states:effort"},
        "joints": {"rename": {"a": "joint1", "b": "joint2", "c": "joint3"}},
    }
    log = read_rosbag(path, mapping=table, robot=wrist)
    assert log.joint_names == WRIST and np.array_equal(log.tau_J, state["effort"])


def test_out_of_order_stamps_are_sorted_and_reported(tmp_path: Path) -> None:
    state = series(10, WRIST, seed=10)
    msgs = messages(state, WRIST)
    # Messages 3 and 4, and 7 and 8, arrive in order but are stamped the other way round.
    for a, b in ((3, 4), (7, 8)):
        msgs[a]["t"], msgs[b]["t"] = msgs[b]["t"], msgs[a]["t"]
    path = write_bag(tmp_path / "run.bag", "ros1", {"/joint_states": msgs})
    log = read_rosbag(path)
    order = [0, 1, 2, 4, 3, 5, 6, 8, 7, 9]
    assert np.array_equal(log.q, state["position"][order])
    assert np.array_equal(log.t, expected_t(state["t"]))
    (topic,) = bag_import(log).topics
    assert topic.out_of_order == 2 and topic.duplicates == 0
    assert any("2 messages out of order, sorted by stamp" in n for n in bag_import(log).notes)


def test_duplicated_stamps_keep_the_last_message(tmp_path: Path) -> None:
    state = series(6, WRIST, seed=11)
    msgs = messages(state, WRIST)
    msgs[3]["t"] = msgs[2]["t"]  # message 3 repeats the stamp of message 2, received after it
    path = write_bag(tmp_path / "run", "sqlite3", {"/joint_states": msgs})
    log = read_rosbag(path)
    assert len(log) == 5 and np.array_equal(log.q, state["position"][[0, 1, 3, 4, 5]])
    (topic,) = bag_import(log).topics
    assert topic.duplicates == 1 and topic.out_of_order == 0
    # A gap is left where message 3's own stamp was.
    assert bag_import(log).gaps == 1 and bag_import(log).max_step_s == pytest.approx(2e-3)


def test_an_empty_topic_is_an_error(tmp_path: Path) -> None:
    state = series(5, WRIST, seed=12)
    path = write_bag(tmp_path / "run", "mcap", {"/joint_states": messages(state, WRIST), "/motor": []})
    with pytest.raises(
        jtfdi.LogError, match=r"topic /motor \(for tau_m, sensor_msgs/msg/JointState\) has no messages"
    ):
        read_rosbag(path, topics={"tau_m": "/motor:effort"})


def test_a_missing_topic_lists_the_bag_topics(tmp_path: Path) -> None:
    state = series(5, WRIST, seed=13)
    path = write_bag(tmp_path / "run.bag", "ros1", {"/arm/joint_states": messages(state, WRIST)})
    with pytest.raises(
        jtfdi.LogError,
        match=r"topic /joint_states \(for q\) is not in the bag \(the default mapping reads /joint_states\); "
        r"its topics are /arm/joint_states \(sensor_msgs/msg/JointState, 5 messages\)",
    ):
        read_rosbag(path)


def test_a_topic_of_another_type_says_which_fields_it_has(tmp_path: Path) -> None:
    state = series(5, WRIST, seed=14)
    cmd = [(int(t), np.ones(3)) for t in state["t"]]
    path = write_bag(tmp_path / "run", "mcap", {"/joint_states": messages(state, WRIST), "/cmd": (F64, cmd)})
    with pytest.raises(
        jtfdi.LogError,
        match=r"topic /cmd \(std_msgs/msg/Float64MultiArray\) has no field `effort`: .* layout, data",
    ):
        read_rosbag(path, topics={"tau_m": "/cmd"})
    with pytest.raises(
        jtfdi.LogError, match=r"`layout` is a message, not numbers; its fields are dim, data_offset"
    ):
        read_rosbag(path, topics={"tau_m": "/cmd:layout"})
    with pytest.raises(jtfdi.LogError, match=r"has no field `stamp`: .* header, name, position"):
        read_rosbag(path, topics={"tau_m": "/joint_states:stamp"})


def test_a_float_array_topic_is_held_by_receive_time_in_the_log_joint_order(
    tmp_path: Path, wrist: jtfdi.Robot
) -> None:
    names = ("joint3", "joint1", "joint2")
    state = series(8, names, seed=15)
    cmd = np.random.default_rng(16).normal(size=(8, 3))
    path = write_bag(
        tmp_path / "run",
        "mcap",
        {
            "/joint_states": messages(state, names),
            "/cmd": (F64, [(int(t), c) for t, c in zip(state["t"], cmd, strict=True)]),
        },
    )
    log = read_rosbag(path, topics={"tau_m": "/cmd:data"}, robot=wrist)
    assert np.array_equal(log.tau_m, cmd)  # names no joints: one value per joint of the log, in its order
    assert np.array_equal(log.q, state["position"][:, [1, 2, 0]])
    report = bag_import(log)
    assert next(t for t in report.topics if t.topic == "/cmd").clock == "receive"
    assert any("/cmd: std_msgs/msg/Float64MultiArray has no header" in n for n in report.notes)
    # With the order of its values given, they are matched by name.
    log = read_rosbag(path, topics={"tau_m": "/cmd:data"}, robot=wrist, joint_names=names)
    assert np.array_equal(log.tau_m, cmd[:, [1, 2, 0]])
    with pytest.raises(jtfdi.LogError, match=r"names no joints and has 3 values; it must have one per joint"):
        read_rosbag(path, topics={"tau_m": "/cmd:data"}, joint_names=("joint1", "joint2"))


# ------------------------------------------------------------------ alignment
def test_other_topics_are_held_onto_the_state_stamps(tmp_path: Path) -> None:
    state = series(20, WRIST, seed=17)  # 1 kHz from T0
    motor = series(5, WRIST, seed=18, dt_ns=4 * MS, t0=T0 + 2 * MS + MS // 2)  # 250 Hz, from T0 + 2.5 ms
    path = write_bag(
        tmp_path / "run",
        "sqlite3",
        {"/joint_states": messages(state, WRIST), "/motor": messages(motor, WRIST, ("effort",))},
    )
    log = read_rosbag(path, topics={"tau_m": "/motor"})
    # Independently: sample k keeps the last motor message stamped at or before it.
    rows, kept = [], []
    for k, t in enumerate(state["t"]):
        before = [i for i, s in enumerate(motor["t"]) if s <= t]
        if before:
            kept.append(k)
            rows.append(motor["effort"][before[-1]])
    assert kept[0] == 3  # samples 0, 1, 2 come before the first motor message: cut
    assert np.array_equal(log.tau_m, np.array(rows)) and np.array_equal(log.q, state["position"][kept])
    assert np.array_equal(log.t, expected_t(state["t"][kept]))
    report = bag_import(log)
    assert report.cut_start == 3 and report.samples == 17 and report.t0_ns == int(state["t"][3])
    motor_report = next(t for t in report.topics if t.topic == "/motor")
    assert motor_report.before_first == 3 and motor_report.held == 17 and motor_report.unused == 0
    assert motor_report.max_age_s == pytest.approx(3.5e-3)
    assert any("/motor: no message before sample 3 of /joint_states; cut" in n for n in report.notes)


def test_an_extra_column_starting_late_is_nan_not_cut(tmp_path: Path) -> None:
    state = series(6, WRIST, seed=19)
    ext = series(2, WRIST, seed=20, t0=int(state["t"][4]))
    path = write_bag(
        tmp_path / "run",
        "mcap",
        {"/joint_states": messages(state, WRIST), "/ext": messages(ext, WRIST, ("effort",))},
    )
    log = read_rosbag(path, topics={"extra.tau_ext": "/ext:effort"})
    assert len(log) == 6 and np.isnan(log.extra["tau_ext"][:4]).all()
    assert np.array_equal(log.extra["tau_ext"][4:], ext["effort"])


def test_receive_time_and_unstamped_messages(tmp_path: Path) -> None:
    state = series(5, WRIST, seed=21)
    msgs = messages(state, WRIST)
    for k, m in enumerate(msgs):
        m["recv"], m["t"] = T0 + 7 * k * MS, 0  # the publisher leaves header.stamp at zero
    path = write_bag(tmp_path / "run", "mcap", {"/joint_states": msgs})
    with pytest.raises(jtfdi.LogError, match=r"every header stamp of /joint_states is 0 .* stamp='receive'"):
        read_rosbag(path)
    log = read_rosbag(path, stamp="receive")
    assert np.array_equal(log.t, expected_t(T0 + 7 * MS * np.arange(5)))
    assert log.dt == 7e-3


def test_non_finite_values_of_a_joint_of_the_log_are_an_error(tmp_path: Path, wrist: jtfdi.Robot) -> None:
    names = (*WRIST, "gripper")
    state = series(4, names, seed=22)
    state["effort"][:, 3] = np.nan  # a gripper without effort: dropped, harmless
    path = write_bag(tmp_path / "run", "mcap", {"/joint_states": messages(state, names)})
    assert np.array_equal(read_rosbag(path, robot=wrist).tau_J, state["effort"][:, :3])
    state["effort"][2, 1] = np.inf
    path = write_bag(tmp_path / "bad", "mcap", {"/joint_states": messages(state, names)})
    with pytest.raises(
        jtfdi.LogError, match=r"/joint_states:effort \(for tau_J\) has a non-finite value for joint joint2"
    ):
        read_rosbag(path, robot=wrist)


def test_an_unfilled_field_is_an_error(tmp_path: Path) -> None:
    state = series(3, WRIST, seed=23)
    path = write_bag(tmp_path / "run", "mcap", {"/joint_states": messages(state, WRIST, ("position",))})
    with pytest.raises(
        jtfdi.LogError, match=r"`effort` has 0 values for 3 joint names \(the publisher does not fill it\)"
    ):
        read_rosbag(path)


# ------------------------------------------------------------------ mappings
def test_shipped_mappings_load_and_say_what_is_documented() -> None:
    shipped = shipped_mappings()
    assert {"franka_ros2", "ros2_kortex"} <= set(shipped)
    franka = load_mapping("franka_ros2")
    assert str(franka.signals["q"]) == "/franka/joint_states:position"
    assert str(franka.signals["tau_J"]) == "/franka/joint_states:effort" and "tau_m" not in franka.signals
    kortex = load_mapping("ros2_kortex")
    assert str(kortex.signals["tau_J"]) == "/joint_states:effort" and kortex.unwrap == "continuous"
    for path in shipped.values():
        text = path.read_text()
        assert "documented" in text.lower() and "assumed" in text.lower(), path.name
        assert load_mapping(path) == load_mapping(path.stem)


def test_kortex_positions_wrapped_to_pi_are_unwrapped_on_continuous_joints(tmp_path: Path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        kinova = jtfdi.load("kinova")  # joints 1, 4 and 6 are continuous
    names = kinova.joint_names
    n = 200
    q = np.zeros((n, len(names)))
    q[:, 0] = np.linspace(3.0, 3.5, n)  # continuous, crosses pi
    q[:, 1] = np.linspace(-1.0, 1.0, n)
    wrapped = (q + np.pi) % (2 * np.pi) - np.pi
    state = {"t": T0 + MS * np.arange(n), "position": wrapped, "velocity": np.zeros_like(q), "effort": q * 2}
    path = write_bag(tmp_path / "run", "mcap", {"/joint_states": messages(state, names)})
    log = read_rosbag(path, mapping="ros2_kortex", robot=kinova)
    assert np.allclose(log.q, q, rtol=0, atol=1e-12) and np.array_equal(log.tau_J, q * 2)
    assert bag_import(log).unwrapped == {names[0]: 1}
    assert np.array_equal(read_rosbag(path, mapping="ros2_kortex", robot=kinova, unwrap=False).q, wrapped)
    assert bag_import(read_rosbag(path, mapping="ros2_kortex", unwrap=[names[0]])).unwrapped == {names[0]: 1}


def test_a_mapping_file_written_once_per_robot(tmp_path: Path, wrist: jtfdi.Robot) -> None:
    state = series(5, WRIST, seed=24)
    motor = series(5, WRIST, seed=25)
    path = write_bag(
        tmp_path / "run",
        "mcap",
        {"/arm/state": messages(state, WRIST), "/arm/motor": messages(motor, WRIST, ("effort",))},
    )
    (tmp_path / "arm.toml").write_text(
        'name = "my arm"\nstate_topic = "/arm/state"\n'
        "[signals]\n"
        'q = { topic = "/arm/state", field = "position" }\n'
        'tau_J = { topic = "/arm/state" }\n'
        'tau_m = "/arm/motor:effort"\n'
        "[extra]\n"
        'speed = { topic = "/arm/state", field = "velocity" }\n'
    )
    log = read_rosbag(path, mapping=tmp_path / "arm.toml", robot=wrist)
    assert np.array_equal(log.tau_m, motor["effort"]) and np.array_equal(
        log.extra["speed"], state["velocity"]
    )
    assert bag_import(log).mapping == "my arm" and bag_import(log).state_topic == "/arm/state"
    log = read_rosbag(path, mapping=tmp_path / "arm.toml", topics={"tau_m": None, "qd": "/arm/state"})
    assert log.tau_m is None and np.array_equal(log.qd, state["velocity"])


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"signals": {"q": "/js"}, "sigals": {}}, r"unknown keys \['sigals'\]"),
        ({"signals": {"q": "/js:position"}}, r"no source for tau_J \(required\)"),
        ({"signals": {"q": "/js", "tau_J": "/js", "tau": "/js"}}, r"unknown signals \['tau'\]"),
        ({"signals": {"q": "js", "tau_J": "/js"}}, r"topic of `q` must be a name like '/joint_states'"),
        ({"signals": {"q": "/js:pos-ition", "tau_J": "/js"}}, r"field of `q` must be a message field"),
        ({"signals": {"q": {"topic": "/js", "fld": "x"}, "tau_J": "/js"}}, r"signals.q must be \{topic"),
        (
            {"signals": {"q": "/js", "tau_J": "/js"}, "extra": {"x": "/js"}},
            r"source of `extra.x` needs a field",
        ),
        ({"signals": {"q": "/js", "tau_J": "/js"}, "unwrap": "some"}, r"`unwrap` must be one of"),
        (
            {"signals": {"q": "/js", "tau_J": "/js"}, "stamp": "sent"},
            r"`stamp` must be one of header, receive",
        ),
        ({"signals": {"q": "/js", "tau_J": "/js"}, "state_topic": "/x"}, r"`state_topic` '/x' is none of"),
        (
            {"signals": {"q": "/js", "tau_J": "/js"}, "joints": {"order": []}},
            r"\[joints\] takes names, rename",
        ),
    ],
)
def test_bad_mappings_are_refused(table: dict, message: str) -> None:
    with pytest.raises(jtfdi.LogError, match=message):
        mapping_from_dict(table)


def test_bad_arguments_are_refused(tmp_path: Path) -> None:
    state = series(3, WRIST, seed=26)
    path = write_bag(tmp_path / "run", "mcap", {"/joint_states": messages(state, WRIST)})
    with pytest.raises(
        jtfdi.LogError, match=r"mapping 'franka' is neither a file nor a shipped mapping; shipped"
    ):
        read_rosbag(path, mapping="franka")
    with pytest.raises(jtfdi.LogError, match=r"`topics` key 'tau' is not a signal"):
        read_rosbag(path, topics={"tau": "/joint_states"})
    with pytest.raises(jtfdi.LogError, match=r"`state_topic` '/other' is none of the mapped topics"):
        read_rosbag(path, state_topic="/other")
    with pytest.raises(jtfdi.LogError, match=r"`unwrap` names joints \['joint9'\]"):
        read_rosbag(path, unwrap=["joint9"])
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(jtfdi.LogError, match=r"not a ROS bag \(expected a .bag, .mcap or .db3 file"):
        read_rosbag(tmp_path / "notes.txt")
    (tmp_path / "empty").mkdir()
    with pytest.raises(
        jtfdi.LogError, match=r"a folder without metadata.yaml, .mcap or .db3 files is not a ROS 2 bag"
    ):
        jtfdi.load_log(tmp_path / "empty", format="rosbag")
    (tmp_path / "broken.mcap").write_bytes(b"not an mcap file")
    with pytest.raises(jtfdi.LogError, match=r"broken.mcap: cannot read the bag"):
        read_rosbag(tmp_path / "broken.mcap")
    assert "rosbag" in jtfdi.io.log_formats()


def test_missing_rosbags_says_how_to_install_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    state = series(3, WRIST, seed=27)
    path = write_bag(tmp_path / "run", "mcap", {"/joint_states": messages(state, WRIST)})
    monkeypatch.setitem(sys.modules, "rosbags", None)
    with pytest.raises(jtfdi.LogError, match=r'needs the rosbags package: pip install "jtfdi\[ros\]"'):
        read_rosbag(path)


# ------------------------------------------------------------------ nested and custom messages
#: A made-up robot-state message (not franka_msgs' text): a header, a nested JointState and arrays.
DEMO = """std_msgs/Header header
sensor_msgs/JointState measured
float64[3] tau_cmd
uint8 mode
"""


def demo_store() -> Any:
    ts = get_typestore(Stores.ROS2_HUMBLE)
    ts.register(get_types_from_msg(DEMO, "demo_msgs/msg/RobotState"))
    return ts


def demo_bag(path: Path, kind: str, state: dict, cmd: np.ndarray) -> Path:
    ts = demo_store()
    msgs = []
    for k, t in enumerate(state["t"]):
        stamp = ts.types["builtin_interfaces/msg/Time"](sec=int(t) // 10**9, nanosec=int(t) % 10**9)
        header = ts.types["std_msgs/msg/Header"](stamp=stamp, frame_id="")
        inner = ts.types[JS](
            header=header,
            name=list(WRIST),
            position=state["position"][k],
            velocity=np.array([], dtype=np.float64),
            effort=state["effort"][k],
        )
        msg = ts.types["demo_msgs/msg/RobotState"](header=header, measured=inner, tau_cmd=cmd[k], mode=k % 3)
        msgs.append((int(t), msg))
    return write_bag(path, kind, {"/robot_state": ("demo_msgs/msg/RobotState", msgs)}, typestore=ts)


def test_fields_of_nested_messages(tmp_path: Path) -> None:
    state = series(6, WRIST, seed=28)
    cmd = np.random.default_rng(29).normal(size=(6, 3))
    path = demo_bag(tmp_path / "run", "mcap", state, cmd)  # rosbags embeds the definitions
    topics = {
        "q": "/robot_state:measured.position",
        "tau_J": "/robot_state:measured.effort",
        "tau_m": "/robot_state:tau_cmd",
        "extra.mode": "/robot_state:mode",
    }
    log = read_rosbag(path, topics=topics)
    assert log.joint_names == WRIST and np.array_equal(log.q, state["position"])
    assert np.array_equal(log.tau_J, state["effort"]) and np.array_equal(log.tau_m, cmd)
    assert np.array_equal(log.extra["mode"], np.arange(6) % 3)
    with pytest.raises(jtfdi.LogError, match=r"`mode` \(for tau_m\) is one number, not one per joint"):
        read_rosbag(path, topics={**topics, "tau_m": "/robot_state:mode"})


def test_bags_without_type_definitions_take_msg_definitions(tmp_path: Path) -> None:
    state = series(4, WRIST, seed=30)
    cmd = np.zeros((4, 3))
    path = demo_bag(tmp_path / "run", "sqlite3", state, cmd)
    (db,) = path.glob("*.db3")
    with sqlite3.connect(db) as con:  # as a ROS 2 Humble recorder writes them: no definitions
        con.execute("DELETE FROM message_definitions")
    topics = {"q": "/robot_state:measured.position", "tau_J": "/robot_state:measured.effort"}
    with pytest.raises(
        jtfdi.LogError,
        match=r"no definition of 'demo_msgs/msg/RobotState' \(topic /robot_state\); pass msg_definitions=",
    ):
        read_rosbag(path, topics=topics)
    (tmp_path / "RobotState.msg").write_text(DEMO)
    log = read_rosbag(
        path, topics=topics, msg_definitions={"demo_msgs/msg/RobotState": tmp_path / "RobotState.msg"}
    )
    assert np.array_equal(log.q, state["position"])


# ------------------------------------------------------------------ a diagnosis from a bag
def test_a_diagnosis_from_a_bag_equals_that_of_the_original_log(tmp_path: Path, wrist: jtfdi.Robot) -> None:
    log = jtfdi.simulate(wrist, 1.0, 1e-3, faults=[jtfdi.StepFault(0, 1e-2, 0.5)])
    stamps = T0 + np.round(log.t * 1e9).astype(np.int64)
    state = [js(int(t), WRIST, q, (), tau) for t, q, tau in zip(stamps, log.q, log.tau_J, strict=True)]
    cmd = [(int(t), u) for t, u in zip(stamps, log.tau_m, strict=True)]  # received at its stamp
    path = write_bag(tmp_path / "run", "mcap", {"/joint_states": state, "/cmd": (F64, cmd)})
    read = read_rosbag(path, topics={"tau_m": "/cmd:data"}, robot=wrist)
    assert np.array_equal(read.q, log.q) and np.array_equal(read.tau_m, log.tau_m)
    assert np.array_equal(read.tau_J, log.tau_J)
    assert np.allclose(read.t, log.t, rtol=0, atol=1e-15)
    ours, theirs = jtfdi.diagnose(wrist, read), jtfdi.diagnose(wrist, log)
    assert ours.events and [(e.joint, e.t) for e in ours.events] == [(e.joint, e.t) for e in theirs.events]
    for a, b in zip(ours.events, theirs.events, strict=True):
        assert a.amplitude == pytest.approx(b.amplitude, rel=1e-9)


def test_a_joint_named_twice_in_a_message_is_an_error(tmp_path: Path, wrist: jtfdi.Robot) -> None:
    names = ("joint1", "joint2", "joint2", "joint3")
    state = series(4, names, seed=11)
    path = write_bag(tmp_path / "run", "mcap", {"/joint_states": messages(state, names)})
    with pytest.raises(jtfdi.LogError, match=r"names joint joint2 more than once: which value"):
        read_rosbag(path, robot=wrist)
    # Twice after the mapping's rename: a bag name renamed onto a name the message also has.
    names = ("a", "joint1", "joint2", "joint3")
    state = series(4, names, seed=12)
    path = write_bag(tmp_path / "run2", "mcap", {"/joint_states": messages(state, names)})
    table = {
        "signals": {"q": "/joint_states:position", "tau_J": "/joint_states:effort"},
        "joints": {"rename": {"a": "joint1"}},
    }
    with pytest.raises(
        jtfdi.LogError, match=r"joint1 more than once after the mapping's rename \(a -> joint1\)"
    ):
        read_rosbag(path, mapping=table, robot=wrist)
