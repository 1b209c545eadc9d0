"""Which samples a detector tests: the one normaliser of `exclude=`, the readers' flags, the speed seen.

`exclude=` of `calibrate`, `diagnose` and the link-side calibration takes one
family of shapes, normalised here (`exclusion_mask`):

- None: nothing excluded;
- a (T,) or (T, n) mask, bool or numbers 0/1 (a reader's float flag such as the
  Kinova reader's `extra["stale_sample"]` is such a mask): True / 1 = not tested;
- a sequence of `(start, stop)` intervals [s], both ends included (every joint).

An array with T rows is a mask, any other (m, 2) array a list of intervals.

Any other value is an `InputError` that names it. The readers' own flags
(`reader_flags`) are added by default: a sample a reader marked stale or
repeated is not tested, and neither are the few samples after it in which the
residual recovers; a stream carries them per sample (`sample_flags`) and honours them
by the same rule (`FlagHold`). Missing torque channels are a per-joint matter and stay with
`jtfdi.io.log.missing_channels`.

A call on several logs (`calibrate`, `identify`, `calibrate_residuals`) takes one such
entry per log, or with a single log its own (`exclusion_masks`); `mask_intervals` gives a
mask's intervals back. A sample is stale when it repeats the previous one's `q` and
`tau_J` (`fresh`, `is_fresh` for a stream); differences of `q` are taken between fresh
samples (`difference_velocity`). The one hysteresis of alarm episodes is `hysteresis.py`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..exceptions import InputError

#: Time a residual is not tested after a stale or repeated sample of a reader [s]: the
#: observer's input slips by one sample there and recovers within a few samples (10 rows at
#: 1 kHz on the Kinova Gen3, `benchmarks` of jtfdi 0.x).
STALE_HOLD = 0.01
#: Joint-wise (T, n) flags of a reader, then row-wise (T,) flags: `extra` keys honoured by default.
JOINT_FLAGS = ("stale_sample",)
ROW_FLAGS = ("repeated",)


def exclusion_mask(
    t: np.ndarray, exclude: object, n: int | None = None, *, name: str = "exclude"
) -> np.ndarray:
    """`exclude` (module docstring) as a bool mask: (T, n) with `n`, else (T,) (any joint).

    Args:
        t: (T,) sample times [s].
        exclude: None, a (T,) or (T, n) mask (bool or 0/1 numbers), or `(start, stop)` intervals [s].
        n: number of joints; None for a (T,) result (a (T, n) mask is then reduced by "any").
        name: the argument's name, for the error.

    Returns:
        (T, n) or (T,) bool, True on the samples not to test.

    Raises:
        InputError: any other shape, a mask with values other than 0 and 1, non-finite
            or reversed intervals.
    """
    t = np.asarray(t, dtype=float)
    T = t.size
    shape = (T,) if n is None else (T, n)
    if exclude is None:
        return np.zeros(shape, dtype=bool)
    if isinstance(exclude, (str, bytes)):
        raise InputError(f"`{name}` must be a mask or (start, stop) intervals [s], got {exclude!r}")
    try:
        arr = np.asarray(exclude)
    except (TypeError, ValueError) as err:
        raise InputError(f"`{name}` must be a mask or (start, stop) intervals [s], got {exclude!r}") from err
    if arr.size == 0:
        return np.zeros(shape, dtype=bool)
    if arr.ndim in (1, 2) and arr.shape[0] == T:  # T rows: a mask (T intervals would be absurd)
        mask = _mask(arr, T, n, name)
    elif arr.ndim == 2 and arr.shape[1] == 2 and arr.dtype != bool:
        mask = _intervals(t, arr, name)
        if n is not None:
            mask = np.repeat(mask[:, None], n, axis=1)
    else:
        want = f"({T},)" + ("" if n is None else f" or ({T}, {n})")
        raise InputError(
            f"`{name}` must be a mask of shape {want} (bool or 0/1) or (start, stop) intervals [s], "
            f"got shape {arr.shape}"
        )
    if n is None and mask.ndim == 2:
        return np.asarray(mask.any(axis=1))
    return mask


def _mask(arr: np.ndarray, T: int, n: int | None, name: str) -> np.ndarray:
    if arr.dtype != bool:
        if arr.dtype.kind not in "iuf":
            raise InputError(f"`{name}` as a mask must be bool or numbers 0/1, got dtype {arr.dtype}")
        values = arr.astype(float)
        if not np.all((values == 0) | (values == 1)):
            bad = float(values[(values != 0) & (values != 1)].ravel()[0])
            raise InputError(f"`{name}` as a number mask must hold only 0 and 1, got {bad!r}")
        arr = values == 1
    if arr.ndim == 1:
        return arr.copy() if n is None else np.repeat(arr[:, None], n, axis=1)
    if n is not None and arr.shape != (T, n):
        raise InputError(f"`{name}` must have shape ({T},) or ({T}, {n}), got {arr.shape}")
    return arr.copy()


def _intervals(t: np.ndarray, arr: np.ndarray, name: str) -> np.ndarray:
    try:
        pairs = arr.astype(float)
    except (TypeError, ValueError) as err:
        raise InputError(f"`{name}` intervals must be numbers [s], got {arr!r}") from err
    if not np.all(np.isfinite(pairs)):
        raise InputError(f"`{name}` intervals must be finite [s], got {arr.tolist()!r}")
    if np.any(pairs[:, 1] < pairs[:, 0]):
        k = int(np.argmax(pairs[:, 1] < pairs[:, 0]))
        raise InputError(f"`{name}` interval {pairs[k].tolist()} ends before it starts")
    out = np.zeros(t.size, dtype=bool)
    for a, b in pairs:
        out |= (t >= a) & (t <= b)
    return out


def exclusion_masks(
    exclude: object,
    times: Sequence[np.ndarray],
    n: int | None = None,
    *,
    count_error: type[InputError] = InputError,
    what: str = "log",
) -> list[np.ndarray]:
    """`exclude` of a call on several logs as one mask per log (each entry by `exclusion_mask`).

    None: nothing excluded. Else one entry per log: a list or tuple as long as the logs,
    or holding a None or an array (entries, then, of the wrong number). With a single
    log, `exclude` may also be that log's entry itself: an array, or a list of
    `(start, stop)` intervals.

    Args:
        exclude: as above.
        times: per log, its (T_k,) sample times [s].
        n: number of joints: masks (T_k, n); None: (T_k,) (any joint).
        count_error: the error of a wrong number of entries (`CalibrationError` for `calibrate`).
        what: what the entries are of, for the error (`"log"`, `"run"`).

    Returns:
        One bool mask per log, True on the samples not to test (nor learn from).

    Raises:
        InputError: not one entry per log (as `count_error`), or an entry `exclusion_mask`
            refuses (named `exclude[k]`).
    """
    count = len(times)
    seq: list[Any] | None = list(exclude) if isinstance(exclude, (list, tuple)) else None
    items: list[Any]
    if exclude is None:
        items = [None] * count
    elif seq is not None and len(seq) == count:
        items = seq
    elif count == 1 and not (seq is not None and any(e is None or isinstance(e, np.ndarray) for e in seq)):
        items = [exclude]  # the one log's own mask or intervals
    else:
        got = len(seq) if seq is not None else type(exclude).__name__
        raise count_error(f"`exclude` must have one entry per {what} ({count}), got {got}")
    return [
        exclusion_mask(t, e, n, name=f"exclude[{k}]")
        for k, (t, e) in enumerate(zip(times, items, strict=True))
    ]


def mask_intervals(t: np.ndarray, mask: np.ndarray) -> list[tuple[float, float]]:
    """The `(start, stop)` intervals [s] of the runs of a (T,) mask: `exclusion_mask`'s inverse.

    Each run of True samples gives the times of its first and last sample (both ends
    included, as `exclusion_mask` reads them), so `exclusion_mask(t, mask_intervals(t, m))`
    is `m` for increasing times.

    Raises:
        InputError: `mask` is not (T,) bool.
    """
    t = np.asarray(t, dtype=float)
    m = np.asarray(mask)
    if m.dtype != bool or m.shape != t.shape:
        raise InputError(f"`mask` must be a bool array of shape {t.shape}, got {m.dtype} {m.shape}")
    edges = np.diff(np.concatenate([[False], m, [False]]).astype(np.int8))
    starts = np.flatnonzero(edges == 1)
    stops = np.flatnonzero(edges == -1) - 1
    return [(float(t[a]), float(t[b])) for a, b in zip(starts.tolist(), stops.tolist(), strict=True)]


def reader_flags(log: Any, n: int, *, hold: float = STALE_HOLD, repeated: bool = True) -> np.ndarray:
    """(T, n) True on the samples a reader flagged stale or repeated, and `hold` seconds after each.

    Honoured keys: `extra["stale_sample"]` (T, n) per joint (Kinova reader: a joint's
    position repeated or skipped while the other signals moved on) and `extra["repeated"]`
    (T,) for every joint (Franka reader: the whole robot state repeated); any nonzero
    value flags.

    Args:
        log: the log.
        n: number of joints.
        hold: time after a flagged sample that is not tested either [s].
        repeated: include the whole-row repeats. The link side leaves them out: its
            velocity from differences of fresh samples holds `p` and `tau_J` over a repeated
            row exactly (`difference_velocity`), so the row is no error there (and they
            are half of the Franka rows).
    """
    t = np.asarray(log.t, dtype=float)
    out = np.zeros((t.size, n), dtype=bool)
    extra = getattr(log, "extra", None) or {}
    for key in JOINT_FLAGS + (ROW_FLAGS if repeated else ()):
        if key not in extra:
            continue
        flag = np.asarray(extra[key]) != 0
        out |= flag if flag.ndim == 2 else flag[:, None]
    if not out.any() or hold <= 0:
        return out
    widened = out.copy()
    for i in range(n):
        for k in np.flatnonzero(out[:, i]):
            stop = int(np.searchsorted(t, t[k] + hold, side="right"))
            widened[k:stop, i] = True
    return widened


def sample_flags(log: Any, n: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The reader's flags of a log per sample, as a stream carries them (`jtfdi.live.Sample`).

    Returns:
        `(stale_sample, repeated)`: (T, n) bool of `JOINT_FLAGS` (a (T,) flag on every
        joint), (T,) bool of `ROW_FLAGS`, each None when the log has none; any nonzero
        value flags, as `reader_flags` reads them.
    """
    T = len(np.asarray(log.t))
    extra = getattr(log, "extra", None) or {}
    joint: np.ndarray | None = None
    row: np.ndarray | None = None
    for key in JOINT_FLAGS:
        if key in extra:
            flag = np.asarray(extra[key]) != 0
            flag = flag if flag.ndim == 2 else np.repeat(flag.reshape(T, 1), n, axis=1)
            joint = flag if joint is None else joint | flag
    for key in ROW_FLAGS:
        if key in extra:
            flag = np.asarray(extra[key]) != 0
            flag = flag.reshape(T) if flag.ndim < 2 else flag.any(axis=1)
            row = flag if row is None else row | flag
    return joint, row


class FlagHold:
    """`reader_flags` for a stream: per sample, the joints not tested, from the reader's flags so far.

    A joint flagged stale at sample k (or every joint, at a repeated row with
    `repeated=True`) is not tested at k nor at the samples with `t <= t_k + hold`: the
    batch rule (`reader_flags`), decided causally, so that a stream honours the flags as
    `diagnose` does on the whole log.

    Args:
        n: number of joints.
        hold: time after a flagged sample that is not tested either [s] (`STALE_HOLD`;
            the link side takes 0).
        repeated: whole-row repeats count (the rotor side; the link side leaves them out,
            see `reader_flags`).
    """

    def __init__(self, n: int, *, hold: float = STALE_HOLD, repeated: bool = True) -> None:
        self.n = int(n)
        self.hold = float(hold)
        self.repeated = bool(repeated)
        self.reset()

    def reset(self) -> None:
        """Forget the flags seen."""
        self._until = np.full(self.n, -np.inf)  # per joint, the last time within a hold [s]
        #: The last time a hold covers [s]: a sample after it without flags tests every joint.
        self.latest = -np.inf

    def update(self, t: float, stale_sample: np.ndarray | None, repeated: bool = False) -> np.ndarray | None:
        """The (n,) bool mask of the joints not tested at sample time `t` [s], or None for none.

        Args:
            t: the sample's time [s] (increasing along the stream).
            stale_sample: (n,) bool, the joints the reader flagged at this sample, or None.
            repeated: the reader flagged the whole row.
        """
        flagged = stale_sample is not None and bool(stale_sample.any())
        row = repeated and self.repeated
        if not (flagged or row) and t > self.latest:
            return None  # the typical sample: one comparison
        out = t <= self._until  # within the hold of an earlier flag
        if flagged or row:
            new = np.ones(self.n, dtype=bool) if row else np.asarray(stale_sample, dtype=bool)
            out |= new
            self._until[new] = t + self.hold
            self.latest = float(self._until.max())
        return out if out.any() else None


# ------------------------------------------------------------------ fresh samples
def fresh(q: np.ndarray, tau_J: np.ndarray) -> np.ndarray:
    """(T,) True on the fresh samples: the first, and each whose `q` or `tau_J` differs from the one before.

    A stale sample repeats the previous sample's `q` and `tau_J` exactly; it then repeats
    the latest fresh sample too, which is how a stream tests it (`is_fresh`).

    Args:
        q: (T, n) joint angles [rad].
        tau_J: (T, n) joint torques [N m].
    """
    q = np.asarray(q)
    tau_J = np.asarray(tau_J)
    return np.concatenate(
        [[True], np.any(np.diff(q, axis=0) != 0, axis=1) | np.any(np.diff(tau_J, axis=0) != 0, axis=1)]
    )


def is_fresh(
    q: np.ndarray, tau_J: np.ndarray, q_fresh: np.ndarray | None, tau_fresh: np.ndarray | None
) -> bool:
    """`fresh` for one sample of a stream: whether `(q, tau_J)` differs from the latest fresh sample's.

    `q_fresh` None: the stream's first sample, which is fresh.
    """
    if q_fresh is None or tau_fresh is None:
        return True
    return not (np.array_equal(q, q_fresh) and np.array_equal(tau_J, tau_fresh))


def difference_velocity(t: np.ndarray, q: np.ndarray, tau_J: np.ndarray) -> np.ndarray:
    """Joint velocity from differences of `q` between fresh samples, held on stale ones [rad/s].

    A sample is stale when it repeats the previous sample's `q` and `tau_J`
    exactly (`fresh`: a logger that writes faster than the robot refreshes its state).
    At fresh sample `b` after fresh sample `a`, `v_b = (q_b - q_a) / (t_b - t_a)`;
    stale samples hold the latest value; the samples before the second fresh one get zero
    (causal, as a stream has no difference yet: batch equals live, `jtfdi.live.Monitor`).

    Args:
        t: (T,) sample times [s].
        q: (T, n) joint angles [rad].
        tau_J: (T, n) joint torques [N m].

    Returns:
        (T, n) velocities [rad/s].
    """
    idx = np.flatnonzero(fresh(q, tau_J))
    v = np.zeros_like(q)
    if idx.size < 2:
        return v
    if idx.size == t.size:  # every sample fresh (the common case): the same quotients, no gather
        np.divide(np.diff(q, axis=0), np.diff(t)[:, None], out=v[1:])
        return v
    vf = np.diff(q[idx], axis=0) / np.diff(t[idx])[:, None]
    seg = np.searchsorted(idx, np.arange(t.size), side="right") - 1  # latest fresh sample at or before k
    out = np.where(seg[:, None] >= 1, vf[np.maximum(seg - 1, 0)], 0.0)
    return np.asarray(out)


def peak_speed(log: Any) -> tuple[float, str]:
    """Largest joint speed `max ||qd||` of a log and where it comes from [rad/s].

    The log's measured `qd` when it has one, else differences of `q` between fresh
    samples (`difference_velocity`). Samples a reader flagged (`reader_flags`) are
    left out: a skipped sample doubles a difference.

    Returns:
        `(speed, source)` with source `"measured"` or `"differenced"`.
    """
    q = np.asarray(log.q, dtype=float)
    n = q.shape[1]
    qd = getattr(log, "qd", None)
    if qd is not None:
        v, source = np.asarray(qd, dtype=float), "measured"
    else:
        tau_J = getattr(log, "tau_J", None)
        tau_J = np.zeros_like(q) if tau_J is None else np.asarray(tau_J, dtype=float)
        v, source = difference_velocity(np.asarray(log.t, dtype=float), q, tau_J), "differenced"
    keep = ~reader_flags(log, n).any(axis=1)
    if not keep.any():
        return 0.0, source
    return float(np.max(np.linalg.norm(v[keep], axis=1))), source


#: A log starts at rest when its speed over the first `REST_TIME` seconds stays below this [rad/s].
REST_SPEED = 0.02
REST_TIME = 0.02


def starts_at_rest(log: Any) -> bool:
    """Whether `||qd||` stays below `REST_SPEED` over the log's first `REST_TIME` seconds.

    The measured `qd` when the log has one, else differences of `q` (`difference_velocity`).
    The link observer may then start from rest (`LinkObserver(initial="rest")`), with no
    start-up transient to wait out.
    """
    t = np.asarray(log.t, dtype=float)
    q = np.asarray(log.q, dtype=float)
    stop = max(int(np.searchsorted(t, t[0] + REST_TIME, side="right")), 2)
    qd = getattr(log, "qd", None)
    if qd is not None:
        v = np.asarray(qd, dtype=float)[:stop]
    else:
        tau_J = getattr(log, "tau_J", None)
        tau_J = np.zeros_like(q) if tau_J is None else np.asarray(tau_J, dtype=float)
        v = difference_velocity(t[:stop], q[:stop], tau_J[:stop])
    return bool(np.max(np.linalg.norm(v, axis=1)) < REST_SPEED)


# ------------------------------------------------------------------ absurd samples
#: A torque this many times a joint's effort limit is absurd (no drive or sensor gives it).
ABSURD_FACTOR = 1e3
#: The absurd torque [N m] of a joint without an effort limit.
ABSURD_TORQUE = 1e6


def default_absurd_torque(effort: np.ndarray | None, n: int) -> np.ndarray:
    """(n,) the torque [N m] beyond which a sample is absurd.

    `ABSURD_FACTOR` x the effort limit, or `ABSURD_TORQUE` where the URDF gives
    none (0, negative or not finite).

    A real fault or contact stays far below: drives saturate near their limit and
    sensors clip. An absurd sample (a glitch of 1e8 or 1e300 N m) would otherwise drive
    the observer's error to a size that takes seconds to decay, with every joint after
    it masked; `Detector.update` restarts the observer there instead (`Restart`).
    """
    out = np.full(n, ABSURD_TORQUE)
    if effort is not None:
        e = np.asarray(effort, dtype=float)
        ok = np.isfinite(e) & (e > 0)
        out[ok] = ABSURD_FACTOR * e[ok]
    return out


def absurd_limit(given: float | np.ndarray | None, effort: np.ndarray | None, n: int) -> np.ndarray:
    """(n,) read-only absurd-torque limit [N m]: `given` checked (> 0, inf allowed), else the default.

    Raises:
        InputError: not a number or n numbers, or not > 0 on every joint.
    """
    if given is None:
        out = default_absurd_torque(effort, n)
    else:
        try:
            out = np.broadcast_to(np.asarray(given, dtype=float), (n,)).copy()
        except (TypeError, ValueError) as err:
            raise InputError(f"`absurd_torque` must be a number or {n} numbers, got {given!r}") from err
        if not np.all(out > 0):  # NaN fails too; inf turns the check off
            raise InputError(f"`absurd_torque` must be > 0 on every joint, got {given!r}")
    out.setflags(write=False)
    return out


def beyond(limit: np.ndarray, tau: np.ndarray, *, rows: bool = False) -> Any:
    """The absurd-sample rule of both sides: a torque with `|tau_i| > limit_i`.

    Args:
        limit: (n,) the limit [N m].
        tau: (n,) one sample, or (T, n) rows [N m].
        rows: return the (T,) mask of rows instead of one bool for all.
    """
    over = np.abs(tau) > limit
    return over.any(axis=-1) if rows else bool(over.any())


#: Default `max_gap` of both sides, in sample periods: a longer step is a gap, after which
#: the observers restart (`Restart`).
GAP_PERIODS = 3.0


@dataclass(frozen=True)
class Restart:
    """A (re)start of the observer after the first one: why and when.

    Attributes:
        t: time of the sample the observer restarted at [s].
        reason: `"gap"` (a step longer than `max_gap` before this sample),
            `"absurd"` (a torque of this sample beyond `Detector.absurd_torque`: no drive
            or sensor gives it; the sample's input is not used), `"non-finite"` (the
            state overflowed) or `"time"` (this sample came before the one that opened the
            last gap, but after the sample before that gap: that stamp was wrong, far in
            the future, and the stream goes on from here instead of being refused).
        detail: a one-line description (the gap's length, the offending values).
    """

    t: float
    reason: str
    detail: str
