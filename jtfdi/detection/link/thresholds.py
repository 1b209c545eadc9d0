"""Learned thresholds of the link side: `LinkCalibration`, and `calibrate_residuals` that learns them.

Thresholds from residuals of runs without contacts, `margin` times the largest value
seen, in two passes so that the bias and the thresholds do not depend on each other.
The link part of `jtfdi.calibrate` is one; `LinkObserver(threshold=)` takes one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..._checks import positive
from ...exceptions import InputError
from ..masks import exclusion_masks
from .bias import SlowBias, _track
from .parameters import LinkParameters

if TYPE_CHECKING:  # an annotation only: the observer sits above its thresholds
    from .observer import LinkResidual


@dataclass(frozen=True, eq=False)
class LinkCalibration:
    """Link part of a `jtfdi.Calibration`: link-side thresholds and the observer they hold for.

    Learned by `jtfdi.calibrate` (or from residuals, `calibrate_residuals`) on data without contacts.

    Attributes:
        threshold: (n,) per-joint thresholds on `|r - b|`, `margin` times the largest value
            seen [N m] (inf: a joint never learned, e.g. its torque channel is missing).
        freeze_threshold: (n,) thresholds the bias freezes on: the same rule with the bias
            held at its initial value (so the two do not depend on each other) [N m].
        margin: the factor over the largest value.
        samples: number of samples the maxima were taken over.
        mahalanobis_joints: joints of the Mahalanobis statistic, or None.
        covariance: (m, m) covariance of `r - b` on those joints [N^2 m^2], or None.
        mahalanobis_threshold: `margin` times the largest Mahalanobis distance seen [-], or None.
        seen: time learned from (every joint tested) [s].
        K: gain of the observer the thresholds hold for [1/s].
        velocity: its velocity source (`"difference"` or `"measured"`).
        initial: its start: `"zero"`, `"rest"` or `"auto"` (`"rest"` on a log that starts at
            rest, `masks.starts_at_rest`, else `"zero"`).
        bias: its bias settings (`SlowBias`), or None.
        parameters: identified links and torque-sensor offsets its observer runs with
            (`LinkParameters`, `jtfdi.detection.identify_link`), or None (the URDF's).
        scale: (n, 2 + 4n) coefficients of the residual's scale along the motion
            (`link.parameters.motion_features`), or None: constant thresholds. With it the
            thresholds along a log are `level * sigma(t)` and `freeze_level * sigma(t)`;
            `threshold` and `freeze_threshold` are then their values at rest at `dt`.
        level: (n,) detection thresholds in units of sigma [-], or None.
        freeze_level: (n,) freeze thresholds in units of sigma [-], or None.
        dt: the sample period `threshold` is given at [s] (0: any).
        speed: (n,) largest |velocity| per joint on the samples learned from [rad/s], or
            None (not recorded): `jtfdi.diagnose` warns on a log that moves a joint faster,
            where the thresholds are extrapolated.
    """

    threshold: np.ndarray
    freeze_threshold: np.ndarray
    margin: float
    samples: int
    mahalanobis_joints: tuple[int, ...] | None = None
    covariance: np.ndarray | None = None
    mahalanobis_threshold: float | None = None
    seen: float = 0.0
    K: float = 50.0
    velocity: str = "difference"
    initial: str = "auto"
    bias: SlowBias | None = SlowBias()  # noqa: RUF009 (a frozen dataclass, as in bias.py)
    parameters: LinkParameters | None = None
    scale: np.ndarray | None = None
    speed: np.ndarray | None = None
    level: np.ndarray | None = None
    freeze_level: np.ndarray | None = None
    dt: float = 0.0

    def along(self, t: np.ndarray, velocity: np.ndarray, K: float) -> tuple[np.ndarray, np.ndarray]:
        """(T, n) detection and freeze thresholds along a log: the constant ones without `scale` [N m]."""
        n = self.threshold.shape[0]
        if self.scale is None or self.level is None or self.freeze_level is None:
            shape = (np.shape(t)[0], n)
            return np.broadcast_to(self.threshold, shape), np.broadcast_to(self.freeze_threshold, shape)
        from .parameters import motion_features, motion_sigma

        sigma = motion_sigma(self.scale, motion_features(np.asarray(t, dtype=float), velocity, K))
        return self.level * sigma, self.freeze_level * sigma

    def mahalanobis(self, x: np.ndarray) -> np.ndarray:
        """Mahalanobis distance `sqrt(x_J^T S^-1 x_J)` over the joints J, of (n,) or rows of (T, n) [-].

        Raises:
            InputError: the calibration has no Mahalanobis statistic.
        """
        if self.covariance is None or self.mahalanobis_joints is None:
            raise InputError("this calibration has no Mahalanobis statistic; pass `mahalanobis_joints`")
        x = np.asarray(x, dtype=float)
        X = np.atleast_2d(x)[:, list(self.mahalanobis_joints)]
        d2 = np.sum(X.T * np.linalg.solve(self.covariance, X.T), axis=0)
        d = np.sqrt(np.maximum(d2, 0.0))
        return d if x.ndim > 1 else d[0]


def calibrate_residuals(
    residuals: Sequence[LinkResidual],
    exclude: Sequence[object] | None = None,
    *,
    margin: float = 1.2,
    bias: SlowBias | None = None,
    mahalanobis_joints: Sequence[int] | None = None,
) -> LinkCalibration:
    """Thresholds from residuals of runs without contacts, `margin` times the largest value seen.

    Two passes, so that the bias and the thresholds do not depend on each other:
    (1) the bias held at its initial value gives `freeze_threshold`; (2) the
    slow bias frozen on those gives `threshold` (and the Mahalanobis statistic).
    Without `bias` both passes use the residuals' own bias.

    Args:
        residuals: residuals of runs without contacts (or with them excluded).
        exclude: per residual, the samples to leave out: (T,) or (T, n) masks, or intervals
            (`masks.exclusion_masks`: a single residual's own entry too). A joint with no
            sample left gets an infinite threshold.
        margin: factor over the largest value seen (>= 1 is sensible).
        bias: the bias settings to re-track the residuals with, or None.
        mahalanobis_joints: joints of a Mahalanobis statistic (covariance of the
            samples kept), or None.

    Returns:
        The calibration.

    Raises:
        InputError: no residuals, mismatched `exclude`, or no sample left.
    """
    residuals = list(residuals)
    if not residuals:
        raise InputError("`residuals` is empty: calibrate on at least one run")
    margin = positive(margin, "margin")
    n = residuals[0].r.shape[1]
    excluded = exclusion_masks(exclude, [res.t for res in residuals], n, what="run")
    keep = [res.ready[:, None] & ~e for res, e in zip(residuals, excluded, strict=True)]
    if not any(k.any() for k in keep):
        raise InputError("no sample left to calibrate on (all excluded or in the initial window)")

    def largest(corrected: list[np.ndarray]) -> np.ndarray:
        peaks = [np.where(k, np.abs(c), -np.inf).max(axis=0) for c, k in zip(corrected, keep, strict=True)]
        out = np.max(peaks, axis=0)
        return np.where(np.isfinite(out), out, np.inf)  # no sample of that joint: never tested

    if bias is None:
        corrected = [res.corrected for res in residuals]
        freeze = margin * largest(corrected)
    else:
        # The settled samples: after the start-up and after each restart at a gap (`LinkResidual.settled`).
        settle = [res.settle_time if res.settled is None else res.settled for res in residuals]
        fixed = [
            res.r - _track(res.t, res.r, bias, np.zeros(n), s)[0]
            for res, s in zip(residuals, settle, strict=True)
        ]
        freeze = margin * largest(fixed)
        corrected = [
            res.r - _track(res.t, res.r, bias, freeze, s)[0] for res, s in zip(residuals, settle, strict=True)
        ]
    threshold = margin * largest(corrected)
    samples = int(sum(k.all(axis=1).sum() for k in keep))
    rows = [k.all(axis=1) for k in keep]  # the Mahalanobis statistic: rows with every joint kept
    if mahalanobis_joints is None:
        return LinkCalibration(threshold=threshold, freeze_threshold=freeze, margin=margin, samples=samples)
    joints = tuple(int(j) for j in mahalanobis_joints)
    if not joints or len(set(joints)) != len(joints) or not all(0 <= j < n for j in joints):
        raise InputError(f"`mahalanobis_joints` must be distinct joint indices in 0..{n - 1}, got {joints}")
    X = np.vstack([c[k] for c, k in zip(corrected, rows, strict=True)])
    cov = np.atleast_2d(np.cov(X[:, list(joints)].T))
    if X.shape[0] <= len(joints) or not np.all(np.linalg.eigvalsh(cov) > 0):
        raise InputError("the calibration samples do not span the Mahalanobis joints (singular covariance)")
    unit = LinkCalibration(threshold, freeze, margin, samples, joints, cov, 1.0)
    return LinkCalibration(
        threshold, freeze, margin, samples, joints, cov, float(margin * unit.mahalanobis(X).max())
    )
