"""The monitor on a Franka through franky, against franky-sim's MuJoCo FR3 on loopback (started here).

franky-sim lumps each drive and its link into one MuJoCo joint (with armature,
damping and friction loss) and reports the applied torque as `tau_J`. The test
bed puts the joint torque sensor where a real one is, between the drive and the
link: `tau_J = applied + f + passive + constraint - armature * qacc` (MuJoCo's
own terms of the step), plus seeded noise (franky-sim's signals are noise-free).
Then the link side obeys (L) of `jtfdi.detection.link.observer` with the arm's links (the
URDF franky-sim compensates gravity with, and MuJoCo's hand, which it does not),
and the drive obeys eq. (5) with `J` = the armature, friction being an unmodelled
rotor-side torque. A push is a force in MuJoCo's `xfrc_applied` on the hand; an
actuator fault is an offset added to the applied torque of one joint; both from a
known tick of the robot's clock (`state.time`).
"""

from __future__ import annotations

import re
import threading
import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import jtfdi
from jtfdi.detection.link import LinkCalibration, calibrate_link
from jtfdi.live import Alarm, Monitor
from jtfdi.live.franka import FrankaSource

franky = pytest.importorskip("franky", reason="needs franky-control (pip install jtfdi[franka])")
mujoco = pytest.importorskip("mujoco", reason="needs franky-sim (pip install jtfdi[live-test])")
franky_sim = pytest.importorskip("franky_sim", reason="needs franky-sim (pip install jtfdi[live-test])")
from franky_sim import SimulationServer  # noqa: E402
from franky_sim.base_simulator import InnerRobotState  # noqa: E402
from franky_sim.mujoco_simulator import MUJOCO_DEFAULT_KV, MujocoSimulator  # noqa: E402
from franky_sim.urdf import URDF_PATH  # noqa: E402

pytestmark = pytest.mark.slow

ARMATURE_GEAR = 100.0  # a large gear ratio: jtfdi's rotor model tends to MuJoCo's armature (T -> I)
NOISE = 0.05  # std of the torque-sensor noise added [N m]
NOISE_BOUND = 1.6  # friction loss (<= 1.137) + damping (0.21 x |qd| <= 1 rad/s) + noise [N m]
T_EVENT = 0.6  # robot time of the push or the fault [s]
PUSH = np.array([0.0, 30.0, 0.0])  # [N], world frame, at the hand's centre of mass
LINK_DELAY = 0.02  # [s]
#: Rise time constant of the actuator fault [s]. A step of f on one joint makes a link-side
#: transient of about K h f / 2 (the trapezoid over the sample the step falls in: 0.1 N m for
#: 4 N m at K = 50 1/s and 1 kHz), above the calibrated thresholds of this noise level.
FAULT_RISE = 0.005


def hand_inertia(m: object, data: object, link7: int, bodies: list[int]) -> pin.Inertia:
    """The hand and fingers of MuJoCo's FR3 as one rigid inertia in link7's frame (fingers where they are)."""
    out = pin.Inertia.Zero()
    X7 = pin.SE3(data.xmat[link7].reshape(3, 3), data.xpos[link7])  # type: ignore[attr-defined]
    for b in bodies:
        R = data.ximat[b].reshape(3, 3)  # type: ignore[attr-defined]  # principal axes, world
        I_world = R @ np.diag(m.body_inertia[b]) @ R.T  # type: ignore[attr-defined]
        body = pin.Inertia(float(m.body_mass[b]), np.zeros(3), I_world)  # type: ignore[attr-defined]
        at = pin.SE3(np.eye(3), data.xipos[b])  # type: ignore[attr-defined]
        out += (X7.inverse() * at).act(body)
    return out


def fr3_urdf(tmp_path: Path, inertia: pin.Inertia) -> Path:
    """franky-sim's FR3 URDF with the hand as a fixed link on link7 (meshes by absolute path)."""
    text = URDF_PATH.read_text()
    base = URDF_PATH.parent
    text = re.sub(r'filename="(?!/)([^"]+)"', lambda mt: f'filename="{(base / mt.group(1)).resolve()}"', text)
    c, In = inertia.lever, inertia.inertia
    hand = (
        '<link name="hand"><inertial>'
        f'<origin xyz="{c[0]} {c[1]} {c[2]}" rpy="0 0 0"/><mass value="{inertia.mass}"/>'
        f'<inertia ixx="{In[0, 0]}" ixy="{In[0, 1]}" ixz="{In[0, 2]}" '
        f'iyy="{In[1, 1]}" iyz="{In[1, 2]}" izz="{In[2, 2]}"/>'
        '</inertial></link><joint name="hand_joint" type="fixed"><parent link="link7"/><child link="hand"/>'
        '<origin xyz="0 0 0" rpy="0 0 0"/></joint></robot>'
    )
    path = tmp_path / "fr3_hand.urdf"
    path.write_text(text.replace("</robot>", hand))
    return path


class Bed:
    """franky-sim with a virtual joint torque sensor, a push and an actuator fault, on loopback."""

    def __init__(
        self, *, push: np.ndarray | None = None, fault: tuple[int, float] | None = None, seed: int = 0
    ):
        kv = list(MUJOCO_DEFAULT_KV)
        kv[4:7] = [100.0] * 3  # the default wrist damping makes joint 7 oscillate at 500 Hz
        self.sim = MujocoSimulator()
        self.arm = self.sim.add_robot(kv=tuple(kv))
        self.push, self.fault = push, fault
        self.rng = np.random.default_rng(seed)
        self.tau = np.zeros(7)
        self.tau_ext = np.zeros(7)  # J^T F at the push's first tick
        self.stopped = threading.Event()

    def __enter__(self) -> Bed:
        self.sim.__enter__()
        self.server = SimulationServer(self.sim)
        self.server.__enter__()
        m, d, arm = self.sim.model, self.sim.data, self.arm
        self.dofs = list(arm._dof_addrs)
        self.armature = m.dof_armature[self.dofs].copy()
        name = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, i): i for i in range(m.nbody)}
        self.hand = name["robot0_hand"]
        self.link7 = name["robot0_fr3_link7"]
        self.hand_bodies = [name["robot0_hand"], name["robot0_left_finger"], name["robot0_right_finger"]]
        get_state = arm._get_state

        link = self.server.robot_servers[0]

        def pre(_: object) -> None:
            # The time stamp of the state this step produces: libfranka's `time` is the message id
            # [ms], which franky-sim counts from the client's connection (private, hence the name).
            tick = 1e-3 * link._FrankaServer__message_id if link.udp_connected else 0.0
            d.xfrc_applied[:] = 0.0
            command = arm._applied_torques
            offset = np.zeros(7)
            if tick >= T_EVENT - 1e-9:
                if self.push is not None:
                    d.xfrc_applied[self.hand, :3] = self.push
                    if not self.tau_ext.any():
                        jacp = np.zeros((3, m.nv))
                        mujoco.mj_jac(m, d, jacp, None, d.xipos[self.hand], self.hand)
                        self.tau_ext = jacp[:, self.dofs].T @ self.push
                if self.fault is not None:
                    # A drive's torque loop: the offset rises with time constant FAULT_RISE.
                    offset[self.fault[0]] = self.fault[1] * -np.expm1(-(tick - T_EVENT + 1e-3) / FAULT_RISE)
            d.qfrc_applied[self.dofs] = command + offset

        def post(_: object) -> None:
            dofs = self.dofs
            self.tau = (
                d.qfrc_applied[dofs]
                + d.qfrc_passive[dofs]
                + d.qfrc_constraint[dofs]
                - self.armature * d.qacc[dofs]
            ) + self.rng.normal(0.0, NOISE, 7)

        def state() -> InnerRobotState:
            s = get_state()
            return InnerRobotState(q=s.q, dq=s.dq, tau_j=tuple(float(x) for x in self.tau))

        self.sim.register_pre_step_callback(pre)
        self.sim.register_post_step_callback(post)
        arm._get_state = state
        self.server.run_async()
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.__exit__(*exc)
        self.sim.__exit__(*exc)


def fr3(tmp_path: Path) -> jtfdi.Robot:
    with Bed() as bed:  # the hand's inertia from MuJoCo's model at its initial pose
        inertia = hand_inertia(bed.sim.model, bed.sim.data, bed.link7, bed.hand_bodies)
        armature = bed.armature
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        return jtfdi.from_urdf(
            fr3_urdf(tmp_path, inertia),
            rotor_inertia=list(armature / ARMATURE_GEAR**2),
            gear_ratio=[ARMATURE_GEAR] * 7,
        )


def motion_source(robot: jtfdi.Robot, bed: Bed) -> FrankaSource:
    """A 1.2 s joint motion of the FR3 from its initial pose, as a source."""
    q0 = np.array(bed.arm.initial_q)
    target = (q0 + np.array([0.3, -0.2, 0.2, 0.3, 0.2, -0.3, 0.4])).tolist()
    motion = franky.JointWaypointMotion([franky.JointWaypoint(target)], relative_dynamics_factor=0.15)
    assert bed.arm.hostname.startswith("127.")  # loopback only
    return FrankaSource(robot, bed.arm.hostname, motion)


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> tuple[jtfdi.Robot, LinkCalibration]:
    """The FR3 robot, and the link side calibrated on one fault-free run (noise of another seed)."""
    robot = fr3(tmp_path_factory.mktemp("fr3"))
    with Bed(seed=1) as bed:
        source = motion_source(robot, bed)
        samples = list(source.samples())
    log = jtfdi.Log(
        t=[s.t for s in samples],
        q=[s.q for s in samples],
        qd=[s.qd for s in samples],
        tau_m=None,
        tau_J=[s.tau_J for s in samples],
        robot=robot.name,
        joint_names=robot.joint_names,
        dt=1e-3,
    )
    # Margin 3: the thresholds come from one 1.2 s run; the noise of another run may exceed 2x its largest.
    return robot, calibrate_link(robot, [log], margin=3.0)


def run(
    robot: jtfdi.Robot, cal: LinkCalibration, bed: Bed, tmp_path: Path, *, stop: bool
) -> tuple[Monitor, FrankaSource, list[Alarm]]:
    """Monitor the motion; the reaction keeps the alarms and, with `stop`, stops the motion."""
    source = motion_source(robot, bed)
    alarms: list[Alarm] = []

    def react(alarm: Alarm) -> None:
        alarms.append(alarm)
        if stop:
            source.stop()

    monitor = Monitor(
        robot, dt=1e-3, calibration=cal, noise_bound=NOISE_BOUND, on_alarm=react, save_dir=tmp_path
    )
    monitor.run(source)
    # Every state franky's callback got reached the monitor: jtfdi drops none. (States that
    # libfranka's client itself missed on a loaded machine show as `monitor.gaps`.)
    assert not source.errors and source.count == monitor.samples
    return monitor, source, alarms


#: Runs of the test bed tried for one without dropped states up to the push (see `monitored`).
ATTEMPTS = 3


def monitored(
    robot: jtfdi.Robot, cal: LinkCalibration, tmp_path: Path, *, stop: bool, **bed: object
) -> tuple[Monitor, FrankaSource, list[Alarm], np.ndarray]:
    """`run` on a fresh test bed until franky delivered every state up to the push's window.

    On a loaded machine franky's callback relay thread can fall behind and drop states
    ("callback input queue overflowed"; jtfdi drops none: `run` checks it). A dropped state
    takes its share of the torque integral with it: franky-sim's torque chatters by 1-2 N m
    from sample to sample, so single drops leave link-side errors of the size of the
    thresholds, which no observer can undo. (Gaps themselves are tested in
    tests/detection/test_link_pass.py and test_robustness.py.) Such a run is the test bed
    falling behind real time, not a result: it is run again, and after `ATTEMPTS` such
    runs the test is skipped, naming the drops.
    """
    seen = []
    for k in range(ATTEMPTS):
        folder = tmp_path / f"run{k}"
        folder.mkdir()
        with Bed(**bed) as b:  # type: ignore[arg-type]
            monitor, source, alarms = run(robot, cal, b, folder, stop=stop)
            tau_ext = b.tau_ext.copy()
        dropped = [g for g in monitor.gaps if g[0] < T_EVENT + LINK_DELAY]
        if not dropped:
            return monitor, source, alarms, tau_ext
        seen.append(len(dropped))
    pytest.skip(
        f"franky dropped states before the push in each of {ATTEMPTS} runs ({seen} gaps): machine overloaded"
    )


def test_push_is_a_contact_on_the_right_joints_within_20_ms(
    setup: tuple[jtfdi.Robot, LinkCalibration], tmp_path: Path
) -> None:
    robot, cal = setup
    monitor, _, alarms, tau_ext = monitored(robot, cal, tmp_path, stop=False, push=PUSH)
    report = monitor.report()
    assert alarms and all(a.t >= T_EVENT for a in alarms), alarms  # nothing before the push
    first = alarms[0]
    assert first.kind == "contact" and first.t - T_EVENT <= LINK_DELAY, first
    assert not report.events  # the rotor side is blind to a contact
    # The recorder's log holds the push and diagnoses to the same contact offline.
    rec = jtfdi.load_log(report.saved[0])
    assert rec.t[0] < T_EVENT < rec.t[-1]
    offline = jtfdi.diagnose(robot, rec, link=cal)
    assert offline.link is not None and offline.contacts
    got, want = offline.contacts[0], report.contacts[0]
    # The same contact: joint and joints; its onset to a sample (offline the observer starts
    # at the recording's first sample, mid-motion, and learns its bias from the recording
    # alone, so its residual differs from the live one's by a little more than the noise;
    # franky may also drop states on a loaded machine, which both see as the same gaps).
    assert (got.joint, got.significant) == (want.joint, want.significant)
    assert abs(got.start - want.start) <= 1.5e-3, (got, want)
    # The right joints, from MuJoCo's Jacobian of the hand (J^T F at the push's first tick): the
    # residual is J^T F through K / (s + K), K = 50 1/s, to within the calibrated thresholds ...
    window = (rec.t >= T_EVENT) & (rec.t <= T_EVENT + LINK_DELAY)
    t = rec.t[window]
    filtered = (1 - np.exp(-50.0 * (t - T_EVENT + 1e-3)))[:, None] * tau_ext
    np.testing.assert_allclose(offline.link.corrected[window], filtered, atol=0.1, rtol=0.1)
    # ... so within 20 ms (63 % of it) a joint with |J^T F| well above its threshold is significant,
    # and one well below never.
    seen = set(np.flatnonzero((offline.link_ratio[window] > 1).any(axis=0)).tolist())
    must = set(np.flatnonzero(np.abs(tau_ext) > 1.25 * cal.threshold / (1 - np.exp(-1))).tolist())
    never = set(np.flatnonzero(np.abs(tau_ext) < 0.75 * cal.threshold).tolist())
    assert len(must) >= 3 and must <= seen and not (never & seen), (tau_ext, cal.threshold, seen)
    assert set(first.joints) <= seen


def test_the_reaction_stops_the_motion(setup: tuple[jtfdi.Robot, LinkCalibration], tmp_path: Path) -> None:
    robot, cal = setup
    monitor, source, alarms, _ = monitored(robot, cal, tmp_path, stop=True, push=PUSH)
    assert alarms[0].kind == "contact" and alarms[0].t - T_EVENT <= LINK_DELAY
    # libfranka ended the motion on our stop; the last state came within 20 ms of the alarm,
    # where the motion would have run to about 1.17 s.
    assert source.stopped_with is not None and "preempted" in source.stopped_with
    assert monitor.report().recordings[0].t[-1] <= alarms[0].t + 0.02


def test_an_actuator_fault_is_told_from_a_push(
    setup: tuple[jtfdi.Robot, LinkCalibration], tmp_path: Path
) -> None:
    """An offset on the applied torque of joint 3: the rotor side names it, the link side stays quiet.

    The torque sensor sits between the drive and the link, so it measures the offset: the link
    side is blind to it (module docstring of `jtfdi.detection.link.observer`), the rotor side is not.
    """
    robot, cal = setup
    monitor, _, alarms, _ = monitored(robot, cal, tmp_path, stop=True, fault=(3, 8.0))
    assert alarms, "the fault was not seen"
    first = alarms[0]
    assert first.t >= T_EVENT and first.side == "rotor" and first.kind == "actuator" and first.joint == 3, (
        alarms
    )
    assert not monitor.report().contacts  # the torque sensor measures the drive's torque: no contact
