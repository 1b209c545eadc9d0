"""Sensor and actuator noise: bounded and Gaussian torque noise, encoder quantisation, seeded.

The torque-sensor noise `n(t)` of the paper's section 4.2 is bounded,
`||n|| <= c_n`; here it is drawn uniformly in the ball of radius `c_n`
(independently at each sample), optionally plus Gaussian noise (which is not
bounded: the bound `c_n` then no longer holds). Motor-torque noise is drawn
the same way and adds to the torque that reaches the joints; the log keeps
the commanded `tau_m`, so for the observer it is an unmodelled torque that
`c_n` must also cover (ERRATA section 4).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .._checks import nonnegative
from ..exceptions import InputError


def uniform_ball(rng: np.random.Generator, size: int, n: int, radius: float) -> np.ndarray:
    """Samples uniform in the n-ball `||x|| <= radius` (the bound holds in floating point).

    A Gaussian direction scaled by `radius U^(1/n)`, `U` uniform on [0, 1).

    Args:
        rng: random generator.
        size: number of samples K.
        n: dimension.
        radius: ball radius (>= 0).

    Returns:
        (K, n) samples.
    """
    if radius == 0.0:
        return np.zeros((size, n))
    x = rng.standard_normal((size, n))
    norm = np.linalg.norm(x, axis=1, keepdims=True)
    norm[norm == 0.0] = 1.0
    # The factor 1 - 1e-12 keeps ||x|| <= radius despite rounding (statistically invisible).
    r = radius * (1.0 - 1e-12) * rng.random((size, 1)) ** (1.0 / n)
    return x / norm * r


@dataclass(frozen=True)
class Noise:
    """Noise and sensor settings of a simulation (all zero: ideal sensors).

    Attributes:
        torque_bound: `c_n` [N m]: joint-torque noise uniform in the ball `||n|| <= c_n`.
        torque_std: standard deviation of extra Gaussian joint-torque noise, per joint [N m].
        encoder_counts: encoder counts per joint revolution (scalar or one per joint);
            measured `q` is rounded to the nearest multiple of `2 pi / counts`. None: exact.
        motor_bound: motor-torque noise uniform in the ball of this radius [N m], joint side.
        motor_std: standard deviation of extra Gaussian motor-torque noise, per joint [N m].
    """

    torque_bound: float = 0.0
    torque_std: float = 0.0
    encoder_counts: int | Sequence[int] | None = None
    motor_bound: float = 0.0
    motor_std: float = 0.0

    def __post_init__(self) -> None:
        for name in ("torque_bound", "torque_std", "motor_bound", "motor_std"):
            nonnegative(getattr(self, name), name)
        counts = self.encoder_counts
        if counts is not None:
            arr = np.atleast_1d(np.asarray(counts))
            if arr.ndim != 1 or arr.size == 0 or not np.issubdtype(arr.dtype, np.integer) or np.any(arr <= 0):
                raise InputError(
                    f"`encoder_counts` must be a positive integer or a sequence of them, got {counts!r}"
                )
            # Normalise to an int or a tuple of ints (hashable, JSON-friendly).
            value = int(arr[0]) if np.ndim(counts) == 0 else tuple(int(c) for c in arr)
            object.__setattr__(self, "encoder_counts", value)

    def resolution(self, n: int) -> np.ndarray | None:
        """(n,) encoder resolution `2 pi / counts` [rad], or None for exact encoders.

        Raises:
            InputError: a per-joint `encoder_counts` of the wrong length.
        """
        if self.encoder_counts is None:
            return None
        counts = np.atleast_1d(np.asarray(self.encoder_counts, dtype=float))
        if counts.size != 1 and counts.size != n:
            raise InputError(f"`encoder_counts` must have {n} entries, got {counts.size}")
        return 2.0 * math.pi / np.broadcast_to(counts, (n,))

    def quantize(self, q: np.ndarray) -> np.ndarray:
        """Encoder reading of joint angles `q` (..., n) [rad]: nearest multiple of the resolution."""
        q = np.asarray(q, dtype=float)
        step = self.resolution(q.shape[-1])
        if step is None:
            return q.copy()
        return np.round(q / step) * step

    def sample(
        self, n: int, size: int, seed: int | np.random.SeedSequence = 0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Draw the joint-torque noise and the motor-torque noise of a run.

        The two come from independent streams of `seed`, so switching one on
        does not change the other's realisation.

        Args:
            n: number of joints.
            size: number of samples K.
            seed: integer seed or `SeedSequence`.

        Returns:
            `(n_tau_J, n_tau_m)`, each (K, n) [N m].
        """
        ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        out = []
        for child, bound, std in zip(
            ss.spawn(2), (self.torque_bound, self.motor_bound), (self.torque_std, self.motor_std), strict=True
        ):
            rng = np.random.default_rng(child)
            x = uniform_ball(rng, size, n, float(bound))
            if std > 0.0:
                x = x + std * rng.standard_normal((size, n))
            out.append(x)
        return out[0], out[1]

    def to_dict(self) -> dict[str, object]:
        """JSON-serialisable settings."""
        counts = self.encoder_counts
        return {
            "torque_bound": float(self.torque_bound),
            "torque_std": float(self.torque_std),
            "encoder_counts": list(counts) if isinstance(counts, tuple) else counts,
            "motor_bound": float(self.motor_bound),
            "motor_std": float(self.motor_std),
        }
