"""A source with the torque sensors' lag compensated on line (`AlignedSource`): `align_torque`, causally."""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from .._checks import positive
from ..detection.friction import TorqueLag
from ..exceptions import InputError
from .source import Sample, Source

#: A step longer than this many periods is a gap: no sample is paired across it (the monitor's rule).
GAP_STEPS = 1.5


class AlignedSource:
    """`source` with each joint's `tau_J` moved earlier by its lag, as `TorqueLag.align` does to a log.

    The sample of time `t_k` is passed on when sample `k + D` has arrived (`D = max(d)`),
    with `tau_J_i` taken from sample `k + d_i` and every other signal and flag from sample
    `k`: what `align_torque` gives on the recorded stream, sample for sample. On line it
    costs `D` sample periods of delay (`delay`, `TorqueLag.cost`). No sample is paired
    across a gap (a step longer than `GAP_STEPS` periods, or a time that does not increase):
    the last `D` samples before it are dropped, as `align_torque` drops the log's last `D`
    rows, and the monitor sees the gap.

    Args:
        source: the source (its `joint_names`, `stop` and `missing_channels` are passed on).
        lag: a `TorqueLag` (`jtfdi.detection.estimate_lag`), or (n,) integer lags [samples].
        dt: the sample period [s] (default: the `TorqueLag`'s; required with plain lags).

    Raises:
        InputError: negative or non-integer lags, not one per joint, or no period.
    """

    def __init__(
        self, source: Source, lag: TorqueLag | Sequence[int] | np.ndarray, *, dt: float | None = None
    ):
        if not callable(getattr(source, "samples", None)):
            raise InputError(f"`source` must be a jtfdi.live.Source, got {type(source).__name__}")
        self.source = source
        self.joint_names = tuple(source.joint_names)
        n = len(self.joint_names)
        if isinstance(lag, TorqueLag):
            if tuple(lag.joint_names) != self.joint_names:
                raise InputError(
                    f"the lag's joints {', '.join(lag.joint_names)} differ from the source's "
                    f"{', '.join(self.joint_names)}"
                )
            d = np.asarray(lag.samples)
            dt = lag.dt if dt is None else dt
        else:
            d = np.asarray(lag)
        if (
            d.shape != (n,)
            or d.dtype.kind not in "iuf"
            or not np.all(np.isfinite(d))
            or np.any(d != np.round(d))
        ):
            raise InputError(f"`lag` must be {n} integer lags [samples], got {lag!r}")
        if np.any(d < 0):
            raise InputError(f"`lag` must be >= 0 (tau_J lags tau_m), got {d.tolist()}")
        if dt is None:
            raise InputError("`dt` (the sample period [s]) is required with lags given in samples")
        self.lag = d.astype(int)
        self.dt = positive(dt, "dt")
        self.missing_channels: Any = getattr(source, "missing_channels", None)

    @property
    def delay(self) -> float:
        """Delay the compensation adds on line: `max(lag)` periods [s]."""
        return float(self.lag.max(initial=0)) * self.dt

    def __repr__(self) -> str:
        return f"AlignedSource({self.source!r}, lag={self.lag.tolist()})"

    def stop(self) -> None:
        """Ask the wrapped source to end."""
        self.source.stop()

    def samples(self) -> Iterator[Sample]:
        """The aligned samples, each `delay` after it arrived."""
        D = int(self.lag.max(initial=0))
        if D == 0:
            yield from self.source.samples()
            return
        joints = list(enumerate(self.lag.tolist()))
        buf: deque[Sample] = deque()
        for s in self.source.samples():
            if buf and not 0.0 < s.t - buf[-1].t <= GAP_STEPS * self.dt:
                buf.clear()  # a gap: nothing pairs across it
            buf.append(s)
            if len(buf) > D:
                first = buf.popleft()  # sample k; buf[j - 1] is sample k + j
                tau = np.array([first.tau_J[i] if di == 0 else buf[di - 1].tau_J[i] for i, di in joints])
                yield dataclasses.replace(first, tau_J=tau)
