"""Sources of live samples: the `Source` protocol, and a `Log` (or a bag) replayed at real time or faster."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .._checks import positive
from ..exceptions import InputError
from ..io.log import Log, load_log


@dataclass(frozen=True, eq=False)
class Sample:
    """One state of the robot as it arrives.

    Attributes:
        t: sample time [s], the robot's clock (strictly increasing along a source).
        q: (n,) joint angles [rad].
        tau_J: (n,) measured joint torques [N m].
        qd: (n,) measured joint velocities [rad/s], or None.
        tau_m: (n,) commanded motor torque at the joint side [N m], or None (the rotor side
            then does not run).
    """

    t: float
    q: np.ndarray
    tau_J: np.ndarray
    qd: np.ndarray | None = None
    tau_m: np.ndarray | None = None


@runtime_checkable
class Source(Protocol):
    """Anything that yields `Sample`s as they arrive, and can be told to stop.

    `samples()` is iterated in the thread that runs the monitor; it blocks until the
    next sample arrives (it never busy-polls) and ends when the source is done or
    stopped. `stop()` may be called from any thread, e.g. from an alarm's reaction.
    """

    joint_names: tuple[str, ...]

    def samples(self) -> Iterator[Sample]:
        """The samples, in time order, as they arrive."""
        ...

    def stop(self) -> None:
        """Ask the source to end (the motion stops; `samples()` then ends)."""
        ...


class LogSource:
    """A `Log` replayed sample by sample, at `speed` times real time (None: as fast as possible).

    Pacing sleeps until each sample's due time on the monotonic clock (no busy
    poll), so a replay at `speed=1` delivers a 1 kHz log at 1 kHz.

    Args:
        log: the log to replay.
        speed: replay speed, > 0 (1: real time), or None (no pacing).
        start: sample index to start from.
        sleep: the sleep function (a test may pass a fake clock's).
        clock: the monotonic clock [s].

    Raises:
        InputError: `log` is not a `Log`, a bad speed or start.
    """

    def __init__(
        self,
        log: Log,
        *,
        speed: float | None = None,
        start: int = 0,
        sleep: Callable[[float], None] = time.sleep,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not isinstance(log, Log):
            raise InputError(f"`log` must be a jtfdi.Log, got {type(log).__name__}")
        self.log = log
        self.speed = None if speed is None else positive(speed, "speed")
        if isinstance(start, bool) or not isinstance(start, int) or not 0 <= start < len(log.t):
            raise InputError(f"`start` must be a sample index in 0..{len(log.t) - 1}, got {start!r}")
        self.start = start
        self.joint_names = log.joint_names
        self._sleep = sleep
        self._clock = clock
        self._stop = threading.Event()

    def __repr__(self) -> str:
        return f"LogSource({self.log!r}, speed={self.speed})"

    def stop(self) -> None:
        """End the replay after the current sample."""
        self._stop.set()

    @property
    def stopped(self) -> bool:
        """Whether `stop` was called."""
        return self._stop.is_set()

    def samples(self) -> Iterator[Sample]:
        """The log's samples from `start` on, paced at `speed`."""
        log = self.log
        t, q, tau_J = log.t, log.q, log.tau_J
        qd, tau_m = log.qd, log.tau_m
        t0 = float(t[self.start])
        wall0 = self._clock()
        for k in range(self.start, t.size):
            if self._stop.is_set():
                return
            if self.speed is not None:
                wait = wall0 + (float(t[k]) - t0) / self.speed - self._clock()
                if wait > 0:
                    self._sleep(wait)
            yield Sample(
                t=float(t[k]),
                q=q[k],
                tau_J=tau_J[k],
                qd=None if qd is None else qd[k],
                tau_m=None if tau_m is None else tau_m[k],
            )


def replay(
    path: str | Path, *, format: str | None = None, speed: float | None = 1.0, **options: Any
) -> LogSource:
    """A file replayed as a source: a jtfdi log, a robot's CSV, or a ROS bag (`format="rosbag"`).

    Args:
        path: the file.
        format: as in `jtfdi.load_log` (None: a jtfdi log).
        speed: replay speed (1: real time; None: as fast as possible).
        **options: the reader's options (`topic=`, `mapping=` for a bag).

    Returns:
        The source.
    """
    return LogSource(load_log(path, format=format, **options), speed=speed)
