"""Reader of ROS bags (ROS 2 MCAP and SQLite3, ROS 1): joint-state topics to a `Log`.

`load_log(path, format="rosbag", ...)` calls `read_rosbag`. Which topic and
field is which signal (`BagMapping`, mapping files in TOML), how joints are
matched and how topics are aligned on time are in docs/LOG_FORMAT.md
("ROS bags"). The bag is read with rosbags (pure Python, no ROS install),
imported when a bag is read: `pip install "jtfdi[ros]"`.
"""

from __future__ import annotations

import math
import re
import struct
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..exceptions import LogError
from ..model.rotors import robots_dir
from .log import MAX_DEPTH, Log, check_depth, register_format

FORMAT = "rosbag"
INSTALL_HINT = 'pip install "jtfdi[ros]"'
JOINT_STATE = "sensor_msgs/msg/JointState"
#: Signals a bag can give, (T, n) each; `q` and `tau_J` are required.
SIGNALS = ("q", "tau_J", "tau_m", "qd")
REQUIRED = ("q", "tau_J")
#: The JointState field a signal reads when its source names none.
DEFAULT_FIELDS = {"q": "position", "qd": "velocity", "tau_J": "effort", "tau_m": "effort"}
DEFAULT_TOPIC = "/joint_states"
#: Clocks of a message: its `header.stamp`, or the time the recorder received it.
STAMPS = ("header", "receive")
UNWRAP = ("continuous", "all", "none")
#: Prefix of the `topics=` keys that fill `Log.extra`.
EXTRA = "extra."
#: Suffixes of bag files (a ROS 2 bag is usually a folder).
BAG_SUFFIXES = (".bag", ".mcap", ".db3")
_NS = 1_000_000_000
_MAPPING_KEYS = ("name", "note", "state_topic", "stamp", "unwrap", "signals", "extra", "joints")
_JOINT_KEYS = ("names", "rename")


# ------------------------------------------------------------------ mapping
@dataclass(frozen=True)
class Source:
    """Where a signal is in a bag: a topic and a field of its messages.

    Attributes:
        topic: topic name, e.g. `/joint_states`.
        field: attribute path in the message, e.g. `effort`, `data` or
            `measured_joint_state.effort` (a field of a nested message).
    """

    topic: str
    field: str

    def __str__(self) -> str:
        return f"{self.topic}:{self.field}"

    @classmethod
    def parse(cls, text: str, signal: str) -> Source:
        """A source from `TOPIC[:FIELD]` (FIELD defaults by signal, see `DEFAULT_FIELDS`).

        Raises:
            LogError: not a topic name, or no field given for an extra column.
        """
        if not isinstance(text, str):
            raise LogError(f"source of `{signal}` must be 'TOPIC:FIELD', got {text!r}")
        topic, sep, name = text.rpartition(":")
        if not sep:
            topic, name = text, ""
        return cls.of(topic, name or None, signal)

    @classmethod
    def of(cls, topic: Any, name: Any, signal: str) -> Source:
        """A checked source; `name` None takes the signal's default field."""
        if not isinstance(topic, str) or not topic.startswith("/") or any(c.isspace() for c in topic):
            raise LogError(f"topic of `{signal}` must be a name like '/joint_states', got {topic!r}")
        if name is None:
            if signal not in DEFAULT_FIELDS:
                raise LogError(f"source of `{signal}` needs a field, e.g. '{topic}:effort'")
            name = DEFAULT_FIELDS[signal]
        parts = name.split(".") if isinstance(name, str) else [""]
        if not all(p.isidentifier() for p in parts):
            raise LogError(f"field of `{signal}` must be a message field such as 'effort', got {name!r}")
        return cls(topic, name)


@dataclass(frozen=True)
class BagMapping:
    """Which topic and field of a bag is each signal of the log, written once per robot.

    Attributes:
        name: label of the mapping (its file name, `default`, ...).
        signals: `{signal: Source}` for `q`, `tau_J` (required), `tau_m`, `qd`.
        extra: `{name: Source}` of further columns, kept in `Log.extra` by name.
        state_topic: topic whose stamps are the log's samples (None: the topic of `q`).
        stamp: clock of the messages, `header` (their `header.stamp`; topics without a
            header use the receive time) or `receive` (the recorder's receive time).
        joints: the log's joints in order when no robot is given, and the order of
            fields that carry no joint names (None: the robot's, else the `q` topic's).
        rename: `{name in the bag: name in the log}`, applied before matching.
        unwrap: joints whose positions wrap to +-pi and are unwrapped: `continuous`
            (the robot's continuous joints), `all`, `none`, or joint names.
        note: what the mapping is documented from.
    """

    name: str
    signals: Mapping[str, Source]
    extra: Mapping[str, Source] = field(default_factory=dict)
    state_topic: str | None = None
    stamp: str = "header"
    joints: tuple[str, ...] | None = None
    rename: Mapping[str, str] = field(default_factory=dict)
    unwrap: str | tuple[str, ...] = "continuous"
    note: str = ""

    def __post_init__(self) -> None:
        unknown = sorted(set(self.signals) - set(SIGNALS))
        if unknown:
            raise LogError(
                f"mapping {self.name!r}: unknown signals {unknown}; signals are {', '.join(SIGNALS)} "
                f"(other columns go to `extra`)"
            )
        missing = [s for s in REQUIRED if s not in self.signals]
        if missing:
            raise LogError(f"mapping {self.name!r}: no source for {', '.join(missing)} (required)")
        for key, value in self.extra.items():
            if not isinstance(key, str) or not key.isidentifier():
                raise LogError(f"mapping {self.name!r}: extra column names must be identifiers, got {key!r}")
            if not isinstance(value, Source):
                raise LogError(f"mapping {self.name!r}: extra {key!r} must be a Source")
        if self.stamp not in STAMPS:
            raise LogError(f"`stamp` must be one of {', '.join(STAMPS)}, got {self.stamp!r}")
        if isinstance(self.unwrap, str):
            if self.unwrap not in UNWRAP:
                raise LogError(
                    f"`unwrap` must be one of {', '.join(UNWRAP)} or a list of joints, got {self.unwrap!r}"
                )
        elif not isinstance(self.unwrap, (tuple, list)) or not all(isinstance(j, str) for j in self.unwrap):
            raise LogError(f"`unwrap` joints must be names, got {self.unwrap!r}")
        if self.joints is not None and (
            not self.joints or not all(isinstance(j, str) and j for j in self.joints)
        ):
            raise LogError(f"mapping {self.name!r}: `joints` must be a non-empty list of names")
        if self.joints is not None and len(set(self.joints)) != len(self.joints):
            raise LogError(f"mapping {self.name!r}: `joints` has duplicates: {list(self.joints)}")
        if not all(isinstance(k, str) and isinstance(v, str) and v for k, v in self.rename.items()):
            raise LogError(f"mapping {self.name!r}: `rename` must map names to names")
        targets = list(self.rename.values())
        twice = sorted({j for j in targets if targets.count(j) > 1})
        if twice:
            sources = [k for k, v in self.rename.items() if v in twice]
            raise LogError(
                f"mapping {self.name!r}: `rename` maps {', '.join(sources)} onto the same name "
                f"{', '.join(twice)}: each joint of the log must come from one joint of the bag"
            )
        if self.state_topic is not None and self.state_topic not in self.topics:
            raise LogError(
                f"mapping {self.name!r}: `state_topic` {self.state_topic!r} is none of the mapped topics "
                f"({', '.join(self.topics)})"
            )

    @property
    def topics(self) -> tuple[str, ...]:
        """The topics the mapping reads, in order of first use."""
        sources = [*self.signals.values(), *self.extra.values()]
        return tuple(dict.fromkeys(s.topic for s in sources))

    def with_topics(self, topics: Mapping[str, str | None]) -> BagMapping:
        """This mapping with the sources of `topics` put in.

        Args:
            topics: `{signal or 'extra.NAME': 'TOPIC[:FIELD]'}`; None removes a source.
        """
        if not isinstance(topics, Mapping):
            raise LogError(f"`topics` must map signals to 'TOPIC:FIELD', got {type(topics).__name__}")
        signals, extra = dict(self.signals), dict(self.extra)
        for key, text in topics.items():
            target, name = (extra, key[len(EXTRA) :]) if key.startswith(EXTRA) else (signals, key)
            if target is signals and key not in SIGNALS:
                raise LogError(
                    f"`topics` key {key!r} is not a signal; signals are {', '.join(SIGNALS)}, "
                    f"and `extra.NAME` for a further column"
                )
            if text is None:
                target.pop(name, None)
            else:
                target[name] = Source.parse(text, key)
        state = self.state_topic
        topics_left = {s.topic for s in (*signals.values(), *extra.values())}
        return replace(
            self, signals=signals, extra=extra, state_topic=state if state in topics_left else None
        )


#: With no mapping: `/joint_states` positions are `q`, its efforts `tau_J`; no `tau_m`.
DEFAULT_MAPPING = BagMapping(
    "default",
    {"q": Source(DEFAULT_TOPIC, "position"), "tau_J": Source(DEFAULT_TOPIC, "effort")},
    note="jtfdi's default: /joint_states position -> q, effort -> tau_J (measured), no tau_m",
)


def mappings_dir() -> Path:
    """The folder of the shipped mapping files (`robots/mappings/`)."""
    return robots_dir() / "mappings"


def shipped_mappings() -> dict[str, Path]:
    """`{name: path}` of the shipped mapping files (`mapping="franka_ros2"` finds one)."""
    return {p.stem: p for p in sorted(mappings_dir().glob("*.toml"))}


def mapping_from_dict(data: Mapping[str, Any], name: str = "mapping") -> BagMapping:
    """A `BagMapping` from the parsed TOML of a mapping file (docs/LOG_FORMAT.md, "ROS bags").

    Raises:
        LogError: unknown keys, missing or malformed sources.
    """
    if not isinstance(data, Mapping):
        raise LogError(f"mapping {name!r} must be a table, got {type(data).__name__}")
    unknown = sorted(set(data) - set(_MAPPING_KEYS))
    if unknown:
        raise LogError(f"mapping {name!r}: unknown keys {unknown}; keys are {', '.join(_MAPPING_KEYS)}")
    label = data.get("name", name)
    if not isinstance(label, str):
        raise LogError(f"mapping {name!r}: `name` must be a string")

    def sources(table: Any, what: str) -> dict[str, Source]:
        if not isinstance(table, Mapping):
            raise LogError(f"mapping {label!r}: [{what}] must be a table of sources")
        unknown = sorted(set(table) - set(SIGNALS)) if what == "signals" else []
        if unknown:
            raise LogError(
                f"mapping {label!r}: unknown signals {unknown}; signals are {', '.join(SIGNALS)} "
                f"(other columns go to [extra])"
            )
        out = {}
        for key, value in table.items():
            signal = key if what == "signals" else EXTRA + key
            if isinstance(value, str):
                out[key] = Source.parse(value, signal)
            elif isinstance(value, Mapping):
                bad = sorted(set(value) - {"topic", "field"})
                if bad or "topic" not in value:
                    raise LogError(
                        f"mapping {label!r}: {what}.{key} must be {{topic = '/...', field = '...'}}, got "
                        f"{dict(value)!r}"
                    )
                out[key] = Source.of(value["topic"], value.get("field"), signal)
            else:
                raise LogError(f"mapping {label!r}: {what}.{key} must be a table or 'TOPIC:FIELD'")
        return out

    joints = data.get("joints", {})
    if not isinstance(joints, Mapping) or set(joints) - set(_JOINT_KEYS):
        raise LogError(f"mapping {label!r}: [joints] takes {', '.join(_JOINT_KEYS)}")
    names = joints.get("names")
    if names is not None and (not isinstance(names, list) or not all(isinstance(j, str) for j in names)):
        raise LogError(f"mapping {label!r}: joints.names must be a list of names")
    rename = joints.get("rename", {})
    if not isinstance(rename, Mapping):
        raise LogError(f"mapping {label!r}: joints.rename must be a table {{bag_name = 'log_name'}}")
    unwrap = data.get("unwrap", "continuous")
    if isinstance(unwrap, list):
        unwrap = tuple(unwrap)
    elif not isinstance(unwrap, str):
        raise LogError(
            f"mapping {label!r}: `unwrap` must be one of {', '.join(UNWRAP)} or a list of joints, "
            f"got {unwrap!r}"
        )
    for key in ("state_topic", "stamp", "note"):
        if key in data and not isinstance(data[key], str):
            raise LogError(f"mapping {label!r}: `{key}` must be a string")
    return BagMapping(
        name=label,
        signals=sources(data.get("signals", {}), "signals"),
        extra=sources(data.get("extra", {}), "extra"),
        state_topic=data.get("state_topic"),
        stamp=data.get("stamp", "header"),
        joints=None if names is None else tuple(names),
        rename=dict(rename),
        unwrap=unwrap,
        note=data.get("note", ""),
    )


def load_mapping(ref: str | Path | Mapping[str, Any] | BagMapping) -> BagMapping:
    """A mapping from a TOML file, the name of a shipped one (`franka_ros2`), or its parsed table.

    Raises:
        LogError: unknown name, unreadable file, malformed mapping.
    """
    if isinstance(ref, BagMapping):
        return ref
    if isinstance(ref, Mapping):
        return mapping_from_dict(ref)
    if not isinstance(ref, (str, Path)):
        raise LogError(f"`mapping` must be a file, a shipped name or a table, got {type(ref).__name__}")
    path = Path(ref)
    shipped = shipped_mappings()
    if not path.is_file():
        if str(ref) in shipped:
            path = shipped[str(ref)]
        else:
            raise LogError(
                f"mapping {str(ref)!r} is neither a file nor a shipped mapping; shipped are "
                f"{', '.join(shipped)}"
            )
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise LogError(f"mapping file {path}: {err}") from err
    except RecursionError:
        raise LogError(f"mapping file {path}: nested deeper than {MAX_DEPTH} levels") from None
    check_depth(data, f"mapping file {path}")
    return mapping_from_dict(data, path.stem)


# ------------------------------------------------------------------ report
@dataclass(frozen=True)
class TopicImport:
    """What happened to one topic of the bag.

    Attributes:
        topic: topic name.
        msgtype: message type, e.g. `sensor_msgs/msg/JointState`.
        signals: the signals and extra columns read from it (`extra.NAME` for those).
        messages: messages read.
        clock: `header` or `receive` (the stamps its messages were placed by).
        out_of_order: messages stamped earlier than the message before them (then sorted).
        duplicates: messages dropped because a later message has the same stamp (the last is kept).
        dropped_joints: joints of its messages that are not joints of the log.
        before_first: samples before its first message (cut from the log's start for a
            signal, NaN in an extra column).
        held: samples that hold an earlier message (stamped before the sample; 0 on the
            state topic).
        max_age_s: largest age of a held message at a sample [s].
        unused: messages no sample holds (superseded before the next sample, or after the last).
    """

    topic: str
    msgtype: str
    signals: tuple[str, ...]
    messages: int
    clock: str
    out_of_order: int = 0
    duplicates: int = 0
    dropped_joints: tuple[str, ...] = ()
    before_first: int = 0
    held: int = 0
    max_age_s: float = 0.0
    unused: int = 0


@dataclass(frozen=True)
class BagImport:
    """How a log was read from a bag, kept in `log.metadata["import"]` (`bag_import(log)`).

    Attributes:
        path: the bag.
        storage: `mcap`, `sqlite3` or `ros1`.
        mapping: the mapping's name, with the `topics=` overrides if any.
        signals: `{signal or extra.NAME: 'TOPIC:FIELD'}` read.
        absent: signals of `SIGNALS` the mapping does not give (e.g. `tau_m`).
        state_topic: the topic whose stamps are the samples.
        stamp: `header` or `receive`.
        joints: the log's joints.
        samples: samples in the log.
        cut_start: samples of the state topic cut from the start (some signal had no message yet).
        t0_ns: stamp of the log's first sample [ns]; `t = (stamp - t0_ns) 1e-9`.
        dt: median step of `t` [s].
        max_step_s: largest step of `t` [s].
        gaps: steps longer than 1.5 `dt` (messages the recorder may have lost).
        unwrapped: `{joint: number of 2 pi jumps removed}` of unwrapped positions.
        topics: one `TopicImport` per topic read.
        notes: what a user should know, one sentence each.
    """

    path: str
    storage: str
    mapping: str
    signals: Mapping[str, str]
    absent: tuple[str, ...]
    state_topic: str
    stamp: str
    joints: tuple[str, ...]
    samples: int
    cut_start: int
    t0_ns: int
    dt: float
    max_step_s: float
    gaps: int
    unwrapped: Mapping[str, int]
    topics: tuple[TopicImport, ...]
    notes: tuple[str, ...]

    def as_dict(self) -> dict[str, Any]:
        """The report as JSON-ready dict (what `log.metadata["import"]` holds)."""
        return {"format": FORMAT, **asdict(self)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> BagImport:
        """The report back from `as_dict()`."""
        if not isinstance(data, Mapping) or data.get("format") != FORMAT:
            raise LogError("not the import report of a ROS bag")
        values: dict[str, Any] = {k: v for k, v in data.items() if k != "format"}
        topics: list[dict[str, Any]] = [
            {k: tuple(v) if isinstance(v, list) else v for k, v in t.items()} for t in values["topics"]
        ]
        values["topics"] = tuple(TopicImport(**t) for t in topics)
        for key in ("absent", "joints", "notes"):
            values[key] = tuple(values[key])
        return cls(**values)


def bag_import(log: Log) -> BagImport:
    """The typed import report of a log read from a bag.

    Raises:
        LogError: the log was not read from a ROS bag.
    """
    data = log.metadata.get("import")
    if data is None:
        raise LogError(f"log of {log.robot or 'no robot'} was not read from a ROS bag (no metadata 'import')")
    return BagImport.from_dict(data)


# ------------------------------------------------------------------ reading
def _storage(path: Path) -> str:
    suffix = path.suffix.lower()
    if not path.is_file() and not path.is_dir():
        raise LogError(f"{path}: not a regular file or a folder (a FIFO, device or socket); not a ROS bag")
    if path.is_file():
        kinds = {".bag": "ros1", ".mcap": "mcap", ".db3": "sqlite3"}
        if suffix not in kinds:
            raise LogError(
                f"{path}: not a ROS bag (expected a .bag, .mcap or .db3 file, or a ROS 2 bag folder)"
            )
        return kinds[suffix]
    meta = path / "metadata.yaml"
    if meta.is_file():  # says the storage also of compressed files (.mcap.zstd)
        found = re.search(
            r"storage_identifier:\s*['\"]?(\w+)", meta.read_text(encoding="utf-8", errors="replace")
        )
        if found:
            return found.group(1)
    files = [p.suffix.lower() for p in path.iterdir()]
    if ".mcap" in files:
        return "mcap"
    if ".db3" in files:
        return "sqlite3"
    raise LogError(f"{path}: a folder without metadata.yaml, .mcap or .db3 files is not a ROS 2 bag")


def _rosbags() -> Any:
    try:
        from rosbags import highlevel, typesys
    except ImportError as err:
        raise LogError(f"reading ROS bags needs the rosbags package: {INSTALL_HINT}") from err
    return highlevel, typesys


def _typestore(typesys: Any, msg_definitions: Mapping[str, str | Path] | None) -> Any:
    """The types used when a bag embeds no definitions (ROS 2 Humble SQLite3 bags), plus the user's."""
    store = typesys.get_typestore(typesys.Stores.ROS2_HUMBLE)
    if msg_definitions:
        if not isinstance(msg_definitions, Mapping):
            raise LogError("`msg_definitions` must map type names ('pkg/msg/Name') to .msg text or files")
        types: dict[str, Any] = {}
        for name, text in msg_definitions.items():
            if isinstance(text, Path) or (isinstance(text, str) and text.endswith(".msg")):
                try:
                    text = Path(text).read_text(encoding="utf-8")
                except OSError as err:
                    raise LogError(f"`msg_definitions[{name!r}]`: {err}") from err
            try:
                types.update(typesys.get_types_from_msg(text, name))
            except typesys.TypesysError as err:
                raise LogError(f"`msg_definitions[{name!r}]`: {err}") from err
        store.register(types)
    return store


def _fields_of(obj: Any) -> list[str]:
    names = getattr(obj, "__dataclass_fields__", {})
    return [n for n in names if not n.startswith("__")]


def _check_field(msg: Any, path: str, topic: str, msgtype: str) -> None:
    """Raise if a message has no field `path` (a dotted path into nested messages)."""
    obj = msg
    parts = path.split(".")
    for k, part in enumerate(parts):
        if part not in _fields_of(obj):
            where = ".".join(parts[:k]) or msgtype
            raise LogError(
                f"topic {topic} ({msgtype}) has no field `{path}`: {where} has "
                f"{', '.join(_fields_of(obj)) or 'no fields'}"
            )
        obj = getattr(obj, part)


def _get(msg: Any, parts: Sequence[str]) -> tuple[Any, Any]:
    """(parent message, value) of a checked field path."""
    parent = obj = msg
    for part in parts:
        parent, obj = obj, getattr(obj, part)
    return parent, obj


@dataclass
class _Column:
    """The values of one source, message by message."""

    key: str
    source: Source
    names: list[tuple[str, ...] | None] = field(default_factory=list)
    values: list[np.ndarray] = field(default_factory=list)

    @property
    def parts(self) -> list[str]:
        """The field path, split."""
        return self.source.field.split(".")


@dataclass
class _Topic:
    name: str
    msgtype: str
    columns: list[_Column]
    recv: list[int] = field(default_factory=list)
    header: list[int] = field(default_factory=list)
    has_header: bool = False


def _read_messages(
    path: Path, mapping: BagMapping, stamp: str, implicit: set[str], msg_definitions: Any
) -> dict[str, _Topic]:
    """The messages of the mapped topics, field by field, in the bag's (receive-time) order."""
    highlevel, typesys = _rosbags()
    default_store = _typestore(typesys, msg_definitions)
    keyed = [*mapping.signals.items(), *((EXTRA + k, s) for k, s in mapping.extra.items())]
    try:
        reader_ctx = highlevel.AnyReader([path], default_typestore=default_store)
        with reader_ctx as reader:
            bag = {name: (info.msgtype, int(info.msgcount)) for name, info in reader.topics.items()}

            def listing() -> str:
                return ", ".join(f"{t} ({m}, {c} messages)" for t, (m, c) in sorted(bag.items())) or "none"

            # The default mapping guesses /joint_states: refuse the guess when other joint states
            # could be meant (a 1 kHz arm topic beside a 30 Hz merged one, say).
            explicit = {s.topic for k, s in keyed if k not in implicit}
            states = sorted(t for t, (m, c) in bag.items() if m == JOINT_STATE and c and t not in explicit)
            if implicit and len(states) > 1:
                raise LogError(
                    f"{path}: no mapping given and the bag has {len(states)} JointState topics "
                    f"({', '.join(f'{t} ({bag[t][1]} messages)' for t in states)}); say which is which "
                    f"with a mapping (e.g. mapping='franka_ros2') or topics={{'q': 'TOPIC:position', ...}}"
                )
            topics: dict[str, _Topic] = {}
            for key, src in keyed:
                if src.topic not in bag:
                    hint = " (the default mapping reads /joint_states)" if implicit else ""
                    raise LogError(
                        f"{path}: topic {src.topic} (for {key}) is not in the bag{hint}; its topics are "
                        f"{listing()}"
                    )
                msgtype, count = bag[src.topic]
                if count == 0:
                    raise LogError(f"{path}: topic {src.topic} (for {key}, {msgtype}) has no messages")
                topic = topics.setdefault(src.topic, _Topic(src.topic, msgtype, []))
                topic.columns.append(_Column(key, src))
            connections = [c for c in reader.connections if c.topic in topics]
            first = dict.fromkeys(topics, True)
            for conn, recv_ns, raw in reader.messages(connections=connections):
                topic = topics[conn.topic]
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                except KeyError as err:
                    short = conn.msgtype.rsplit("/", 1)[-1]
                    raise LogError(
                        f"{path}: the bag has no definition of {err} (topic {conn.topic}); pass "
                        f"msg_definitions={{'{conn.msgtype}': 'path/to/{short}.msg'}}"
                    ) from err
                if first[conn.topic]:
                    first[conn.topic] = False
                    topic.has_header = stamp == "header" and _has_stamp(msg)
                    for col in topic.columns:
                        _check_field(msg, col.source.field, topic.name, topic.msgtype)
                topic.recv.append(int(recv_ns))
                if topic.has_header:
                    s = msg.header.stamp
                    topic.header.append(int(s.sec) * _NS + int(s.nanosec))
                for col in topic.columns:
                    parent, value = _get(msg, col.parts)
                    names = getattr(parent, "name", None)
                    col.names.append(tuple(names) if isinstance(names, list) else None)
                    col.values.append(_numbers(value, col, topic))
    except LogError:
        raise
    except OSError as err:
        raise LogError(f"{path}: cannot read the bag: {err}") from err
    except (UnicodeDecodeError, struct.error, EOFError) as err:
        # Bytes rosbags cannot parse (random data named .bag): a damaged file, not a bug.
        raise LogError(f"{path}: cannot read the bag (damaged, or not a bag): {err}") from err
    except Exception as err:
        # rosbags' own errors (AnyReaderError, ReaderError, SerdeError, TypesysError) derive
        # from Exception only; a bag it cannot parse is the user's file, not a bug of jtfdi.
        if type(err).__module__.startswith("rosbags"):
            raise LogError(f"{path}: cannot read the bag: {err}") from err
        raise
    return topics


def _has_stamp(msg: Any) -> bool:
    header = getattr(msg, "header", None)
    s = getattr(header, "stamp", None)
    return hasattr(s, "sec") and hasattr(s, "nanosec")


def _numbers(value: Any, col: _Column, topic: _Topic) -> np.ndarray:
    if hasattr(value, "__dataclass_fields__"):
        raise LogError(
            f"topic {topic.name}: field `{col.source.field}` is a message, not numbers; its fields are "
            f"{', '.join(_fields_of(value))} (e.g. '{col.source}.{_fields_of(value)[-1]}')"
        )
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise LogError(f"topic {topic.name}: field `{col.source.field}` is not numeric ({err})") from err
    if arr.ndim > 1:
        raise LogError(f"topic {topic.name}: field `{col.source.field}` has shape {arr.shape}, not (n,)")
    if arr.ndim == 0 and not col.key.startswith(EXTRA):
        raise LogError(
            f"topic {topic.name}: field `{col.source.field}` (for {col.key}) is one number, not one per joint"
        )
    return arr


def _clock(topic: _Topic, path: Path) -> tuple[np.ndarray, str]:
    if topic.has_header:
        stamps = np.asarray(topic.header, dtype=np.int64)
        if not stamps.any():
            raise LogError(
                f"{path}: every header stamp of {topic.name} is 0 (its publisher does not stamp); "
                f"read with stamp='receive'"
            )
        return stamps, "header"
    return np.asarray(topic.recv, dtype=np.int64), "receive"


def _sorted(stamps: np.ndarray) -> tuple[np.ndarray, int, int]:
    """(kept message indices in stamp order, out-of-order count, duplicates dropped)."""
    order = np.argsort(stamps, kind="stable")
    out_of_order = int(np.count_nonzero(np.diff(stamps) < 0))
    s = stamps[order]
    last = np.append(s[1:] != s[:-1], True)  # stable sort: the last of equal stamps is the latest
    return order[last], out_of_order, int(np.count_nonzero(~last))


def _refuse_duplicates(
    names: tuple[str, ...], renamed: list[str], joints: tuple[str, ...], topic: Any, k: int
) -> None:
    """Raise for a joint of the log that a message names twice (itself, or after the mapping's rename).

    A name twice is ambiguous: which value is the joint's? "The last one" would be a guess.
    A duplicate among joints the log does not use is harmless and passes.
    """
    twice = sorted({j for j in renamed if renamed.count(j) > 1 and j in joints})
    if not twice:
        return
    how = [f"{a} -> {b}" for a, b in zip(names, renamed, strict=True) if b in twice and a != b]
    raise LogError(
        f"topic {topic.name} (message {k}) names joint {', '.join(twice)} more than once"
        + (f" after the mapping's rename ({', '.join(how)})" if how else "")
        + ": which value is the joint's is ambiguous"
    )


def _joint_table(
    col: _Column,
    keep: np.ndarray,
    joints: tuple[str, ...],
    order: tuple[str, ...] | None,
    rename: Mapping[str, str],
    topic: _Topic,
    who: str,
) -> tuple[np.ndarray, set[str]]:
    """(messages, n) values of `col` for the log's joints, and the joints of the messages it drops."""
    n = len(joints)
    out = np.empty((keep.size, n))
    dropped: set[str] = set()
    cache: dict[tuple[str, ...] | None, np.ndarray] = {}
    for row, k in enumerate(keep):
        names, values = col.names[k], col.values[k]
        if names is not None and len(values) != len(names):
            raise LogError(
                f"topic {topic.name} message {k}: `{col.source.field}` has {len(values)} values for "
                f"{len(names)} joint names"
                + (" (the publisher does not fill it)" if len(values) == 0 else "")
            )
        if names not in cache:
            if names is None:
                labels = order if order is not None else joints
                if len(values) != len(labels):
                    raise LogError(
                        f"topic {topic.name}: `{col.source.field}` names no joints and has {len(values)} "
                        f"values; it must have one per joint of "
                        + ("`joints` " if order is not None else "the log ")
                        + f"({', '.join(labels)}), in that order"
                    )
                index = {j: i for i, j in enumerate(labels)}
            else:
                renamed = [rename.get(j, j) for j in names]
                index = {j: i for i, j in enumerate(renamed)}
                if len(index) < len(renamed):
                    _refuse_duplicates(names, renamed, joints, topic, k)
                dropped |= set(renamed) - set(joints)
            missing = [j for j in joints if j not in index]
            if missing:
                have = ", ".join(index) or "none"
                raise LogError(
                    f"topic {topic.name} (message {k}) lacks joints {', '.join(missing)} of {who}; it names "
                    f"{have}" + (" (rename them with the mapping's [joints] rename)" if names else "")
                )
            cache[names] = np.array([index[j] for j in joints], dtype=np.intp)
        out[row] = values[cache[names]]
    return out, dropped


def read_rosbag(
    path: str | Path,
    *,
    topics: Mapping[str, str | None] | None = None,
    mapping: str | Path | Mapping[str, Any] | BagMapping | None = None,
    robot: Any = None,
    joint_names: Sequence[str] | None = None,
    state_topic: str | None = None,
    stamp: str | None = None,
    unwrap: bool | str | Sequence[str] | None = None,
    msg_definitions: Mapping[str, str | Path] | None = None,
) -> Log:
    """Read a ROS 2 bag (MCAP or SQLite3, folder or file) or a ROS 1 `.bag` into a `Log`.

    Samples are the messages of the state topic, sorted by stamp (duplicated
    stamps: the last message is kept). Every other topic is held onto them: a
    sample takes the latest message stamped at or before it. Samples before the
    first message of a signal's topic are cut from the start. All of it is
    counted in `log.metadata["import"]` (`bag_import(log)`).

    Args:
        path: the bag: a ROS 2 bag folder, a `.mcap` or `.db3` file, or a ROS 1 `.bag` file.
        topics: `{signal: 'TOPIC[:FIELD]'}` for `q`, `tau_J`, `tau_m`, `qd`, or `extra.NAME`;
            they override the mapping's sources (None removes one). FIELD defaults to
            `position` for q, `velocity` for qd, `effort` for tau_J and tau_m.
        mapping: a mapping file (TOML), the name of a shipped one (`shipped_mappings()`:
            `franka_ros2`, `ros2_kortex`), its parsed table or a `BagMapping`. Default:
            `DEFAULT_MAPPING` (`/joint_states` position -> q, effort -> tau_J, no tau_m).
        robot: a `jtfdi.Robot` (or a robot name for `jtfdi.load`): the log's joints are its
            joints, matched by name; joints of the bag it lacks are dropped and reported.
        joint_names: the log's joints in order when no robot is given, and the order of
            fields without joint names (overrides the mapping's `[joints] names`).
        state_topic: the topic whose stamps are the samples (default: the mapping's, else
            the topic of `q`).
        stamp: `header` (default: `header.stamp`; receive time for types without a header)
            or `receive` (the recorder's receive time).
        unwrap: joints whose positions wrap to +-pi: `continuous` (default: the robot's
            continuous joints), `all` (or True), `none` (or False) or a list of joints.
        msg_definitions: `{'pkg/msg/Name': .msg text or file}` of custom types, used when
            the bag embeds no definitions (ROS 2 Humble SQLite3 bags).

    Returns:
        The log; its `robot` is the robot's name (`""` without one), `dt` the median step.

    Raises:
        LogError: rosbags missing, unreadable bag, missing or empty topic, missing joints,
            ambiguous topics without a mapping, fields of the wrong kind, non-finite values.
    """
    path = Path(path)
    if not path.exists():
        raise LogError(f"bag not found: {path}")
    storage = _storage(path)
    base = DEFAULT_MAPPING if mapping is None else load_mapping(mapping)
    # Signals read from the default mapping's guess (no mapping, not in `topics`).
    implicit = set() if mapping is not None else set(DEFAULT_MAPPING.signals) - set(topics or {})
    chosen = base if topics is None else base.with_topics(topics)
    label = base.name
    if topics:
        label += " + topics " + ", ".join(f"{k}={v}" for k, v in topics.items())
    if state_topic is not None:
        if state_topic not in chosen.topics:
            raise LogError(
                f"`state_topic` {state_topic!r} is none of the mapped topics ({', '.join(chosen.topics)})"
            )
        chosen = replace(chosen, state_topic=state_topic)
    if stamp is not None:
        chosen = replace(chosen, stamp=stamp)
    if unwrap is not None:
        chosen = replace(chosen, unwrap=_unwrap_setting(unwrap))
    if isinstance(robot, str):
        from ..model.registry import load

        robot = load(robot)
    if robot is not None and not hasattr(robot, "joint_names"):
        raise LogError(f"`robot` must be a jtfdi Robot or a robot name, got {type(robot).__name__}")
    if joint_names is not None:
        if isinstance(joint_names, str) or not all(isinstance(j, str) for j in joint_names):
            raise LogError(f"`joint_names` must be a list of names, got {joint_names!r}")
        chosen = replace(chosen, joints=tuple(joint_names))

    raw = _read_messages(path, chosen, chosen.stamp, implicit, msg_definitions)
    return _assemble(path, storage, chosen, label, raw, robot)


def _unwrap_setting(unwrap: bool | str | Sequence[str]) -> str | tuple[str, ...]:
    if unwrap is True:
        return "all"
    if unwrap is False:
        return "none"
    if isinstance(unwrap, str):
        return unwrap
    return tuple(unwrap)


def _log_joints(
    path: Path, mapping: BagMapping, raw: dict[str, _Topic], robot: Any
) -> tuple[tuple[str, ...], str]:
    """The log's joints (the robot's, the given ones, else the `q` topic's) and who chose them."""
    if robot is not None:
        return tuple(robot.joint_names), f"robot '{robot.name}'"
    if mapping.joints is not None:
        return tuple(mapping.joints), "the given joints"
    q_source = mapping.signals["q"]
    col = next(c for c in raw[q_source.topic].columns if c.key == "q")
    if col.names[0] is None:
        raise LogError(
            f"{path}: {q_source} names no joints: give `robot=`, `joint_names=` or the mapping's "
            f"[joints] names"
        )
    return tuple(mapping.rename.get(j, j) for j in col.names[0]), f"{q_source.topic}'s first message"


def _hold(
    path: Path,
    mapping: BagMapping,
    state: str,
    prepared: dict[str, tuple[np.ndarray, np.ndarray, str, int, int]],
) -> tuple[dict[str, np.ndarray], dict[str, int], int]:
    """Return each topic's held message index per state stamp, its count before the first, and the cut."""
    ref = prepared[state][1]

    # Hold every topic onto the state stamps: the latest message at or before each sample.
    held_index: dict[str, np.ndarray] = {}
    before: dict[str, int] = {}
    for name, (_keep, stamps, _clock_name, _o, _d) in prepared.items():
        idx = np.searchsorted(stamps, ref, side="right") - 1
        held_index[name] = idx
        before[name] = int(np.count_nonzero(idx < 0))
    signal_topics = {s.topic for s in mapping.signals.values()}
    cut = max(before[t] for t in signal_topics)
    if cut >= ref.size:
        late = max(signal_topics, key=lambda t: before[t])
        raise LogError(
            f"{path}: topic {late} has no message at or before the last sample of {state}; "
            f"nothing to align (are the stamps of both on the same clock? try stamp='receive')"
        )
    if ref.size - cut < 2:
        raise LogError(f"{path}: {ref.size - cut} sample after alignment; a log needs at least 2")
    return held_index, before, cut


def _assemble(
    path: Path, storage: str, mapping: BagMapping, label: str, raw: dict[str, _Topic], robot: Any
) -> Log:
    state = mapping.state_topic or mapping.signals["q"].topic
    order = None if mapping.joints is None else tuple(mapping.joints)
    joints, who = _log_joints(path, mapping, raw, robot)

    # Stamps, sorting and duplicates, topic by topic.
    prepared: dict[str, tuple[np.ndarray, np.ndarray, str, int, int]] = {}
    for name, topic in raw.items():
        stamps, clock = _clock(topic, path)
        keep, out_of_order, duplicates = _sorted(stamps)
        prepared[name] = (keep, stamps[keep], clock, out_of_order, duplicates)
    held_index, before, cut = _hold(path, mapping, state, prepared)
    ref = prepared[state][1][cut:]

    arrays: dict[str, np.ndarray] = {}
    extra: dict[str, np.ndarray] = {}
    reports = []
    for name, topic in raw.items():
        keep, stamps, clock, out_of_order, duplicates = prepared[name]
        idx = held_index[name][cut:]
        ok = idx >= 0
        dropped: set[str] = set()
        for col in topic.columns:
            if col.values[0].ndim == 0:
                table = np.array([float(col.values[k]) for k in keep])[:, None]
            else:
                table, lost = _joint_table(col, keep, joints, order, mapping.rename, topic, who)
                dropped |= lost
            values = np.full((ref.size, table.shape[1]), np.nan)
            values[ok] = table[idx[ok]]
            if col.key.startswith(EXTRA):
                extra[col.key[len(EXTRA) :]] = values[:, 0] if col.values[0].ndim == 0 else values
            else:
                bad = np.argwhere(~np.isfinite(values))
                if bad.size:
                    i, j = (int(v) for v in bad[0])
                    raise LogError(
                        f"{path}: {col.source} (for {col.key}) has a non-finite value for joint "
                        f"{joints[j]} at the sample stamped {int(ref[i])} ns"
                    )
                arrays[col.key] = values
        ages = ref[ok] - stamps[idx[ok]]
        used = np.unique(idx[ok])
        reports.append(
            TopicImport(
                topic=name,
                msgtype=topic.msgtype,
                signals=tuple(c.key for c in topic.columns),
                messages=len(topic.recv),
                clock=clock,
                out_of_order=out_of_order,
                duplicates=duplicates,
                dropped_joints=tuple(sorted(dropped)),
                before_first=before[name],
                held=int(np.count_nonzero(ages > 0)),
                max_age_s=float(ages.max()) / _NS if ages.size else 0.0,
                unused=int(stamps.size - used.size),
            )
        )

    unwrapped = _unwrap(arrays, mapping.unwrap, joints, robot)
    t = (ref - ref[0]).astype(np.float64) / _NS
    steps = np.diff(ref)  # integer nanoseconds: the median step is exact
    dt = float(np.median(steps)) / _NS
    absent = tuple(s for s in SIGNALS if s not in mapping.signals)
    report = BagImport(
        path=str(path),
        storage=storage,
        mapping=label,
        signals={
            **{k: str(s) for k, s in mapping.signals.items()},
            **{EXTRA + k: str(s) for k, s in mapping.extra.items()},
        },
        absent=absent,
        state_topic=state,
        stamp=mapping.stamp,
        joints=joints,
        samples=int(ref.size),
        cut_start=cut,
        t0_ns=int(ref[0]),
        dt=dt,
        max_step_s=float(steps.max()) / _NS,
        gaps=int(np.count_nonzero(steps > 1.5 * dt * _NS)),
        unwrapped=unwrapped,
        topics=tuple(reports),
        notes=(),
    )
    report = replace(report, notes=_notes(report))
    try:
        return Log(
            t=t,
            q=arrays["q"],
            tau_m=arrays.get("tau_m"),
            tau_J=arrays["tau_J"],
            qd=arrays.get("qd"),
            robot=robot.name if robot is not None else "",
            joint_names=joints,
            dt=dt,
            metadata={"source": FORMAT, "import": report.as_dict()},
            extra=extra,
        )
    except LogError as err:
        raise LogError(f"{path}: {err}") from err


def _unwrap(
    arrays: dict[str, np.ndarray], setting: str | tuple[str, ...], joints: tuple[str, ...], robot: Any
) -> dict[str, int]:
    """Unwrap the positions of the chosen joints in place; `{joint: jumps removed}`."""
    if setting == "none":
        return {}
    if setting == "all":
        chosen = list(joints)
    elif setting == "continuous":
        flags = getattr(robot, "continuous", None)
        chosen = [] if flags is None else [j for j, c in zip(joints, flags, strict=True) if c]
    else:
        unknown = [j for j in setting if j not in joints]
        if unknown:
            raise LogError(f"`unwrap` names joints {unknown} the log does not have ({', '.join(joints)})")
        chosen = list(setting)
    q = arrays["q"]
    out = {}
    for j in chosen:
        i = joints.index(j)
        jumps = int(np.count_nonzero(np.abs(np.diff(q[:, i])) > math.pi))
        if jumps:
            q[:, i] = np.unwrap(q[:, i])
            out[j] = jumps
    return out


def _notes(r: BagImport) -> tuple[str, ...]:
    notes = []
    if "tau_m" in r.absent:
        notes.append(
            "no tau_m: the mapping gives no motor torque, so the rotor-side observer (jtfdi diagnose) "
            "cannot run on this log"
        )
    for t in r.topics:
        if t.dropped_joints:
            notes.append(f"{t.topic}: dropped joints {', '.join(t.dropped_joints)} (not joints of the log)")
        if t.out_of_order:
            notes.append(f"{t.topic}: {t.out_of_order} messages out of order, sorted by stamp")
        if t.duplicates:
            notes.append(f"{t.topic}: {t.duplicates} messages with a repeated stamp dropped (the last kept)")
        if t.before_first and any(not s.startswith(EXTRA) for s in t.signals):
            notes.append(f"{t.topic}: no message before sample {t.before_first} of {r.state_topic}; cut")
        elif t.before_first:
            notes.append(f"{t.topic}: no message for the first {t.before_first} samples; its columns are NaN")
        if t.clock == "receive" and r.stamp == "header":
            notes.append(f"{t.topic}: {t.msgtype} has no header; placed by receive time")
    if r.gaps:
        notes.append(f"{r.gaps} steps longer than 1.5 dt (largest {r.max_step_s:.6g} s): messages missing?")
    for j, k in r.unwrapped.items():
        notes.append(f"q[{j}]: unwrapped {k} jumps of 2 pi")
    return tuple(notes)


register_format(
    FORMAT,
    read_rosbag,
    "ROS 2 bags (MCAP, SQLite3) and ROS 1 bags: sensor_msgs/JointState and other topics mapped to "
    f"q, tau_J, tau_m, qd (docs/LOG_FORMAT.md, ROS bags; needs {INSTALL_HINT})",
)
