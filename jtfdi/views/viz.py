"""MeshCat view of a diagnosis: the arm replays q(t) and a link is red while its joint's signature fires."""

from __future__ import annotations

import base64
import contextlib
import html
import io
import json
import math
import os
import subprocess
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from ..exceptions import InputError, ModelWarning, RobotFileError
from ..io.files import atomic_write_text, check_output_path
from ..model.kinematics import local_axes

if TYPE_CHECKING:
    from ..model.robot import Robot

#: Colour of a link whose joint's signature has fired (0xRRGGBB).
FAULT_RED = 0xDC1414
#: Axis-marker colours by residual level |q_tilde_i| / l_i: below 0.5, below 1, at or above 1.
#: None of them is red, so red on screen always means a fired signature.
LEVEL_COLOURS = {"ok": 0x2CA02C, "near": 0xFFB000, "over": 0xB000C8}
_LEVEL_BANDS = (("ok", 0.0, 0.5), ("near", 0.5, 1.0), ("over", 1.0, math.inf))
#: Marker length at level 0 and its growth per unit level (capped at `_LEVEL_CAP`), in robot sizes.
_MARKER_LENGTH = 0.24
_MARKER_GROWTH = 0.12
_MARKER_RADIUS = 0.009
_LEVEL_CAP = 2.0

_ROOT = "jtfdi"
_ROBOT = f"{_ROOT}/robot"
_RED = f"{_ROOT}/red"
_AXES = f"{_ROOT}/axes"


# --------------------------------------------------------------------------- input
@dataclass(frozen=True)
class Replay:
    """What the view replays: the motion and, per joint, the residual level and the signature.

    Attributes:
        t: (T,) sample times [s], strictly increasing.
        q: (T, n) joint angles [rad].
        level: (T, n) residual relative to its threshold, `|q_tilde_i| / l_i` [-]
            (>= 0, may be inf).
        fired: (T, n) signature `r_i` of each sample, eq. (27) [bool].
        title: shown above the view.
    """

    t: np.ndarray
    q: np.ndarray
    level: np.ndarray
    fired: np.ndarray
    title: str = ""

    def __post_init__(self) -> None:
        t = _float_array(self.t, "t")
        if t.ndim != 1 or t.size == 0:
            raise InputError(f"`t` must have shape (T,) with T >= 1, got {t.shape}")
        if not np.all(np.isfinite(t)):
            raise InputError("`t` must be finite")
        if t.size > 1 and not np.all(np.diff(t) > 0):
            k = int(np.flatnonzero(np.diff(t) <= 0)[0])
            raise InputError(f"`t` must be strictly increasing; t[{k}] = {t[k]} >= t[{k + 1}] = {t[k + 1]}")
        q = _float_array(self.q, "q")
        if q.ndim != 2 or q.shape[0] != t.size or q.shape[1] == 0:
            raise InputError(f"`q` must have shape ({t.size}, n) like `t`, got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise InputError("`q` must be finite")
        level = _float_array(self.level, "level")
        if level.shape != q.shape:
            raise InputError(f"`level` must have shape {q.shape} like `q`, got {level.shape}")
        if np.any(np.isnan(level)) or np.any(level < 0):
            raise InputError("`level` must be >= 0 (inf allowed), got NaN or a negative value")
        fired = np.asarray(self.fired)
        if fired.shape != q.shape:
            raise InputError(f"`fired` must have shape {q.shape} like `q`, got {fired.shape}")
        if fired.dtype != bool:
            if fired.dtype.kind not in "iu" or not np.all((fired == 0) | (fired == 1)):
                raise InputError(f"`fired` must be boolean, got dtype {fired.dtype}")
            fired = fired.astype(bool)
        if not isinstance(self.title, str):
            raise InputError(f"`title` must be a string, got {type(self.title).__name__}")
        for name, arr in (("t", t), ("q", q), ("level", level), ("fired", fired)):
            arr = arr.copy()
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.q.shape[1])

    @property
    def duration(self) -> float:
        """`t[-1] - t[0]` [s]."""
        return float(self.t[-1] - self.t[0])

    def fire_times(self) -> np.ndarray:
        """(n,) time of the first sample where `r_i` fires [s], inf where it never does."""
        out = np.full(self.n, np.inf)
        any_fired = self.fired.any(axis=0)
        out[any_fired] = self.t[np.argmax(self.fired[:, any_fired], axis=0)]
        return out


def _float_array(x: object, name: str) -> np.ndarray:
    try:
        return np.array(x, dtype=float)
    except (TypeError, ValueError) as err:
        raise InputError(f"`{name}` must be an array of numbers: {err}") from err


def _check(robot: Robot, replay: object, speed: float, fps: float) -> Replay:
    if not isinstance(replay, Replay):
        raise InputError(f"`replay` must be a jtfdi.views.Replay, got {type(replay).__name__}")
    if replay.n != robot.n:
        raise InputError(
            f"`replay` has {replay.n} joints but robot '{robot.name}' has {robot.n}: "
            f"{', '.join(robot.joint_names)}"
        )
    for name, value in (("speed", speed), ("fps", fps)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise InputError(f"`{name}` must be a finite number > 0, got {value!r}")
    return replay


def _meshcat() -> Any:
    """Import meshcat, or say how to install it (it is a heavy, optional-in-spirit import)."""
    try:
        with warnings.catch_warnings():
            # meshcat 0.3 imports pyzmq's deprecated `zmq.eventloop.ioloop`.
            warnings.simplefilter("ignore", DeprecationWarning)
            import meshcat
            import meshcat.animation
            import meshcat.geometry
    except ImportError as err:
        raise ImportError("jtfdi.viz needs meshcat: `pip install meshcat` (or `pip install jtfdi`)") from err
    return meshcat


# --------------------------------------------------------------------------- scene
class _Recorder:
    """Stands in for meshcat's `ViewerWindow`: keeps each command, in order, instead of sending it.

    The commands then go into the static HTML in the order they were made;
    meshcat's own `static_html` asks a server, which reorders them (the
    animation before the objects it drives) and needs a subprocess.
    """

    web_url = ""

    def __init__(self) -> None:
        self.commands: list[bytes] = []

    def send(self, command: Any) -> None:
        import umsgpack  # meshcat's own dependency

        self.commands.append(umsgpack.packb(command.lower()))


def _node_name(geom_name: str) -> str:
    # meshcat paths split at '/'; a geometry name never needs one.
    return geom_name.replace("/", "_")


def _scaled(M: np.ndarray, scale: np.ndarray) -> np.ndarray:
    out = M.copy()
    out[:3, :3] = out[:3, :3] @ np.diag(scale)
    return out


#: Grey of the simple shapes drawn for links without a visual (RGBA).
SHAPE_GREY = np.array([0.62, 0.64, 0.68, 1.0])


def drawable_geometry(robot: Robot) -> pin.GeometryModel:
    """The robot's visual model, with a capsule for every link that has no visual of its own.

    A link without a visual (a URDF without meshes) is drawn as a capsule from its
    joint's origin to the next joint's origin (the last link: along its joint axis, a
    tenth of the arm's reach); a missing mesh file makes the whole arm simple shapes,
    with a `ModelWarning` naming the file, instead of an error after the diagnosis.
    """
    import coal

    try:
        geom = robot.visual_model()
    except RobotFileError as err:
        warnings.warn(f"{err}: the links are drawn as simple shapes", ModelWarning, stacklevel=3)
        geom = pin.GeometryModel()
    model = robot.model
    have = {int(o.parentJoint) for o in geom.geometryObjects}
    steps = [np.asarray(model.jointPlacements[i].translation) for i in range(2, model.njoints)]
    reach = float(sum(np.linalg.norm(d) for d in steps)) or 0.5
    radius = 0.04 * reach
    axes = local_axes(model)
    for i in range(1, model.njoints):
        if i in have:
            continue
        end = steps[i - 1] if i - 1 < len(steps) else 0.1 * reach * axes[i - 1]
        length = float(np.linalg.norm(end))
        if length < 1e-6:
            shape: Any = coal.Sphere(radius)
            placement = pin.SE3.Identity()
        else:
            z = end / length
            helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
            x = np.cross(helper, z)
            x /= np.linalg.norm(x)
            placement = pin.SE3(np.column_stack([x, np.cross(z, x), z]), 0.5 * end)
            shape = coal.Capsule(radius, 0.5 * length)
        obj = pin.GeometryObject(f"jtfdi_link_{i}", i, placement, shape)
        obj.meshColor = SHAPE_GREY.copy()
        geom.addGeometryObject(obj)
    return geom


class _Scene:
    """The robot, its red copies and its axis markers in one meshcat visualizer."""

    def __init__(self, vis: Any, robot: Robot) -> None:
        from pinocchio.visualize import MeshcatVisualizer

        self.vis = vis
        self.robot = robot
        self.geom = drawable_geometry(robot)
        self.gdata = self.geom.createData()
        self.data = robot.model.createData()
        with contextlib.redirect_stdout(io.StringIO()):
            self.viz = MeshcatVisualizer(robot.model, None, self.geom)
            self.viz.initViewer(viewer=vis)
            self.viz.loadViewerModel(rootNodeName=_ROBOT)
        self.red_loaded: set[int] = set()
        self.shown_red: dict[int, bool] = {}  # geometry id -> red copy shown (`show`)
        # Geometry ids per joint: the body joint i drives is parentJoint i + 1 in the reduced model.
        self.link_geoms: list[list[int]] = [
            [g for g, o in enumerate(self.geom.geometryObjects) if o.parentJoint == i + 1]
            for i in range(robot.n)
        ]
        self.size = self._robot_size()
        # (3,) axis of each joint in its own frame: constant for revolute joints.
        self._axis_local = list(local_axes(robot.model))
        self._load_markers()
        vis["/Axes"].set_property("visible", False)  # its red x line would read as a fault

    # ------------------------------------------------------------- geometry
    def _placements(self, q: np.ndarray) -> None:
        cfg = self.robot.configuration(q)
        pin.forwardKinematics(self.robot.model, self.data, cfg)
        pin.updateGeometryPlacements(self.robot.model, self.data, self.geom, self.gdata)

    def _robot_size(self) -> float:
        """Distance from the base to the farthest joint at the neutral pose, plus a link [m]."""
        self._placements(self.robot.neutral())
        pts = np.array([self.data.oMi[i].translation for i in range(self.robot.model.njoints)])
        reach = float(np.max(np.linalg.norm(pts - pts[0], axis=1)))
        return max(reach * 1.15, 0.2)

    # -------------------------------------------------------------- objects
    def load_red(self, joints: set[int]) -> None:
        """Load the red copies (hidden) of the links driven by `joints` not loaded yet."""
        mg = _meshcat().geometry
        for i in sorted(joints - self.red_loaded):
            for g in self.link_geoms[i]:
                obj = self.geom.geometryObjects[g]
                node = self.vis[f"{_RED}/{_node_name(obj.name)}"]
                suffix = Path(obj.meshPath).suffix.lower() if obj.meshPath else ""
                if suffix in (".dae", ".stl", ".obj"):
                    # Geometry only, with our material: a textured .dae object keeps its own
                    # materials and ignores a colour, a bare geometry cannot.
                    reader = {
                        ".dae": mg.DaeMeshGeometry,
                        ".stl": mg.StlMeshGeometry,
                        ".obj": mg.ObjMeshGeometry,
                    }[suffix]
                    node.set_object(reader.from_file(obj.meshPath), mg.MeshPhongMaterial(color=FAULT_RED))
                else:
                    prim = self.viz.loadPrimitive(obj)
                    if prim is None:
                        continue
                    node.set_object(prim, mg.MeshPhongMaterial(color=FAULT_RED))
                node.set_property("visible", False)
            self.red_loaded.add(i)

    def _load_markers(self) -> None:
        mg = _meshcat().geometry
        length, radius = _MARKER_LENGTH * self.size, _MARKER_RADIUS * self.size
        for name in self.robot.joint_names:
            for band, colour in LEVEL_COLOURS.items():
                node = self.vis[f"{_AXES}/{_node_name(name)}/{band}"]
                node.set_object(mg.Cylinder(length, radius), mg.MeshPhongMaterial(color=colour))
                node.set_property("visible", band == "ok")

    def marker_pose(self, i: int) -> np.ndarray:
        """(4, 4) pose of joint i's marker: three.js's cylinder axis (y) along the joint axis."""
        a = self._axis_local[i]
        helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
        x = np.cross(a, helper)
        x /= np.linalg.norm(x)
        R = np.column_stack([x, a, np.cross(x, a)])
        out = self.data.oMi[i + 1].homogeneous.copy()
        out[:3, :3] = out[:3, :3] @ R
        return out

    def set_camera(self, q: np.ndarray) -> None:
        """Frame the arm's joints over the replay, seen from its side and a little above.

        meshcat 0.3's camera always looks at the world origin, so the scene (robot
        and grid) is shifted to put the middle of the motion there instead.
        """
        pts = []
        for k in np.linspace(0, len(q) - 1, min(len(q), 20)).astype(int):
            self._placements(q[k])
            pts += [self.data.oMi[i].translation for i in range(self.robot.model.njoints)]
        P = np.array(pts)
        centre = 0.5 * (P.min(axis=0) + P.max(axis=0))
        radius = 0.5 * float(np.linalg.norm(P.max(axis=0) - P.min(axis=0))) + 0.2 * self.size
        shift = np.eye(4)
        shift[:3, 3] = -centre
        self.vis[_ROOT].set_transform(shift)
        # meshcat's grid does not follow a transform of its node in a static page (it stayed
        # at the motion's centre height, cutting through the arm): hide it rather than mislead.
        self.vis["/Grid"].set_property("visible", False)
        # A three-quarter side view of where the arm reaches (its mean horizontal extension).
        reach = (P - P[0])[:, :2].mean(axis=0)
        heading = math.atan2(reach[1], reach[0]) if np.linalg.norm(reach) > 1e-3 else 0.0
        heading -= math.radians(60)
        eye = np.array([math.cos(heading), math.sin(heading), 0.5])
        eye *= radius / math.tan(math.radians(75 / 2)) * 1.15 / np.linalg.norm(eye)
        # The camera lives in a y-up frame under /Cameras/default/rotated: world (x, y, z) is (x, z, -y).
        self.vis["/Cameras/default/rotated/<object>"].set_property("position", [eye[0], eye[2], -eye[1]])

    # ------------------------------------------------------------ animation
    def animate(self, replay: Replay, speed: float, fps: float, markers: bool) -> Any:
        """Pose the scene at the first sample and build the animation of the whole replay."""
        meshcat = _meshcat()
        fire = replay.fire_times()
        fired_joints = {int(i) for i in np.flatnonzero(np.isfinite(fire))}
        self.load_red(fired_joints)
        self.vis[_AXES].set_property("visible", bool(markers))

        times, frames = _frame_times(replay.t, speed, fps)
        q = np.column_stack([np.interp(times, replay.t, replay.q[:, j]) for j in range(replay.n)])
        level = _frame_levels(replay.t, replay.level, times)
        anim = meshcat.animation.Animation(default_framerate=fps)
        nodes = self.vis
        geoms = self.geom.geometryObjects
        red_geoms = {g for i in self.red_loaded for g in self.link_geoms[i]}
        end = frames[-1]
        for k, frame in enumerate(frames):
            self._placements(q[k])
            with anim.at_frame(nodes, frame) as f:
                for g, obj in enumerate(geoms):
                    M = self.gdata.oMg[g].homogeneous
                    f[f"{_ROBOT}/visuals/{obj.name}"].set_transform(M)
                    if g in red_geoms:
                        f[f"{_RED}/{_node_name(obj.name)}"].set_transform(M)
                for i, name in enumerate(self.robot.joint_names):
                    node = f[f"{_AXES}/{_node_name(name)}"]
                    node.set_transform(self.marker_pose(i))
                    growth = 1.0 + _MARKER_GROWTH / _MARKER_LENGTH * min(level[k, i], _LEVEL_CAP)
                    node.set_property("scale", "vector3", [1.0, growth, 1.0])
            if k == 0:
                self._pose(q[0], red_geoms)
        # Visibility: discrete tracks, keyed at 0, at each change and at the end so every
        # clip lasts the whole replay (the viewer seeks all clips together). A link is red
        # only while its joint fires (a frame shows a firing since the previous frame).
        active = _frame_fired(replay.t, replay.fired, times)
        for i in sorted(self.red_loaded):
            on = active[:, i]
            changes = [(frames[k], bool(on[k])) for k in range(1, len(frames)) if on[k] != on[k - 1]]
            for g in self.link_geoms[i]:
                name = geoms[g].name
                for node, red in ((f"{_ROBOT}/visuals/{name}", False), (f"{_RED}/{_node_name(name)}", True)):
                    keys = [(frames[0], red == bool(on[0]))]
                    keys += [(frame, red == value) for frame, value in changes]
                    _key_visible(anim, nodes[node], keys, end)
        for i, name in enumerate(self.robot.joint_names):
            band = _bands(level[:, i])
            for b in LEVEL_COLOURS:
                on = band == b
                keys = [(frames[0], bool(on[0]))]
                keys += [(frames[k], bool(on[k])) for k in range(1, len(frames)) if on[k] != on[k - 1]]
                _key_visible(anim, nodes[f"{_AXES}/{_node_name(name)}/{b}"], keys, end)
        return anim

    def show(self, q: np.ndarray, red: set[int]) -> None:
        """Pose the arm at `q`, the links driven by `red` joints red and the others in their colours."""
        self.load_red(red)
        self.viz.display(self.robot.configuration(q))  # also updates gdata's placements
        geoms = self.geom.geometryObjects
        for i in sorted(self.red_loaded):
            on = i in red
            for g in self.link_geoms[i]:
                obj = geoms[g]
                node = self.vis[f"{_RED}/{_node_name(obj.name)}"]
                if on:
                    node.set_transform(_scaled(self.gdata.oMg[g].homogeneous, obj.meshScale))
                if self.shown_red.get(g) != on:
                    node.set_property("visible", on)
                    self.vis[f"{_ROBOT}/visuals/{obj.name}"].set_property("visible", not on)
                    self.shown_red[g] = on

    def _pose(self, q0: np.ndarray, red_geoms: set[int]) -> None:
        """Static pose at the first sample (with mesh scale), for viewers that do not play."""
        self.viz.display(self.robot.configuration(q0))
        for g in red_geoms:
            obj = self.geom.geometryObjects[g]
            M = _scaled(self.gdata.oMg[g].homogeneous, obj.meshScale)
            self.vis[f"{_RED}/{_node_name(obj.name)}"].set_transform(M)
        for i, name in enumerate(self.robot.joint_names):
            self.vis[f"{_AXES}/{_node_name(name)}"].set_transform(self.marker_pose(i))


def _frame_times(t: np.ndarray, speed: float, fps: float) -> tuple[np.ndarray, list[float]]:
    """Replay times of the animation frames and their frame numbers (at least two frames)."""
    steps = max(1, math.ceil(float(t[-1] - t[0]) / speed * fps - 1e-9))
    frames = [float(k) for k in range(steps + 1)]
    times = np.minimum(t[0] + np.arange(steps + 1) * speed / fps, t[-1])
    return times, frames


def _frame_levels(t: np.ndarray, level: np.ndarray, times: np.ndarray) -> np.ndarray:
    """(K, n) largest level of the samples since the previous frame, so no spike is skipped."""
    idx = np.searchsorted(t, times, side="right") - 1
    out = np.empty((len(times), level.shape[1]))
    lo = 0
    for k, hi in enumerate(idx):
        out[k] = level[min(lo, hi) : hi + 1].max(axis=0)
        lo = hi + 1
    return out


def _frame_fired(t: np.ndarray, fired: np.ndarray, times: np.ndarray) -> np.ndarray:
    """(K, n) whether a joint fired at any sample since the previous frame (a short firing shows)."""
    idx = np.searchsorted(t, times, side="right") - 1
    out = np.zeros((len(times), fired.shape[1]), dtype=bool)
    lo = 0
    for k, hi in enumerate(idx):
        out[k] = fired[min(lo, hi) : hi + 1].any(axis=0)
        lo = hi + 1
    return out


def _bands(level: np.ndarray) -> np.ndarray:
    """Name of the level band of each entry of `level` (inf falls in the last band)."""
    out = np.empty(level.shape, dtype=object)
    for band, lo, hi in _LEVEL_BANDS:
        out[(level >= lo) & ((level < hi) | (hi == math.inf))] = band
    return out


def _key_visible(anim: Any, node: Any, keys: list[tuple[float, bool]], end: float) -> None:
    """Key the `visible` property of `node` at `keys` (frame, value), held to frame `end`."""
    if keys[-1][0] < end:
        keys = [*keys, (end, keys[-1][1])]
    for frame, value in keys:
        with anim.at_frame(node, frame) as f:
            f.set_property("visible", "boolean", bool(value))


# --------------------------------------------------------------------------- static
def static_html(
    robot: Robot, replay: Replay, *, speed: float = 1.0, fps: float = 30, markers: bool = True
) -> str:
    """One self-contained HTML page that replays `replay` on `robot` in MeshCat, offline.

    The arm follows `q(t)` at `speed` times real time; from the first sample where
    `fired[:, i]` is true, the link driven by joint i (the child body of joint i)
    turns red and stays red. A rod along each joint axis `z_i` at the joint
    origin shows the residual level `|q_tilde_i| / l_i`: it grows with the level
    and is green below 0.5, amber below 1 and magenta at or above the threshold.
    The meshes are inlined; the animation plays once on load (controls: "Open
    Controls", Animations). Open `page.html#t=1.5` to show the replay paused at
    t = 1.5 s. Once the scene is built and drawn, the page sets
    `<body data-jtfdi-ready="1">` and prefixes its title with `[ready]`, for
    tools that screenshot it.

    Args:
        robot: the robot (its `visual_model()` meshes are used).
        replay: motion, residual levels and signatures of `robot`'s joints.
        speed: playback speed relative to real time [-].
        fps: animation frames per second [1/s].
        markers: show the joint-axis markers.

    Returns:
        The HTML text.

    Raises:
        InputError: `replay` does not match `robot`, or a bad `speed` or `fps`.
        ImportError: meshcat is not installed.
    """
    replay = _check(robot, replay, speed, fps)
    meshcat = _meshcat()
    recorder = _Recorder()
    vis = meshcat.Visualizer(window=recorder)
    scene = _Scene(vis, robot)
    scene.set_camera(replay.q)
    anim = scene.animate(replay, speed, fps, markers)
    vis.set_animation(anim, play=True, repetitions=1)
    return _page(recorder.commands, robot, replay, speed)


def save_html(
    robot: Robot,
    replay: Replay,
    path: str | Path,
    *,
    speed: float = 1.0,
    fps: float = 30,
    markers: bool = True,
) -> Path:
    """Write `static_html(robot, replay, ...)` to `path` atomically and return the path.

    Raises:
        InputError: the folder of `path` does not exist or is not writable (checked first).
    """
    out = check_output_path(path, what="HTML page")
    atomic_write_text(
        out, static_html(robot, replay, speed=speed, fps=fps, markers=markers), what="HTML page"
    )
    return out


def _page(commands: list[bytes], robot: Robot, replay: Replay, speed: float) -> str:
    meshcat = _meshcat()
    js = (Path(meshcat.__file__).parent / "viewer" / "dist" / "main.min.js").read_text(encoding="utf-8")
    fire = replay.fire_times()
    fired = [
        [float(fire[i]), f"joint {i} ({html.escape(robot.joint_names[i])}) at {fire[i]:.3f} s"]
        for i in np.argsort(fire)
        if math.isfinite(fire[i])
    ]
    title = html.escape(replay.title or f"{robot.name}: replay")
    info = {"t0": float(replay.t[0]), "speed": float(speed), "fired": fired}
    data = ",\n".join(json.dumps(base64.b64encode(c).decode("ascii")) for c in commands)
    return _TEMPLATE.format(
        title=title,
        mainjs=js,
        info=json.dumps(info),
        commands=data,
        legend=html.escape(
            "red link: the signature r_i of its joint fired | rod on joint axis i: "
            "length grows with |q~_i| / l_i; green < 0.5, amber < 1, magenta >= 1"
        ),
    )


_TEMPLATE = """<!DOCTYPE html>
<html>
<head>
<meta charset="utf-8">
<title>{title}</title>
<style>
body {{ margin: 0; overflow: hidden; }}
#meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
#jtfdi-hud {{ position: absolute; left: 8px; top: 8px; padding: 4px 8px; border-radius: 4px;
  font: 13px sans-serif; color: #222; background: rgba(255, 255, 255, 0.75); pointer-events: none; }}
</style>
</head>
<body>
<div id="meshcat-pane"></div>
<div id="jtfdi-hud"><b>{title}</b> &nbsp; t = <span id="jtfdi-t">0.000</span> s
<div id="jtfdi-fired"></div><div style="font-size: 11px">{legend}</div></div>
<script>
{mainjs}
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
var JTFDI = {info};
(function () {{
  var commands = [
{commands}
  ];
  for (var i = 0; i < commands.length; i++) {{
    var s = atob(commands[i]);
    var bytes = new Uint8Array(s.length);
    for (var j = 0; j < s.length; j++) bytes[j] = s.charCodeAt(j);
    viewer.handle_command_bytearray(bytes);
    commands[i] = null;
  }}
}})();
function jtfdiSeek() {{
  var m = /t=([-+0-9.eE]+)/.exec(window.location.hash);
  if (!m) return;
  var a = viewer.animator;
  a.pause();
  var time = (parseFloat(m[1]) - JTFDI.t0) / JTFDI.speed;
  a.seek(time);
  a.display_progress(Math.max(0, Math.min(a.duration, time)));
}}
function jtfdiHud() {{
  var t = JTFDI.t0 + viewer.animator.time * JTFDI.speed;
  document.getElementById("jtfdi-t").textContent = t.toFixed(3);
  var fired = JTFDI.fired.filter(function (f) {{ return f[0] <= t + 1e-9; }});
  fired = fired.map(function (f) {{ return f[1]; }});
  document.getElementById("jtfdi-fired").innerHTML = fired.length ? "fired: " + fired.join("; ") : "";
}}
jtfdiSeek();
window.addEventListener("hashchange", jtfdiSeek);
setInterval(jtfdiHud, 50);
jtfdiHud();
// Readiness for automation (screenshots, tests): the scene is built and two frames are drawn.
requestAnimationFrame(function () {{
  requestAnimationFrame(function () {{
    document.body.setAttribute("data-jtfdi-ready", "1");
    document.title = "[ready] " + document.title;
  }});
}});
</script>
</body>
</html>
"""


# --------------------------------------------------------------------------- live
def _start_server(host: str) -> tuple[subprocess.Popen, str]:
    """Start `_meshcat_server` on `host`; the process and its ZeroMQ address."""
    import sys

    from ..exceptions import OutputError

    args = [
        sys.executable,
        "-u",
        "-m",
        "jtfdi.views._meshcat_server",
        "--host",
        host,
        "--parent",
        str(os.getpid()),
    ]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    assert proc.stdout is not None
    line = proc.stdout.readline().decode("utf-8", "replace").strip()
    if not line.startswith("zmq_url="):
        _, err = proc.communicate(timeout=10)
        last = (err.decode("utf-8", "replace").strip().splitlines() or ["no message"])[-1]
        raise OutputError(f"the MeshCat server could not start on {host}: {last}")
    proc.stdout.readline()  # web_url=..., asked again through the command channel
    proc.stderr.close()  # type: ignore[union-attr]  # never read: it must not fill up and block
    proc.stderr = None
    return proc, line.partition("=")[2]


class Viewer:
    """Live MeshCat view: starts its own meshcat server, shows `robot`, plays replays.

    Use it as a context manager so the server stops however the block ends:

        with Viewer(robot) as viewer:
            print(viewer.url)
            viewer.play(replay)

    The server's page listens on loopback only (127.0.0.1) unless `host` asks for
    another interface, its command channel on loopback always; it exits by itself
    within half a second when this process dies, however it dies (`_meshcat_server`).

    Args:
        robot: the robot to show.
        host: the interface the page is served on: "127.0.0.1" (default), "::1", or
            an address of this machine ("0.0.0.0" serves every interface: anyone who
            reaches the port sees the robot).

    Raises:
        InputError: `host` is not a string.
        OutputError: the server could not start.
    """

    def __init__(self, robot: Robot, *, host: str = "127.0.0.1") -> None:
        meshcat = _meshcat()
        self.robot = robot
        if not isinstance(host, str) or not host:
            raise InputError(f"`host` must be an interface address such as '127.0.0.1', got {host!r}")
        self.host = host
        proc, zmq_url = _start_server(host)
        try:
            from meshcat.visualizer import ViewerWindow

            with contextlib.redirect_stdout(io.StringIO()):
                window = ViewerWindow(zmq_url=zmq_url, start_server=False, server_args=[])
            window.server_proc = proc
            self._vis = meshcat.Visualizer(window=window)
        except BaseException:
            proc.kill()
            proc.wait()
            raise
        self._closed = False
        try:
            self._scene = _Scene(self._vis, robot)
            self._scene.set_camera(robot.neutral()[None, :])
        except BaseException:
            self.close()
            raise

    @property
    def url(self) -> str:
        """Address of the MeshCat page served by this viewer."""
        return str(self._vis.window.web_url)

    @property
    def zmq_url(self) -> str:
        """Address of the server's ZeroMQ socket (meshcat's command channel)."""
        return str(self._vis.window.zmq_url)

    @property
    def process(self) -> subprocess.Popen | None:
        """The meshcat server process (None once closed)."""
        return None if self._closed else self._vis.window.server_proc

    def play(self, replay: Replay, *, speed: float = 1.0, fps: float = 30, markers: bool = True) -> None:
        """Send `replay` to the browser(s) and start playing it (returns at once).

        Args:
            replay: motion, residual levels and signatures of the robot's joints.
            speed: playback speed relative to real time [-].
            fps: animation frames per second [1/s].
            markers: show the joint-axis markers.

        Raises:
            InputError: `replay` does not match the robot, a bad `speed` or `fps`, or the viewer is closed.
        """
        if self._closed:
            raise InputError("this Viewer is closed")
        replay = _check(self.robot, replay, speed, fps)
        self._scene.set_camera(replay.q)
        anim = self._scene.animate(replay, speed, fps, markers)
        self._vis.set_animation(anim, play=True, repetitions=1)

    def show(self, q: np.ndarray, red: set[int] | frozenset[int] = frozenset()) -> None:
        """Show the arm at `q` now, the links moved by the joints in `red` red (a live view's frame).

        Args:
            q: (n,) joint angles [rad].
            red: 0-based joints whose links are drawn red (a fault or contact active there).

        Raises:
            InputError: the viewer is closed, or a bad `q` or joint.
        """
        if self._closed:
            raise InputError("this Viewer is closed")
        n = self.robot.n
        q = np.asarray(q, dtype=float)
        if q.shape != (n,) or not np.all(np.isfinite(q)):
            raise InputError(f"`q` must be finite with shape ({n},), got {q.shape}")
        joints = {int(i) for i in red}
        if not all(0 <= i < n for i in joints):
            raise InputError(f"`red` joints must be in 0..{n - 1}, got {sorted(joints)}")
        self._scene.show(q, joints)

    def close(self) -> None:
        """Stop the meshcat server and wait for it to exit; the ports are free afterwards."""
        if self._closed:
            return
        self._closed = True
        window = self._vis.window
        with contextlib.suppress(Exception):
            window.zmq_socket.close(linger=0)
        proc = window.server_proc
        if proc is not None:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            for pipe in (proc.stdout, proc.stderr):
                if pipe is not None:
                    pipe.close()

    def __enter__(self) -> Viewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()


def replay_of(log: Any, diagnosis: Any, title: str = "") -> Replay:
    """The MeshCat replay of a log and its diagnosis (measured q, level |residual|/l, signatures).

    Without the rotor side (a log without `tau_m`) the level is the link side's
    `|r_i - b_i| / threshold_i` and a joint is lit while it is above its threshold.

    Args:
        log: the `jtfdi.Log` that was diagnosed.
        diagnosis: its `jtfdi.Diagnosis`.
        title: shown above the view.
    """
    if "rotor" not in getattr(diagnosis, "sides", ("rotor",)):
        level = diagnosis.link_ratio
        return Replay(t=log.t, q=log.q, level=level, fired=level > 1.0, title=title)
    return Replay(t=log.t, q=log.q, level=diagnosis.ratio, fired=diagnosis.r, title=title)
