"""Thresholds learned from fault-free logs, with a stated false-alarm rate (`calibrate`, `Calibration`).

The guaranteed thresholds (`thresholds.py`) bound the worst case of every
unmodelled torque; real noise is far from its bound most of the time. A
calibration learns, per joint, how large the residual `q_tilde_i` of the same
observer gets on fault-free data, and sets the threshold for a requested rate
of false alarms:

1. **Scale.** The residual's spread depends on the state: the discretisation
   error grows with the torque rate, model errors with the speed. A scale
   `sigma_i(x)^2 = a_i + b_i ||v||^2 + c_i ||du/dt||^2` (v the observer's
   velocity estimate, u = J^-1 (tau_m - tau_J) its input) is fitted by
   non-negative least squares to `q_tilde_i^2`, and `z_i = |q_tilde_i| / sigma_i`
   is the normalised residual.
2. **Tail.** The fault-free time is cut into blocks of `block` seconds; the
   block maxima of `z_i` follow a generalised extreme-value law (Fisher-Tippett),
   fitted by probability-weighted moments (Hosking, Wallis and Wood 1985); a
   fitted bounded tail (xi < 0) is replaced by the Gumbel law (xi = 0), since
   data of this size cannot show a light tail (`tail_fit`). With
   the requested rate `lambda` shared equally by the n joints, joint i's level
   `x_i` is the GEV quantile exceeded by a block maximum with probability
   `lambda block / (3600 n)`: at most one false alarm per block, so the expected
   number per hour is at most `lambda` (a union bound over joints).
3. **Confidence.** A bootstrap over the blocks (200 resamples, seeded) refits the
   laws and gives a 90 % interval of the false-alarm rate the chosen levels yield.
4. **Data.** The extrapolation is refused beyond a factor 100: the data must hold
   at least 1 % of the return period of every level, and 30 blocks; too little
   data is a `CalibrationError` that says how much more to record.

The detector's calibrated threshold is `x_i sigma_i(x(t))` plus the start-up part
of the guaranteed bound (its excess over its settled value, which bounds the
observer's initial error and vanishes after the start-up). The guaranteed
thresholds keep running beside it: an event says whether they were crossed too.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import nnls
from scipy.special import gamma as gamma_fn
from scipy.stats import genextreme

from .._checks import positive
from ..exceptions import InputError
from ..io.files import atomic_write_text
from ..io.log import check_log

FORMAT = "jtfdi-calibration"
VERSION = 1
#: Largest extrapolation beyond the data: the data hold at least this share of a level's return period.
MIN_SHARE = 0.01
MIN_BLOCKS = 30
BOOTSTRAP = 200


class CalibrationError(InputError):
    """A calibration cannot be learned or used: too little data, another robot or rate."""


@dataclass(frozen=True)
class Calibration:
    """Per-joint thresholds learned from fault-free logs (see the module docstring).

    Attributes:
        robot: robot name.
        joint_names: (n,) joint names.
        k: observer gain the residuals were computed with [1/s].
        L: (n,) observer gains [1/s].
        sample_period: sample period of the data [s].
        alpha: velocity bound of the guaranteed start-up part [rad/s].
        noise_bound: c_n of the guaranteed thresholds beside it [N m] (float, or (n,) per joint).
        torque_timing: pairing of the torque readings ("after" or "before").
        false_alarms_per_hour: the requested rate [1/h].
        block: block length of the extreme-value fit [s].
        scale: (n, 3) coefficients (a, b, c) of sigma_i^2 = a + b ||v||^2 + c ||du/dt||^2
            [rad^2, rad^2 s^2/rad^2, rad^2 s^6/rad^2].
        level: (n,) x_i, the threshold in units of sigma_i [-].
        gev: (n, 3) shape (scipy's c = -xi), location and scale of the block maxima of z_i.
        seen: fault-free time the calibration learned from [s].
        blocks: number of blocks.
        rate_interval: 90 % bootstrap interval of the total false-alarm rate at these levels [1/h].
        method: the method, in words.
        version: the jtfdi version that learned it.
        friction: the identified friction model, as a dict (`FrictionModel.to_dict`), or None.
        friction_velocity: where the detector evaluates it ("estimated" or "measured").
    """

    robot: str
    joint_names: tuple[str, ...]
    k: float
    L: np.ndarray
    sample_period: float
    alpha: float
    noise_bound: float | np.ndarray
    torque_timing: str
    false_alarms_per_hour: float
    block: float
    scale: np.ndarray
    level: np.ndarray
    gev: np.ndarray
    seen: float
    blocks: int
    rate_interval: tuple[float, float]
    method: str
    version: str
    friction: dict | None = field(default=None)
    friction_velocity: str = "estimated"

    kind = "calibrated"

    def sigma(self, speed2: np.ndarray | float, rate2: np.ndarray | float) -> np.ndarray:
        """(n,) or (T, n) scale sigma_i of the residual at ||v||^2 and ||du/dt||^2 [rad]."""
        s = np.asarray(speed2, dtype=float)[..., None]
        r = np.asarray(rate2, dtype=float)[..., None]
        a, b, c = self.scale[:, 0], self.scale[:, 1], self.scale[:, 2]
        return np.sqrt(a + b * s + c * r)

    def threshold(self, speed2: np.ndarray | float, rate2: np.ndarray | float) -> np.ndarray:
        """(n,) or (T, n) calibrated threshold x_i sigma_i (without the start-up part) [rad]."""
        return self.level * self.sigma(speed2, rate2)

    def check(self, robot: Any, sample_period: float | None) -> None:
        """Raise `CalibrationError` unless the calibration fits this robot and sample period."""
        if tuple(robot.joint_names) != self.joint_names or robot.name != self.robot:
            raise CalibrationError(
                f"calibration is for robot '{self.robot}' (joints {', '.join(self.joint_names)}), "
                f"not '{robot.name}' ({', '.join(robot.joint_names)})"
            )
        if sample_period is not None and abs(sample_period - self.sample_period) > 1e-6 * self.sample_period:
            raise CalibrationError(
                f"calibration is for a sample period of {self.sample_period:g} s, the data have "
                f"{sample_period:g} s: calibrate at this rate"
            )

    # ------------------------------------------------------------------- files
    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (what `save` writes)."""
        return {
            "format": FORMAT,
            "format_version": VERSION,
            "robot": self.robot,
            "joint_names": list(self.joint_names),
            "k": self.k,
            "L": self.L.tolist(),
            "sample_period": self.sample_period,
            "alpha": self.alpha,
            "noise_bound": np.asarray(self.noise_bound, dtype=float).tolist(),
            "torque_timing": self.torque_timing,
            "false_alarms_per_hour": self.false_alarms_per_hour,
            "block": self.block,
            "scale": self.scale.tolist(),
            "level": self.level.tolist(),
            "gev": self.gev.tolist(),
            "seen": self.seen,
            "blocks": self.blocks,
            "rate_interval": list(self.rate_interval),
            "method": self.method,
            "version": self.version,
            "friction": self.friction,
            "friction_velocity": self.friction_velocity,
        }

    def save(self, path: str | Path) -> Path:
        """Write the calibration as JSON, atomically (temporary file, fsync, rename)."""
        return atomic_write_text(path, json.dumps(self.to_dict(), indent=1) + "\n", what="calibration file")

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        """Read a calibration written by `save`.

        Raises:
            CalibrationError: missing file, not a calibration, or a malformed field.
        """
        path = Path(path)
        if not path.is_file():
            raise CalibrationError(f"calibration file not found: {path}")
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as err:
            raise CalibrationError(f"{path}: not a readable JSON calibration: {err}") from err
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise CalibrationError(f"{path}: not a {FORMAT} file")
        if data.get("format_version") != VERSION:
            raise CalibrationError(f"{path}: {FORMAT} version {data.get('format_version')!r} not supported")
        try:
            n = len(data["joint_names"])
            out = cls(
                robot=str(data["robot"]),
                joint_names=tuple(str(j) for j in data["joint_names"]),
                k=float(data["k"]),
                L=_array(data["L"], (n,)),
                sample_period=float(data["sample_period"]),
                alpha=float(data["alpha"]),
                noise_bound=_bound(data["noise_bound"], n),
                torque_timing=str(data["torque_timing"]),
                false_alarms_per_hour=float(data["false_alarms_per_hour"]),
                block=float(data["block"]),
                scale=_array(data["scale"], (n, 3)),
                level=_array(data["level"], (n,)),
                gev=_array(data["gev"], (n, 3)),
                seen=float(data["seen"]),
                blocks=int(data["blocks"]),
                rate_interval=(float(data["rate_interval"][0]), float(data["rate_interval"][1])),
                method=str(data["method"]),
                version=str(data["version"]),
                friction=data.get("friction"),
                friction_velocity=str(data.get("friction_velocity", "estimated")),
            )
        except (KeyError, TypeError, ValueError, IndexError) as err:
            raise CalibrationError(f"{path}: malformed calibration field: {err!r}") from err
        return out


def _bound(value: Any, n: int) -> float | np.ndarray:
    if isinstance(value, list):
        return _array(value, (n,))
    return float(value)


def _array(value: Any, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise ValueError(f"expected finite values of shape {shape}, got {arr.shape}")
    return arr


# ----------------------------------------------------------------------------------- the method
def gev_pwm(x: np.ndarray) -> tuple[float, float, float]:
    """GEV parameters of a sample by probability-weighted moments (Hosking et al. 1985).

    Returns:
        (c, loc, scale) in scipy's convention (`genextreme(c, loc, scale)`, c = -xi).
    """
    x = np.sort(np.asarray(x, dtype=float))
    m = x.size
    i = np.arange(m)
    b0 = x.mean()
    b1 = float(np.sum(i / (m - 1) * x)) / m
    b2 = float(np.sum(i * (i - 1) / ((m - 1) * (m - 2)) * x)) / m
    l2 = 2 * b1 - b0
    l3 = 6 * b2 - 6 * b1 + b0
    if not l2 > 0:  # a constant sample
        return 0.0, float(b0), 1e-12 * max(abs(float(b0)), 1e-300)
    t3 = l3 / l2
    z = 2.0 / (3.0 + t3) - math.log(2.0) / math.log(3.0)
    kh = 7.8590 * z + 2.9554 * z * z  # Hosking's k, scipy's c
    if abs(kh) < 1e-6:  # Gumbel
        scale = l2 / math.log(2.0)
        return 0.0, float(b0 - 0.5772156649015329 * scale), float(scale)
    g = float(gamma_fn(1.0 + kh))
    scale = l2 * kh / ((1.0 - 2.0 ** (-kh)) * g)
    loc = b0 - scale * (1.0 - g) / kh
    return float(kh), float(loc), float(scale)


def tail_fit(x: np.ndarray) -> tuple[float, float, float]:
    """The GEV of block maxima used for the levels: `gev_pwm`, with no bounded tail.

    A fitted shape xi < 0 (scipy's c > 0) says the maxima have an upper end point. Finite
    samples of Gaussian-like maxima show that often (their convergence to the Gumbel law
    is slow), and a level extrapolated far beyond the data under such a fit is too low
    (on the Panda at k = 40, a held-out run crossed a 1/h level within 30 s). A light
    tail cannot be told from data of this size, so it is not assumed: such a sample gets
    the Gumbel law (xi = 0) of the same L-moments instead.

    Returns:
        (c, loc, scale) in scipy's convention, c <= 0.
    """
    c, loc, scale = gev_pwm(x)
    if c <= 0.0:
        return c, loc, scale
    x = np.sort(np.asarray(x, dtype=float))
    m = x.size
    b0 = x.mean()
    b1 = float(np.sum(np.arange(m) / (m - 1) * x)) / m
    scale = (2 * b1 - b0) / math.log(2.0)
    return 0.0, float(b0 - 0.5772156649015329 * scale), float(scale)


def _blocks(mask: np.ndarray, t: np.ndarray, block: float) -> list[np.ndarray]:
    """Index arrays of whole blocks of `block` seconds inside the True stretches of `mask`."""
    out: list[np.ndarray] = []
    idx = np.flatnonzero(mask)
    if not idx.size:
        return out
    breaks = np.flatnonzero(np.diff(idx) > 1) + 1
    for run in np.split(idx, breaks):
        start = 0
        times = t[run]
        while True:
            stop = int(np.searchsorted(times, times[start] + block, side="left"))
            if stop >= run.size:
                break
            out.append(run[start:stop])
            start = stop
    return out


def calibrate(
    robot: Any,
    logs: Sequence[Any],
    *,
    exclude: Sequence[np.ndarray | None] | None = None,
    false_alarms_per_hour: float = 1.0,
    block: float | None = None,
    seed: int = 0,
    friction: Any = True,
    friction_velocity: str | None = None,
    identify_options: Mapping[str, Any] | None = None,
    **detector_options: Any,
) -> Calibration:
    """Learn per-joint thresholds from fault-free logs for a requested false-alarm rate.

    Args:
        robot: the robot.
        logs: fault-free logs of the robot, at one sample period (`jtfdi.Log`).
        exclude: one boolean (T,) array per log (or None) of samples not to learn from
            (known contacts, faults); the settling time after each excluded stretch is left
            out as well.
        false_alarms_per_hour: requested rate of false alarms of the whole detector [1/h].
        block: block length of the extreme-value fit [s] (default: 10 observer time
            constants, at least 0.5 s).
        seed: seed of the bootstrap.
        friction: True (default): identify the rotor-side friction from the same logs
            (`jtfdi.identify`, with `exclude`) and learn the thresholds on the
            friction-compensated residual; the model is saved with the calibration.
            False: no friction model. A `FrictionModel`: use that one.
        friction_velocity: where the detector evaluates the friction: "measured" (the
            logs' `qd`; the default when every log has it) or "estimated" (the observer's
            own velocity; the default otherwise). At the estimated velocity the model's
            smoothing is widened, doubling it until its feedback `Lip_i / J_i` leaves the
            designed gain stable (`jtfdi.design`); the method text says so.
        identify_options: keywords of `jtfdi.identify` (`inertia`, `stribeck_velocity`,
            `smoothing_velocity`, `min_speed`, ...).
        **detector_options: options of `jtfdi.diagnose` / `Detector` (gains, noise bound,
            torque timing, ...); without gains they are designed for the logs' period.

    Returns:
        The calibration.

    Raises:
        CalibrationError: too little fault-free data (the message says how much more), logs
            of other periods, a friction model whose feedback no gain can take.
        LogError: a log that does not fit the robot.
    """
    from .. import __version__
    from .diagnose import diagnose

    lam = positive(false_alarms_per_hour, "false_alarms_per_hour")
    logs = list(logs)
    if not logs:
        raise CalibrationError("`logs` must hold at least one fault-free log")
    if exclude is not None and len(exclude) != len(logs):
        raise CalibrationError(f"`exclude` must have one entry per log ({len(logs)}), got {len(exclude)}")
    periods = []
    for idx, log in enumerate(logs):
        check_log(robot, log)
        if exclude is not None and exclude[idx] is not None:
            shape = np.asarray(exclude[idx]).shape
            if shape != (len(log.t),):
                raise CalibrationError(f"`exclude[{idx}]` must have shape ({len(log.t)},), got {shape}")
        periods.append(float(np.median(np.diff(np.asarray(log.t, dtype=float)))))
    period = periods[0]
    if any(abs(p - period) > 1e-6 * period for p in periods):
        raise CalibrationError(
            f"the logs have different sample periods {sorted(set(periods))}: calibrate per rate"
        )
    options = {"sample_period": period, **detector_options}
    timing = str(options.get("torque_timing") or logs[0].metadata.get("torque_timing") or "after")
    n = robot.n
    notes: list[str] = []
    model, where = _friction(
        robot, logs, exclude, friction, friction_velocity, identify_options, period, notes, options.get("k")
    )
    if model is not None:
        options.update(friction=model, friction_velocity=where)
    unmonitored = np.zeros(n, dtype=bool)
    qt, sp, rt, masks, times = [], [], [], [], []
    first = None
    for idx, log in enumerate(logs):
        d = diagnose(robot, log, **options)
        if d.monitored is not None:
            unmonitored |= ~d.monitored
        if first is None:
            first = d
            options.update(k=d.constants.k, L=d.constants.L)
        t = np.asarray(log.t, dtype=float)
        keep = np.ones(t.size, dtype=bool)
        hold = max(_settle(d.constants))
        starts = [t[0]] + [r.t for r in d.restarts]
        for s in starts:
            keep &= ~((t >= s) & (t < s + hold))
        if exclude is not None and exclude[idx] is not None:
            ex = np.asarray(exclude[idx], dtype=bool)
            if ex.shape != t.shape:
                raise CalibrationError(f"`exclude[{idx}]` must have shape {t.shape}, got {ex.shape}")
            keep &= ~_widen(ex, t, hold)
        qt.append(d.q_tilde)
        sp.append(np.sum(d.v**2, axis=1))
        rt.append(_rate2(robot, log, d, timing))
        masks.append(keep)
        times.append(t)
    assert first is not None
    c = first.constants
    # 1. Scale: sigma_i^2 = a + b speed^2 + c rate^2, non-negative least squares on the kept samples.
    Q = np.concatenate([q[m] for q, m in zip(qt, masks, strict=True)])
    X = np.column_stack(
        [
            np.ones(Q.shape[0]),
            np.concatenate([s[m] for s, m in zip(sp, masks, strict=True)]),
            np.concatenate([r[m] for r, m in zip(rt, masks, strict=True)]),
        ]
    )
    if Q.shape[0] < 10:
        raise CalibrationError("no fault-free samples left to learn from after the start-ups and exclusions")
    col = np.maximum(np.abs(X).max(axis=0), 1e-300)
    scale = np.empty((n, 3))
    for i in range(n):
        coef, _ = nnls(X / col, Q[:, i] ** 2)
        coef = coef / col
        coef[0] = max(coef[0], 1e-6 * float(np.mean(Q[:, i] ** 2)) + 1e-300)
        scale[i] = coef
    # 2. Block maxima of z_i = |q_tilde_i| / sigma_i.
    block = max(0.5, 10.0 / min(c.k, float(np.min(c.L)))) if block is None else positive(block, "block")
    maxima: list[np.ndarray] = []
    seen = 0.0
    for q, s, r, m, t in zip(qt, sp, rt, masks, times, strict=True):
        a, b, cc = scale[:, 0], scale[:, 1], scale[:, 2]
        z = np.abs(q) / np.sqrt(a + b * s[:, None] + cc * r[:, None])
        for blk in _blocks(m, t, block):
            maxima.append(z[blk].max(axis=0))
            seen += block
    m_blocks = len(maxima)
    p = lam * block / (3600.0 * n)  # per joint and block
    need_blocks = max(MIN_BLOCKS, math.ceil(MIN_SHARE / p))
    if m_blocks < need_blocks:
        raise CalibrationError(
            f"too little fault-free data for {lam:g} false alarms per hour: {m_blocks} blocks of "
            f"{block:g} s ({seen:.0f} s) after start-ups and exclusions, {need_blocks} needed "
            f"({need_blocks * block:.0f} s): record {(need_blocks - m_blocks) * block:.0f} s more, "
            f"or ask for more false alarms per hour"
        )
    M = np.array(maxima)  # (blocks, n)
    gev = np.array([tail_fit(M[:, i]) for i in range(n)])
    level = np.array([float(genextreme.isf(p, *gev[i])) for i in range(n)])
    level = np.maximum(level, M.max(axis=0))  # never below what the data already showed
    # A joint some log could not monitor (a missing torque channel) learned from rows that
    # bound nothing: it is never tested with this calibration.
    level[unmonitored] = math.inf
    # 3. Bootstrap interval of the total rate at these levels.
    rng = np.random.default_rng(seed)
    rates = np.empty(BOOTSTRAP)
    for b_ in range(BOOTSTRAP):
        pick = rng.integers(0, m_blocks, m_blocks)
        tot = 0.0
        for i in np.flatnonzero(~unmonitored).tolist():
            g = tail_fit(M[pick, i])
            tot += float(genextreme.sf(level[i], *g))
        rates[b_] = tot * 3600.0 / block
    lo, hi = np.percentile(rates, [5.0, 95.0])
    method = (
        f"scale sigma_i^2 = a + b ||v||^2 + c ||du/dt||^2 (NNLS); block maxima ({block:g} s) of "
        f"|q_tilde_i|/sigma_i, GEV by probability-weighted moments (xi >= 0); level at exceedance "
        f"{p:.3g} per block and joint ({lam:g}/h over {n} joints); {BOOTSTRAP}-resample bootstrap"
    )
    if unmonitored.any():
        notes.append(
            "not monitored (a torque channel missing in some log): "
            + ", ".join(robot.joint_names[i] for i in np.flatnonzero(unmonitored))
        )
    if notes:
        method += "; " + "; ".join(notes)
    return Calibration(
        robot=robot.name,
        joint_names=tuple(robot.joint_names),
        k=float(c.k),
        L=np.asarray(c.L, dtype=float).copy(),
        sample_period=period,
        alpha=float(c.alpha),
        noise_bound=c.noise_bound if np.ndim(c.noise_bound) else float(c.noise_bound),
        torque_timing=timing,
        false_alarms_per_hour=lam,
        block=block,
        scale=scale,
        level=level,
        gev=gev,
        seen=seen,
        blocks=m_blocks,
        rate_interval=(float(lo), float(hi)),
        method=method,
        version=__version__,
        friction=None if model is None else model.to_dict(),
        friction_velocity="estimated" if where is None else where,
    )


def _settle(c: Any) -> list[float]:
    from .events import settling_time

    return [settling_time(c.k, float(Li)) for Li in c.L]


def _widen(mask: np.ndarray, t: np.ndarray, after: float) -> np.ndarray:
    """`mask` extended by `after` seconds past each True stretch (a fault's effect decays)."""
    if not mask.any():
        return mask
    out = mask.copy()
    ends = np.flatnonzero(mask & ~np.r_[mask[1:], False])
    for e in ends:
        out |= (t > t[e]) & (t <= t[e] + after)
    return out


def _rate2(robot: Any, log: Any, d: Any, timing: str) -> np.ndarray:
    """(T,) ||du/dt||^2 of the observer's input u = J^-1 (tau_m - tau_J) [rad^2/s^6] (0 at restarts)."""
    t = np.asarray(log.t, dtype=float)
    tau_m = np.asarray(log.tau_m, dtype=float)
    if timing == "before":
        tau_m = np.vstack([tau_m[:1], tau_m[:-1]])
    u = (tau_m - np.asarray(log.tau_J, dtype=float)) / robot.J
    out = np.zeros(t.size)
    out[1:] = np.sum((np.diff(u, axis=0) / np.diff(t)[:, None]) ** 2, axis=1)
    for r in d.restarts:
        out[np.searchsorted(t, r.t)] = 0.0
    return out


def _friction(
    robot: Any,
    logs: list[Any],
    exclude: Sequence[np.ndarray | None] | None,
    friction: Any,
    where: str | None,
    identify_options: Mapping[str, Any] | None,
    period: float,
    notes: list[str],
    k: float | None = None,
) -> tuple[Any, str | None]:
    """The friction model `calibrate` compensates, and where the detector evaluates it."""
    from .design import MAX_K_DT
    from .friction import SMOOTHING_VELOCITY, FrictionModel, identify

    if friction is False or friction is None:
        return None, None
    if where is None:
        where = "measured" if all(getattr(log, "qd", None) is not None for log in logs) else "estimated"
    if where not in ("measured", "estimated"):
        raise InputError(f"`friction_velocity` must be 'measured' or 'estimated', got {where!r}")
    if where == "measured" and any(getattr(log, "qd", None) is None for log in logs):
        raise CalibrationError("friction_velocity='measured' needs every log's `qd` (measured velocity)")
    opts = dict(identify_options or {})
    masks = None if exclude is None else list(exclude)

    def fit(eps: float) -> Any:
        ident = identify(robot, logs, exclude=masks, **{**opts, "smoothing_velocity": eps})
        return ident.friction, ident.joints_fitted

    if isinstance(friction, FrictionModel):
        if friction.n != robot.n:
            raise InputError(f"`friction` has {friction.n} joints, the robot {robot.n}")
        model = friction
        notes.append("friction model given")
    elif friction is True:
        model, fitted = fit(float(opts.get("smoothing_velocity", SMOOTHING_VELOCITY)))
        names = [robot.joint_names[i] for i in np.flatnonzero(fitted)]
        notes.append(f"friction identified on {', '.join(names) or 'no joint'} (jtfdi.identify)")
    else:
        raise InputError(
            f"`friction` must be True, False or a jtfdi.FrictionModel, got {type(friction).__name__}"
        )
    if where == "estimated":
        # At the estimated velocity the model's slope feeds back Lip/J (CascadeConstants.friction_gain);
        # design needs k >= 2 max Lip/J within its sampling limit (or below the given k).
        k_max = MAX_K_DT / period if k is None else float(k)
        start = float(np.max(model.smoothing_velocity))
        for _ in range(16):
            bad = 2.0 * model.lipschitz / robot.J >= k_max
            if not bad.any():
                break
            if friction is True:
                model = fit(2.0 * float(np.max(model.smoothing_velocity)))[0]
            else:
                eps = np.where(bad, 2.0, 1.0) * model.smoothing_velocity
                model = dataclasses.replace(model, smoothing_velocity=eps)
        else:
            raise CalibrationError(
                "the friction model's slope feeds back more than any gain can take at the estimated "
                "velocity: calibrate with friction_velocity='measured' (logs with `qd`)"
            )
        if float(np.max(model.smoothing_velocity)) != start:
            notes.append(
                f"friction smoothing widened from v_eps = {start:g} to "
                f"{float(np.max(model.smoothing_velocity)):g} rad/s "
                "for the estimated velocity"
            )
    return model, where
