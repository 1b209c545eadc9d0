"""Flight recorder: a preallocated ring buffer of the last N seconds of samples, given as a `Log`."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from .._checks import positive
from ..exceptions import InputError
from ..io.log import Log
from .source import Sample


class FlightRecorder:
    """Keeps the last `duration` seconds of samples in preallocated arrays (no allocation per sample).

    `push` copies a sample into the ring (a few array writes); `log()` returns the
    samples held, oldest first, as a `jtfdi.Log`. Channels that a sample lacks (`qd`,
    `tau_m`) are left out of the log if any held sample lacks them. The source's flags
    (`Sample.stale_sample`, `Sample.repeated`) go to the log's `extra` as the readers
    name them, when a held sample has one: the log diagnoses as the monitor saw it.

    Args:
        robot_name: the robot's name (the log's `robot`).
        joint_names: (n,) joint names.
        dt: nominal sample period [s].
        duration: how many seconds to keep [s].
        metadata: the saved logs' metadata (e.g. the declared noise bound).

    Raises:
        InputError: bad period or duration.
    """

    def __init__(
        self,
        robot_name: str,
        joint_names: tuple[str, ...],
        dt: float,
        *,
        duration: float = 5.0,
        metadata: Mapping[str, Any] | None = None,
    ) -> None:
        self.robot_name = robot_name
        self.joint_names = tuple(joint_names)
        self.dt = positive(dt, "dt")
        self.duration = positive(duration, "duration")
        n = len(self.joint_names)
        # A margin of 10 % over the nominal count: a source faster than nominal still fills `duration`.
        self.capacity = max(2, math.ceil(1.1 * self.duration / self.dt) + 1)
        self.metadata = dict(metadata or {})
        self._t = np.empty(self.capacity)
        self._q = np.empty((self.capacity, n))
        self._tau_J = np.empty((self.capacity, n))
        self._qd = np.empty((self.capacity, n))
        self._tau_m = np.empty((self.capacity, n))
        self._has_qd = np.zeros(self.capacity, bool)
        self._has_tau_m = np.zeros(self.capacity, bool)
        self._stale = np.zeros((self.capacity, n), bool)
        self._has_stale = np.zeros(self.capacity, bool)
        self._repeated = np.zeros(self.capacity, bool)
        self._n = n
        self.count = 0  # samples pushed since the start
        self._head = 0  # where the next sample goes

    def __len__(self) -> int:
        return min(self.count, self.capacity)

    def push(self, sample: Sample) -> None:
        """Copy a sample into the ring (the oldest one is overwritten when it is full)."""
        k = self._head
        self._t[k] = sample.t
        self._q[k] = sample.q
        self._tau_J[k] = sample.tau_J
        if sample.qd is not None:
            self._qd[k] = sample.qd
        self._has_qd[k] = sample.qd is not None
        if sample.tau_m is not None:
            self._tau_m[k] = sample.tau_m
        self._has_tau_m[k] = sample.tau_m is not None
        if sample.stale_sample is not None:
            self._stale[k] = sample.stale_sample
        self._has_stale[k] = sample.stale_sample is not None
        self._repeated[k] = sample.repeated
        self._head = k + 1 if k + 1 < self.capacity else 0
        self.count += 1

    def _order(self) -> np.ndarray:
        held = len(self)
        if held < self.capacity:
            return np.arange(held)
        return (np.arange(held) + self._head) % self.capacity

    def log(self, *, since: float = -math.inf, metadata: Mapping[str, Any] | None = None) -> Log:
        """The samples held with `t >= since`, oldest first, as a `Log` (copies).

        Args:
            since: earliest sample time to keep [s].
            metadata: merged into the recorder's metadata.

        Raises:
            InputError: fewer than two samples held.
        """
        idx = self._order()
        idx = idx[self._t[idx] >= since]
        if idx.size < 2:
            raise InputError(f"the flight recorder holds {idx.size} sample(s) from t = {since}: need 2")
        meta = {**self.metadata, **(metadata or {}), "recorder": "jtfdi.live.FlightRecorder"}
        extra = {}
        stale = self._stale[idx] & self._has_stale[idx, None]
        if stale.any():
            extra["stale_sample"] = stale.astype(float)  # as the Kinova reader gives it
        if self._repeated[idx].any():
            extra["repeated"] = self._repeated[idx].astype(float)
        return Log(
            t=self._t[idx],
            q=self._q[idx],
            tau_m=self._tau_m[idx] if bool(self._has_tau_m[idx].all()) else None,
            tau_J=self._tau_J[idx],
            robot=self.robot_name,
            joint_names=self.joint_names,
            dt=self.dt,
            qd=self._qd[idx] if bool(self._has_qd[idx].all()) else None,
            metadata=meta,
            extra=extra,
        )
