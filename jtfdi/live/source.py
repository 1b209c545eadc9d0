"""Sources of live samples: the `Source` protocol, and a `Log` (or a bag) replayed at real time or faster."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .._checks import positive
from ..detection.masks import sample_flags
from ..exceptions import InputError
from ..io.log import Log, load_log, missing_channels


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
        stale_sample: (n,) bool, the joints whose reading the source marks stale at this
            sample (a position repeated or skipped while the other signals moved on: the
            Kinova reader's `extra["stale_sample"]`), or None for none.
        repeated: the source marks the whole sample a repeat of the previous one (the
            Franka reader's `extra["repeated"]`).

    The monitor honours the two flags as `jtfdi.diagnose` honours the reader's flags of a
    log (`masks.reader_flags`, `masks.FlagHold`): the flagged joints are not tested at the
    sample nor for `masks.STALE_HOLD` after it on the rotor side (every joint, at a
    repeated sample), at the sample only on the link side (a repeat not at all).
    """

    t: float
    q: np.ndarray
    tau_J: np.ndarray
    qd: np.ndarray | None = None
    tau_m: np.ndarray | None = None
    stale_sample: np.ndarray | None = None
    repeated: bool = False


@runtime_checkable
class Source(Protocol):
    """Anything that yields `Sample`s as they arrive, and can be told to stop.

    `samples()` is iterated in the thread that runs the monitor; it blocks until the
    next sample arrives (it never busy-polls) and ends when the source is done or
    stopped. `stop()` may be called from any thread, e.g. from an alarm's reaction.
    A source may also declare `missing_channels` (`{"tau_J": [joint names], "tau_m": [...]}`:
    channels that carry no data), which `Monitor.run` honours.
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
    poll), so a replay at `speed=1` delivers a 1 kHz log at 1 kHz. The reader's flags of
    the log (`extra["stale_sample"]`, `extra["repeated"]`: `masks.sample_flags`) ride on
    each sample (`Sample.stale_sample`, `Sample.repeated`), and its torque channels that
    carry no data are declared in `missing_channels` (`{"tau_J": [names], ...}`, as the
    readers' `metadata["missing_channels"]` plus the all-zero `tau_J` rule of
    `io.log.missing_channels`), which `Monitor.run` honours.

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
        self.missing_channels = _missing_of(log)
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
        stale, repeated = sample_flags(log, q.shape[1])
        # None on the rows without a flag: the monitor's typical sample tests nothing more.
        stales: list[np.ndarray | None] = [None] * t.size
        if stale is not None:
            for k in np.flatnonzero(stale.any(axis=1)).tolist():
                stales[k] = stale[k]
        repeats: list[bool] = [False] * t.size if repeated is None else repeated.tolist()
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
                stale_sample=stales[k],
                repeated=repeats[k],
            )


def _missing_of(log: Log) -> dict[str, list[str]]:
    """The log's torque channels that carry no data, by signal (`io.log.missing_channels`)."""
    joints = SimpleNamespace(n=len(log.joint_names), joint_names=tuple(log.joint_names), name="the log's")
    out = {}
    for signal in ("tau_J", "tau_m"):
        mask = missing_channels(joints, log, signals=(signal,))
        if mask.any():
            out[signal] = [name for name, on in zip(log.joint_names, mask, strict=True) if on]
    return out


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
