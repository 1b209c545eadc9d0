"""Plausibility of a robot log's units: a time step a controller runs at, angles within the joint limits.

A log in other units than the reader assumes reads without error and
diagnoses into nonsense (a Franka `time` in ms gives 1 s steps, `q` in degrees
angles of 120 rad, a Kinova `Time` in seconds a step of 1 us). The readers
call these checks, which refuse such a log with the likely unit named.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import numpy as np

from ..exceptions import LogError, ModelWarning

#: Sample periods of a joint-torque controller [s]: 10 Hz to 100 kHz.
STEP_RANGE = (1e-5, 0.1)
#: How far past a joint limit an angle may go [rad] before the log is refused (encoder
#: offsets, a limit written with few digits).
LIMIT_MARGIN = 0.5

_UNITS = (("milliseconds", 1e-3), ("microseconds", 1e-6), ("nanoseconds", 1e-9))


def time_step_problem(t: np.ndarray, what: str, nominal: float = 1e-3) -> str | None:
    """What is wrong with time stamps [s] whose median step lies outside `STEP_RANGE`, or None.

    Args:
        t: (T,) time stamps, strictly increasing, as the reader turned them into seconds.
        what: the column and file, for the message (e.g. "x.csv: `time`").
        nominal: the controller's usual period [s], to name the unit the stamps are likely in.

    Returns:
        One line naming the median step and the likely unit, or None for a plausible step.
    """
    if t.size < 2:
        return None
    step = float(np.median(np.diff(t)))
    lo, hi = STEP_RANGE
    if lo <= step <= hi:
        return None
    guess = min(_UNITS, key=lambda u: abs(math.log(step * u[1] / nominal)))
    hint = f"; in {guess[0]}?" if abs(math.log(step * guess[1] / nominal)) < math.log(10) else ""
    return (
        f"{what} steps by {step:.6g} s (median), not a sample period of a torque-controlled arm "
        f"({lo:g} to {hi:g} s){hint}{' The' if hint else '; the'} reader expects seconds"
    )


def check_time_step(t: np.ndarray, what: str, nominal: float = 1e-3) -> None:
    """Refuse time stamps [s] whose median step lies outside `STEP_RANGE`, naming the likely unit.

    Args:
        t: (T,) time stamps, strictly increasing, as the reader turned them into seconds.
        what: the column and file, for the message (e.g. "x.csv: `time`").
        nominal: the controller's usual period [s], to name the unit the stamps are likely in.

    Raises:
        LogError: the median step is not a plausible sample period.
    """
    problem = time_step_problem(t, what, nominal)
    if problem is not None:
        raise LogError(problem)


def warn_time_step(t: np.ndarray, what: str, nominal: float = 1e-3, stacklevel: int = 3) -> None:
    """Warn about time stamps [s] whose median step lies outside `STEP_RANGE` (see `check_time_step`).

    For jtfdi's own logs, which may hold a simulation at any step: a warning, not a refusal.

    Warns:
        ModelWarning: the median step is not a plausible sample period; the likely unit is named.
    """
    problem = time_step_problem(t, what, nominal)
    if problem is not None:
        if "; in " not in problem and float(np.median(np.diff(t))) > STEP_RANGE[1]:  # name the usual units
            problem = problem.replace("; the reader", "; is it in ms or us? The reader")
        warnings.warn(problem, ModelWarning, stacklevel=stacklevel)


def check_angles(
    q: np.ndarray, lower: np.ndarray, upper: np.ndarray, names: Sequence[str], what: str
) -> None:
    """Check joint angles [rad] against the joint limits: refuse degrees, warn past a limit.

    Joints without finite limits (continuous ones) are not checked.

    Args:
        q: (T, n) joint angles as read [rad].
        lower: (n,) lower joint limits [rad] (-inf for none).
        upper: (n,) upper joint limits [rad] (inf for none).
        names: (n,) joint names.
        what: the column and file, for the message.

    Raises:
        LogError: an angle beyond 2 pi (+ `LIMIT_MARGIN`) on a joint with limits: not radians
            (with a hint when the values fit the limits as degrees).

    Warns:
        ModelWarning: an angle beyond its joint's limits by more than `LIMIT_MARGIN`.
    """
    lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    finite = np.isfinite(lo) & np.isfinite(hi)
    if not finite.any() or q.size == 0:
        return
    below = np.where(finite, lo - q.min(axis=0), 0.0)
    above = np.where(finite, q.max(axis=0) - hi, 0.0)
    excess = np.maximum(below, above)
    i = int(np.argmax(excess))
    if excess[i] <= LIMIT_MARGIN:
        return
    worst = float(q[:, i].max() if above[i] >= below[i] else q[:, i].min())
    where = f"{what}: joint {i} ({names[i]}) reaches {worst:.4g}, beyond its limits "
    where += f"[{lo[i]:.4g}, {hi[i]:.4g}] rad"
    big = np.abs(q[:, finite]).max() > 2.0 * math.pi + LIMIT_MARGIN
    if not big:
        warnings.warn(f"{where}: check the encoder offsets and the units", ModelWarning, stacklevel=3)
        return
    deg = np.radians(q[:, finite])
    fits = bool(
        np.all(deg.min(axis=0) >= lo[finite] - LIMIT_MARGIN)
        and np.all(deg.max(axis=0) <= hi[finite] + LIMIT_MARGIN)
    )
    raise LogError(
        f"{where}, more than a turn: not radians"
        + ("; the angles fit the limits as degrees: convert them to radians" if fits else "")
    )


#: A rate or torque this many times its limit is implausible for a sample of a working arm.
LIMIT_FACTOR = 3.0


def check_magnitudes(x: np.ndarray, limit: np.ndarray, names: Sequence[str], what: str, unit: str) -> None:
    """Warn when a joint's `|x|` exceeds `LIMIT_FACTOR` times its limit (velocity, torque).

    Not an error: a contact or a sensor glitch can exceed a limit for a sample; a whole
    log in other units (deg/s, N mm) exceeds it by far, and the warning names the joint.

    Args:
        x: (T, n) values as read.
        limit: (n,) limits, same unit (inf or NaN: none).
        names: (n,) joint names.
        what: the column and file, for the message.
        unit: the unit the reader expects, for the message.

    Warns:
        ModelWarning: some `|x_i|` beyond `LIMIT_FACTOR * limit_i`.
    """
    lim = np.asarray(limit, dtype=float)
    peak = np.abs(x).max(axis=0) if x.size else np.zeros(lim.shape)
    with np.errstate(invalid="ignore"):
        ratio = np.where(np.isfinite(lim) & (lim > 0), peak / lim, 0.0)
    i = int(np.argmax(ratio))
    if ratio[i] > LIMIT_FACTOR:
        warnings.warn(
            f"{what}: joint {i} ({names[i]}) reaches {peak[i]:.4g} {unit}, {ratio[i]:.3g} x its limit "
            f"{lim[i]:.4g} {unit}: check the units",
            ModelWarning,
            stacklevel=3,
        )
