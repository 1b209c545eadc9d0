"""The hardening probe of issue 21: bad inputs, faults, concurrency; each fine, traceback or silent-wrong.

Rebuilds the issue's case families from its text (data loss and security,
silent wrong answers, tracebacks instead of one-line errors, live-grade
timing) and runs each in this process, in a temporary folder:

- fine: the documented outcome (a one-line `JtfdiError`, the right answer,
  the input untouched);
- traceback: any exception that is not a `JtfdiError`;
- silent-wrong: no error, and a wrong result (a replaced input, a dead
  stream, a nonsense diagnosis, a second lock).

    python benchmarks/probe_hardening.py            # every case, a table and the counts
    python benchmarks/probe_hardening.py --verbose  # with each case's outcome detail

Exit status 1 when any case is not fine. The link-side absurd-sample guard
(issue 22) and `Calibration.load` validation (issue 19a) are other issues'
and not probed here.
"""

from __future__ import annotations

import contextlib
import errno
import gzip
import io
import json
import math
import os
import stat
import sys
import tempfile
import threading
import time
import traceback
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

import jtfdi
from jtfdi import exceptions
from jtfdi.cli import main
from jtfdi.exceptions import JtfdiError

try:  # the probe also runs on a tree from before issue 21
    from jtfdi.detection.rotor.detector import GAP_RUN
except ImportError:
    GAP_RUN = 20

ROOT = Path(__file__).resolve().parents[1]
#: (getattr: the probe also runs on a tree from before issue 21, to count what it fixed)
ConcurrentUseError = getattr(exceptions, "ConcurrentUseError", JtfdiError)
FRANKA = ROOT / "tests" / "data" / "franka" / "c3_head.csv.gz"
KINOVA = ROOT / "tests" / "data" / "kinova" / "opti_traj_testing1.csv.gz"
CASES: list[tuple[str, str, Callable[[Path], None]]] = []


class SilentError(AssertionError):
    """The case ran without an error and gave a wrong result."""


def case(family: str, name: str) -> Callable[[Callable[[Path], None]], Callable[[Path], None]]:
    def add(fn: Callable[[Path], None]) -> Callable[[Path], None]:
        CASES.append((family, name, fn))
        return fn

    return add


def expect_error(fn: Callable[[], object], kind: type[BaseException] = JtfdiError, what: str = "") -> None:
    """`fn` must raise `kind` (a JtfdiError by default) with a one-line message; returning is silent-wrong."""
    try:
        fn()
    except kind as err:
        if "\n" in str(err):
            raise SilentError(f"a {type(err).__name__} of several lines") from err
        return
    raise SilentError(what or "accepted without a word")


def cli(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(argv)
    return code, err.getvalue().strip()


def cli_refuses(argv: list[str], *keep: Path, match: str = "") -> None:
    before = [p.read_bytes() for p in keep]
    code, err = cli(argv)
    if "Traceback" in err:
        raise RuntimeError(err.splitlines()[-1])
    changed = [str(p) for p, b in zip(keep, before, strict=True) if p.read_bytes() != b]
    if changed:
        raise SilentError(f"exit {code}, replaced {', '.join(changed)}")
    if code != 2 or len(err.splitlines()) != 1 or match not in err:
        raise SilentError(f"exit {code}: {err!r}")


_LOG: dict[str, Path] = {}


def wrist_log(tmp: Path) -> Path:
    if "npz" not in _LOG:
        log = jtfdi.simulate(jtfdi.load("wrist3"), 0.3, 1e-3, noise=jtfdi.Noise(torque_bound=1e-4), seed=1)
        _LOG["npz"] = log.save(Path(tempfile.mkdtemp(prefix="jtfdi-probe-log-")) / "in.npz")
    copy = tmp / "in.npz"
    copy.write_bytes(_LOG["npz"].read_bytes())
    return copy


# ------------------------------------------------------------------ data loss and security
@case("data loss", "calibrate in.npz --out in.npz")
def _(tmp: Path) -> None:
    log = wrist_log(tmp)
    cli_refuses(["calibrate", str(log), "--out", str(log)], log)


@case("data loss", "calibrate in.npz --out in.json (a hardlink of the log)")
def _(tmp: Path) -> None:
    log = wrist_log(tmp)
    os.link(log, tmp / "in.json")
    cli_refuses(["calibrate", str(log), "--out", str(tmp / "in.json")], log)


@case("data loss", "view in.npz --html in.npz")
def _(tmp: Path) -> None:
    log = wrist_log(tmp)
    cli_refuses(["view", str(log), "--html", str(log)], log)


@case("data loss", "view --html c.json")
def _(tmp: Path) -> None:
    cal = tmp / "c.json"
    cal.write_text("{}")
    cli_refuses(["view", "--robot", "wrist3", "--duration", "0.2", "--html", str(cal)], cal)


@case("data loss", "view in.npz --html alias.html (a symlink of the log)")
def _(tmp: Path) -> None:
    log = wrist_log(tmp)
    (tmp / "alias.html").symlink_to(log)
    cli_refuses(["view", str(log), "--html", str(tmp / "alias.html")], log)


@case("data loss", "convert in.npz --to in.npz")
def _(tmp: Path) -> None:
    log = wrist_log(tmp)
    cli_refuses(["convert", str(log), "--to", str(log)], log)


@case("data loss", "diagnose bag/ --out bag/ (an output inside the input folder)")
def _(tmp: Path) -> None:
    folder = tmp / "run"
    folder.mkdir()
    log = wrist_log(tmp)
    cli_refuses(["diagnose", str(folder), "--out", str(folder)], log, match="inside the input folder")


@case("data loss", "atomic write onto a FIFO")
def _(tmp: Path) -> None:
    from jtfdi.io.files import atomic_write_text

    fifo = tmp / "pipe"
    os.mkfifo(fifo)
    expect_error(lambda: atomic_write_text(fifo, "x"))
    if not stat.S_ISFIFO(os.lstat(fifo).st_mode):
        raise SilentError("the FIFO became a regular file")


@case("data loss", "output path /dev/null (checked, not written)")
def _(tmp: Path) -> None:
    from jtfdi.io.files import check_output_path

    expect_error(lambda: check_output_path("/dev/null"), what="/dev/null would be replaced")


@case("data loss", "a planted CSV.lock symlink")
def _(tmp: Path) -> None:
    from jtfdi.io.files import exclusive_lock

    victim = tmp / "victim"
    victim.write_text("precious")
    (tmp / "runs.csv.lock").symlink_to(victim)

    def take() -> None:
        with exclusive_lock(tmp / "runs.csv"):
            pass

    expect_error(take)
    if victim.read_text() != "precious":
        raise SilentError("the symlink's target was truncated")


for _alias in ("symlink", "hardlink"):

    @case("data loss", f"a {_alias} alias of the CSV takes a second lock")
    def _(tmp: Path, alias: str = _alias) -> None:
        from jtfdi.io.files import exclusive_lock

        csv = tmp / "runs.csv"
        csv.write_text("a\n")
        other = tmp / "other.csv"
        other.symlink_to(csv) if alias == "symlink" else os.link(csv, other)
        with exclusive_lock(csv):

            def second() -> None:
                with exclusive_lock(other):
                    pass

            expect_error(second, what="a second writer locked the same file")


@case("data loss", "a new file respects the umask (027 -> 0640)")
def _(tmp: Path) -> None:
    from jtfdi.io.files import atomic_write_text

    old = os.umask(0o027)
    try:
        atomic_write_text(tmp / "x.txt", "x")
    finally:
        os.umask(old)
    mode = stat.S_IMODE(os.stat(tmp / "x.txt").st_mode)
    if mode != 0o640:
        raise SilentError(f"mode {mode:o}")


@case("data loss", "a replaced file keeps its mode (0604)")
def _(tmp: Path) -> None:
    from jtfdi.io.files import atomic_write_text

    path = tmp / "x.txt"
    path.write_text("a")
    os.chmod(path, 0o604)
    atomic_write_text(path, "b")
    mode = stat.S_IMODE(os.stat(path).st_mode)
    if mode != 0o604:
        raise SilentError(f"mode {mode:o}")


@case("security", "the live MeshCat server listens on loopback only")
def _(tmp: Path) -> None:
    from jtfdi.views.viz import Viewer

    with Viewer(jtfdi.load("wrist3")) as viewer:
        pid = viewer.process.pid  # type: ignore[union-attr]
        inodes = {
            os.readlink(f)[8:-1] for f in Path(f"/proc/{pid}/fd").iterdir() if "socket:" in os.readlink(f)
        }
        wild = []
        for table in ("/proc/net/tcp", "/proc/net/tcp6"):
            for line in Path(table).read_text().splitlines()[1:]:
                f = line.split()
                if f[3] == "0A" and f[9] in inodes and f[1].split(":")[0].strip("0") == "":
                    wild.append(f"{table}: {f[1]}")
        if wild:
            raise SilentError(f"listens on every interface: {wild}")


# ------------------------------------------------------------------ silent wrong answers
def _slow_log() -> jtfdi.Log:
    return jtfdi.simulate(
        jtfdi.load("wrist3"),
        2.0,
        4e-3,
        faults=[jtfdi.StepFault(1, 2e-3, 1.0)],
        noise=jtfdi.Noise(torque_bound=1e-4),
        seed=5,
    )


def _feed(det: jtfdi.Detector, t: np.ndarray, log: jtfdi.Log) -> None:
    for j in range(len(t)):
        det.update(float(t[j]), log.q[j], log.tau_m[j], log.tau_J[j])


for _period in (1e-3, 2e-3, 1.2e-3):

    @case("silent wrong", f"Detector(dt={_period:g}) on 4 ms data")
    def _(tmp: Path, period: float = _period) -> None:
        log = _slow_log()
        det = jtfdi.Detector(jtfdi.load("wrist3"), k=10.0, noise_bound=1e-4, dt=period)
        try:
            _feed(det, log.t, log)
        except JtfdiError:
            return
        if len(det.restarts) >= GAP_RUN and not det.events:
            raise SilentError(f"{len(det.restarts)} restarts, no event, no warning")


@case("silent wrong", "a period inferred from a short first step")
def _(tmp: Path) -> None:
    log = _slow_log()
    t = log.t.copy()
    t[1] = 5e-4
    det = jtfdi.Detector(jtfdi.load("wrist3"), k=10.0, noise_bound=1e-4)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        _feed(det, t, log)
    if len(det.restarts) >= GAP_RUN or not any("inferred" in str(w.message) for w in seen):
        raise SilentError(f"{len(det.restarts)} restarts, {len(seen)} warnings")


for _far in (1e9, 1e4, 50.0):

    @case("silent wrong", f"one stamp at t = {_far:g} s in a stream")
    def _(tmp: Path, far: float = _far) -> None:
        log = _slow_log()
        t = log.t.copy()
        t[100] = far
        det = jtfdi.Detector(jtfdi.load("wrist3"), k=10.0, noise_bound=1e-4, dt=4e-3)
        refused = 0
        for j in range(len(t)):
            try:
                det.update(float(t[j]), log.q[j], log.tau_m[j], log.tau_J[j])
            except JtfdiError:
                refused += 1
        if refused > 1 or not det.events:
            raise SilentError(f"{refused} samples refused after it, events {det.events}")


def _franka(time_scale: float, q_scale: float) -> str:
    with gzip.open(FRANKA, "rt") as fh:
        lines = fh.read().splitlines()
    cols = lines[0].split(",")
    rows = np.array([[float(x) for x in line.split(",")] for line in lines[1:]])
    rows[:, cols.index("time")] *= time_scale
    for j in range(7):
        rows[:, cols.index(f"q{j}")] *= q_scale
    return "\n".join([lines[0], *(",".join(repr(float(x)) for x in r) for r in rows)]) + "\n"


for _label, _ts, _qs in (
    ("time in ms", 1e3, 1.0),
    ("time in us", 1e6, 1.0),
    ("time in ns", 1e9, 1.0),
    ("q in degrees", 1.0, 180 / math.pi),
):

    @case("silent wrong", f"Franka log with {_label}")
    def _(tmp: Path, ts: float = _ts, qs: float = _qs) -> None:
        path = tmp / "f.csv"
        path.write_text(_franka(ts, qs))
        expect_error(lambda: jtfdi.load_log(path, format="franka"), what="read without a word")


@case("silent wrong", "Kinova log with Time in seconds")
def _(tmp: Path) -> None:
    with gzip.open(KINOVA, "rt") as fh:
        lines = fh.read().splitlines()
    out = [lines[0]] + [f"{float(r.partition(',')[0]) * 1e-3!r},{r.partition(',')[2]}" for r in lines[1:]]
    path = tmp / "k.csv"
    path.write_text("\n".join(out) + "\n")
    expect_error(lambda: jtfdi.load_log(path, format="kinova"), what="read without a word")


def _bag(tmp: Path, names: tuple[str, ...]) -> Path:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    path = tmp / "bag"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=ts)
        for k in range(5):
            stamp = ts.types["builtin_interfaces/msg/Time"](sec=1, nanosec=k * 1_000_000)
            msg = ts.types["sensor_msgs/msg/JointState"](
                header=ts.types["std_msgs/msg/Header"](stamp=stamp, frame_id=""),
                name=list(names),
                position=np.arange(len(names), dtype=float) * 0.1,
                velocity=np.zeros(len(names)),
                effort=np.arange(len(names), dtype=float),
            )
            w.write(conn, 1_000_000_000 + k * 1_000_000, ts.serialize_cdr(msg, "sensor_msgs/msg/JointState"))
    return path


@case("silent wrong", "a joint named twice in a JointState")
def _(tmp: Path) -> None:
    from jtfdi.io.rosbag import read_rosbag

    path = _bag(tmp, ("joint1", "joint2", "joint2", "joint3"))
    expect_error(lambda: read_rosbag(path, robot=jtfdi.load("wrist3")), what="last one wins")


@case("silent wrong", "two joints renamed onto one by a mapping")
def _(tmp: Path) -> None:
    from jtfdi.io.rosbag import read_rosbag

    path = _bag(tmp, ("a", "joint1", "joint2", "joint3"))
    table = {
        "signals": {"q": "/joint_states:position", "tau_J": "/joint_states:effort"},
        "joints": {"rename": {"a": "joint1"}},
    }
    expect_error(lambda: read_rosbag(path, mapping=table, robot=jtfdi.load("wrist3")), what="last one wins")


@case("silent wrong", "10 % jitter: compiled step equals the expm reference")
def _(tmp: Path) -> None:
    log = _slow_log()
    rng = np.random.default_rng(7)
    t = np.r_[0.0, np.cumsum(4e-3 * (1 + 0.1 * rng.uniform(-1, 1, len(log.t) - 1)))]
    a = jtfdi.Detector(jtfdi.load("wrist3"), k=10.0, noise_bound=1e-4, dt=4e-3, kernel="numba")
    b = jtfdi.Detector(jtfdi.load("wrist3"), k=10.0, noise_bound=1e-4, dt=4e-3, kernel="python")
    worst = 0.0
    for j in range(len(t)):
        sa = a.update(float(t[j]), log.q[j], log.tau_m[j], log.tau_J[j])
        sb = b.update(float(t[j]), log.q[j], log.tau_m[j], log.tau_J[j])
        worst = max(worst, float(np.max(np.abs(sa.q_tilde - sb.q_tilde))))
    if worst > 1e-12:
        raise SilentError(f"residuals differ by {worst:.3g} rad")


# ------------------------------------------------------------------ tracebacks
DEEP = sys.getrecursionlimit() * 4


@case("traceback", "NPZ header nested 4x the recursion limit")
def _(tmp: Path) -> None:
    log = wrist_log(tmp)
    with np.load(log) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["header"] = np.array(str(arrays["header"])[:-1] + ', "d": ' + "[" * DEEP + "]" * DEEP + "}")
    np.savez(tmp / "deep.npz", **arrays)
    expect_error(lambda: jtfdi.load_log(tmp / "deep.npz"))


@case("traceback", "CSV header line nested 4x the recursion limit")
def _(tmp: Path) -> None:
    (tmp / "deep.csv").write_text(
        '# {"a": ' + "[" * DEEP + "]" * DEEP + "}\nt,q[j],tau_J[j]\n0,0,0\n0.001,0,0\n"
    )
    expect_error(lambda: jtfdi.load_log(tmp / "deep.csv"))


@case("traceback", "mapping TOML nested 4x the recursion limit")
def _(tmp: Path) -> None:
    from jtfdi.io.rosbag import load_mapping

    (tmp / "deep.toml").write_text("x = " + "[" * DEEP + "]" * DEEP + "\n")
    expect_error(lambda: load_mapping(tmp / "deep.toml"))


for _shape in ((10**14, 3), (10**9, 3), (2**62,)):

    @case("traceback", f"NPZ member header claiming shape {_shape}")
    def _(tmp: Path, shape: tuple[int, ...] = _shape) -> None:
        log = wrist_log(tmp)
        bad = tmp / "huge.npz"
        with zipfile.ZipFile(log) as src, zipfile.ZipFile(bad, "w") as dst:
            for info in src.infolist():
                if info.filename == "q.npy":
                    buf = io.BytesIO()
                    np.lib.format.write_array_header_1_0(
                        buf, {"descr": "<f8", "fortran_order": False, "shape": shape}
                    )
                    dst.writestr("q.npy", buf.getvalue() + b"\0" * 64)
                else:
                    dst.writestr(info, src.read(info))
        expect_error(lambda: jtfdi.load_log(bad))


@case("traceback", "simulate --duration 1e9")
def _(tmp: Path) -> None:
    cli_refuses(["simulate", "--robot", "wrist3", "--duration", "1e9", "--out", str(tmp / "x.npz")])


for _meta in (
    {"noise_bound": "lots"},
    {"noise_bound": [1, "x", 2]},
    {"noise": {"torque_bound": "big"}},
    {"q_resolution": {}},
):

    @case("traceback", f"metadata {json.dumps(_meta)}")
    def _(tmp: Path, meta: dict = _meta) -> None:
        log = jtfdi.load_log(wrist_log(tmp))
        bad = jtfdi.Log(
            t=log.t,
            q=log.q,
            tau_J=log.tau_J,
            tau_m=log.tau_m,
            robot=log.robot,
            joint_names=log.joint_names,
            dt=log.dt,
            metadata=meta,
        )
        expect_error(lambda: jtfdi.diagnose(jtfdi.load("wrist3"), bad, k=10.0))


for _unwrap in (5, 1.5, True, {"a": 1}):

    @case("traceback", f"mapping unwrap = {_unwrap!r}")
    def _(tmp: Path, unwrap: object = _unwrap) -> None:
        from jtfdi.io.rosbag import mapping_from_dict

        table = {"signals": {"q": "/js:position", "tau_J": "/js:effort"}, "unwrap": unwrap}
        expect_error(lambda: mapping_from_dict(table))


for _fmt, _opts in (("franka", {"bogus": 1}), ("kinova", {"speed": 2}), ("franka", {"repeat": "keep"})):

    @case("traceback", f"unknown option {list(_opts)} to the {_fmt} reader")
    def _(tmp: Path, fmt: str = _fmt, opts: dict = _opts) -> None:
        path = FRANKA if fmt == "franka" else KINOVA
        expect_error(lambda: jtfdi.load_log(path, format=fmt, **opts))


for _seed in range(8):

    @case("traceback", f"random bytes in a .bag (seed {_seed})")
    def _(tmp: Path, seed: int = _seed) -> None:
        from jtfdi.io.rosbag import read_rosbag

        rng = np.random.default_rng(seed)
        path = tmp / "junk.bag"
        path.write_bytes((b"#ROSBAG V2.0\n" if seed % 2 else b"") + rng.bytes(3000))
        expect_error(lambda: read_rosbag(path))


@case("traceback", "a FIFO read as a bag")
def _(tmp: Path) -> None:
    from jtfdi.io.rosbag import read_rosbag

    os.mkfifo(tmp / "pipe")
    expect_error(lambda: read_rosbag(tmp / "pipe"))


@case("traceback", "a FIFO read as a log")
def _(tmp: Path) -> None:
    os.mkfifo(tmp / "pipe.npz")
    expect_error(lambda: jtfdi.load_log(tmp / "pipe.npz"))


@case("traceback", "disk full while saving a log")
def _(tmp: Path) -> None:
    log = jtfdi.load_log(wrist_log(tmp))
    real = os.fsync

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    os.fsync = full
    try:
        expect_error(lambda: log.save(tmp / "out.npz"))
    finally:
        os.fsync = real


for _where in ("/proc/self/x.npz", "/sys/x.npz", "/proc/x.npz"):

    @case("traceback", f"simulate --out {_where}")
    def _(tmp: Path, where: str = _where) -> None:
        cli_refuses(["simulate", "--robot", "wrist3", "--duration", "0.01", "--out", where])


# ------------------------------------------------------------------ live-grade timing
@case("timing", "update at 10 % jitter within 2x of the constant step")
def _(tmp: Path) -> None:
    robot = jtfdi.load("panda")

    def median(jitter: float) -> float:
        det = jtfdi.Detector(robot, dt=1e-3, noise_bound=0.05)
        rng = np.random.default_rng(0)
        q, z = robot.neutral(), np.zeros(robot.n)
        t, out = 0.0, []
        for _ in range(1500):
            t += 1e-3 * (1 + jitter * rng.uniform(-1, 1))
            a = time.perf_counter()
            det.update(t, q, z, z)
            out.append(time.perf_counter() - a)
        return float(np.median(out[300:]))

    base, jit = median(0.0), median(0.1)
    if jit > 2 * base:
        raise SilentError(f"{jit * 1e6:.1f} us against {base * 1e6:.1f} us")


@case("timing", "a Detector fed from two threads at once")
def _(tmp: Path) -> None:
    robot = jtfdi.load("wrist3")
    det = jtfdi.Detector(robot, k=10.0, noise_bound=1e-4, dt=1e-3)
    errors: list[BaseException] = []
    clash = threading.Event()

    def feed(offset: float) -> None:
        for i in range(3000):
            try:
                det.update(offset + i * 1e-3, np.zeros(3), np.zeros(3), np.zeros(3))
            except ConcurrentUseError:
                clash.set()
            except JtfdiError as err:  # time not increasing: the other thread's samples
                errors.append(err)

    threads = [threading.Thread(target=feed, args=(o,)) for o in (0.0, 0.0005)]
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        for th in threads:
            th.start()
        for th in threads:
            th.join()
    finally:
        sys.setswitchinterval(old)
    state_ok = all(np.all(np.isfinite(v)) for v in det.state.values())
    if not state_ok:
        raise SilentError("the state is corrupt")


def run() -> int:
    counts = {"fine": 0, "traceback": 0, "silent-wrong": 0}
    verbose = "--verbose" in sys.argv
    rows = []
    for family, name, fn in CASES:
        with tempfile.TemporaryDirectory(prefix="jtfdi-probe-") as tmp, warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                fn(Path(tmp))
                verdict, detail = "fine", ""
            except SilentError as err:
                verdict, detail = "silent-wrong", str(err)
            except Exception as err:  # the probe counts what escapes
                verdict = "traceback"
                detail = f"{type(err).__name__}: {err}"
                if verbose:
                    detail += "\n" + traceback.format_exc()
        counts[verdict] += 1
        rows.append((family, name, verdict, detail))
        print(
            f"{verdict:<13} {family:<13} {name}"
            + (f"  -- {detail}" if detail and (verbose or verdict != "fine") else "")
        )
    print(
        f"\n{len(CASES)} cases: {counts['fine']} fine, {counts['traceback']} tracebacks, "
        f"{counts['silent-wrong']} silent wrong"
    )
    return 0 if counts["fine"] == len(CASES) else 1


if __name__ == "__main__":
    sys.exit(run())
