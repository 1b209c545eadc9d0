"""Property-based fuzzing (hypothesis) of what reads user files: URDF reader, from_urdf, log readers.

Whatever the input: a `JtfdiError` (the documented subclass) or a valid result,
never another exception, a hang (each call runs under a SIGALRM deadline) or
a NaN inside the result. Seeded (`derandomize`): every run tries the same
inputs, so a failure reproduces.
"""

from __future__ import annotations

import contextlib
import io
import json
import tempfile
import warnings
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

import jtfdi
from jtfdi.model.urdf import read_urdf

FUZZ = settings(
    max_examples=120,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
#: Seconds any one call may take before it counts as a hang.
HANG = 20.0

FOLDER = Path(tempfile.mkdtemp(prefix="jtfdi-fuzz-"))


def write(name: str, data: str | bytes) -> Path:
    path = FOLDER / name
    if isinstance(data, str):
        path.write_text(data, encoding="utf-8")
    else:
        path.write_bytes(data)
    return path


# ---------------------------------------------------------------- URDF reader
NAMES = st.sampled_from(["base", "l1", "l2", "l3", "l4", "", "l1 ", "wörld"])
NUMBER_TEXT = st.one_of(
    st.sampled_from(["0", "1", "-1", "0.5", "1e308", "-1e308", "nan", "inf", "-inf", "", "x", "1,2", "0x10"]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
)
PRINTABLE = st.text(st.characters(blacklist_categories=("Cs", "Cc")), max_size=8)
VECTOR_TEXT = st.one_of(st.lists(NUMBER_TEXT, min_size=0, max_size=4).map(" ".join), PRINTABLE)
JOINT_TYPES = st.sampled_from(
    ["revolute", "continuous", "prismatic", "fixed", "floating", "planar", "", "hinge"]
)


@st.composite
def urdf_trees(draw: st.DrawFn) -> str:
    """A `<robot>` of random links and joints: names that repeat or are missing, loops, garbage numbers."""
    robot = ET.Element("robot", {"name": draw(st.sampled_from(["r", ""]))})
    for _ in range(draw(st.integers(0, 5))):
        attrs = {"name": draw(NAMES)} if draw(st.booleans()) or True else {}
        if draw(st.integers(0, 9)) == 0:
            attrs = {}
        link = ET.SubElement(robot, "link", attrs)
        if draw(st.booleans()):
            inertial = ET.SubElement(link, "inertial")
            if draw(st.booleans()):
                ET.SubElement(inertial, "mass", {"value": draw(NUMBER_TEXT)})
            if draw(st.booleans()):
                keys = draw(
                    st.lists(st.sampled_from(["ixx", "ixy", "ixz", "iyy", "iyz", "izz"]), unique=True)
                )
                ET.SubElement(inertial, "inertia", {k: draw(NUMBER_TEXT) for k in keys})
            if draw(st.booleans()):
                ET.SubElement(inertial, "origin", {"xyz": draw(VECTOR_TEXT)})
    for k in range(draw(st.integers(0, 6))):
        attrs = {"type": draw(JOINT_TYPES)}
        if draw(st.integers(0, 9)):
            attrs["name"] = draw(st.sampled_from([f"j{k}", "j0", "j1"]))
        joint = ET.SubElement(robot, "joint", attrs)
        for tag in ("parent", "child"):
            if draw(st.integers(0, 9)):
                ET.SubElement(joint, tag, {"link": draw(NAMES)} if draw(st.integers(0, 9)) else {})
        for tag, attr in (("axis", "xyz"), ("origin", "xyz"), ("origin", "rpy")):
            if draw(st.booleans()):
                el = joint.find(tag)
                if el is None:
                    el = ET.SubElement(joint, tag)
                el.set(attr, draw(VECTOR_TEXT))
        if draw(st.booleans()):
            ET.SubElement(
                joint, "limit", {a: draw(NUMBER_TEXT) for a in ("lower", "upper", "effort", "velocity")}
            )
    if draw(st.booleans()):
        trans = ET.SubElement(robot, "transmission", {"name": "t"})
        ET.SubElement(trans, "joint", {"name": draw(st.sampled_from(["j0", "j1", "x"]))})
        act = ET.SubElement(trans, "actuator")
        ET.SubElement(act, "mechanicalReduction").text = draw(NUMBER_TEXT)
    return ET.tostring(robot, encoding="unicode")


@st.composite
def chain_trees(draw: st.DrawFn) -> str:
    """A serial chain of unique links and joints, then one or two defects (or none) drawn in."""
    k = draw(st.integers(1, 5))
    robot = ET.Element("robot", {"name": "chain"})
    for i in range(k + 1):
        ET.SubElement(robot, "link", {"name": f"l{i}"})
    for i in range(1, k + 1):
        joint = ET.SubElement(robot, "joint", {"name": f"j{i}", "type": draw(JOINT_TYPES)})
        ET.SubElement(joint, "parent", {"link": f"l{i - 1}"})
        ET.SubElement(joint, "child", {"link": f"l{i}"})
        ET.SubElement(joint, "axis", {"xyz": draw(st.sampled_from(["0 0 1", "1 0 0", "0 0 0"]))})
    for _ in range(draw(st.integers(0, 2))):
        defect = draw(st.sampled_from(["loop", "two parents", "dup link", "dup joint", "unknown", "garbage"]))
        a, b = draw(st.integers(0, k)), draw(st.integers(0, k))
        if defect in ("loop", "two parents"):
            joint = ET.SubElement(robot, "joint", {"name": f"x{a}{b}", "type": "revolute"})
            ET.SubElement(joint, "parent", {"link": f"l{max(a, b)}"})
            ET.SubElement(joint, "child", {"link": f"l{min(a, b)}"})
        elif defect == "dup link":
            ET.SubElement(robot, "link", {"name": f"l{a}"})
        elif defect == "dup joint":
            robot.findall("joint")[min(a, k - 1)].set("name", "j1")
        elif defect == "unknown":
            robot.findall("joint")[min(a, k - 1)].find("child").set("link", "ghost")  # type: ignore[union-attr]
        else:
            robot.findall("joint")[min(a, k - 1)].find("axis").set("xyz", draw(VECTOR_TEXT))  # type: ignore[union-attr]
    return ET.tostring(robot, encoding="unicode")


def check_tree(tree: jtfdi.model.urdf.UrdfTree) -> None:
    """What a tree `read_urdf` returns promises: one root, known links, walks that end."""
    assert tree.root in tree.links and len(set(tree.links)) == len(tree.links)
    for j in tree.joints.values():
        assert j.parent in tree.links and j.child in tree.links
        assert all(np.isfinite(j.axis))
    for inertial in tree.inertials.values():
        assert np.isfinite(inertial.mass) and all(np.isfinite(inertial.inertia))
    for leaf in tree.leaves():
        assert [j.child for j in tree.path_joints(tree.root, leaf)][-1:] in ([leaf], [])


@FUZZ
@given(text=st.one_of(urdf_trees(), chain_trees()))
def test_urdf_reader_on_random_trees(within, text: str) -> None:
    path = write("tree.urdf", text)
    with within(HANG):
        try:
            tree = read_urdf(path)
        except (jtfdi.RobotModelError, jtfdi.exceptions.RobotFileError) as err:
            event(f"refused: {str(err).split(':')[0][:40]}")
            return
        event("a tree")
        check_tree(tree)
        with contextlib.suppress(jtfdi.RobotModelError):
            tree.default_tip(tree.root)


@FUZZ
@given(data=st.one_of(st.binary(max_size=300), st.text(max_size=300)))
def test_urdf_reader_on_random_bytes(within, data: str | bytes) -> None:
    path = write("bytes.urdf", data)
    with within(HANG), contextlib.suppress(jtfdi.RobotModelError, jtfdi.exceptions.RobotFileError):
        check_tree(read_urdf(path))


# ---------------------------------------------------------------- from_urdf on mutated chains
GARBAGE = st.sampled_from(
    ["nan", "inf", "-1", "0", "0 0 0", "1e30", "1e308", "-1e308", "", "abc", "1 2", "1 2 3 4", "1e-300", "3"]
)


@st.composite
def mutated_chains(draw: st.DrawFn) -> tuple[str, int]:
    """`random_chain_urdf(n)` with a few numeric attributes replaced by garbage."""
    n = draw(st.integers(1, 4))
    root = ET.fromstring(jtfdi.model.random_chain_urdf(n, seed=draw(st.integers(0, 3))))
    slots = [
        (el, attr)
        for el in root.iter()
        for attr in el.attrib
        if attr in ("xyz", "rpy", "value", "lower", "upper", "effort", "velocity", "ixx", "iyy", "izz", "ixy")
    ]
    for k in draw(st.lists(st.integers(0, len(slots) - 1), min_size=1, max_size=3, unique=True)):
        el, attr = slots[k]
        el.set(attr, draw(GARBAGE))
    return ET.tostring(root, encoding="unicode"), n


@FUZZ
@given(chain=mutated_chains())
def test_from_urdf_on_mutated_chains(within, chain: tuple[str, int]) -> None:
    text, n = chain
    path = write("chain.urdf", text)
    with within(HANG), warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        try:
            robot = jtfdi.from_urdf(path, tip="tool", rotor_inertia=5e-5)
        except jtfdi.JtfdiError as err:
            event(f"refused: {type(err).__name__}")
            return
        event("a robot")
        assert robot.n == n
        lo, hi = robot.sample_range()
        assert np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo <= hi)
        q = robot.random_q(np.random.default_rng(0))
        for matrix in (robot.T(q), robot.Tdot(q, np.ones(n)), robot.axes(q)):
            assert np.all(np.isfinite(matrix))
        b = robot.bounds(samples=16, refine=0)
        assert all(np.isfinite([b.lam_lo, b.lam_hi, b.T_max, b.c_prime]))


# ---------------------------------------------------------------- log readers
def check_log(log: jtfdi.Log) -> None:
    """A Log a reader returns: finite signals of one shape, increasing times (extras may hold NaN)."""
    assert np.all(np.isfinite(log.t)) and np.all(np.diff(log.t) > 0)
    for name, arr in log.signals().items():
        assert arr.shape == (len(log), log.n) and np.all(np.isfinite(arr)), name
    assert np.isfinite(log.dt) and log.dt > 0


COLUMNS = st.sampled_from(
    [
        "t",
        "q[a]",
        "q[b]",
        "tau_J[a]",
        "tau_J[b]",
        "tau_m[a]",
        "qd[a]",
        "extra.x",
        "extra.y[a]",
        "f[a]",
        "bogus",
        "",
    ]
)
CELL = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64).map(repr),
    st.sampled_from(["", "nan", "1e400", "x", " 1 ", "1,", '"2"', "0x1", "٣"]),
    st.integers(-5, 5).map(str),
)


@st.composite
def csv_texts(draw: st.DrawFn) -> str:
    lines = []
    if draw(st.booleans()):
        lines.append("# jtfdi-log 2")
    if draw(st.booleans()):
        header = {"format": "jtfdi-log", "version": draw(st.sampled_from([1, 2, 3, "2"]))}
        header.update(
            draw(
                st.fixed_dictionaries(
                    {},
                    optional={
                        "robot": st.sampled_from(["r", 3, None]),
                        "joint_names": st.sampled_from([["a"], ["a", "b"], "ab", [1]]),
                        "dt": st.sampled_from([1e-3, 0, -1, "x", True, float("nan")]),
                        "metadata": st.sampled_from([{}, [], {"noise": 1}]),
                    },
                )
            )
        )
        lines.append("# " + json.dumps(header))
    columns = draw(st.lists(COLUMNS, min_size=0, max_size=6))
    if draw(st.integers(0, 4)):
        columns = ["t", "q[a]", "tau_J[a]", *columns]
    lines.append(",".join(columns))
    width = len(columns)
    t = 0.0
    for _ in range(draw(st.integers(0, 6))):
        cells = draw(st.lists(CELL, min_size=max(width - 1, 0), max_size=width + 1))
        if draw(st.integers(0, 3)):
            t += draw(st.sampled_from([1e-3, 0.5, 0.0, -1.0]))
            cells = [repr(t), *cells[1:]] if cells else [repr(t)]
        lines.append(",".join(cells))
    return "\n".join(lines) + draw(st.sampled_from(["\n", "", "\r\n"]))


@st.composite
def clean_csv_texts(draw: st.DrawFn) -> str:
    """A recorded log's CSV (no header line): finite numbers, increasing times, now and then a bad cell."""
    n = draw(st.integers(1, 3))
    joints = [f"j{i}" for i in range(n)]
    signals = ["q", "tau_J", *draw(st.lists(st.sampled_from(["tau_m", "qd", "f"]), unique=True))]
    columns = ["t", *[f"{s}[{j}]" for s in signals for j in joints]]
    rows = draw(st.integers(0, 8))
    finite = st.floats(-1e6, 1e6, allow_nan=False)
    lines = [",".join(columns)]
    for k in range(rows):
        cells = [repr(k * 1e-3), *[repr(draw(finite)) for _ in columns[1:]]]
        if draw(st.integers(0, 7)) == 0:
            cells[draw(st.integers(0, len(cells) - 1))] = draw(CELL)
        lines.append(",".join(cells))
    return "\n".join(lines) + "\n"


@pytest.mark.filterwarnings("ignore:loadtxt. input contained no data")
@FUZZ
@given(text=st.one_of(csv_texts(), clean_csv_texts()))
def test_csv_reader_on_random_text(within, text: str) -> None:
    path = write("log.csv", text)
    with within(HANG):
        try:
            log = jtfdi.load_log(path)
        except jtfdi.LogError:
            event("refused")
            return
        event("a log")
        check_log(log)


@pytest.mark.filterwarnings("ignore:loadtxt. input contained no data")
@FUZZ
@given(data=st.binary(max_size=200))
def test_csv_reader_on_random_bytes(within, data: bytes) -> None:
    path = write("bytes.csv", b"t,q[a],tau_J[a]\n" + data)
    with within(HANG), contextlib.suppress(jtfdi.LogError):
        check_log(jtfdi.load_log(path))


ARRAY_NAMES = st.sampled_from(["t", "q", "tau_J", "tau_m", "qd", "v_true", "extra.x", "bogus", "header"])


@st.composite
def npz_contents(draw: st.DrawFn) -> bytes:
    rows, n = draw(st.integers(0, 4)), draw(st.integers(1, 2))
    arrays: dict[str, np.ndarray] = {}
    for name in draw(st.lists(ARRAY_NAMES, unique=True, max_size=6)):
        kind = draw(st.sampled_from(["float", "int", "bool", "str", "shape"]))
        shape = (rows,) if name == "t" else (rows, n)
        if kind == "shape":
            shape = draw(st.sampled_from([(), (rows + 1,), (rows, n + 1), (1, 1, 1)]))
        values = draw(
            st.lists(
                st.floats(allow_nan=True, allow_infinity=True),
                min_size=int(np.prod(shape)),
                max_size=int(np.prod(shape)),
            )
        )
        arr = np.array(values, dtype=float).reshape(shape)
        if name == "t" and kind == "float" and arr.size and draw(st.booleans()):
            arr = np.arange(rows) * 1e-3
        with np.errstate(invalid="ignore"):  # 1e308 does not fit an int: any value will do
            as_int = arr.astype(int) if np.all(np.isfinite(arr)) else arr
        arrays[name] = {
            "int": as_int,
            "bool": arr > 0,
            "str": arr.astype(str),
        }.get(kind, arr)
    header = draw(
        st.one_of(
            st.just(
                {"format": "jtfdi-log", "version": 2, "robot": "r", "joint_names": ["a", "b"][:n], "dt": 1e-3}
            ),
            st.dictionaries(
                st.sampled_from(["format", "version", "robot", "joint_names", "dt"]),
                st.sampled_from(["jtfdi-log", 2, 1, None, ["a"], 1e-3, "x"]),
            ),
            st.sampled_from([[1, 2], "text", 3]),
        )
    )
    if draw(st.integers(0, 5)):
        arrays["header"] = np.array(json.dumps(header))
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    data = buf.getvalue()
    cut = draw(st.sampled_from([None, None, None, 10, len(data) // 2, len(data) - 1]))
    return data if cut is None else data[:cut]


@st.composite
def clean_npz_contents(draw: st.DrawFn) -> bytes:
    """A jtfdi NPZ of finite arrays of the right shapes, now and then one entry spoiled."""
    rows, n = draw(st.integers(1, 5)), draw(st.integers(1, 3))
    finite = st.floats(-1e6, 1e6, allow_nan=False)
    arrays = {"t": np.arange(rows) * 1e-3}
    for name in ("q", "tau_J", *draw(st.lists(st.sampled_from(["tau_m", "qd", "v_true"]), unique=True))):
        arrays[name] = np.array(draw(st.lists(finite, min_size=rows * n, max_size=rows * n))).reshape(rows, n)
    header = {"format": "jtfdi-log", "version": 2, "robot": "r", "joint_names": [f"j{i}" for i in range(n)]}
    header["dt"] = 1e-3
    if draw(st.integers(0, 3)) == 0:
        spoil = draw(st.sampled_from(["nan", "shape", "header", "name"]))
        if spoil == "nan":
            arrays["q"] = arrays["q"].copy()
            arrays["q"].flat[0] = np.nan
        elif spoil == "shape":
            arrays["tau_J"] = arrays["tau_J"][:-1]
        elif spoil == "header":
            header["joint_names"] = header["joint_names"] * 2
        else:
            arrays["unknown"] = arrays["t"]
    buf = io.BytesIO()
    np.savez(buf, header=np.array(json.dumps(header)), **arrays)
    return buf.getvalue()


@FUZZ
@given(data=st.one_of(npz_contents(), clean_npz_contents()))
def test_npz_reader_on_random_contents(within, data: bytes) -> None:
    path = write("log.npz", data)
    with within(HANG):
        try:
            log = jtfdi.load_log(path)
        except jtfdi.LogError:
            event("refused")
            return
        event("a log")
        check_log(log)


@FUZZ
@given(data=st.binary(max_size=300))
def test_npz_reader_on_random_bytes(within, data: bytes) -> None:
    assume(not data.startswith(b"PK\x03\x04") or len(data) > 30)
    path = write("bytes.npz", data)
    with within(HANG), contextlib.suppress(jtfdi.LogError):
        check_log(jtfdi.load_log(path))


def test_a_zip_that_is_not_an_npz() -> None:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("header.npy", b"not an array")
    path = write("zip.npz", buf.getvalue())
    with pytest.raises(jtfdi.LogError):
        jtfdi.load_log(path)
