"""One learner from fault-free logs to a monitor: `calibrate` and its `Calibration`.

`calibrate(robot, logs)` learns, from fault-free logs of any format, what a
monitor needs and returns one `Calibration` with two parts, each present when
the logs allow it:

- **rotor part** (`RotorCalibration`, logs with `tau_m`): thresholds of the
  rotor-side observer's residual `q_tilde_i` for a requested rate of false
  alarms, the friction model it compensates, the velocity bound `alpha` and the
  noise bounds, all from the data;
- **link part** (`link.LinkCalibration`, logs with `tau_J`): thresholds of the
  link-side residual (`LinkObserver`) and the observer settings they hold for.

A slot `link_parameters` is kept for identified inertial parameters and torque
sensor offsets of the links (filled by another learner; None here).

Rotor part, the method:

1. **Scale.** The residual's spread depends on the state: the discretisation
   error grows with the torque rate, model errors with the speed. A scale
   `sigma_i(x)^2 = a_i + b_i ||v||^2 + c_i ||du/dt||^2` (v the observer's
   velocity estimate, u = J^-1 (tau_m - tau_J) its input) is fitted by
   non-negative least squares to `q_tilde_i^2`, and `z_i = |q_tilde_i| / sigma_i`
   is the normalised residual.
2. **Tail.** The fault-free time is cut into blocks of `block` seconds; a block
   counts for joint i when at least half of its samples are tested there. The
   block maxima of `z_i` follow a generalised extreme-value law (Fisher-Tippett),
   fitted by probability-weighted moments (Hosking, Wallis and Wood 1985); a
   fitted bounded tail (xi < 0) is replaced by the Gumbel law (xi = 0), since
   data of this size cannot show a light tail (`tail_fit`). With the requested
   rate `lambda` shared equally by the n joints, joint i's level `x_i` is the
   GEV quantile exceeded by a block maximum with probability
   `lambda block / (3600 n)`: at most one false alarm per block, so the expected
   number per hour is at most `lambda` (a union bound over joints).
3. **Confidence.** A bootstrap over the blocks (200 resamples, seeded) refits the
   laws and gives a 90 % interval of the false-alarm rate the chosen levels yield.
4. **Data.** The extrapolation is allowed up to a factor 100: the data must hold
   at least 1 % of the return period of every level, and 30 blocks. With less,
   the levels are **engineering thresholds**, `margin` times the largest `z_i`
   seen, `states_rate` is False, `needed_seconds` says how much more fault-free
   time would state the rate, and a `ModelWarning` says so.

The detector's calibrated threshold is `x_i sigma_i(x(t))` plus the start-up part
of the guaranteed bound (its excess over its settled value, which bounds the
observer's initial error and vanishes after the start-up; it needs `alpha` at
least the initial speed, so `alpha` is `ALPHA_MARGIN` times the largest speed of
the logs). The guaranteed thresholds keep running beside it: an event says
whether they were crossed too.

Samples not learned from: `exclude=` (`samples.exclusion_mask`), the readers'
stale or repeated samples (`samples.reader_flags`), a joint's missing torque
channel (`jtfdi.io.log.missing_channels`), the start-up after each start and
gap, and the settling time after each excluded stretch.
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import nnls
from scipy.special import gamma as gamma_fn
from scipy.stats import genextreme

from .._checks import positive
from ..exceptions import CalibrationError, InputError, ModelWarning
from ..io.files import atomic_write_text
from ..io.log import check_log, missing_channels
from .link.bias import SlowBias
from .link.parameters import DT_REF
from .link.thresholds import LinkCalibration
from .masks import exclusion_masks, peak_speed, reader_flags

FORMAT = "jtfdi-calibration"
VERSION = 2
#: Largest extrapolation beyond the data: the data hold at least this share of a level's return period.
MIN_SHARE = 0.01
MIN_BLOCKS = 30
BOOTSTRAP = 200
#: Sample periods that differ by less than this share are one rate (timestamps jitter: the Franka
#: logs' median steps differ by 6e-5 of 5 ms) [-].
PERIOD_TOLERANCE = 1e-3
#: The link part's thresholds: this times the largest value seen (the Franka study's rule).
MARGIN = 1.2
#: Time left out before and after each excluded stretch by the link part [s]: a touch's label leads
#: its torque by 10-35 ms and its tail outlasts it (Franka study: with 5/K = 0.1 s after only, the
#: thresholds learn the tails, and 3 of 183 held-out touches are missed).
LINK_GUARD = 0.2
#: Engineering rotor thresholds (too little data for a rate): this times the largest value seen. On
#: the Kinova Gen3 (studies/REAL_DATA.md), a held-out third of a recording reached 1.43 times the
#: largest value of 4.4 s of calibration data: 1.2 would have alarmed there.
ROTOR_MARGIN = 1.5
#: `alpha` = this times the largest joint speed `max ||qd||` of the logs [-], at least `DEFAULT_ALPHA`.
ALPHA_MARGIN = 1.1
#: The detector's default velocity bound [rad/s] (`Detector(alpha=)`).
DEFAULT_ALPHA = 0.1
#: A block counts for a joint when at least this share of its samples is tested there.
BLOCK_SHARE = 0.5
#: Window of the floor of a motion-scaled link threshold at rest [s] (`_quiet_floor`).
QUIET_WINDOW = 0.1
#: The floor's quantile of the windows' mean squares [-]: the quietest stretches of the data.
QUIET_QUANTILE = 0.05
#: Velocity sources of the link part (`calibrate(link_velocity=)`).
LINK_VELOCITY_SOURCES = ("difference", "measured")
#: Largest level `Calibration.load` accepts, in units of sigma [-] (a 1/h level over 7 joints
#: at 1 kHz blocks is about 10; 1e6 is no calibration `calibrate` writes).
MAX_LEVEL = 1e6


@dataclass(frozen=True)
class RotorCalibration:
    """Rotor part of a `Calibration`: per-joint thresholds of the rotor-side residual.

    Attributes:
        robot: robot name.
        joint_names: (n,) joint names.
        k: observer gain the residuals were computed with [1/s].
        L: (n,) observer gains [1/s].
        dt: sample period of the data [s].
        alpha: velocity bound of the guaranteed start-up part [rad/s] (from the data).
        noise_bound: c_n of the guaranteed thresholds beside it [N m] (float, or (n,) per joint).
        torque_timing: pairing of the torque readings ("after" or "before").
        false_alarms_per_hour: the requested rate [1/h].
        block: block length of the extreme-value fit [s].
        scale: (n, 3) coefficients (a, b, c) of sigma_i^2 = a + b ||v||^2 + c ||du/dt||^2
            [rad^2, rad^2 s^2/rad^2, rad^2 s^6/rad^2].
        level: (n,) x_i, the threshold in units of sigma_i [-] (inf: a joint not monitored).
        gev: (n, 3) shape (scipy's c = -xi), location and scale of the block maxima of z_i.
        seen: fault-free time the calibration learned from, the most any joint had [s].
        blocks: number of blocks, the fewest any monitored joint had.
        rate_interval: 90 % bootstrap interval of the total false-alarm rate at these levels
            [1/h] (NaN, NaN when `states_rate` is False).
        method: the method, in words.
        version: the jtfdi version that learned it.
        friction: the identified friction model, as a dict (`FrictionModel.to_dict`), or None.
        friction_velocity: where the detector evaluates it ("estimated" or "measured").
        states_rate: whether the levels state `false_alarms_per_hour` (False: engineering
            thresholds, `margin` times the largest value seen).
        needed_seconds: fault-free time still needed to state the rate [s] (0 if it is stated).
        margin: factor of the engineering thresholds [-].
        J: (n,) joint-side rotor inertias the residuals were computed with [kg m^2].
        gear_ratio: (n,) gear ratios they were computed with [-].
    """

    robot: str
    joint_names: tuple[str, ...]
    k: float
    L: np.ndarray
    dt: float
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
    states_rate: bool = True
    needed_seconds: float = 0.0
    margin: float = ROTOR_MARGIN
    J: np.ndarray | None = None
    gear_ratio: np.ndarray | None = None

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

    @property
    def sample_period(self) -> float:
        """The sample period [s]: `dt` (its name in files and code before jtfdi 0.x; read-only)."""
        return self.dt

    def check(self, robot: Any, dt: float | None) -> None:
        """Raise `CalibrationError` unless it fits this robot (names, rotor data) and period `dt` [s]."""
        _check_robot(self.robot, self.joint_names, self.J, self.gear_ratio, robot)
        _check_period(self.dt, dt)

    def statement(self) -> str:
        """The false-alarm statement these levels can make, and the one they cannot, in one line."""
        if self.states_rate:
            lo, hi = self.rate_interval
            return (
                f"rotor side: at most {self.false_alarms_per_hour:g} false alarms/h on data like the "
                f"{self.seen:.0f} s learned from (90 % bootstrap interval {lo:.2g}-{hi:.2g}/h); "
                "nothing is stated for motions faster or more loaded than those"
            )
        return (
            f"rotor side: no false-alarm rate (engineering thresholds, {self.margin:g} x the largest "
            f"residual seen in {self.seen:.1f} s); {self.false_alarms_per_hour:g}/h would need "
            f"{self.needed_seconds:.0f} s more fault-free data"
        )


def _check_period(mine: float, dt: float | None) -> None:
    if dt is not None and abs(dt - mine) > PERIOD_TOLERANCE * mine:
        raise CalibrationError(
            f"calibration is for a sample period of {mine:g} s, the data have {dt:g} s: "
            "calibrate at this rate"
        )


def _check_robot(
    name: str, joints: tuple[str, ...], J: np.ndarray | None, N: np.ndarray | None, robot: Any
) -> None:
    if tuple(robot.joint_names) != tuple(joints) or robot.name != name:
        raise CalibrationError(
            f"calibration is for robot '{name}' (joints {', '.join(joints)}), "
            f"not '{robot.name}' ({', '.join(robot.joint_names)})"
        )
    for what, mine, theirs, unit in (
        ("rotor inertias J", J, robot.J, "kg m^2"),
        ("gear ratios", N, robot.gear_ratio, ""),
    ):
        if mine is None:
            continue
        if not np.allclose(mine, theirs, rtol=1e-9, atol=0.0):
            i = int(np.argmax(~np.isclose(mine, theirs, rtol=1e-9, atol=0.0)))
            raise CalibrationError(
                f"calibration was learned with other {what}: joint {joints[i]} {float(mine[i]):.6g} {unit}, "
                f"the robot has {float(theirs[i]):.6g}: calibrate this robot"
            )


@dataclass(frozen=True)
class Calibration:
    """What a monitor needs, learned from fault-free logs (`calibrate`): a rotor and a link part.

    Attributes:
        robot: robot name.
        joint_names: (n,) joint names.
        dt: sample period of the logs [s] (the rotor part's; without one, the link logs' shortest).
        rotor: the rotor part, or None (no log with `tau_m`).
        link: the link part (`LinkCalibration`: thresholds, observer settings), or None.
        link_parameters: identified inertial parameters and torque-sensor offsets of the
            links (a JSON-able mapping; its learner documents its keys), or None. The link
            side uses the URDF's parameters while it is None.
        alpha: velocity bound of the logs, `ALPHA_MARGIN` times their largest `||qd||` [rad/s].
        peak_speed: the largest `||qd||` seen (measured, else differenced) [rad/s].
        J: (n,) joint-side rotor inertias of the robot it was learned on [kg m^2].
        gear_ratio: (n,) gear ratios of that robot [-].
        notes: what was done that a user should know, one line each.
        version: the jtfdi version that learned it.
    """

    robot: str
    joint_names: tuple[str, ...]
    dt: float
    rotor: RotorCalibration | None
    link: LinkCalibration | None
    alpha: float
    peak_speed: float
    J: np.ndarray
    gear_ratio: np.ndarray
    notes: tuple[str, ...] = ()
    version: str = ""
    link_parameters: Mapping[str, Any] | None = None

    @property
    def states_rate(self) -> bool:
        """Whether the rotor part states its false-alarm rate (the link part never does)."""
        return self.rotor is not None and self.rotor.states_rate

    @property
    def needed_seconds(self) -> float:
        """More fault-free time the rotor part needs to state its rate [s] (0: stated or no rotor part)."""
        return 0.0 if self.rotor is None else self.rotor.needed_seconds

    def statement(self) -> str:
        """What false-alarm statement each part can and cannot make (one line per part)."""
        lines = []
        lines.append(
            "rotor side: not calibrated (no log with tau_m)" if self.rotor is None else self.rotor.statement()
        )
        if self.link is None:
            lines.append("link side: not calibrated (no log with tau_J)")
        else:
            lines.append(link_statement(self.link))
        return "\n".join(lines)

    @property
    def sample_period(self) -> float:
        """The sample period [s]: `dt` (its name in files and code before jtfdi 0.x; read-only)."""
        return self.dt

    def check(self, robot: Any, dt: float | None = None) -> None:
        """Raise `CalibrationError` unless it fits this robot (names, rotor data) and sample period `dt` [s].

        The period is checked for the rotor part only: the link part holds at any rate.
        """
        _check_robot(self.robot, self.joint_names, self.J, self.gear_ratio, robot)
        if self.rotor is not None:
            _check_period(self.dt, dt)

    # ------------------------------------------------------------------- files
    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (what `save` writes)."""
        return {
            "format": FORMAT,
            "format_version": VERSION,
            "robot": self.robot,
            "joint_names": list(self.joint_names),
            "dt": self.dt,
            "alpha": self.alpha,
            "peak_speed": self.peak_speed,
            "J": np.asarray(self.J, dtype=float).tolist(),
            "gear_ratio": np.asarray(self.gear_ratio, dtype=float).tolist(),
            "notes": list(self.notes),
            "version": self.version,
            "rotor": None if self.rotor is None else _rotor_dict(self.rotor),
            "link": None if self.link is None else _link_dict(self.link),
            "link_parameters": None if self.link_parameters is None else dict(self.link_parameters),
        }

    def save(self, path: str | Path) -> Path:
        """Write the calibration as one JSON file, atomically (temporary file, fsync, rename)."""
        return atomic_write_text(path, json.dumps(self.to_dict(), indent=1) + "\n", what="calibration file")

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        """Read a calibration written by `save`, every field checked against what `calibrate` writes.

        Raises:
            CalibrationError: missing file, not a calibration, or a field `calibrate` cannot
                produce (wrong type or shape, NaN, a negative scale, a level <= 0 or absurd,
                ...); the message names the field.
        """
        path = Path(path)
        if not path.is_file():
            raise CalibrationError(f"calibration file not found: {path}")
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError, RecursionError) as err:
            raise CalibrationError(f"{path}: not a readable JSON calibration: {err}") from err
        try:
            return cls.from_dict(data)
        except CalibrationError as err:
            raise CalibrationError(f"{path}: {err}") from None

    @classmethod
    def from_dict(cls, data: Any) -> Calibration:
        """The calibration of `to_dict`'s form, validated (see `load`)."""
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise CalibrationError(f"not a {FORMAT} file")
        if data.get("format_version") != VERSION:
            raise CalibrationError(
                f"{FORMAT} version {data.get('format_version')!r} not supported (this jtfdi reads {VERSION}; "
                "calibrate again)"
            )
        r = _Reader(data, "")
        r.used.update(("rotor", "link"))  # either may be null (a part the logs did not allow)
        names = r.names("joint_names")
        n = len(names)
        period = r.number("dt" if "dt" in data or "sample_period" not in data else "sample_period", low=0.0)
        out = cls(
            robot=r.text("robot"),
            joint_names=names,
            dt=period,
            alpha=r.number("alpha", low=0.0),
            peak_speed=r.number("peak_speed", low=0.0, strict=False),
            J=r.array("J", (n,), low=0.0),
            gear_ratio=r.array("gear_ratio", (n,), nonzero=True),
            notes=tuple(r.texts("notes")),
            version=r.text("version"),
            rotor=None
            if data.get("rotor", None) is None
            else _rotor_from(r.sub("rotor"), data, names, period),
            link=None if data.get("link", None) is None else _link_from(r.sub("link"), n),
            link_parameters=r.mapping_or_none("link_parameters"),
        )
        r.done()
        if out.link_parameters is not None:
            out = _with_link_parameters(out)
        return out


def _with_link_parameters(cal: Calibration) -> Calibration:
    """`cal` with its link part running on the identified links its file holds.

    Raises:
        CalibrationError: the parameters do not read back, are of other joints, or there is
            no link part for them.
    """
    from .link.parameters import LinkParameters

    if cal.link is None:
        raise CalibrationError("`link_parameters` given but the calibration has no link part")
    try:
        params = LinkParameters.from_dict(cal.link_parameters)
    except (InputError, KeyError, TypeError, ValueError) as err:
        raise CalibrationError(f"`link_parameters`: {err}") from err
    if tuple(params.joint_names) != tuple(cal.joint_names) or not np.all(np.isfinite(params.offsets)):
        raise CalibrationError("`link_parameters` are of other joints than the calibration, or not finite")
    return dataclasses.replace(cal, link=dataclasses.replace(cal.link, parameters=params))


def link_statement(link: LinkCalibration) -> str:
    """The link part's false-alarm statement: none (it is a margin over the largest value seen)."""
    return (
        f"link side: no false-alarm rate (thresholds {link.margin:g} x the largest residual seen in "
        f"{link.seen:.1f} s of {link.samples} samples); a rate needs an extreme-value fit it does not make"
    )


# --------------------------------------------------------------------------- file fields
class _Reader:
    """Typed access to one JSON object, naming the field of each error; `done` refuses unknown keys."""

    def __init__(self, data: Any, where: str) -> None:
        if not isinstance(data, dict):
            raise CalibrationError(
                f"`{where.rstrip('.') or 'calibration'}` must be an object, got {type(data).__name__}"
            )
        self.data = data
        self.where = where
        self.used: set[str] = {"format", "format_version"} if not where else set()

    def _get(self, key: str) -> Any:
        self.used.add(key)
        if key not in self.data:
            raise CalibrationError(f"field `{self.where}{key}` is missing")
        return self.data[key]

    def _fail(self, key: str, what: str, value: Any) -> CalibrationError:
        text = repr(value)
        return CalibrationError(f"field `{self.where}{key}` must be {what}, got {text[:60]}")

    def text(self, key: str, choices: Sequence[str] | None = None) -> str:
        value = self._get(key)
        if not isinstance(value, str) or (choices is not None and value not in choices):
            raise self._fail(key, "a string" if choices is None else f"one of {', '.join(choices)}", value)
        return value

    def texts(self, key: str) -> list[str]:
        value = self._get(key)
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise self._fail(key, "a list of strings", value)
        return value

    def names(self, key: str) -> tuple[str, ...]:
        value = self.texts(key)
        if not value or len(set(value)) != len(value):
            raise self._fail(key, "distinct joint names, at least one", value)
        return tuple(value)

    def number(
        self, key: str, *, low: float | None = None, strict: bool = True, high: float = math.inf
    ) -> float:
        value = self._get(key)
        return _number(value, f"{self.where}{key}", low=low, strict=strict, high=high)

    def integer(self, key: str, low: int) -> int:
        value = self._get(key)
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise self._fail(key, f"an integer >= {low}", value)
        return value

    def flag(self, key: str) -> bool:
        value = self._get(key)
        if not isinstance(value, bool):
            raise self._fail(key, "true or false", value)
        return value

    def array(
        self,
        key: str,
        shape: tuple[int, ...],
        *,
        low: float | None = None,
        strict: bool = True,
        nonzero: bool = False,
        inf: bool = False,
        high: float = math.inf,
    ) -> np.ndarray:
        value = self._get(key)
        return _array(
            value, f"{self.where}{key}", shape, low=low, strict=strict, nonzero=nonzero, inf=inf, high=high
        )

    def array_or_none(self, key: str, shape: tuple[int, ...], **options: Any) -> np.ndarray | None:
        if self.data.get(key, None) is None:
            self.used.add(key)
            return None
        return self.array(key, shape, **options)

    def mapping_or_none(self, key: str) -> dict | None:
        self.used.add(key)
        value = self.data.get(key, None)
        if value is not None and not isinstance(value, dict):
            raise self._fail(key, "an object or null", value)
        return value

    def sub(self, key: str) -> _Reader:
        return _Reader(self._get(key), f"{self.where}{key}.")

    def done(self) -> None:
        extra = sorted(set(self.data) - self.used)
        if extra:
            raise CalibrationError(f"unknown field `{self.where}{extra[0]}` (this jtfdi does not write it)")


def _number(value: Any, where: str, *, low: float | None, strict: bool, high: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise CalibrationError(f"field `{where}` must be a finite number, got {repr(value)[:60]}")
    x = float(value)
    if low is not None and (x < low or (strict and x == low)):
        raise CalibrationError(f"field `{where}` must be {'>' if strict else '>='} {low:g}, got {x!r}")
    if x > high:
        raise CalibrationError(f"field `{where}` must be at most {high:g}, got {x!r}")
    return x


def _array(
    value: Any,
    where: str,
    shape: tuple[int, ...],
    *,
    low: float | None = None,
    strict: bool = True,
    nonzero: bool = False,
    inf: bool = False,
    high: float = math.inf,
) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise CalibrationError(
            f"field `{where}` must be numbers of shape {shape}, got {repr(value)[:60]}"
        ) from None
    if arr.shape != shape:
        raise CalibrationError(f"field `{where}` must have shape {shape}, got {arr.shape}")
    if _has_bool(value):
        raise CalibrationError(f"field `{where}` must hold numbers, not true/false")
    bad = np.isnan(arr) | (np.isinf(arr) & ~(inf & (arr > 0)))
    if bad.any():
        raise CalibrationError(
            f"field `{where}` must be finite{' (or +inf)' if inf else ''}, got {arr[bad].ravel()[0]!r}"
        )
    fin = arr[np.isfinite(arr)]
    if low is not None and np.any((fin < low) | (strict & (fin == low))):
        x = fin[(fin < low) | (strict & (fin == low))][0]
        raise CalibrationError(f"field `{where}` must be {'>' if strict else '>='} {low:g}, got {float(x)!r}")
    if np.any(fin > high):
        raise CalibrationError(f"field `{where}` must be at most {high:g}, got {float(fin[fin > high][0])!r}")
    if nonzero and np.any(arr == 0):
        raise CalibrationError(f"field `{where}` must be nonzero")
    return arr


def _has_bool(value: Any) -> bool:
    if isinstance(value, bool):
        return True
    if isinstance(value, list):
        return any(_has_bool(v) for v in value)
    return False


def _json_float(x: float) -> float | str:
    return "inf" if x == math.inf else float(x)


def _rotor_dict(c: RotorCalibration) -> dict[str, Any]:
    return {
        "k": c.k,
        "L": c.L.tolist(),
        "alpha": c.alpha,
        "noise_bound": np.asarray(c.noise_bound, dtype=float).tolist(),
        "torque_timing": c.torque_timing,
        "false_alarms_per_hour": c.false_alarms_per_hour,
        "block": c.block,
        "scale": c.scale.tolist(),
        "level": [_json_float(x) for x in c.level],
        "gev": c.gev.tolist(),
        "seen": c.seen,
        "blocks": c.blocks,
        "rate_interval": [None if math.isnan(x) else x for x in c.rate_interval],
        "method": c.method,
        "friction": c.friction,
        "friction_velocity": c.friction_velocity,
        "states_rate": c.states_rate,
        "needed_seconds": c.needed_seconds,
        "margin": c.margin,
    }


def _levels(value: Any, where: str, n: int) -> np.ndarray:
    if isinstance(value, list):
        value = [math.inf if v == "inf" else v for v in value]
    return (
        _array(value, where, (n,), low=0.0, inf=True, high=MAX_LEVEL)
        if isinstance(value, list)
        else _array(value, where, (n,))
    )


def _rotor_from(r: _Reader, top: dict, names: tuple[str, ...], period: float) -> RotorCalibration:
    from .friction import FrictionModel

    n = len(names)
    noise = r._get("noise_bound")
    noise_bound: float | np.ndarray = (
        _array(noise, "rotor.noise_bound", (n,), low=0.0, strict=False)
        if isinstance(noise, list)
        else _number(noise, "rotor.noise_bound", low=0.0, strict=False)
    )
    scale = r.array("scale", (n, 3), low=0.0, strict=False)
    if np.any(scale[:, 0] <= 0):
        raise CalibrationError("field `rotor.scale` must have a > 0 in every row (sigma^2 = a + ...)")
    level = _levels(r._get("level"), "rotor.level", n)
    if not np.any(np.isfinite(level)):
        raise CalibrationError("field `rotor.level` is inf on every joint: no joint is monitored")
    states = r.flag("states_rate")
    rate = r._get("rate_interval")
    if not isinstance(rate, list) or len(rate) != 2:
        raise CalibrationError(f"field `rotor.rate_interval` must be two numbers, got {repr(rate)[:60]}")
    if states:
        lo, hi = (_number(x, "rotor.rate_interval", low=0.0, strict=False) for x in rate)
        if hi < lo:
            raise CalibrationError("field `rotor.rate_interval` must be (low, high) with low <= high")
    else:
        if rate != [None, None]:
            raise CalibrationError(
                "field `rotor.rate_interval` must be [null, null] when `states_rate` is false"
            )
        lo = hi = math.nan
    friction = r.mapping_or_none("friction")
    if friction is not None:
        try:
            model = FrictionModel.from_dict(friction)
        except (InputError, KeyError, TypeError, ValueError) as err:
            raise CalibrationError(f"field `rotor.friction` is not a friction model: {err}") from None
        if model.n != n:
            raise CalibrationError(f"field `rotor.friction` has {model.n} joints, the calibration {n}")
    L = r.array("L", (n,), low=0.0)
    out = RotorCalibration(
        robot=str(top["robot"]),
        joint_names=names,
        k=r.number("k", low=0.0),
        L=L,
        dt=period,
        alpha=r.number("alpha", low=0.0),
        noise_bound=noise_bound,
        torque_timing=r.text("torque_timing", ("after", "before")),
        false_alarms_per_hour=r.number("false_alarms_per_hour", low=0.0),
        block=r.number("block", low=0.0),
        scale=scale,
        level=level,
        gev=r.array("gev", (n, 3)),
        seen=r.number("seen", low=0.0, strict=False),
        blocks=r.integer("blocks", 0),
        rate_interval=(lo, hi),
        method=r.text("method"),
        version=str(top.get("version", "")),
        friction=friction,
        friction_velocity=r.text("friction_velocity", ("estimated", "measured")),
        states_rate=states,
        needed_seconds=r.number("needed_seconds", low=0.0, strict=False),
        margin=r.number("margin", low=1.0, strict=False, high=100.0),
        J=_array(top.get("J"), "J", (n,), low=0.0),
        gear_ratio=_array(top.get("gear_ratio"), "gear_ratio", (n,), nonzero=True),
    )
    if np.any(out.gev[:, 2] <= 0) and states:
        raise CalibrationError("field `rotor.gev` must have a scale > 0 in every row")
    if states and out.needed_seconds != 0:
        raise CalibrationError("field `rotor.needed_seconds` must be 0 when the rate is stated")
    if not states and out.needed_seconds == 0:
        raise CalibrationError("field `rotor.needed_seconds` must be > 0 when the rate is not stated")
    r.done()
    return out


def _link_dict(c: LinkCalibration) -> dict[str, Any]:
    bias = None if c.bias is None else dataclasses.asdict(c.bias)
    return {
        "threshold": [_json_float(x) for x in c.threshold],
        "freeze_threshold": [_json_float(x) for x in c.freeze_threshold],
        "margin": c.margin,
        "samples": c.samples,
        "seen": c.seen,
        "K": c.K,
        "velocity": c.velocity,
        "initial": c.initial,
        "bias": bias,
        "mahalanobis_joints": None if c.mahalanobis_joints is None else list(c.mahalanobis_joints),
        "covariance": None if c.covariance is None else c.covariance.tolist(),
        "mahalanobis_threshold": c.mahalanobis_threshold,
        "scale": None if c.scale is None else c.scale.tolist(),
        "level": None if c.level is None else [_json_float(x) for x in c.level],
        "freeze_level": None if c.freeze_level is None else [_json_float(x) for x in c.freeze_level],
        "dt": c.dt,
        "speed": None if c.speed is None else [_json_float(x) for x in c.speed],
    }


def _link_from(r: _Reader, n: int) -> LinkCalibration:
    def thresholds(key: str) -> np.ndarray:
        value = r._get(key)
        if isinstance(value, list):
            value = [math.inf if v == "inf" else v for v in value]
        return _array(value, f"link.{key}", (n,), low=0.0, strict=False, inf=True)

    threshold = thresholds("threshold")
    if not np.any(np.isfinite(threshold)):
        raise CalibrationError("field `link.threshold` is inf on every joint: no joint is monitored")
    freeze = thresholds("freeze_threshold")
    bias_data = r.mapping_or_none("bias")
    bias = None
    if bias_data is not None:
        names = {f.name for f in dataclasses.fields(SlowBias)}
        if set(bias_data) != names:
            raise CalibrationError(f"field `link.bias` must have the keys {', '.join(sorted(names))}")
        try:
            bias = SlowBias(**bias_data)
        except (InputError, TypeError, ValueError) as err:
            raise CalibrationError(f"field `link.bias` is not SlowBias settings: {err}") from None
    joints_value = r._get("mahalanobis_joints")
    joints = None
    cov = None
    mthr = None
    if joints_value is not None:
        if (
            not isinstance(joints_value, list)
            or not joints_value
            or not all(isinstance(j, int) and not isinstance(j, bool) and 0 <= j < n for j in joints_value)
            or len(set(joints_value)) != len(joints_value)
        ):
            raise CalibrationError(
                f"field `link.mahalanobis_joints` must be distinct joint indices 0..{n - 1}"
            )
        joints = tuple(joints_value)
        m = len(joints)
        cov = r.array("covariance", (m, m))
        if not np.allclose(cov, cov.T) or not np.all(np.linalg.eigvalsh(0.5 * (cov + cov.T)) > 0):
            raise CalibrationError("field `link.covariance` must be symmetric positive definite")
        mthr = r.number("mahalanobis_threshold", low=0.0)
    else:
        for key in ("covariance", "mahalanobis_threshold"):
            if r._get(key) is not None:
                raise CalibrationError(f"field `link.{key}` must be null without `link.mahalanobis_joints`")
    scale, level, freeze_level = _link_scale(r, n)
    out = LinkCalibration(
        threshold=threshold,
        freeze_threshold=freeze,
        scale=scale,
        level=level,
        freeze_level=freeze_level,
        dt=r.number("dt", low=0.0, strict=False) if "dt" in r.data else 0.0,
        speed=r.array_or_none("speed", (n,), low=0.0, strict=False),
        margin=r.number("margin", low=1.0, strict=False, high=100.0),
        samples=r.integer("samples", 1),
        mahalanobis_joints=joints,
        covariance=cov,
        mahalanobis_threshold=mthr,
        seen=r.number("seen", low=0.0),
        K=r.number("K", low=0.0),
        velocity=r.text("velocity", LINK_VELOCITY_SOURCES),
        initial=r.text("initial", ("zero", "rest", "auto")),
        bias=bias,
    )
    r.done()
    return out


def _link_scale(r: _Reader, n: int) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """`(scale, level, freeze_level)` of a link part: all three or none (files before them have none)."""
    scale = r.array_or_none("scale", (n, 2 + 4 * n), low=0.0, strict=False)
    levels = []
    for key in ("level", "freeze_level"):
        value = r.data.get(key)
        r.used.add(key)
        levels.append(None if value is None else _levels(value, f"link.{key}", n))
    if (scale is None) != (levels[0] is None) or (scale is None) != (levels[1] is None):
        raise CalibrationError("fields `link.scale`, `link.level` and `link.freeze_level` go together")
    if scale is not None and np.any(scale[:, 0] <= 0):
        raise CalibrationError("field `link.scale` must have s_0 > 0 in every row (sigma^2 = s_0 + ...)")
    return scale, levels[0], levels[1]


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


# ----------------------------------------------------------------------------------- the learner
def calibrate(
    robot: Any,
    logs: Sequence[Any],
    *,
    format: str | None = None,
    exclude: Sequence[object] | object | None = None,
    false_alarms_per_hour: float = 1.0,
    margin: float | None = None,
    guard: float | None = None,
    block: float | None = None,
    seed: int = 0,
    friction: Any = True,
    friction_velocity: str | None = None,
    identify_options: Mapping[str, Any] | None = None,
    link: bool | None = None,
    link_velocity: str = "difference",
    link_gain: float | None = None,
    link_parameters: Any = None,
    link_scale: bool = False,
    **detector_options: Any,
) -> Calibration:
    """Learn what a monitor needs from fault-free logs of any format (module docstring).

    Args:
        robot: the robot.
        logs: fault-free logs: `jtfdi.Log` objects or paths (`jtfdi.load_log(path, format=)`).
            The logs with `tau_m` share one sample period (the rotor part holds at one);
            the link part learns from logs of any periods.
        format: the paths' log format (`jtfdi.io.log_formats()`; default jtfdi's own).
        exclude: samples not to learn from (contacts, faults), one entry per log: None, a (T,)
            or (T, n) mask, or `(start, stop)` intervals [s] (`samples.exclusion_mask`), and
            `guard` around each; the readers' flags and missing channels always.
        false_alarms_per_hour: requested rate of false alarms of the rotor side [1/h].
        margin: factor over the largest value seen [-], >= 1, of the link part (default
            `MARGIN`, 1.2) and of engineering rotor thresholds (`ROTOR_MARGIN`, 1.5).
        guard: time left out around each excluded stretch [s] (default: the rotor part's
            settling time after it; `LINK_GUARD`, 0.2 s, on both sides for the link part).
        block: block of the extreme-value fit [s] (default: 10 time constants, >= 0.5 s).
        seed: seed of the bootstrap.
        friction: True (default): identify the rotor-side friction on the same logs
            (`jtfdi.identify`) and learn on the compensated residual; False: none; or a
            `FrictionModel`.
        friction_velocity: where the detector evaluates the friction: "measured" (`qd`;
            the default when every log has it) or "estimated" (its smoothing is widened
            until the designed gain stays stable; the notes say so).
        identify_options: keywords of `jtfdi.identify` (`inertia`, `min_speed`, ...).
        link: None (default): a link part when a log has `tau_J`; False: none; True: required.
        link_velocity: the link observer's velocity: "difference" (of `q`, the default) or
            "measured".
        link_gain: the link observer's gain K [1/s] (default `diagnose.LINK_GAIN`).
        link_parameters: identified links and torque-sensor offsets (`identify_link`) the
            link part is learned and run with, or None (the URDF's).
        link_scale: True: link thresholds that follow the motion, `level_i * sigma_i(t)`
            (`link_parameters.motion_features`; for long logs, e.g. the iiwa); False (default):
            `margin` x the largest `|r_i|` seen (a few seconds cannot fit 2 + 4n terms).
        **detector_options: options of `jtfdi.diagnose` / `Detector` for the rotor part
            (`k`, `L`, `noise_bound`, `torque_timing`, `alpha`, `max_delay`, ...). Without
            `noise_bound`, the largest unmodelled torque of the friction identification per
            joint; without `alpha`, `ALPHA_MARGIN` times the logs' largest speed.

    Returns:
        The calibration (`Detector(..., calibration=)`, `diagnose(..., calibration=)`,
        `jtfdi diagnose --calibration FILE`).

    Warns:
        ModelWarning: the rotor part states no rate (too little data; it says how much more).

    Raises:
        CalibrationError: no log, nothing to learn from, logs with `tau_m` of several periods,
            an `alpha` below the logs' speed, a friction feedback no gain can take.
        LogError: a log that does not fit the robot.
    """
    from .. import __version__

    lam, margin, guard = _checked_options(false_alarms_per_hour, margin, guard, link, link_velocity)
    notes: list[str] = []
    logs, users, flags, missing, periods = _prepared(robot, logs, format, exclude, notes)
    peak, alpha = _alpha(logs, detector_options.get("alpha"), notes)
    rotor_idx, link_idx = (
        [k for k, log in enumerate(logs) if getattr(log, key, None) is not None and not missing[k].all()]
        for key in ("tau_m", "tau_J")
    )
    period = _one_period(periods, rotor_idx, link_idx, notes)
    if link is True and not link_idx:
        raise CalibrationError("`link=True` needs a log with `tau_J`, and none has one")
    rotor = None
    if rotor_idx:
        options = {key: value for key, value in detector_options.items() if key != "alpha"}
        settings = _RotorSettings(
            period, alpha, lam, ROTOR_MARGIN if margin is None else margin, guard, block, seed,
            friction, friction_velocity, identify_options, options, __version__,
        )  # fmt: skip
        lg, us, fl, mi = ([x[k] for k in rotor_idx] for x in (logs, users, flags, missing))
        skip = [u | f | m[None, :] for u, f, m in zip(us, fl, mi, strict=True)]
        rotor = _learn_rotor(robot, lg, skip, us, mi, settings, notes)
    else:
        notes.append("no log has tau_m: no rotor part")
    link_part = None
    if link is not False and link_idx:
        link_part = _learn_link(
            robot, [logs[k] for k in link_idx], [users[k] for k in link_idx], [missing[k] for k in link_idx],
            MARGIN if margin is None else margin, guard, link_velocity, link_gain, notes, link_parameters,
            link_scale,
        )  # fmt: skip
    if rotor is None and link_part is None:
        raise CalibrationError(f"nothing to learn from: {_nothing_learned(notes)}")
    return Calibration(
        robot=robot.name,
        joint_names=tuple(robot.joint_names),
        dt=period,
        rotor=rotor,
        link=link_part,
        alpha=alpha,
        peak_speed=peak,
        J=np.asarray(robot.J, dtype=float).copy(),
        gear_ratio=np.asarray(robot.gear_ratio, dtype=float).copy(),
        notes=tuple(notes),
        version=__version__,
        link_parameters=None if link_part is None or link_parameters is None else link_parameters.to_dict(),
    )


def _checked_options(
    lam: float, margin: float | None, guard: float | None, link: object, link_velocity: str
) -> tuple[float, float | None, float | None]:
    """`(false_alarms_per_hour, margin, guard)` of `calibrate`, checked (the others raise if bad)."""
    lam = positive(lam, "false_alarms_per_hour")
    if margin is not None:
        margin = positive(margin, "margin")
        if margin < 1.0:
            raise CalibrationError(
                f"`margin` must be >= 1 (a factor over the largest value seen), got {margin!r}"
            )
    if guard is not None:
        guard = positive(guard, "guard", zero=True)
    if link not in (None, True, False):
        raise InputError(f"`link` must be None, True or False, got {link!r}")
    if link_velocity not in LINK_VELOCITY_SOURCES:
        raise InputError(
            f"`link_velocity` must be one of {', '.join(LINK_VELOCITY_SOURCES)}, got {link_velocity!r}"
        )
    return lam, margin, guard


def _prepared(
    robot: Any, logs: Any, format: str | None, exclude: Any, notes: list[str]
) -> tuple[list[Any], list[np.ndarray], list[np.ndarray], list[np.ndarray], list[float]]:
    """`(logs, user masks, reader flags, missing channels, periods)` of `calibrate`'s logs, checked."""
    logs = _read_logs(logs, format)
    n = robot.n
    users = _user_masks(exclude, logs, n)
    periods = []
    for log in logs:
        check_log(robot, log, tau_m=False)
        periods.append(float(np.median(np.diff(np.asarray(log.t, dtype=float)))))
    flags = [reader_flags(log, n) for log in logs]
    missing = [missing_channels(robot, log) for log in logs]
    flagged = sum(int(f.any(axis=1).sum()) for f in flags)
    if flagged:
        notes.append(
            f"{flagged} samples flagged stale or repeated by the reader (and {STALE_NOTE}) not learned from"
        )
    for log, user in zip(logs, users, strict=True):
        labels = tuple(getattr(log, "fault_labels", ()) or ())
        if labels and not user.any():
            warnings.warn(
                f"{_log_name(log)} declares faults ({'; '.join(labels)}) and nothing of it is excluded: "
                "calibrate learns what fault-free motion looks like, so the thresholds will cover these "
                "faults; leave the log out or exclude the faults' time (`exclude=`)",
                ModelWarning,
                stacklevel=4,
            )
    for log, miss in zip(logs, missing, strict=True):
        if miss.any():
            names = ", ".join(robot.joint_names[i] for i in np.flatnonzero(miss))
            notes.append(
                f"{_log_name(log)}: torque channels of {names} missing, those joints not learned from it"
            )
    return logs, users, flags, missing, periods


STALE_NOTE = "the time the residual takes to recover after each"


def _one_period(periods: list[float], rotor_idx: list[int], link_idx: list[int], notes: list[str]) -> float:
    """The calibration's sample period: the rotor logs' one period, else the link logs' shortest.

    The rotor part's levels hold at one period (its thresholds depend on the discretisation),
    so its logs must share one; the link part's thresholds are torques whose scale states the
    period (`link_parameters.motion_features`), so its logs may mix rates.

    Raises:
        CalibrationError: rotor logs of different periods.
    """
    rotor = [periods[k] for k in rotor_idx]
    if rotor:
        period = rotor[0]
        if any(abs(p - period) > PERIOD_TOLERANCE * period for p in rotor):
            raise CalibrationError(
                f"the logs with tau_m have different sample periods {sorted(set(rotor))}: the rotor part "
                "holds at one period, calibrate per rate"
            )
        return period
    link = sorted({round(periods[k], 9) for k in link_idx}) or sorted(set(periods))
    distinct = [p for k, p in enumerate(link) if k == 0 or p > link[k - 1] * (1 + PERIOD_TOLERANCE)]
    if len(distinct) > 1:
        notes.append(
            "link part learned at several sample periods ("
            + ", ".join(f"{p:g} s" for p in distinct)
            + "): its scale has a term in 1/dt^2 (the differenced velocity's quantisation)"
        )
    return distinct[0]


def _log_name(log: Any) -> str:
    """A log's name for the notes: its file (a reader's `metadata["source"]` or the path given)."""
    meta = getattr(log, "metadata", None) or {}
    source = meta.get("path") or meta.get("source")
    if not source:
        return "a log"
    words = [w for w in str(source).split() if "." in w and not w.startswith("(")]
    return f"log {Path(words[0]).name}" if words else f"log {source}"


def _read_logs(logs: Any, format: str | None) -> list[Any]:
    from ..io.log import load_log

    if isinstance(logs, (str, Path)) or hasattr(logs, "tau_J"):
        logs = [logs]
    try:
        items = list(logs)
    except TypeError:
        raise InputError(f"`logs` must be a sequence of logs or paths, got {type(logs).__name__}") from None
    if not items:
        raise CalibrationError("`logs` must hold at least one fault-free log")
    out = []
    for item in items:
        if isinstance(item, (str, Path)):
            log = load_log(item, format=format)
            meta = dict(log.metadata)
            meta.setdefault("path", str(item))
            out.append(dataclasses.replace(log, metadata=meta))
        elif hasattr(item, "t") and hasattr(item, "q"):
            if format is not None:
                raise InputError("`format` applies to paths; these logs are already read")
            out.append(item)
        else:
            raise InputError(f"`logs` entries must be jtfdi.Log objects or paths, got {type(item).__name__}")
    return out


def _nothing_learned(notes: list[str]) -> str:
    """Why neither part was learned: the link part's note when its logs were too short."""
    why = [note for note in notes if note.startswith("no link part")]
    return "; ".join(why) if why else "no log has tau_m or tau_J with data"


def _user_masks(exclude: Any, logs: list[Any], n: int) -> list[np.ndarray]:
    """One (T_k, n) mask per log of the samples the user excludes (`masks.exclusion_masks`)."""
    return exclusion_masks(exclude, [log.t for log in logs], n, count_error=CalibrationError)


def _alpha(logs: list[Any], given: Any, notes: list[str]) -> tuple[float, float]:
    """(largest speed of the logs, alpha): `ALPHA_MARGIN` x the speed, or the given one checked."""
    speeds = [peak_speed(log) for log in logs]
    peak = max(s for s, _ in speeds)
    source = speeds[int(np.argmax([s for s, _ in speeds]))][1]
    if given is not None:
        alpha = positive(given, "alpha")
        if alpha < peak:
            raise CalibrationError(
                f"`alpha` = {alpha:g} rad/s is below the logs' largest speed {peak:.3g} rad/s ({source} "
                f"velocity): give alpha >= {peak:.3g} or leave it out ({ALPHA_MARGIN:g} x the speed)"
            )
        return peak, alpha
    alpha = max(ALPHA_MARGIN * peak, DEFAULT_ALPHA)
    notes.append(
        f"alpha = {alpha:.3g} rad/s (the larger of {DEFAULT_ALPHA:g} and {ALPHA_MARGIN:g} x the largest "
        f"speed, {peak:.3g} rad/s, {source} velocity)"
    )
    return peak, alpha


def _time_blocks(t: np.ndarray, block: float) -> list[slice]:
    """Consecutive slices of `block` seconds from the log's start (the last, partial one dropped)."""
    out = []
    start = 0
    while True:
        stop = int(np.searchsorted(t, t[start] + block, side="left"))
        if stop >= t.size:
            break
        out.append(slice(start, stop))
        start = stop
    return out


@dataclass(frozen=True)
class _RotorSettings:
    """What `calibrate` passes to `_learn_rotor` besides the logs (its arguments, checked)."""

    period: float
    alpha: float
    lam: float
    margin: float
    guard: float | None
    block: float | None
    seed: int
    friction: Any
    friction_velocity: str | None
    identify_options: Mapping[str, Any] | None
    detector_options: dict[str, Any]
    version: str


@dataclass
class _RotorData:
    """The rotor-side residuals `_learn_rotor` learns from, per log, and the setting they ran with."""

    qt: list[np.ndarray]  # (T, n) q_tilde
    sp: list[np.ndarray]  # (T,) ||v||^2
    rt: list[np.ndarray]  # (T,) ||du/dt||^2
    masks: list[np.ndarray]  # (T, n) learned from
    times: list[np.ndarray]  # (T,)
    constants: Any
    model: Any
    where: str | None
    timing: str


def _learn_rotor(
    robot: Any,
    logs: list[Any],
    skip: list[np.ndarray],
    users: list[np.ndarray],
    missing: list[np.ndarray],
    settings: _RotorSettings,
    notes: list[str],
) -> RotorCalibration:
    """The rotor part (module docstring, steps 1-4) from the logs with `tau_m`."""
    n = robot.n
    data = _rotor_residuals(robot, logs, skip, users, missing, settings, notes)
    c = data.constants
    scale, learned = _rotor_scale(data, n)
    block = settings.block
    block = max(0.5, 10.0 / min(c.k, float(np.min(c.L)))) if block is None else positive(block, "block")
    maxima, largest, seen = _block_maxima(data, scale, block, settings.period, n)
    levels = _rotor_levels(maxima, largest, learned, block, settings, n)
    if not learned.all():
        names = ", ".join(robot.joint_names[i] for i in np.flatnonzero(~learned))
        notes.append(f"rotor side: {names} not monitored (no sample with its torque channels)")
    noise = c.noise_bound
    return RotorCalibration(
        robot=robot.name,
        joint_names=tuple(robot.joint_names),
        k=float(c.k),
        L=np.asarray(c.L, dtype=float).copy(),
        dt=settings.period,
        alpha=float(settings.alpha),
        noise_bound=np.asarray(noise, dtype=float).copy() if np.ndim(noise) else float(noise),
        torque_timing=data.timing,
        false_alarms_per_hour=settings.lam,
        block=block,
        scale=scale,
        level=levels.level,
        gev=levels.gev,
        seen=float(seen.max()),
        blocks=levels.blocks,
        rate_interval=levels.rate_interval,
        method=levels.method,
        version=settings.version,
        friction=None if data.model is None else data.model.to_dict(),
        friction_velocity="estimated" if data.where is None else data.where,
        states_rate=levels.states,
        needed_seconds=levels.needed,
        margin=settings.margin,
        J=np.asarray(robot.J, dtype=float).copy(),
        gear_ratio=np.asarray(robot.gear_ratio, dtype=float).copy(),
    )


def _rotor_residuals(
    robot: Any,
    logs: list[Any],
    skip: list[np.ndarray],
    users: list[np.ndarray],
    missing: list[np.ndarray],
    settings: _RotorSettings,
    notes: list[str],
) -> _RotorData:
    """The rotor-side observer over each log (friction and noise bound from the data), and what to learn."""
    from .diagnose import diagnose

    n = robot.n
    period, guard = settings.period, settings.guard
    options: dict[str, Any] = {"sample_period": period, **settings.detector_options, "alpha": settings.alpha}
    declared = any((getattr(log, "metadata", None) or {}).get("noise_bound") is not None for log in logs)
    timing = str(options.get("torque_timing") or logs[0].metadata.get("torque_timing") or "after")
    model, where, ident = _friction(
        robot,
        logs,
        skip,
        settings.friction,
        settings.friction_velocity,
        settings.identify_options,
        period,
        notes,
        options.get("k"),
    )
    if model is not None:
        options.update(friction=model, friction_velocity=where)
    if "noise_bound" not in options and not declared and ident is not None:
        options["noise_bound"] = _noise_from(robot, ident, logs, skip)
        notes.append(
            "noise bound from the data: largest friction-compensated unmodelled torque per joint "
            f"({', '.join(f'{x:.3g}' for x in options['noise_bound'])} N m)"
        )
    out = _RotorData([], [], [], [], [], None, model, where, timing)
    for log, sk, user, miss in zip(logs, skip, users, missing, strict=True):
        extra = {"monitored": n} if miss.any() else {}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ModelWarning)  # the notes say it once
            d = diagnose(robot, log, link=False, **options, **extra)
        if out.constants is None:
            out.constants = d.constants
            options.update(k=d.constants.k, L=d.constants.L)
            if "noise_bound" not in options:
                options["noise_bound"] = d.constants.noise_bound
        t = np.asarray(log.t, dtype=float)
        hold = max(_settle(d.constants))
        keep = ~sk.copy()
        for s in [t[0]] + [r.t for r in d.restarts]:
            keep[(t >= s) & (t < s + hold)] = False
        keep &= ~_widen(user, t, hold if guard is None else guard, before=0.0 if guard is None else guard)
        out.qt.append(d.q_tilde)
        out.sp.append(np.sum(d.v**2, axis=1))
        out.rt.append(_rate2(robot, log, d, timing))
        out.masks.append(keep)
        out.times.append(t)
    return out


def _rotor_scale(data: _RotorData, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Step 1: `(scale, learned)`, sigma_i^2 = a + b speed^2 + c rate^2 by NNLS per joint on its samples.

    Raises:
        CalibrationError: no joint has a sample left to learn from.
    """
    scale = np.empty((n, 3))
    learned = np.zeros(n, dtype=bool)
    for i in range(n):
        Q = np.concatenate([q[m[:, i], i] for q, m in zip(data.qt, data.masks, strict=True)])
        if Q.size < 10:
            scale[i] = (1.0, 0.0, 0.0)
            continue
        learned[i] = True
        X = np.column_stack(
            [
                np.ones(Q.size),
                np.concatenate([s[m[:, i]] for s, m in zip(data.sp, data.masks, strict=True)]),
                np.concatenate([r[m[:, i]] for r, m in zip(data.rt, data.masks, strict=True)]),
            ]
        )
        col = np.maximum(np.abs(X).max(axis=0), 1e-300)
        coef, _ = nnls(X / col, Q**2)
        coef = coef / col
        coef[0] = max(coef[0], 1e-6 * float(np.mean(Q**2)) + 1e-300)
        scale[i] = coef
    if not learned.any():
        raise CalibrationError(
            "no fault-free rotor-side samples left to learn from after the start-ups, exclusions and "
            "readers' flags"
        )
    return scale, learned


def _block_maxima(
    data: _RotorData, scale: np.ndarray, block: float, period: float, n: int
) -> tuple[list[list[float]], np.ndarray, np.ndarray]:
    """Step 2: `(maxima, largest, seen)`, the block maxima of z_i = |q_tilde_i| / sigma_i.

    Per joint: the maxima of the blocks it counts in, the largest z_i, and the time learned from [s].
    """
    maxima: list[list[float]] = [[] for _ in range(n)]
    largest = np.zeros(n)
    seen = np.zeros(n)
    a, b, cc = scale[:, 0], scale[:, 1], scale[:, 2]
    for q, s, r, m, t in zip(data.qt, data.sp, data.rt, data.masks, data.times, strict=True):
        z = np.abs(q) / np.sqrt(a + b * s[:, None] + cc * r[:, None])
        seen += m.sum(axis=0) * period
        if m.any():
            largest = np.maximum(largest, np.where(m, z, 0.0).max(axis=0))
        for blk in _time_blocks(t, block):
            mb, zb = m[blk], z[blk]
            share = mb.mean(axis=0)
            for i in np.flatnonzero(share >= BLOCK_SHARE).tolist():
                maxima[i].append(float(zb[mb[:, i], i].max()))
    return maxima, largest, seen


@dataclass(frozen=True)
class _Levels:
    """The rotor part's levels and what they state (steps 2-4)."""

    level: np.ndarray
    gev: np.ndarray
    states: bool
    rate_interval: tuple[float, float]
    needed: float
    blocks: int
    method: str


def _rotor_levels(
    maxima: list[list[float]],
    largest: np.ndarray,
    learned: np.ndarray,
    block: float,
    settings: _RotorSettings,
    n: int,
) -> _Levels:
    """Steps 2-4: GEV levels for the rate with a bootstrap interval, or engineering levels (and a warning)."""
    lam, margin = settings.lam, settings.margin
    p = lam * block / (3600.0 * n)  # per joint and block
    need_blocks = max(MIN_BLOCKS, math.ceil(MIN_SHARE / p))
    have = np.array([len(mx) for mx in maxima])
    states = bool(np.all(have[learned] >= need_blocks))
    gev = np.zeros((n, 3))
    level = np.full(n, math.inf)
    for i in np.flatnonzero(learned).tolist():
        if have[i] >= 3:
            gev[i] = tail_fit(np.asarray(maxima[i]))
    rng = np.random.default_rng(settings.seed)
    if states:
        for i in np.flatnonzero(learned).tolist():
            level[i] = max(float(genextreme.isf(p, *gev[i])), largest[i])  # never below what the data showed
        rates = np.zeros(BOOTSTRAP)
        for i in np.flatnonzero(learned).tolist():
            M = np.asarray(maxima[i])
            for b_ in range(BOOTSTRAP):
                g = tail_fit(M[rng.integers(0, M.size, M.size)])
                rates[b_] += float(genextreme.sf(level[i], *g)) * 3600.0 / block
        lo, hi = (float(x) for x in np.percentile(rates, [5.0, 95.0]))
        needed = 0.0
        method = (
            f"scale sigma_i^2 = a + b ||v||^2 + c ||du/dt||^2 (NNLS); block maxima ({block:g} s) of "
            f"|q_tilde_i|/sigma_i, GEV by probability-weighted moments (xi >= 0); level at exceedance "
            f"{p:.3g} per block and joint ({lam:g}/h over {n} joints); {BOOTSTRAP}-resample bootstrap"
        )
    else:
        level[learned] = margin * largest[learned]
        lo = hi = math.nan
        short = int(np.max(np.where(learned, need_blocks - have, 0)))
        needed = float(max(short, 1) * block / BLOCK_SHARE) if short > 0 else block
        method = (
            f"scale sigma_i^2 = a + b ||v||^2 + c ||du/dt||^2 (NNLS); engineering levels {margin:g} x the "
            f"largest |q_tilde_i|/sigma_i seen: {int(have[learned].min())} blocks of {block:g} s, "
            f"{need_blocks} needed to state {lam:g}/h"
        )
        warnings.warn(
            f"too little fault-free data to state {lam:g} false alarms/h ({int(have[learned].min())} blocks "
            f"of {block:g} s, {need_blocks} needed): the rotor thresholds are {margin:g} x the largest value "
            f"seen and state no rate; about {needed:.0f} s more fault-free data would state it",
            ModelWarning,
            stacklevel=4,
        )
    return _Levels(level, gev, states, (lo, hi), needed, int(have[learned].min()), method)


def _noise_from(robot: Any, ident: Any, logs: list[Any], skip: list[np.ndarray]) -> np.ndarray:
    """(n,) largest |unmodelled torque| of the identification on the samples learned from [N m]."""
    n = robot.n
    edge = int(ident.settings.get("window", 0)) // 2
    peak = np.zeros(n)
    seen = np.zeros(n, dtype=bool)
    for log, sk in zip(logs, skip, strict=True):
        r = np.abs(np.asarray(ident.residual(robot, log), dtype=float))
        use = ~sk & np.isfinite(r)
        if edge:
            use[:edge] = False
            use[-edge:] = False
        seen |= use.any(axis=0)
        peak = np.maximum(peak, np.where(use, r, 0.0).max(axis=0))
    if seen.any() and not seen.all():
        peak[~seen] = peak[seen].max()
    return peak


def _learn_link(
    robot: Any,
    logs: list[Any],
    users: list[np.ndarray],
    missing: list[np.ndarray],
    margin: float,
    guard: float | None,
    velocity: str,
    gain: float | None,
    notes: list[str],
    parameters: Any = None,
    motion_scale: bool = True,
) -> LinkCalibration | None:
    from .link.parameters import LinkParameters
    from .link.setup import LINK_GAIN, link_observer
    from .link.thresholds import calibrate_residuals

    if parameters is not None and not isinstance(parameters, LinkParameters):
        raise CalibrationError(
            f"`link_parameters` must be LinkParameters (jtfdi.detection.identify_link), got {parameters!r}"
        )

    K = positive(LINK_GAIN if gain is None else gain, "link_gain")
    flags = [reader_flags(log, robot.n, hold=0.0, repeated=False) for log in logs]
    skip = [f | m[None, :] for f, m in zip(flags, missing, strict=True)]
    bias = SlowBias()
    template = LinkCalibration(
        threshold=np.zeros(robot.n),
        freeze_threshold=np.zeros(robot.n),
        margin=margin,
        samples=1,
        K=K,
        velocity=velocity,
        initial="auto",
        bias=bias,
        parameters=parameters,
    )
    residuals = []
    excl = []
    for log, user, sk in zip(logs, users, skip, strict=True):
        obs, _ = link_observer(robot, log, template)
        res = obs.residual(log, velocity=None if velocity == "difference" else "measured")
        residuals.append(res)
        t = res.t
        side = LINK_GUARD if guard is None else guard
        # The observer's start-up after each gap or plan reset is no model error (it restarts there).
        excl.append(_widen(user, t, side, before=side) | sk | _after_breaks(t, 5.0 / K)[:, None])
    if not any((res.ready[:, None] & ~e).any() for res, e in zip(residuals, excl, strict=True)):
        longest = max(float(res.t[-1] - res.t[0]) for res in residuals)
        notes.append(
            f"no link part: no sample left after the link observer's start-up ({5.0 / K:g} s, and "
            f"{bias.init_time:g} s of bias averaging) and the exclusions; the longest log has {longest:.2f} s"
        )
        return None
    cal = calibrate_residuals(residuals, excl, margin=margin, bias=bias)
    if motion_scale:
        cal = _motion_scaled(residuals, excl, cal, bias, margin, K)
    seen = float(
        sum(
            float(np.sum((res.ready[:, None] & ~e).all(axis=1))) * float(np.median(np.diff(res.t)))
            for res, e in zip(residuals, excl, strict=True)
        )
    )
    unlearned = ~np.isfinite(cal.threshold)
    if unlearned.any():
        names = ", ".join(robot.joint_names[i] for i in np.flatnonzero(unlearned))
        notes.append(f"link side: {names} not monitored (no sample with its torque channel)")
    speed = np.zeros(robot.n)
    for res, e in zip(residuals, excl, strict=True):
        kept = res.ready[:, None] & ~e
        speed = np.maximum(
            speed, np.where(kept, np.abs(np.asarray(res.velocity, dtype=float)), 0.0).max(axis=0)
        )
    return dataclasses.replace(
        cal, seen=seen, K=K, velocity=velocity, initial="auto", bias=bias, parameters=parameters, speed=speed
    )


def _motion_scaled(
    residuals: list[Any],
    excl: list[np.ndarray],
    cal: LinkCalibration,
    bias: SlowBias,
    margin: float,
    K: float,
) -> LinkCalibration:
    """`cal` with thresholds that follow the motion: `level * sigma(t)` (`link_parameters.motion_features`).

    The scale is fitted per joint by non-negative least squares to `r_i^2` of the residual
    corrected with `cal`'s constant thresholds, reweighted twice by the inverse of the fitted
    variance (so that the samples at rest count as much as the fast ones); the levels are
    `margin` times the largest `|r_i| / sigma_i` seen, in two passes as `calibrate_residuals`
    does (the bias held at its initial value for the freeze level, then tracked on it).
    """
    from .link.parameters import motion_features, motion_sigma

    n = cal.threshold.shape[0]
    feats = [motion_features(res.t, res.velocity, K) for res in residuals]
    keep = [res.ready[:, None] & ~e for res, e in zip(residuals, excl, strict=True)]
    base = [res.with_thresholds(cal, bias).corrected for res in residuals]
    m = feats[0].shape[1]
    scale = np.zeros((n, m))
    for i in range(n):
        X = np.concatenate([f[k[:, i]] for f, k in zip(feats, keep, strict=True)])
        y = np.concatenate([c[k[:, i], i] for c, k in zip(base, keep, strict=True)]) ** 2
        if y.size < 10:
            scale[i, 0] = max(float(cal.threshold[i]) if np.isfinite(cal.threshold[i]) else 1.0, 1e-12) ** 2
            continue
        stride = max(1, y.size // 200_000)
        X, y = X[::stride], y[::stride]
        col = np.maximum(np.abs(X).max(axis=0), 1e-300)
        w = np.ones(y.size)
        floor = 1e-6 * float(np.mean(y)) + 1e-12
        for _ in range(3):  # iteratively reweighted: variance model, weights 1 / sigma^2
            coef, _res = nnls((X / col) * w[:, None], y * w)
            coef = coef / col
            coef[0] = max(coef[0], floor)
            w = 1.0 / np.maximum(X @ coef, floor)
        scale[i] = coef
    dt = min(float(np.median(np.diff(res.t))) for res in residuals)
    # Floor at rest: fitted to data that seldom or never rest, the intercept can come out near
    # zero and the threshold at rest below the sensors' own noise; it is raised to the quietest
    # stretches' mean square of the residual (`_quiet_floor`).
    quiet = _quiet_floor(base, keep, [res.t for res in residuals])
    rest_var = scale[:, 0] + scale[:, 1] * (DT_REF / dt) ** 2
    scale[:, 0] += np.maximum(quiet - rest_var, 0.0)
    sigmas = [motion_sigma(scale, f) for f in feats]

    def largest(corrected: list[np.ndarray]) -> np.ndarray:
        peaks = [
            np.where(k, np.abs(c) / s, -np.inf).max(axis=0)
            for c, s, k in zip(corrected, sigmas, keep, strict=True)
        ]
        out = np.max(peaks, axis=0)
        return np.where(np.isfinite(out), out, np.inf)

    fixed = [res.with_thresholds(None, bias).corrected for res in residuals]
    freeze_level = margin * largest(fixed)
    trial = dataclasses.replace(cal, scale=scale, level=freeze_level, freeze_level=freeze_level)
    level = margin * largest([res.with_thresholds(trial, bias).corrected for res in residuals])
    rest = np.sqrt(scale[:, 0] + scale[:, 1] * (DT_REF / dt) ** 2)
    return dataclasses.replace(
        cal,
        threshold=level * rest,
        freeze_threshold=freeze_level * rest,
        scale=scale,
        level=level,
        freeze_level=freeze_level,
        dt=dt,
    )


def _quiet_floor(corrected: list[np.ndarray], keep: list[np.ndarray], times: list[np.ndarray]) -> np.ndarray:
    """(n,) the `QUIET_QUANTILE` of the mean squares of `corrected` over windows of `QUIET_WINDOW` [N^2 m^2].

    Only windows whose samples are all kept count (per joint); a joint without one gets 0.
    This is a floor that the data themselves show: the residual never was quieter than this
    for a tenth of a second in more than a twentieth of such windows.
    """
    n = corrected[0].shape[1]
    means: list[list[np.ndarray]] = [[] for _ in range(n)]
    for c, k, t in zip(corrected, keep, times, strict=True):
        if t.size < 2:
            continue
        W = max(1, round(QUIET_WINDOW / float(np.median(np.diff(t)))))
        if c.shape[0] < W:
            continue
        for i in range(n):
            ok = k[:, i] & np.isfinite(c[:, i])
            x = np.where(ok, c[:, i], 0.0) ** 2
            csum = np.concatenate([[0.0], np.cumsum(x)])
            cnt = np.concatenate([[0], np.cumsum(ok)])
            full = (cnt[W:] - cnt[:-W]) == W
            means[i].append(((csum[W:] - csum[:-W]) / W)[full])
    out = np.zeros(n)
    for i in range(n):
        m = np.concatenate(means[i]) if means[i] else np.zeros(0)
        if m.size:
            out[i] = float(np.quantile(m, QUIET_QUANTILE))
    return out


def _after_breaks(t: np.ndarray, hold: float) -> np.ndarray:
    """(T,) True within `hold` seconds from each gap in time (a step over 3 median periods).

    Why: after a gap the momentum difference spans the gap and the residual starts again
    (the observer's start-up), which is no model error; the readers place a reset across
    which the arm moved as such a gap (`io.iiwa`), a continuous one is no break.
    """
    steps = np.diff(t)
    start = np.zeros(t.size, dtype=bool)
    start[1:] = steps > 3.0 * float(np.median(steps))
    out = np.zeros(t.size, dtype=bool)
    for k in np.flatnonzero(start):
        out[k : int(np.searchsorted(t, t[k] + hold, side="right"))] = True
    return out


def _settle(c: Any) -> list[float]:
    from .events import settling_time

    return [settling_time(c.k, float(Li)) for Li in c.L]


def _widen(mask: np.ndarray, t: np.ndarray, after: float, before: float = 0.0) -> np.ndarray:
    """`mask` ((T,) or (T, n)) widened by `after` seconds past and `before` ahead of each True stretch."""
    if not mask.any():
        return mask.copy()
    out = mask.copy()
    cols = [mask] if mask.ndim == 1 else [mask[:, i] for i in range(mask.shape[1])]
    for i, m in enumerate(cols):
        target = out if mask.ndim == 1 else out[:, i]
        ends = np.flatnonzero(m & ~np.r_[m[1:], False])
        starts = np.flatnonzero(m & ~np.r_[False, m[:-1]])
        for e in ends:
            target |= (t > t[e]) & (t <= t[e] + after)
        if before > 0:
            for s in starts:
                target |= (t < t[s]) & (t >= t[s] - before)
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
) -> tuple[Any, str | None, Any]:
    """The friction model `calibrate` compensates, where the detector evaluates it, its identification."""
    from .friction import SMOOTHING_VELOCITY, FrictionModel, identify
    from .rotor.design import MAX_K_DT

    if friction is False or friction is None:
        return None, None, None
    if where is None:
        where = "measured" if all(getattr(log, "qd", None) is not None for log in logs) else "estimated"
    if where not in ("measured", "estimated"):
        raise InputError(f"`friction_velocity` must be 'measured' or 'estimated', got {where!r}")
    if where == "measured" and any(getattr(log, "qd", None) is None for log in logs):
        raise CalibrationError("friction_velocity='measured' needs every log's `qd` (measured velocity)")
    opts = dict(identify_options or {})
    masks = None if exclude is None else list(exclude)

    fits: list[Any] = []

    def fit(eps: float) -> Any:
        ident = identify(robot, logs, exclude=masks, **{**opts, "smoothing_velocity": eps})
        fits.append(ident)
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
    return model, where, fits[-1] if fits else None
