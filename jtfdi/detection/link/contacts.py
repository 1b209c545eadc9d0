"""Contact episodes of the link-side residual and the link each one bounds (`find_contacts`).

An episode of the alarm (the one hysteresis, `hysteresis.episodes`), its peak (the largest per-joint
ratio `|r_i - b_i| / threshold_i`) and the localisation at that peak (`Contact`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..._checks import positive
from ..hysteresis import episodes


@dataclass(frozen=True, eq=False)
class Contact:
    """One contact episode of the link-side residual, and the link it bounds.

    Localisation: `tau_ext = J_c^T F`, and the Jacobian of a point of link `k`
    (the link joint `k` moves) has zero columns for the joints after `k`. So
    the last joint whose external torque is significant, `joint`, bounds the
    touched link from below: it is the link `joint` moves or one after it,
    never one before. (It can be after `joint`: a force through a joint's axis
    has no torque on that joint.) It is decided at the episode's peak (largest
    per-joint ratio), where the small components are most likely above their
    thresholds; on the ramps they flip.

    Attributes:
        start: first alarm sample [s].
        end: last alarm sample [s].
        closed: whether the residual then stayed below threshold for the hold time
            (False: the log ended first).
        peak_time: time of the largest per-joint ratio `|r_i - b_i| / threshold_i` [s].
        strength: that ratio [-] (> 1 if a joint is significant at the peak).
        peak: (n,) `r - b` at the peak [N m].
        significant: joints above their thresholds at the peak.
        joint: the last of them (0-based), or None if none is.
        joint_name: its name, or None.
    """

    start: float
    end: float
    closed: bool
    peak_time: float
    strength: float
    peak: np.ndarray
    significant: tuple[int, ...]
    joint: int | None
    joint_name: str | None


def find_contacts(
    t: np.ndarray,
    corrected: np.ndarray,
    threshold: np.ndarray,
    *,
    alarm: np.ndarray | None = None,
    ready: np.ndarray | None = None,
    hold: float = 0.1,
    joint_names: Sequence[str] | None = None,
) -> list[Contact]:
    """Contact episodes of a bias-corrected residual: hysteresis, peak, localisation.

    Args:
        t: (T,) sample times [s].
        corrected: (T, n) `r - b` [N m].
        threshold: (n,) or (T, n) per-joint thresholds [N m] (localisation, and the
            alarm unless `alarm` is given).
        alarm: (T,) the alarm of another statistic (e.g. Mahalanobis); default: any
            joint above its threshold.
        ready: (T,) samples that may alarm (default all).
        hold: an episode closes after `hold` seconds without alarm [s].
        joint_names: (n,) names for `Contact.joint_name`.

    Returns:
        The episodes, in time order.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(corrected, dtype=float)
    thr = np.broadcast_to(np.asarray(threshold, dtype=float), x.shape)
    hold = positive(hold, "hold", zero=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(thr > 0, np.abs(x) / thr, np.where(x != 0, np.inf, 0.0))
    on = ratio.max(axis=1) > 1 if alarm is None else np.asarray(alarm, dtype=bool).copy()
    if ready is not None:
        on &= np.asarray(ready, dtype=bool)
        ratio = np.where(np.asarray(ready, dtype=bool)[:, None], ratio, 0.0)
    names = tuple(joint_names) if joint_names is not None else None
    out = []
    for first, last, closed in episodes(t, on, hold):
        seg = ratio[first : last + 1].max(axis=1)
        k = first + int(np.argmax(seg))
        sig = tuple(int(j) for j in np.flatnonzero(ratio[k] > 1))
        joint = sig[-1] if sig else None
        out.append(
            Contact(
                start=float(t[first]),
                end=float(t[last]),
                closed=closed,
                peak_time=float(t[k]),
                strength=float(ratio[k].max()),
                peak=x[k].copy(),
                significant=sig,
                joint=joint,
                joint_name=names[joint] if names is not None and joint is not None else None,
            )
        )
    return out
