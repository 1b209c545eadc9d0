"""MeshCat view: the Replay checks, the static page rendered in headless Chromium, the live server."""

from __future__ import annotations

import base64
import contextlib
import os
import re
import signal
import socket
import struct
import subprocess
import time
from pathlib import Path
from urllib.parse import urlparse

import numpy as np
import pytest

import jtfdi
from jtfdi.views.viz import FAULT_RED, Replay, Viewer, save_html, static_html

CHROMIUM = Path("/usr/bin/chromium")
FAULT_JOINT = 3  # 0-based, as in the Python API
FAULT_TIME = 1.0  # [s]


def smooth_replay(
    rob: jtfdi.Robot, duration: float = 3.0, dt: float = 0.01, joint: int = FAULT_JOINT
) -> Replay:
    """Smooth motion about the neutral pose; `joint` crosses its threshold and fires at FAULT_TIME."""
    t = np.arange(0.0, duration + 1e-9, dt)
    phase = 2 * np.pi * 0.25 * t
    q = rob.neutral() + 0.3 * np.sin(phase)[:, None] * np.linspace(1.0, 0.4, rob.n)
    level = np.tile(0.2 + 0.1 * np.sin(phase)[:, None] ** 2, (1, rob.n))
    level[:, joint] = t / FAULT_TIME
    fired = np.zeros((t.size, rob.n), dtype=bool)
    fired[t >= FAULT_TIME, joint] = True
    return Replay(t=t, q=q, level=level, fired=fired, title="test replay")


# ---------------------------------------------------------------- Replay and arguments
def good() -> dict:
    t = np.linspace(0.0, 1.0, 5)
    return {"t": t, "q": np.zeros((5, 3)), "level": np.zeros((5, 3)), "fired": np.zeros((5, 3), bool)}


def with_(**kw: object) -> dict:
    out = good()
    out.update(kw)
    return out


BAD_REPLAYS = [
    (with_(t=np.zeros((5, 1))), r"`t` must have shape \(T,\)"),
    (with_(t=np.array([])), r"`t` must have shape \(T,\) with T >= 1"),
    (with_(t=np.array([0.0, 0.1, np.nan, 0.3, 0.4])), r"`t` must be finite"),
    (with_(t=np.array([0.0, 0.1, 0.1, 0.3, 0.4])), r"`t` must be strictly increasing; t\[1\]"),
    (with_(t=["a"] * 5), r"`t` must be an array of numbers"),
    (with_(q=np.zeros((4, 3))), r"`q` must have shape \(5, n\)"),
    (with_(q=np.zeros(5)), r"`q` must have shape \(5, n\)"),
    (with_(q=np.full((5, 3), np.inf)), r"`q` must be finite"),
    (with_(level=np.zeros((5, 2))), r"`level` must have shape \(5, 3\)"),
    (with_(level=-np.ones((5, 3))), r"`level` must be >= 0"),
    (with_(level=np.full((5, 3), np.nan)), r"`level` must be >= 0"),
    (with_(fired=np.zeros((5, 2), bool)), r"`fired` must have shape \(5, 3\)"),
    (with_(fired=np.full((5, 3), 0.5)), r"`fired` must be boolean"),
    (with_(fired=np.full((5, 3), 2)), r"`fired` must be boolean"),
    (with_(title=3), r"`title` must be a string"),
]


@pytest.mark.parametrize(("kwargs", "match"), BAD_REPLAYS)
def test_bad_replay(kwargs: dict, match: str) -> None:
    with pytest.raises(jtfdi.InputError, match=match):
        Replay(**kwargs)


def test_replay_is_a_frozen_copy() -> None:
    kw = with_(level=np.array([[0, 0, np.inf]] * 5), fired=np.array([[0, 1, 0]] * 5))
    rep = Replay(**kw)
    kw["q"][:] = 1.0
    assert np.all(rep.q == 0.0)
    assert rep.fired.dtype == bool
    with pytest.raises(ValueError):
        rep.q[0, 0] = 1.0
    with pytest.raises(AttributeError):
        rep.title = "x"  # type: ignore[misc]


def test_fire_times() -> None:
    t = np.linspace(0.0, 0.9, 10)
    fired = np.zeros((10, 3), bool)
    fired[4:, 0] = True
    fired[[2, 7], 2] = True
    rep = Replay(t=t, q=np.zeros((10, 3)), level=np.zeros((10, 3)), fired=fired)
    np.testing.assert_allclose(rep.fire_times(), [t[4], np.inf, t[2]])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"speed": 0.0}, r"`speed` must be a finite number > 0"),
        ({"speed": float("inf")}, r"`speed` must be a finite number > 0"),
        ({"fps": -30}, r"`fps` must be a finite number > 0"),
    ],
)
def test_bad_playback_arguments(robot, kwargs: dict, match: str) -> None:
    wrist = robot("wrist3")
    with pytest.raises(jtfdi.InputError, match=match):
        static_html(wrist, Replay(**good()), **kwargs)


def test_replay_must_match_the_robot(robot) -> None:
    panda = robot("panda")
    with pytest.raises(
        jtfdi.InputError, match=r"`replay` has 3 joints but robot 'panda' has 7: panda_joint1"
    ):
        static_html(panda, Replay(**good()))
    with pytest.raises(jtfdi.InputError, match=r"`replay` must be a jtfdi.views.Replay, got dict"):
        static_html(panda, good())  # type: ignore[arg-type]


# ---------------------------------------------------------------- the page's commands
def page_commands(page: str) -> list[dict]:
    """Decode the meshcat commands inlined in a static page (independently of jtfdi.viz)."""
    import umsgpack

    blobs = re.findall(r'^\s*"([A-Za-z0-9+/=]{8,})",?$', page, flags=re.M)
    return [umsgpack.unpackb(base64.b64decode(b)) for b in blobs]


def visible_at(commands: list[dict], path: str, time: float) -> bool:
    """`visible` of the node at `path` at animation time [s], from the set_animation keys."""
    (anim,) = [c for c in commands if c["type"] == "set_animation"]
    for a in anim["animations"]:
        if a["path"] == path:
            fps = a["clip"]["fps"]
            (track,) = [tr for tr in a["clip"]["tracks"] if tr["name"] == ".visible"]
            keys = [k for k in track["keys"] if k["time"] / fps <= time + 1e-12]
            return bool(keys[-1]["value"])
    raise AssertionError(f"no animation of {path}")


def test_red_copies_are_the_fired_joints_child_body(robot) -> None:
    wrist = robot("wrist3")
    rep = smooth_replay(wrist, duration=2.0, joint=2)
    fired = np.array(rep.fired)
    fired[rep.t >= 1.5, 0] = True  # a second joint, later
    rep = Replay(t=rep.t, q=rep.q, level=rep.level, fired=fired)
    speed = 2.0
    commands = page_commands(static_html(wrist, rep, speed=speed, fps=25))
    red = {
        c["path"].rsplit("/", 1)[-1] for c in commands if c["type"] == "set_object" and "/red/" in c["path"]
    }
    geom = wrist.visual_model()
    # Independent: the child body of joint i is the one whose parent joint is i + 1 in the model.
    expected = {o.name for o in geom.geometryObjects if o.parentJoint in (1, 3)}
    assert red == expected and len(red) == 2
    for name in red:
        normal = f"/meshcat/jtfdi/robot/visuals/{name}"
        copy = f"/meshcat/jtfdi/red/{name}"
        fire = 1.5 if geom.geometryObjects[geom.getGeometryId(name)].parentJoint == 1 else FAULT_TIME
        before, after = (fire - 0.05) / speed, (fire + 0.05) / speed
        assert visible_at(commands, normal, before) and not visible_at(commands, copy, before)
        assert visible_at(commands, copy, after) and not visible_at(commands, normal, after)
        assert visible_at(commands, copy, rep.duration / speed)


def test_a_urdf_next_to_its_meshes(tmp_path: Path) -> None:
    """A URDF with relative STL paths and a primitive: both links get a red copy."""
    (tmp_path / "meshes").mkdir()
    corners = np.array([[x, y, z] for x in (-0.05, 0.05) for y in (-0.05, 0.05) for z in (0.0, 0.1)])
    faces = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1)]
    faces += [(2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]
    stl = b"\0" * 80 + struct.pack("<I", len(faces))
    for a, b, c in faces:
        stl += struct.pack("<12fH", 0, 0, 0, *corners[a], *corners[b], *corners[c], 0)
    (tmp_path / "meshes" / "box.stl").write_bytes(stl)
    limit = '<limit lower="-3" upper="3" effort="10" velocity="2"/>'
    (tmp_path / "arm.urdf").write_text(f"""<robot name="own2">
  <link name="base"><visual><geometry><mesh filename="meshes/box.stl"/></geometry></visual></link>
  <link name="l1"><visual><geometry><mesh filename="meshes/box.stl" scale="0.5 0.5 2"/></geometry>
    </visual></link>
  <link name="l2"><visual><geometry><box size="0.05 0.05 0.3"/></geometry></visual></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 0 1"/>{limit}</joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.4"/>
    <axis xyz="0 1 0"/>{limit}</joint>
</robot>""")
    arm = jtfdi.from_urdf(tmp_path / "arm.urdf", rotor_inertia=1e-5, gear_ratio=50)
    t = np.linspace(0.0, 1.0, 11)
    fired = np.zeros((11, 2), bool)
    fired[5:, :] = True
    rep = Replay(t=t, q=np.zeros((11, 2)), level=np.ones((11, 2)), fired=fired)
    out = save_html(arm, rep, tmp_path / "out.html")
    commands = page_commands(out.read_text())
    red = {c["path"]: c["object"] for c in commands if c["type"] == "set_object" and "/red/" in c["path"]}
    assert set(red) == {"/meshcat/jtfdi/red/l1_0", "/meshcat/jtfdi/red/l2_0"}
    for obj in red.values():
        (material,) = obj["materials"]
        assert material["color"] == FAULT_RED
    assert red["/meshcat/jtfdi/red/l1_0"]["geometries"][0]["format"] == "stl"


# ---------------------------------------------------------------- headless Chromium
#: Wall-clock limit of the whole Chromium test: it fails only if the page never gets ready in it.
#: The virtual-time budget decides what the page shows; the wall clock only how long that takes
#: on a busy machine, so the budgets grow until the page is ready, never a fixed deadline.
CHROMIUM_LIMIT_S = 900.0
#: Wall-clock limit of one browser run: headless Chromium sometimes never ends a virtual-time
#: budget on the playing page (seen in CI and locally, once in many runs); such a run is killed
#: and the shot taken again by a new browser, instead of waiting out the whole limit.
CHROMIUM_ATTEMPT_S = 120.0


def chromium(args: list[str], tmp: Path, wall_s: float) -> str:
    """Run headless Chromium with `args` (own profile, own process group); its stdout."""
    profile = tmp / f"profile{len(list(tmp.glob('profile*')))}"
    cmd = [
        str(CHROMIUM),
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-breakpad",
        f"--user-data-dir={profile}",
        "--window-size=800,600",
        *args,
    ]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, start_new_session=True, text=True
    )
    try:
        out, _ = proc.communicate(timeout=max(wall_s, 1.0))
    except subprocess.TimeoutExpired:
        out = ""
    finally:
        # The browser's helpers share its process group: end them all, finished or not.
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
    return out or ""


def ready_budget(url: str, tmp: Path, deadline: float) -> int:
    """The virtual-time budget [ms] after which the page reports `data-jtfdi-ready` (doubling)."""
    budget = 500
    while time.monotonic() < deadline:
        wall = min(CHROMIUM_ATTEMPT_S, deadline - time.monotonic())
        dom = chromium([f"--virtual-time-budget={budget}", "--dump-dom", url], tmp, wall)
        if 'data-jtfdi-ready="1"' in dom:
            return budget
        budget *= 2
    raise AssertionError(f"the page never set data-jtfdi-ready within {CHROMIUM_LIMIT_S} s of wall clock")


def screenshot(url: str, budget: int, tmp: Path, deadline: float) -> np.ndarray:
    """(600, 800, 3) RGB screenshot of `url` once the robot is drawn, retried with a larger budget."""
    image = pytest.importorskip("PIL.Image", reason="Pillow (a meshcat dependency) reads the screenshots")
    while time.monotonic() < deadline:
        out = tmp / f"shot{len(list(tmp.glob('shot*')))}.png"
        wall = min(CHROMIUM_ATTEMPT_S, deadline - time.monotonic())
        chromium([f"--screenshot={out}", f"--virtual-time-budget={budget}", url], tmp, wall)
        if out.exists():
            img = np.asarray(image.open(out).convert("RGB")).astype(int)
            if drawn_pixels(img) > 5000:
                return img
            budget *= 2  # drawn too early: more virtual time (a run that hung keeps its budget)
    raise AssertionError(
        f"headless Chromium drew no robot for {url} within {CHROMIUM_LIMIT_S} s of wall clock"
    )


def red_pixels(img: np.ndarray) -> int:
    """Pixels of the fault red: strong red channel, green and blue well below it.

    The marker colours (green, amber G/R = 0.69, magenta B/R = 0.9), the white and
    black Panda, the blue background and the HUD all fail this test.
    """
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(np.sum((r > 120) & (g < 0.45 * r) & (b < 0.45 * r)))


def drawn_pixels(img: np.ndarray) -> int:
    """Pixels that differ from the background (a vertical gradient: the row's median), below the HUD."""
    body = img[70:]
    background = np.median(body, axis=1, keepdims=True)
    return int(np.sum(np.abs(body - background).max(axis=2) > 40))


@pytest.mark.slow
@pytest.mark.skipif(
    not CHROMIUM.exists(), reason="headless Chromium (Debian package `chromium`) not installed"
)
def test_static_page_renders_the_fault_in_red(robot, tmp_path: Path) -> None:
    """Once ready, the page shows no red before the fault and the faulty link red after it.

    The wrist's page (primitives, no meshes: small) is shot one browser at a time, each
    after the virtual time the page needed to report itself ready, so the machine's load
    changes how long the test takes, not what it sees.
    """
    wrist = robot("wrist3")
    joint = 2
    page = save_html(wrist, smooth_replay(wrist, joint=joint), tmp_path / "wrist.html")
    url = page.resolve().as_uri()
    deadline = time.monotonic() + CHROMIUM_LIMIT_S
    ready = ready_budget(f"{url}#t={FAULT_TIME - 0.5}", tmp_path, deadline)
    before = screenshot(f"{url}#t={FAULT_TIME - 0.5}", ready, tmp_path, deadline)  # paused before the fault
    after = screenshot(f"{url}#t={FAULT_TIME + 1.0}", ready, tmp_path, deadline)  # paused a second after it
    played = screenshot(url, ready + 2500, tmp_path, deadline)  # playing from load, 2.5 s on: past the fault
    for img in (before, after, played):
        assert drawn_pixels(img) > 5000, "the robot is not drawn"
    assert red_pixels(before) <= 20, f"red before the fault: {red_pixels(before)} pixels"
    assert red_pixels(after) >= 300, f"no red link after the fault: {red_pixels(after)} pixels"
    assert red_pixels(played) >= 300, f"no red link at the end of playback: {red_pixels(played)} pixels"


# ---------------------------------------------------------------- live server
def port_free(port: int) -> bool:
    """A new server could listen on `port` (SO_REUSEADDR, as servers do: TIME_WAIT is free)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
        return True


def listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def children() -> set[int]:
    """Pids whose parent is this process."""
    out = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == os.getpid():
            out.add(int(stat.parent.name))
    return out


def test_live_server_starts_and_stops_cleanly(robot) -> None:
    wrist = robot("wrist3")
    before = children()
    with Viewer(wrist) as viewer:
        url = urlparse(viewer.url)
        assert url.scheme == "http" and url.hostname == "127.0.0.1"
        proc = viewer.process
        assert proc is not None and proc.poll() is None
        zmq_port = int(viewer.zmq_url.rsplit(":", 1)[1])
        assert url.port is not None
        assert not port_free(url.port) and not port_free(zmq_port)
        assert listening(url.port) and listening(zmq_port)
        assert proc.pid in children() - before
        viewer.play(smooth_replay(wrist, duration=1.0, joint=2), speed=2.0)
        with pytest.raises(jtfdi.InputError, match="`replay` has 7 joints but robot 'wrist3' has 3"):
            viewer.play(smooth_replay(robot("panda"), duration=0.2))
    assert proc.poll() is not None
    with pytest.raises(ProcessLookupError):
        os.kill(proc.pid, 0)
    assert children() - before == set()
    assert port_free(url.port) and port_free(zmq_port)
    assert not listening(url.port) and not listening(zmq_port)
    assert viewer.process is None
    viewer.close()  # idempotent
    with pytest.raises(jtfdi.InputError, match="closed"):
        viewer.play(smooth_replay(wrist, duration=0.2, joint=2))


def test_a_link_is_red_only_while_its_joint_fires(robot) -> None:
    """Two touches on joint 2 (0.5-0.8 s and 1.4-1.6 s): red during each, its own colour between and after."""
    wrist = robot("wrist3")
    rep = smooth_replay(wrist, duration=2.0, joint=2)
    fired = np.zeros_like(rep.fired)
    fired[(rep.t >= 0.5) & (rep.t < 0.8), 2] = True
    fired[(rep.t >= 1.4) & (rep.t < 1.6), 2] = True
    rep = Replay(t=rep.t, q=rep.q, level=rep.level, fired=fired)
    commands = page_commands(static_html(wrist, rep, speed=1.0, fps=25))
    geom = wrist.visual_model()
    (name,) = [o.name for o in geom.geometryObjects if o.parentJoint == 3]
    normal, copy = f"/meshcat/jtfdi/robot/visuals/{name}", f"/meshcat/jtfdi/red/{name}"
    for at, red in ((0.3, False), (0.6, True), (1.1, False), (1.5, True), (1.9, False)):
        assert visible_at(commands, copy, at) == red and visible_at(commands, normal, at) != red, at


def test_links_without_meshes_are_drawn_as_shapes_and_a_missing_mesh_warns(tmp_path: Path) -> None:
    """A URDF with no visuals: one capsule per link; a missing mesh file: shapes and a warning, no error."""
    limit = '<limit lower="-3" upper="3" effort="10" velocity="2"/>'
    joints = "".join(
        f'<joint name="j{i}" type="revolute"><parent link="l{i - 1}"/><child link="l{i}"/>'
        f'<origin xyz="0 0 0.3"/><axis xyz="0 {i % 2} {1 - i % 2}"/>{limit}</joint>'
        for i in range(1, 4)
    )
    links = "".join(
        f'<link name="l{i}"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" '
        f'iyy="0.01" iyz="0" izz="0.01"/></inertial></link>'
        for i in range(4)
    )
    (tmp_path / "bare.urdf").write_text(f'<robot name="bare">{links}{joints}</robot>')
    arm = jtfdi.from_urdf(tmp_path / "bare.urdf", rotor_inertia=1e-5, gear_ratio=50)
    t = np.linspace(0.0, 1.0, 11)
    fired = np.zeros((11, 3), bool)
    fired[5:, 1] = True
    rep = Replay(t=t, q=np.zeros((11, 3)), level=np.ones((11, 3)), fired=fired)
    commands = page_commands(static_html(arm, rep))
    shapes = {c["path"] for c in commands if c["type"] == "set_object" and "jtfdi_link_" in c["path"]}
    assert {p.rsplit("/", 1)[-1] for p in shapes} == {"jtfdi_link_1", "jtfdi_link_2", "jtfdi_link_3"}
    assert any("/red/jtfdi_link_2" in p for p in shapes)  # the fired joint's link has its red copy
    missing = (
        (tmp_path / "bare.urdf")
        .read_text()
        .replace(
            '<link name="l2">',
            '<link name="l2"><visual><geometry><mesh filename="gone.stl"/></geometry></visual>',
        )
    )
    (tmp_path / "missing.urdf").write_text(missing)
    arm = jtfdi.from_urdf(tmp_path / "missing.urdf", rotor_inertia=1e-5, gear_ratio=50)
    with pytest.warns(jtfdi.ModelWarning, match="gone.stl"):
        page = static_html(arm, rep)
    assert "jtfdi_link_3" in str(page_commands(page))
