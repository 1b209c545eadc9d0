"""The slow bias of the link-side residual: a torque sensor's offset, a model error of `g`.

`SlowBias` (the settings), `BiasTracker` (the streaming estimate, frozen while a
residual is significant) and `track_bias` (the same along a whole residual). The rule is
in `SlowBias`'s docstring.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..._checks import positive
from ...exceptions import InputError


@dataclass(frozen=True)
class SlowBias:
    """Settings of the per-joint bias estimate `b` subtracted from the residual (`BiasTracker`).

    `bd = (r - b) / time_constant`, integrated exactly per sample, frozen on all
    joints while any joint has `|r_i - b_i| > threshold_i` and for `hold`
    seconds after the last such sample (a contact must not leak into `b`;
    touches come back to back, so the freeze covers the gaps between them).
    Before that, `b` is the mean of `r` over the first `init_time` seconds
    (after the observer's start-up, `LinkObserver.settle_time`), during which
    nothing is tested.

    Unfreeze rule. The freeze ends only when every joint has stayed below its
    threshold for `hold` seconds. No timeout: releasing after a fixed time
    lets `b` learn the middle of the next touch (seen on the Franka data:
    recall 0.6-0.9). The one exception is a *steady* residual: if the freeze
    has lasted `steady_time` seconds and over the last `steady_time` seconds
    every joint's residual stayed within a band of peak-to-peak
    `steady_band * threshold_i`, the offset is taken to be a new bias (the
    Franka torque sensors step by up to 0.6 N m after a touch and stay there)
    and `b` jumps to the mean over that window. Without this rule such a step
    above the threshold would freeze `b`, and alarm, for good. Its price: a
    contact that holds constant (to within the band) for `steady_time`
    seconds is absorbed into the bias; a touch, which rises and falls, is not.

    Attributes:
        time_constant: `T_b` of the integrator [s].
        hold: freeze time after the last sample above threshold [s].
        init_time: length of the initial averaging window [s].
        steady_time: how long a frozen residual must stay steady to be re-anchored [s];
            None: never (pure freeze).
        steady_band: peak-to-peak band of a steady residual, a fraction of the threshold.
    """

    time_constant: float = 3.0
    hold: float = 0.3
    init_time: float = 0.2
    steady_time: float | None = 2.0
    steady_band: float = 1.0

    def __post_init__(self) -> None:
        positive(self.time_constant, "time_constant")
        positive(self.hold, "hold", zero=True)
        positive(self.init_time, "init_time")
        if self.steady_time is not None:
            positive(self.steady_time, "steady_time")
        positive(self.steady_band, "steady_band")


class _Window:
    """The samples of the last `length` seconds, in a growing array (cheap max, min and mean)."""

    def __init__(self, n: int, length: float) -> None:
        self.length = length
        self.t = np.empty(256)
        self.x = np.empty((256, n))
        self.head = self.tail = 0

    def clear(self) -> None:
        self.head = self.tail = 0

    def append(self, t: float, x: np.ndarray) -> None:
        if self.tail == self.t.size:
            count = self.tail - self.head
            if count > self.t.size // 2:  # full of live samples: grow
                self.t = np.concatenate([self.t, np.empty(self.t.size)])
                self.x = np.concatenate([self.x, np.empty(self.x.shape)])
            self.t[:count] = self.t[self.head : self.tail].copy()
            self.x[:count] = self.x[self.head : self.tail].copy()
            self.head, self.tail = 0, count
        self.t[self.tail] = t
        self.x[self.tail] = x
        self.tail += 1
        while self.t[self.head] < t - self.length:
            self.head += 1

    def values(self) -> np.ndarray:
        return self.x[self.head : self.tail]


class BiasTracker:
    """Streaming per-joint bias estimate of `SlowBias` (see there for the rule).

    Args:
        n: number of joints.
        settings: the `SlowBias` settings.

    Attributes:
        bias: (n,) current estimate [N m].
        frozen: whether the estimate is frozen at the latest sample.
        ready: whether the initial window is over (samples may be tested).
        releases: how many times a steady residual re-anchored the bias.
    """

    def __init__(self, n: int, settings: SlowBias) -> None:
        if not isinstance(settings, SlowBias):
            raise InputError(f"`settings` must be a SlowBias, got {type(settings).__name__}")
        self.n = n
        self.settings = settings
        self.reset()

    def reset(self) -> None:
        """Forget everything (the next sample starts the initial window)."""
        self.bias = np.zeros(self.n)
        self.frozen = False
        self.ready = False
        self.releases = 0
        self._t0: float | None = None
        self._t_prev = -math.inf
        self._count = 0
        self._last_alarm = -math.inf
        self._frozen_since: float | None = None
        self._window = _Window(self.n, self.settings.steady_time or 0.0)

    def update(self, t: float, r: np.ndarray, threshold: np.ndarray) -> np.ndarray:
        """Take sample `r` (n,) at time `t` [s] and return the bias (n,) [N m] for it.

        Args:
            t: sample time [s], increasing.
            r: (n,) residual [N m].
            threshold: (n,) freeze thresholds [N m] (0: always frozen once ready).

        Returns:
            (n,) the bias to subtract from `r` (a fresh array).
        """
        s = self.settings
        if self._t0 is None:
            self._t0 = t
        if t - self._t0 < s.init_time or self._count == 0:
            # Initial window: the running mean, nothing tested.
            self._count += 1
            self.bias = self.bias + (r - self.bias) / self._count
            self._t_prev = t
            self.ready = False
            return self.bias.copy()
        self.ready = True
        h = t - self._t_prev
        self._t_prev = t
        if np.any(np.abs(r - self.bias) > threshold):
            self._last_alarm = t
        self.frozen = t - self._last_alarm < s.hold
        if not self.frozen:
            self._frozen_since = None
            self._window.clear()
            self.bias = self.bias + (-math.expm1(-h / s.time_constant)) * (r - self.bias)
            return self.bias.copy()
        if self._frozen_since is None:
            self._frozen_since = t
        # Zero thresholds (uncalibrated: frozen for good) make a zero band: nothing to test.
        if s.steady_time is not None and np.any(threshold > 0):
            window = self._window
            window.append(t, r)
            if t - self._frozen_since >= s.steady_time:
                values = window.values()
                if np.all(values.max(axis=0) - values.min(axis=0) <= s.steady_band * threshold):
                    self.bias = values.mean(axis=0)
                    self.releases += 1
                    self._last_alarm = -math.inf
                    self._frozen_since = None
                    self.frozen = False
                    window.clear()
        return self.bias.copy()


@dataclass(frozen=True, eq=False)
class BiasTrack:
    """The bias along a residual (`track_bias`).

    Attributes:
        bias: (T, n) bias estimate [N m].
        frozen: (T,) whether it was frozen at each sample.
        ready: (T,) whether the initial window was over.
        releases: re-anchorings by the steady-residual rule.
    """

    bias: np.ndarray
    frozen: np.ndarray
    ready: np.ndarray
    releases: int


def track_bias(t: np.ndarray, r: np.ndarray, threshold: np.ndarray, settings: SlowBias) -> BiasTrack:
    """Run a `BiasTracker` along a residual (the batch form; the same arithmetic).

    Args:
        t: (T,) sample times [s], increasing.
        r: (T, n) residual [N m].
        threshold: (n,) or (T, n) freeze thresholds [N m].
        settings: the bias settings.

    Returns:
        The bias, the freeze flags and the ready flags.
    """
    t = np.asarray(t, dtype=float)
    r = np.asarray(r, dtype=float)
    if r.ndim != 2 or r.shape[0] != t.shape[0]:
        raise InputError(f"`r` must have shape ({t.shape[0]}, n), got {r.shape}")
    thr = np.broadcast_to(np.asarray(threshold, dtype=float), r.shape)
    tracker = BiasTracker(r.shape[1], settings)
    bias = np.empty_like(r)
    frozen = np.zeros(t.size, bool)
    ready = np.zeros(t.size, bool)
    for k in range(t.size):
        bias[k] = tracker.update(float(t[k]), r[k], thr[k])
        frozen[k], ready[k] = tracker.frozen, tracker.ready
    return BiasTrack(bias=bias, frozen=frozen, ready=ready, releases=tracker.releases)


def _settled(t: np.ndarray, settle: float | np.ndarray) -> np.ndarray:
    """(T,) samples past the start-up window: a given mask, or those `settle` seconds after `t[0]`."""
    if isinstance(settle, np.ndarray):
        return settle
    return np.asarray(t - t[0] >= settle)


def _track(
    t: np.ndarray, r: np.ndarray, bias: SlowBias, freeze: np.ndarray, settle: float | np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """`(bias, frozen, ready, releases)` of a `SlowBias` fed with the settled samples.

    `settle`: the start-up time [s] (the samples from `settle` seconds after `t[0]` are
    settled), or a (T,) mask of the settled samples (`LinkResidual.settled`: the start-up
    windows after restarts too). On the others the bias follows `r` (nothing is tested)
    and the tracker is not fed, as `LinkObserver.update` does.
    """
    b = r.copy()
    frozen = np.zeros(t.size, bool)
    ready = np.zeros(t.size, bool)
    rows = np.flatnonzero(_settled(t, settle))
    if not rows.size:
        return b, frozen, ready, 0
    track = track_bias(t[rows], r[rows], np.broadcast_to(freeze, r.shape)[rows], bias)
    b[rows], frozen[rows], ready[rows] = track.bias, track.frozen, track.ready
    return b, frozen, ready, track.releases
