"""A Franka arm as a live source, through franky (`pip install jtfdi[franka]`): every 1 kHz state of a motion.

Why franky-control rather than pylibfranka: franky bundles libfranka (0.21.2)
in its wheel and calls a Python callback with every state of the 1 kHz loop
of a motion it runs (`Motion.register_callback`), so the arm keeps its own
trajectory generation and reflexes and jtfdi only listens; pylibfranka would
make jtfdi run the real-time `readOnce`/`writeOnce` loop itself, where a late
Python sample is a communication fault of the robot. franky's callback runs in
libfranka's loop thread: it only copies the state into a queue, and the
monitor runs in the thread that iterates `samples()`.

The Franka gives `q`, `dq` and the link-side torque `tau_J`; it does not give
the motor torque. With `tau_m="desired"` the source gives the commanded joint
torque `tau_J_d + g(q)` as `tau_m` (libfranka's torque command is gravity
compensated by the robot; `g` from the jtfdi robot's model), which is the motor
torque only where the drive follows its command: the rotor side then tests that.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pinocchio as pin

from ..exceptions import InputError
from ..model.robot import Robot
from .source import Sample

#: How long `samples()` waits for a state before it checks whether the motion ended [s].
POLL = 0.05


def _franky() -> Any:
    try:
        import franky
    except ImportError as err:
        raise ImportError("jtfdi.live.FrankaSource needs franky: `pip install jtfdi[franka]`") from err
    return franky


class FrankaSource:
    """The states of a franky motion on a Franka arm (or a libfranka-protocol simulator), as samples.

    Args:
        robot: the jtfdi robot of the arm (its joints name the samples; its model gives
            `g(q)` for `tau_m="desired"`).
        host: the arm's (or simulator's) address.
        motion: the franky motion to run (any franky motion: it has `register_callback`).
        tau_m: `"desired"` (`tau_J_d + g(q)`, see the module docstring) or None (no rotor side).
        realtime: `"enforce"` (a real arm on a real-time kernel) or `"ignore"` (a simulator, or
            a desktop kernel: franky's `RealtimeConfig.Ignore`).
        relative_dynamics_factor: franky's scaling of the arm's velocity, acceleration and jerk
            limits, 0 < f <= 1.
        connect: the function that connects (default `franky.Robot`); a test may pass another.

    Attributes:
        arm: the connected `franky.Robot` (None until `samples()` starts).
        count: states received.
        stopped_with: libfranka's message when `stop` ended the motion, else None.
        errors: errors caught in the callback (none expected).
    """

    def __init__(
        self,
        robot: Robot,
        host: str,
        motion: Any,
        *,
        tau_m: str | None = "desired",
        realtime: str = "ignore",
        relative_dynamics_factor: float = 1.0,
        connect: Callable[..., Any] | None = None,
    ) -> None:
        if not isinstance(robot, Robot):
            raise InputError(f"`robot` must be a jtfdi.Robot, got {type(robot).__name__}")
        if robot.n != 7:
            raise InputError(f"a Franka arm has 7 joints; `robot` '{robot.name}' has {robot.n}")
        if tau_m not in ("desired", None):
            raise InputError(f"`tau_m` must be 'desired' or None, got {tau_m!r}")
        if realtime not in ("enforce", "ignore"):
            raise InputError(f"`realtime` must be 'enforce' or 'ignore', got {realtime!r}")
        if not 0 < relative_dynamics_factor <= 1:
            raise InputError(
                f"`relative_dynamics_factor` must be in (0, 1], got {relative_dynamics_factor!r}"
            )
        self.robot = robot
        self.host = str(host)
        self.motion = motion
        self.tau_m = tau_m
        self.realtime = realtime
        self.relative_dynamics_factor = float(relative_dynamics_factor)
        self.joint_names = robot.joint_names
        self._connect = connect
        self._queue: queue.SimpleQueue[Sample] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._data = robot.model.createData()
        self.arm: Any = None
        self.count = 0
        self.stopped_with: str | None = None
        self.errors: list[BaseException] = []

    def __repr__(self) -> str:
        return f"FrankaSource({self.robot.name!r}, host={self.host!r})"

    def _on_state(self, state: Any, *_: Any) -> None:
        """The motion callback, in libfranka's loop thread: copy the state, nothing else."""
        try:
            q = np.array(state.q, dtype=float)
            tau_m = None
            if self.tau_m == "desired":
                g = pin.computeGeneralizedGravity(self.robot.model, self._data, self.robot.configuration(q))
                tau_m = np.array(state.tau_J_d, dtype=float) + g
            self._queue.put(
                Sample(
                    t=float(state.time.to_sec()),
                    q=q,
                    tau_J=np.array(state.tau_J, dtype=float),
                    qd=np.array(state.dq, dtype=float),
                    tau_m=tau_m,
                )
            )
            self.count += 1
        except Exception as err:  # never let an error escape into libfranka's loop
            self.errors.append(err)

    def samples(self) -> Iterator[Sample]:
        """Connect, start the motion (asynchronously) and yield each state until it ends or `stop`."""
        franky = _franky()
        connect = self._connect or franky.Robot
        config = franky.RealtimeConfig.Enforce if self.realtime == "enforce" else franky.RealtimeConfig.Ignore
        self.arm = arm = connect(self.host, realtime_config=config)
        arm.relative_dynamics_factor = self.relative_dynamics_factor
        self.motion.register_callback(self._on_state)
        arm.move(self.motion, asynchronous=True)
        while True:
            try:
                yield self._queue.get(timeout=POLL)
            except queue.Empty:
                if not arm.is_in_control or self._stop.is_set():
                    break
        try:
            arm.join_motion()
        except Exception as err:
            # A motion we stopped ends with libfranka's "Move command preempted": expected.
            if not self._stop.is_set():
                raise
            self.stopped_with = str(err)
        while True:  # the states that arrived as the motion ended
            try:
                yield self._queue.get_nowait()
            except queue.Empty:
                break

    def stop(self) -> None:
        """Stop the motion now (franky's `Robot.stop`); `samples()` ends after the last state."""
        self._stop.set()
        if self.arm is not None:
            self.arm.stop()
