"""Friction of geared drives on the rotor side, and its identification from logs.

Real drives add friction to the rotor equation (eq. (5), ERRATA 1):

    J d/dt(T(q) qd) = tau_m - tau_J - f_fric(qd) + f

with, per joint and with a smooth sign `t(v) = tanh(v / v_eps)` so that an observer
that feeds its own velocity estimate into `f_fric` stays well posed (Lipschitz),

    f_fric(v, tau_J) = b + C+ s+(v) - C- s-(v) + Fl |tau_J| t(v) + G tau_J + Fv v + Fs t(v) exp(-(v / v_s)^2),
    s+(v) = (1 + t(v)) / 2,   s-(v) = (1 - t(v)) / 2:

an offset `b`, a Coulomb level per direction (`C+` while `v > 0`, `C-` while `v < 0`,
both >= 0 for a dissipative drive), viscous friction `Fv` and a Stribeck term of
amplitude `Fs` and velocity `v_s`, and a load-dependent Coulomb term `Fl |tau_J|`
(harmonic drives: the tooth friction grows with the transmitted torque, which the
rotor side measures), and a share `G tau_J` (not friction: a motor torque constant
off by the ratio `G`, so that `tau_m` carries `G` times the torque it transmits).
For fixed `v_s`, `v_eps` the model is linear in
its parameters; since `s+ + s- = 1`, a moving joint only shows the two levels
`L+ = b + C+` and `L- = b - C-` (the torque approached as `v -> 0+` and `0-`), so
`FrictionModel.regressor` uses the parameters `(L+, L-, Fv, Fs)` and a model built
from them (`FrictionModel.from_parameters`) splits the levels by the convention
`b = (L+ + L-)/2`, `C+ = C- = (L+ - L-)/2` (symmetric Coulomb, offset = mean level).

`identify` fits these parameters (and, optionally, the joint-side rotor inertia `J`)
by linear least squares, joint by joint, on logs that have a measured `tau_J`:

    tau_m - tau_J = J_i (d/dt(T qd))_i + f_fric,i(qd_i, tau_J,i) + e.

Which optional terms a joint keeps (`terms="auto"`): the load term `Fl`, the scale `G`, the Stribeck
term (on a grid of `v_s`) and a position ripple `R_c cos(h q) + R_s sin(h q)` (h the
harmonics `ripple_harmonics`, reported in `Identification.ripple`, not used by the
detectors) are each kept only if they lower the residual's mean square on held-out
data: the samples are cut into `FOLDS` contiguous blocks per log, each block is
predicted by the fit on the others, and a term stays when the held-out mean square
falls by more than `MIN_GAIN` of itself and by more than twice its standard error
across blocks (`Identification.selection` gives the numbers). A term is never scored
on the samples it was fitted on.

Choices (each is a keyword of `identify`):

- velocity: the log's measured `qd` when it has one, else a centred Savitzky-Golay
  derivative of `q` (window `window`, order `polyorder`);
- `d/dt(T(q) qd)`: a centred Savitzky-Golay derivative of `p = T(q) qd` (same window and
  order; zero phase, so the inertia column is aligned with the torques; the first and
  last `window // 2` samples of each log, where the filter is one-sided, are left out);
- samples left out: the `exclude` masks, rows flagged in `log.extra["stale"]` (the
  Kinova reader's glitch mask), joints listed in `log.metadata["missing_channels"]`,
  and optionally slow samples (`min_speed`, where static friction is not a function
  of `v`);
- uncertainty: `sigma^2 (X^T X)^-1` assumes white residuals; they are not (filtering,
  unmodelled dynamics), so the covariance is multiplied by the integrated
  autocorrelation time `tau = 1 + 2 sum_k rho_k` of the residual (lags up to the
  first negative `rho_k`, at most `MAX_LAG`), i.e. the effective sample size is `N / tau`.
  This is exact for residuals of that autocorrelation when the regressors vary slowly
  (`rho_x ~ 1` over the correlation time) and conservative otherwise.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from scipy.signal import savgol_filter

from .._checks import check_vector, integer, nonnegative, positive
from ..exceptions import InputError, LogError
from ..io.log import Log, check_log
from ..model.kinematics import T_from_axes, lower_mask
from ..model.robot import Robot
from .masks import exclusion_masks

#: Default width of the smooth sign `tanh(v / v_eps)` [rad/s] (notes on the Gen3 logs: 0.01).
SMOOTHING_VELOCITY = 0.01
#: Names of the per-joint parameters of `Identification.estimate`, in column order.
PARAMETERS = ("level_pos", "level_neg", "viscous", "stribeck", "J", "load", "scale")
#: Longest lag of the residual autocorrelation summed for the effective sample size [samples].
MAX_LAG = 2000
#: Names of the `Log.extra` columns whose non-zero rows `identify` leaves out (the Kinova
#: reader's glitch mask and the readers' repeated-sample flag).
STALE_COLUMN = "stale"
STALE_COLUMNS = ("stale", "stale_sample")
#: Contiguous blocks of the held-out term selection.
FOLDS = 5
#: A term is kept when it lowers the held-out mean square by more than this share.
MIN_GAIN = 0.01
#: Stribeck velocities tried by the term selection [rad/s].
STRIBECK_GRID = (0.02, 0.05, 0.1, 0.2)
#: Model equation, written into `FrictionModel.to_dict`.
EQUATION = (
    "f(v) = offset + coulomb_pos (1 + t)/2 - coulomb_neg (1 - t)/2 + viscous v "
    "+ load |tau_J| t + scale tau_J + stribeck t exp(-(v / stribeck_velocity)^2), "
    "t = tanh(v / smoothing_velocity)"
)
_FIELDS = (
    "offset",
    "coulomb_pos",
    "coulomb_neg",
    "viscous",
    "stribeck",
    "stribeck_velocity",
    "smoothing_velocity",
    "load",
    "load_range",
    "scale",
)

Velocity = Literal["auto", "measured", "estimated"]
VELOCITIES: tuple[str, ...] = ("auto", "measured", "estimated")


@dataclass(frozen=True, eq=False)
class FrictionModel:
    """Rotor-side friction torque of each joint, a function of its own velocity (module docstring).

    Every field is (n,) (a scalar broadcasts to the joint count of the other fields).
    Arrays are stored as read-only float64 copies.

    Attributes:
        offset: `b`, torque at `v = 0` beyond the Coulomb levels [N m].
        coulomb_pos: `C+`, Coulomb level while `v > 0` [N m].
        coulomb_neg: `C-`, Coulomb level while `v < 0` (friction is `b - C-` there) [N m].
        viscous: `Fv` [N m s/rad].
        stribeck: `Fs`, amplitude of the Stribeck term [N m].
        stribeck_velocity: `v_s` > 0 [rad/s].
        smoothing_velocity: `v_eps` > 0, width of the smooth sign [rad/s].
        load: `Fl`, load-dependent Coulomb coefficient: friction `Fl |tau_J| t(v)` [-]
            (N m of friction per N m of measured joint torque).
        load_range: the largest `|tau_J|` [N m] the load term is known to hold for (the
            identification data's); `lipschitz` bounds the slope up to it.
        scale: `G`, the share of the measured joint torque in `tau_m - tau_J` beyond
            friction (a motor torque constant off by `G`) [-].
        joint_names: (n,) joint names, or () when not given.
    """

    offset: np.ndarray = field(default_factory=lambda: np.zeros(1))
    coulomb_pos: np.ndarray = field(default_factory=lambda: np.zeros(1))
    coulomb_neg: np.ndarray = field(default_factory=lambda: np.zeros(1))
    viscous: np.ndarray = field(default_factory=lambda: np.zeros(1))
    stribeck: np.ndarray = field(default_factory=lambda: np.zeros(1))
    stribeck_velocity: np.ndarray = field(default_factory=lambda: np.full(1, 0.1))
    smoothing_velocity: np.ndarray = field(default_factory=lambda: np.full(1, SMOOTHING_VELOCITY))
    load: np.ndarray = field(default_factory=lambda: np.zeros(1))
    load_range: np.ndarray = field(default_factory=lambda: np.zeros(1))
    scale: np.ndarray = field(default_factory=lambda: np.zeros(1))
    joint_names: tuple[str, ...] = ()
    _base: np.ndarray = field(init=False, repr=False)
    _slope: np.ndarray = field(init=False, repr=False)
    _has_stribeck: bool = field(init=False, repr=False)
    _has_load: bool = field(init=False, repr=False)

    def __post_init__(self) -> None:
        values = {}
        for name in _FIELDS:
            try:
                arr = np.array(getattr(self, name), dtype=np.float64)
            except (TypeError, ValueError) as err:
                raise InputError(f"`{name}` must be numeric: {err}") from err
            if arr.ndim > 1:
                raise InputError(f"`{name}` must be a scalar or have shape (n,), got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise InputError(f"`{name}` must be finite, got {arr}")
            values[name] = arr
        names = (self.joint_names,) if isinstance(self.joint_names, str) else tuple(self.joint_names)
        sizes = {a.size for a in values.values() if a.ndim == 1} | ({len(names)} if names else set())
        sizes.discard(1)
        if len(sizes) > 1:
            shapes = {k: v.shape for k, v in values.items()}
            raise InputError(
                f"friction parameters must share one joint count, got shapes {shapes}"
                + (f" and {len(names)} joint names" if names else "")
            )
        n = sizes.pop() if sizes else 1
        if names and len(names) != n:
            raise InputError(f"`joint_names` must name {n} joints, got {len(names)}")
        if not all(isinstance(j, str) and j for j in names):
            raise InputError(f"`joint_names` must be non-empty strings, got {self.joint_names!r}")
        for name, arr in values.items():
            out = np.broadcast_to(arr, (n,)).copy()
            if name in ("stribeck_velocity", "smoothing_velocity") and np.any(out <= 0):
                raise InputError(f"`{name}` must be > 0 [rad/s], got {out}")
            if name == "load_range" and np.any(out < 0):
                raise InputError(f"`load_range` must be >= 0 [N m], got {out}")
            out.setflags(write=False)
            object.__setattr__(self, name, out)
        object.__setattr__(self, "joint_names", names)
        # `torque` as `base + slope t + Fv v (+ Stribeck)`: the same function in fewer
        # operations, since the plant calls it at every integration stage.
        object.__setattr__(self, "_base", self.offset + 0.5 * (self.coulomb_pos - self.coulomb_neg))
        object.__setattr__(self, "_slope", 0.5 * (self.coulomb_pos + self.coulomb_neg))
        object.__setattr__(self, "_has_stribeck", bool(np.any(self.stribeck != 0)))
        object.__setattr__(self, "_has_load", bool(np.any(self.load != 0) or np.any(self.scale != 0)))

    # ----------------------------------------------------------------- parameters
    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.offset.size)

    @property
    def level_pos(self) -> np.ndarray:
        """(n,) `L+ = b + C+`, the friction approached as `v -> 0+` [N m]."""
        return self.offset + self.coulomb_pos

    @property
    def level_neg(self) -> np.ndarray:
        """(n,) `L- = b - C-`, the friction approached as `v -> 0-` [N m]."""
        return self.offset - self.coulomb_neg

    @property
    def parameters(self) -> np.ndarray:
        """(n, 4) linear parameters `(L+, L-, Fv, Fs)` of `regressor`."""
        return np.column_stack((self.level_pos, self.level_neg, self.viscous, self.stribeck))

    @classmethod
    def from_parameters(
        cls,
        parameters: np.ndarray,
        *,
        stribeck_velocity: float | np.ndarray = 0.1,
        smoothing_velocity: float | np.ndarray = SMOOTHING_VELOCITY,
        joint_names: Sequence[str] = (),
    ) -> FrictionModel:
        """The model of the linear parameters `(L+, L-, Fv, Fs)`, (n, 4) (or (n, 3): no Stribeck).

        The levels are split by the convention of the module docstring:
        `offset = (L+ + L-)/2`, `coulomb_pos = coulomb_neg = (L+ - L-)/2`.
        """
        theta = np.asarray(parameters, dtype=float)
        if theta.ndim != 2 or theta.shape[1] not in (3, 4):
            raise InputError(f"`parameters` must have shape (n, 4) or (n, 3), got {theta.shape}")
        stribeck = theta[:, 3] if theta.shape[1] == 4 else np.zeros(theta.shape[0])
        coulomb = 0.5 * (theta[:, 0] - theta[:, 1])
        return cls(
            offset=0.5 * (theta[:, 0] + theta[:, 1]),
            coulomb_pos=coulomb,
            coulomb_neg=coulomb,
            viscous=theta[:, 2],
            stribeck=stribeck,
            stribeck_velocity=np.asarray(stribeck_velocity, dtype=float),
            smoothing_velocity=np.asarray(smoothing_velocity, dtype=float),
            joint_names=tuple(joint_names),
        )

    @classmethod
    def zeros(cls, n: int, joint_names: Sequence[str] = ()) -> FrictionModel:
        """No friction on `n` joints."""
        n = integer(n, "n", 1)
        return cls(offset=np.zeros(n), joint_names=tuple(joint_names))

    # ----------------------------------------------------------------- evaluation
    def _velocity(self, qd: object) -> np.ndarray:
        if isinstance(qd, np.ndarray) and qd.ndim == 1:
            return check_vector(qd, self.n, "qd")
        try:
            v = np.asarray(qd, dtype=float)
        except (TypeError, ValueError) as err:
            raise InputError(f"`qd` must be numeric: {err}") from err
        if v.ndim not in (1, 2) or v.shape[-1] != self.n:
            raise InputError(f"`qd` must have shape ({self.n},) or (T, {self.n}), got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise InputError("`qd` must be finite")
        return v

    def regressor(self, qd: np.ndarray) -> np.ndarray:
        """Regressor of the linear parameters: `torque(qd) = sum_c regressor[..., c] * parameters[:, c]`.

        Args:
            qd: (n,) or (T, n) joint velocities [rad/s].

        Returns:
            (n, 4) or (T, n, 4): columns `s+(v)`, `s-(v)`, `v` [rad/s] and
            `t(v) exp(-(v/v_s)^2)` for the parameters `(L+, L-, Fv, Fs)`.
        """
        v = self._velocity(qd)
        t = np.tanh(v / self.smoothing_velocity)
        return np.stack(
            (0.5 * (1.0 + t), 0.5 * (1.0 - t), v, t * np.exp(-((v / self.stribeck_velocity) ** 2))), axis=-1
        )

    @property
    def has_load(self) -> bool:
        """Whether a joint has a load term or a scale (`torque` then needs `tau_J`)."""
        return self._has_load

    def torque(self, qd: np.ndarray, tau_J: np.ndarray | None = None) -> np.ndarray:
        """Friction torque `f_fric(qd, tau_J)` of each joint [N m], (n,) or (T, n) like `qd`.

        Args:
            qd: (n,) or (T, n) joint velocities [rad/s].
            tau_J: measured joint torques of the same shape [N m]; needed when the model
                has a load term (`has_load`), ignored otherwise.

        Raises:
            InputError: a load term and no `tau_J`, or shapes that differ.
        """
        v = self._velocity(qd)
        t = np.tanh(v / self.smoothing_velocity)
        slope: np.ndarray = self._slope
        if self._has_load:
            if tau_J is None:
                raise InputError(
                    "this friction model has a load-dependent Coulomb term: pass the measured `tau_J` [N m]"
                )
            tj = np.asarray(tau_J, dtype=float)
            if tj.shape != v.shape:
                raise InputError(f"`tau_J` must have the shape of `qd` {v.shape}, got {tj.shape}")
            slope = self._slope + self.load * np.abs(tj)
        out = self._base + slope * t + self.viscous * v
        if self._has_load:
            out = out + self.scale * tj
        if self._has_stribeck:
            out += self.stribeck * t * np.exp(-((v / self.stribeck_velocity) ** 2))
        return out

    @property
    def lipschitz(self) -> np.ndarray:
        """(n,) bound of `|df/dv|` [N m s/rad]: `|f(v) - f(w)| <= lipschitz * |v - w|` per joint.

        From `|d tanh(v/e)/dv| <= 1/e` and `max_x |2 x exp(-x^2)| = sqrt(2/e)`:
        `(|C+ + C-| / 2 + |Fl| load_range) / v_eps + |Fv| + |Fs| (1 / v_eps + sqrt(2/e) / v_s)`
        (the load term's part holds for `|tau_J| <= load_range`). An observer
        that evaluates `f` at its own velocity estimate `v` instead of `qd` adds an
        error bounded by this times `|v - qd|`.
        """
        eps, vs = self.smoothing_velocity, self.stribeck_velocity
        return (
            (np.abs(self.coulomb_pos + self.coulomb_neg) / 2.0 + np.abs(self.load) * self.load_range) / eps
            + np.abs(self.viscous)
            + np.abs(self.stribeck) * (1.0 / eps + math.sqrt(2.0 / math.e) / vs)
        )

    # ----------------------------------------------------------------- files
    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (`from_dict` reads it back)."""
        out: dict[str, Any] = {"type": "FrictionModel", "equation": EQUATION}
        out.update({name: getattr(self, name).tolist() for name in _FIELDS})
        out["joint_names"] = list(self.joint_names)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> FrictionModel:
        """The model of `to_dict`'s output.

        Raises:
            InputError: not a mapping, another type, unknown or missing fields.
        """
        if not isinstance(data, Mapping):
            raise InputError(f"`data` must be a mapping, got {type(data).__name__}")
        if data.get("type", "FrictionModel") != "FrictionModel":
            raise InputError(f"`data` is a {data.get('type')!r}, not a FrictionModel")
        unknown = sorted(set(data) - {"type", "equation", "joint_names", *_FIELDS})
        if unknown:
            raise InputError(f"unknown FrictionModel fields {unknown}; fields are {', '.join(_FIELDS)}")
        missing = [k for k in ("coulomb_pos", "coulomb_neg", "viscous") if k not in data]
        if missing:
            raise InputError(f"FrictionModel fields {', '.join(missing)} are missing")
        kwargs = {k: data[k] for k in _FIELDS if k in data}
        return cls(**kwargs, joint_names=tuple(data.get("joint_names", ())))

    def __repr__(self) -> str:
        return (
            f"FrictionModel(n={self.n}, level_pos={np.round(self.level_pos, 4).tolist()}, "
            f"level_neg={np.round(self.level_neg, 4).tolist()}, viscous={np.round(self.viscous, 4).tolist()}"
            + (f", load={np.round(self.load, 4).tolist()})" if self._has_load else ")")
        )


@dataclass(frozen=True, eq=False)
class ResidualStats:
    """Per-joint statistics of `tau_m - tau_J` before and after the rotor model with friction.

    "Before" is `tau_m - tau_J` itself; "after" is
    `tau_m - tau_J - J d/dt(T qd) - f_fric(qd)`; both over the samples used.

    Attributes:
        joint_names: (n,) joint names.
        samples: (n,) samples used per joint (0 where a joint has no `tau_J`).
        rms_before: (n,) RMS before [N m] (NaN without samples).
        rms_after: (n,) RMS after [N m].
        p999_before: (n,) 99.9th percentile of the absolute value before [N m].
        p999_after: (n,) the same after [N m].
    """

    joint_names: tuple[str, ...]
    samples: np.ndarray
    rms_before: np.ndarray
    rms_after: np.ndarray
    p999_before: np.ndarray
    p999_after: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form (NaN as None)."""
        return {
            "joint_names": list(self.joint_names),
            **{
                k: _json_list(getattr(self, k))
                for k in ("samples", "rms_before", "rms_after", "p999_before", "p999_after")
            },
        }


@dataclass(frozen=True, eq=False)
class Identification:
    """Result of `identify`: the friction model, `J`, their uncertainty and the fit statistics.

    Attributes:
        friction: the identified `FrictionModel` (zeros on joints not fitted).
        J: (n,) joint-side rotor inertia of the model [kg m^2]: fitted where
            `inertia=True` (and positive), else the robot's `N^2 Jr`.
        estimate: (n, 7) parameters `PARAMETERS` = (L+ [N m], L- [N m], Fv [N m s/rad],
            Fs [N m], J [kg m^2], Fl [-], G [-]); fixed ones hold the value used.
        std: (n, 7) standard errors, autocorrelation corrected (NaN where not fitted).
        fitted: (n, 7) which parameters were fitted.
        joints_fitted: (n,) joints with a fit (False: no usable `tau_J`).
        effective_samples: (n,) `N / tau` of the residual (module docstring).
        fit: residual statistics on the samples of the fit.
        settings: the keywords of the fit and the velocity source of each log.
        notes: what was fixed or left out, and why (no silent choices).
        flags: non-physical fits, refused (refitted without the parameter: a J <= 0, a
            negative load coefficient) or kept with a warning (negative viscous friction,
            L+ < L-); empty when the fit is physical.
        heldout_mse: (n,) mean square of the final model's residual on each of `FOLDS`
            contiguous blocks, fitted on the others, averaged [N m^2] (NaN: not fitted).
        selection: per joint, one record per optional term tested on held-out blocks
            (`term`, `kept`, `heldout_mse_without`, `heldout_mse_with`, `gain`, `gain_se`
            [N m^2], `reason`).
        ripple: per joint with a kept ripple term, its coefficients [N m] by name
            (`cos1`, `sin1`, ...), from a fit beside the model's (the detectors have no
            position term, so the model's other parameters are fitted without it).
    """

    friction: FrictionModel
    J: np.ndarray
    estimate: np.ndarray
    std: np.ndarray
    fitted: np.ndarray
    joints_fitted: np.ndarray
    effective_samples: np.ndarray
    fit: ResidualStats
    settings: Mapping[str, Any]
    notes: tuple[str, ...] = ()
    flags: tuple[str, ...] = ()
    heldout_mse: np.ndarray = field(default_factory=lambda: np.zeros(0))
    selection: Mapping[str, Any] = field(default_factory=dict)
    ripple: Mapping[str, Mapping[str, float]] = field(default_factory=dict)

    @property
    def joint_names(self) -> tuple[str, ...]:
        """(n,) joint names."""
        return self.fit.joint_names

    @property
    def missing(self) -> tuple[str, ...]:
        """Joints not fitted (no usable `tau_J` in any log)."""
        return tuple(j for j, ok in zip(self.joint_names, self.joints_fitted, strict=True) if not ok)

    def residual(self, robot: Robot, log: Log, *, velocity: Velocity | None = None) -> np.ndarray:
        """`tau_m - tau_J - J d/dt(T qd) - f_fric(qd)` of a log under this model, (T, n) [N m].

        Uses the fit's filter settings (and velocity source, unless `velocity` is given).
        Samples within `window // 2` of the ends use the one-sided filter.
        """
        signals = _signals(robot, log, self._filter(velocity), "log")
        return signals.y - self.J * signals.pdot - self.friction.torque(signals.v, signals.tau_J)

    def score(
        self,
        robot: Robot,
        logs: Log | Sequence[Log],
        *,
        exclude: object = None,
        min_speed: float | None = None,
        velocity: Velocity | None = None,
    ) -> ResidualStats:
        """Residual statistics of other logs under this model (same selection rules as the fit).

        Args:
            robot: the robot.
            logs: a log or a sequence of logs (with `tau_m` and `tau_J`).
            exclude: masks of samples to leave out, as in `identify`.
            min_speed: leave out samples with `|qd_i|` below it [rad/s] (default: the fit's).
            velocity: velocity source (default: the fit's).

        Returns:
            The statistics before and after the model ("after" is NaN on joints not fitted).
        """
        logs_ = _as_logs(logs)
        masks = _as_masks(exclude, logs_)
        speed = self.settings["min_speed"] if min_speed is None else nonnegative(min_speed, "min_speed")
        settings = self._filter(velocity)
        before: list[list[np.ndarray]] = [[] for _ in range(robot.n)]
        after: list[list[np.ndarray]] = [[] for _ in range(robot.n)]
        for k, (log, mask) in enumerate(zip(logs_, masks, strict=True)):
            s = _signals(robot, log, settings, f"logs[{k}]")
            rows = _rows(s, mask, speed)
            r = s.y - self.J * s.pdot - self.friction.torque(s.v, s.tau_J)
            for i in range(robot.n):
                before[i].append(s.y[rows[:, i], i])
                after[i].append(r[rows[:, i], i])
        stats = _stats(robot.joint_names, before, after)
        # A joint without a fit has no model to score.
        for name in ("rms_after", "p999_after"):
            getattr(stats, name)[~self.joints_fitted] = np.nan
        return stats

    def _filter(self, velocity: Velocity | None) -> dict[str, Any]:
        out = dict(self.settings)
        if velocity is not None:
            out["velocity"] = _check_velocity(velocity)
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly summary (NaN as None)."""
        return {
            "friction": self.friction.to_dict(),
            "J": self.J.tolist(),
            "parameters": list(PARAMETERS),
            "estimate": [_json_list(row) for row in self.estimate],
            "std": [_json_list(row) for row in self.std],
            "fitted": self.fitted.tolist(),
            "joints_fitted": self.joints_fitted.tolist(),
            "effective_samples": _json_list(self.effective_samples),
            "fit": self.fit.to_dict(),
            "settings": dict(self.settings),
            "notes": list(self.notes),
            "flags": list(self.flags),
            "heldout_mse": _json_list(self.heldout_mse),
            "selection": {k: list(v) for k, v in self.selection.items()},
            "ripple": {k: dict(v) for k, v in self.ripple.items()},
        }


# --------------------------------------------------------------------------- identification
@dataclass(frozen=True)
class _Signals:
    q: np.ndarray  # (T, n) joint angles
    tau_J: np.ndarray  # (T, n) measured joint torque
    y: np.ndarray  # (T, n) tau_m - tau_J
    v: np.ndarray  # (T, n) velocity
    pdot: np.ndarray  # (T, n) d/dt(T(q) qd)
    edge: np.ndarray  # (T,) bool: within window // 2 of an end
    stale: np.ndarray  # (T, n) bool: flagged in extra["stale"] or extra["stale_sample"]
    missing: np.ndarray  # (n,) bool: tau_J or tau_m missing for the joint
    source: str  # velocity source


def _check_velocity(velocity: object) -> Velocity:
    if velocity not in VELOCITIES:
        raise InputError(f"`velocity` must be one of {', '.join(VELOCITIES)}; got {velocity!r}")
    return velocity  # type: ignore[return-value]


def _as_logs(logs: object) -> list[Log]:
    items = [logs] if isinstance(logs, Log) else list(logs) if isinstance(logs, Sequence) else None
    if not items or not all(isinstance(x, Log) for x in items):
        raise InputError(
            f"`logs` must be a jtfdi.Log or a non-empty sequence of them, got {type(logs).__name__}"
        )
    return items


def _as_masks(exclude: object, logs: list[Log]) -> list[np.ndarray | None]:
    """Per log, the (T, n) samples `exclude` leaves out (`masks.exclusion_masks`), or None (none)."""
    if exclude is None:
        return [None] * len(logs)
    n = logs[0].n
    return list(exclusion_masks(exclude, [log.t for log in logs], n))


def _signals(robot: Robot, log: Log, settings: Mapping[str, Any], what: str) -> _Signals:
    """`tau_m - tau_J`, the velocity and `d/dt(T qd)` of one log, and which samples are usable."""
    try:
        check_log(robot, log)
    except LogError as err:
        raise LogError(f"`{what}`: {err}") from err
    assert log.tau_m is not None
    window, order = settings["window"], settings["polyorder"]
    T, n = len(log), robot.n
    if window > T:
        raise InputError(f"`{what}` has {T} samples, fewer than `window` = {window}")
    steps = np.diff(log.t)
    if np.max(np.abs(steps - log.dt)) > 1e-6 * log.dt + 1e-12:
        raise InputError(
            f"`{what}` is not uniformly sampled at dt = {log.dt!r} s (steps {steps.min()!r}.."
            f"{steps.max()!r}); the Savitzky-Golay derivatives need a uniform grid"
        )
    velocity = settings["velocity"]
    if velocity == "measured" and log.qd is None:
        raise InputError(f"`{what}` has no measured `qd`; use velocity='estimated' or 'auto'")
    if log.qd is not None and velocity in ("auto", "measured"):
        v, source = log.qd, "measured qd"
    else:
        v = savgol_filter(log.q, window, order, deriv=1, delta=log.dt, axis=0)
        source = f"Savitzky-Golay derivative of q (window {window}, order {order})"
    Z = robot.axes_batch(log.q)
    p = np.einsum("kij,kj->ki", T_from_axes(Z, lower_mask(robot.gear_ratio)), v)
    pdot = savgol_filter(p, window, order, deriv=1, delta=log.dt, axis=0)
    edge = np.zeros(T, dtype=bool)
    edge[: window // 2] = True
    edge[T - window // 2 :] = True
    stale = np.zeros((T, n), dtype=bool)
    for column in STALE_COLUMNS:
        flags = log.extra.get(column)
        if flags is not None:
            bad = np.nan_to_num(np.asarray(flags, dtype=float), nan=1.0) != 0
            stale |= bad[:, None] if bad.ndim == 1 else bad
    missing = np.zeros(n, dtype=bool)
    channels = log.metadata.get("missing_channels", {})
    for signal in ("tau_J", "tau_m"):
        for name in channels.get(signal, []) if isinstance(channels, Mapping) else []:
            if name in robot.joint_names:
                missing[robot.joint_names.index(name)] = True
    return _Signals(
        q=np.asarray(log.q, dtype=float),
        tau_J=np.asarray(log.tau_J, dtype=float),
        y=log.tau_m - log.tau_J,
        v=np.asarray(v),
        pdot=pdot,
        edge=edge,
        stale=stale,
        missing=missing,
        source=source,
    )


def _rows(
    s: _Signals, mask: np.ndarray | None, min_speed: float, counts: np.ndarray | None = None
) -> np.ndarray:
    """(T, n) samples to use; `counts` (n, 5) adds those left out by missing, edge, stale, exclude, slow."""
    T, n = s.y.shape
    reasons = [
        np.broadcast_to(s.missing, (T, n)),
        np.broadcast_to(s.edge[:, None], (T, n)),
        s.stale,
        np.zeros((T, n), dtype=bool) if mask is None else mask,
        np.abs(s.v) < min_speed,
    ]
    rows = np.ones((T, n), dtype=bool)
    for k, reason in enumerate(reasons):
        if counts is not None:
            counts[:, k] += np.sum(rows & reason, axis=0)
        rows &= ~reason
    return rows


def _stats(
    names: tuple[str, ...], before: list[list[np.ndarray]], after: list[list[np.ndarray]]
) -> ResidualStats:
    n = len(names)
    out = {k: np.full(n, np.nan) for k in ("rms_before", "rms_after", "p999_before", "p999_after")}
    samples = np.zeros(n, dtype=int)
    for i in range(n):
        b = np.concatenate(before[i]) if before[i] else np.zeros(0)
        a = np.concatenate(after[i]) if after[i] else np.zeros(0)
        samples[i] = b.size
        if b.size:
            out["rms_before"][i] = math.sqrt(float(np.mean(b**2)))
            out["rms_after"][i] = math.sqrt(float(np.mean(a**2)))
            out["p999_before"][i] = float(np.percentile(np.abs(b), 99.9))
            out["p999_after"][i] = float(np.percentile(np.abs(a), 99.9))
    return ResidualStats(joint_names=names, samples=samples, **out)


def _autocorrelation_time(series: list[tuple[np.ndarray, np.ndarray]]) -> float:
    """`1 + 2 sum_k rho_k` of residuals on their time grids (masked samples are gaps)."""
    num: np.ndarray | None = None
    cnt: np.ndarray | None = None
    for e, m in series:
        T = e.size
        if T < 2 or not m.any():
            continue
        lags = min(MAX_LAG, T - 1) + 1
        size = 1 << math.ceil(math.log2(2 * T))
        x = np.where(m, e, 0.0)
        fx = np.fft.rfft(x, size)
        fm = np.fft.rfft(m.astype(float), size)
        a = np.fft.irfft(fx * np.conj(fx), size)[:lags]
        c = np.fft.irfft(fm * np.conj(fm), size)[:lags]
        if num is None or cnt is None:
            num, cnt = np.zeros(MAX_LAG + 1), np.zeros(MAX_LAG + 1)
        num[:lags] += a
        cnt[:lags] += np.rint(c)
    if num is None or cnt is None or cnt[0] == 0 or num[0] <= 0:
        return 1.0
    valid = cnt > 0
    gamma = np.where(valid, num / np.where(valid, cnt, 1.0), 0.0)
    rho = gamma / gamma[0]
    tau = 1.0
    for k in range(1, MAX_LAG + 1):
        if not valid[k] or rho[k] <= 0:
            break
        tau += 2.0 * rho[k]
    return tau


def identify(
    robot: Robot,
    logs: Log | Sequence[Log],
    *,
    exclude: object = None,
    inertia: bool = False,
    stribeck_velocity: float | Sequence[float] | None = None,
    velocity: Velocity = "auto",
    smoothing_velocity: float = SMOOTHING_VELOCITY,
    window: int = 31,
    polyorder: int = 2,
    min_speed: float | None = None,
    min_direction_samples: int = 50,
    terms: str | Sequence[str] = "auto",
    ripple_harmonics: Sequence[int] = (1, 2),
) -> Identification:
    """Identify the rotor-side friction (and optionally `J`) of each joint by linear least squares.

    Per joint `i`, over the usable samples of all logs (module docstring),

        tau_m - tau_J - J_i p'_i = L+ s+(v) + L- s-(v) + Fv v [+ Fs t(v) e^{-(v/v_s)^2}]

    with `p' = d/dt(T(q) qd)` (eq. (5) with friction); with `inertia=True`, `J_i` is a
    parameter too (regressor column `p'_i`). A direction of motion with fewer than
    `min_direction_samples` samples beyond `3 v_eps` cannot show its level: that
    level is then fixed by symmetry (`L- = -L+`, no offset) and reported in `notes`;
    a joint that does not move at all gets only an offset. Joints whose `tau_J` (or
    `tau_m`) is missing in every log are not fitted.

    Args:
        robot: the robot (its `T(q)`, and its `J` unless `inertia`).
        logs: a log or a sequence of logs with `tau_m` and `tau_J`, uniformly sampled.
        exclude: None, or one mask per log (a single array for a single log): (T,) or
            (T, n) bool, True = leave the sample out.
        inertia: also fit `J_i` per joint.
        stribeck_velocity: `v_s` [rad/s], scalar or (n,); None: no Stribeck term.
        velocity: `"auto"` (measured `qd` where a log has it, else estimated),
            `"measured"` (error if a log lacks `qd`) or `"estimated"` (from `q`).
        smoothing_velocity: `v_eps` of the smooth sign [rad/s].
        window: Savitzky-Golay window [samples], odd, > `polyorder` + 1.
        polyorder: Savitzky-Golay polynomial order.
        min_speed: leave out samples with `|qd_i| < min_speed` [rad/s]; default
            `5 v_eps`. At rest friction is static (anywhere within the Coulomb band, not a
            function of `v`), and while a joint reverses the smooth sign switches within a
            few samples, faster than the derivative filter resolves (in simulation this
            biases `J` by about +2 sigma); 0 keeps every sample.
        min_direction_samples: samples needed beyond `3 v_eps` to fit a direction's level.
        terms: the optional terms: `"auto"` (default): each of "load", "stribeck" and
            "ripple" (and "scale") kept on a joint only where held-out blocks support it (module
            docstring; `Identification.selection` has the numbers); a sequence of those
            names: fitted without a test; `()`: none. A `stribeck_velocity` given makes
            the Stribeck term fitted at it.
        ripple_harmonics: harmonics `h` of the ripple term `cos(h q)`, `sin(h q)` [1/rad],
            positive integers (cycles per joint turn).

    Returns:
        The identification (model, `J`, standard errors, residual statistics, notes).

    Raises:
        InputError: bad arguments, a log too short or not uniformly sampled.
        LogError: a log that does not fit the robot or has no `tau_m`.
    """
    if not isinstance(robot, Robot):
        raise InputError(f"`robot` must be a jtfdi.Robot, got {type(robot).__name__}")
    logs_ = _as_logs(logs)
    masks = _as_masks(exclude, logs_)
    opts = _options(
        robot.n,
        inertia=inertia,
        stribeck_velocity=stribeck_velocity,
        velocity=velocity,
        smoothing_velocity=smoothing_velocity,
        window=window,
        polyorder=polyorder,
        min_speed=min_speed,
        min_direction_samples=min_direction_samples,
        terms=terms,
        ripple_harmonics=ripple_harmonics,
    )
    settings = opts.settings
    n = robot.n
    signals = [_signals(robot, log, settings, f"logs[{k}]") for k, log in enumerate(logs_)]
    settings["velocity_source"] = [s.source for s in signals]
    left_out = np.zeros((n, 5), dtype=int)
    rows = [_rows(s, m, opts.min_speed, left_out) for s, m in zip(signals, masks, strict=True)]
    settings["left_out"] = {
        name: dict(
            zip(("missing_channel", "filter_edge", "stale", "exclude", "slow"), map(int, c), strict=True)
        )
        for name, c in zip(robot.joint_names, left_out, strict=True)
    }
    acc = _Accumulator.empty(robot, opts)
    for i, name in enumerate(robot.joint_names):
        used = [(s, r[:, i]) for s, r in zip(signals, rows, strict=True)]
        if not any(m.any() for _, m in used):
            acc.notes.append(
                f"{name}: not fitted: no usable samples (tau_J or tau_m missing, or all left out)"
            )
            continue
        _identify_joint(robot, i, used, opts, acc)
    return _result(robot, opts, acc)


KNOWN_TERMS = ("load", "scale", "stribeck", "ripple")


@dataclass(frozen=True)
class _Options:
    """`identify`'s validated options (`settings` is what `Identification.settings` records)."""

    inertia: bool
    eps: float
    min_speed: float
    min_dir: int
    wanted: frozenset[str]
    forced: frozenset[str]
    harmonics: tuple[int, ...]
    vs: np.ndarray
    stribeck_velocity: object
    settings: dict[str, Any]


def _options(
    n: int,
    *,
    inertia: object,
    stribeck_velocity: object,
    velocity: object,
    smoothing_velocity: float,
    window: int,
    polyorder: int,
    min_speed: float | None,
    min_direction_samples: int,
    terms: object,
    ripple_harmonics: object,
) -> _Options:
    """Check `identify`'s options (its Raises) and record them."""
    if not isinstance(inertia, bool):
        raise InputError(f"`inertia` must be True or False, got {inertia!r}")
    velocity_ = _check_velocity(velocity)
    eps = positive(smoothing_velocity, "smoothing_velocity")
    order = integer(polyorder, "polyorder", 1)
    window = integer(window, "window", order + 2)
    if window % 2 == 0:
        raise InputError(f"`window` must be odd, got {window}")
    min_speed = 5.0 * eps if min_speed is None else nonnegative(min_speed, "min_speed")
    min_dir = integer(min_direction_samples, "min_direction_samples", 1)
    if isinstance(terms, str) and terms == "auto":
        wanted, forced = set(KNOWN_TERMS), set()
    elif not isinstance(terms, str) and isinstance(terms, Sequence) and all(t in KNOWN_TERMS for t in terms):
        wanted, forced = set(terms), set(terms)
    else:
        raise InputError(f"`terms` must be 'auto' or a sequence of {', '.join(KNOWN_TERMS)}; got {terms!r}")
    if stribeck_velocity is not None:
        wanted.add("stribeck")
        forced.add("stribeck")
    harmonics = tuple(ripple_harmonics) if isinstance(ripple_harmonics, Sequence) else ()
    if not harmonics or not all(isinstance(h, int) and not isinstance(h, bool) and h > 0 for h in harmonics):
        raise InputError(f"`ripple_harmonics` must be positive integers, got {ripple_harmonics!r}")
    if stribeck_velocity is None:
        vs = np.full(n, 0.1)
    else:
        vs = np.broadcast_to(np.asarray(stribeck_velocity, dtype=float), (n,)).copy()
        if not np.all(np.isfinite(vs)) or np.any(vs <= 0):
            raise InputError(
                f"`stribeck_velocity` must be > 0 [rad/s], scalar or ({n},), got {stribeck_velocity!r}"
            )
    settings: dict[str, Any] = {
        "window": window,
        "polyorder": order,
        "velocity": velocity_,
        "smoothing_velocity": eps,
        "stribeck_velocity": None if stribeck_velocity is None else vs.tolist(),
        "inertia": inertia,
        "min_speed": min_speed,
        "min_direction_samples": min_dir,
        "terms": terms if isinstance(terms, str) else list(terms),
        "selection": f"held-out mean square over {FOLDS} contiguous blocks per log; a term is kept when it "
        f"lowers it by more than {MIN_GAIN:g} of itself and 2 standard errors across blocks",
        "derivative": f"centred Savitzky-Golay, window {window} samples, order {order}",
        "uncertainty": "sigma^2 (X^T X)^-1 times the residual's integrated autocorrelation time",
    }
    return _Options(
        inertia=inertia,
        eps=eps,
        min_speed=min_speed,
        min_dir=min_dir,
        wanted=frozenset(wanted),
        forced=frozenset(forced),
        harmonics=harmonics,
        vs=vs,
        stribeck_velocity=stribeck_velocity,
        settings=settings,
    )


@dataclass
class _Accumulator:
    """What `identify` gathers joint by joint (the `Identification`'s arrays and texts)."""

    estimate: np.ndarray
    std: np.ndarray
    fitted: np.ndarray
    joints_fitted: np.ndarray
    n_eff: np.ndarray
    before: list[list[np.ndarray]]
    after: list[list[np.ndarray]]
    stribeck_grid: np.ndarray
    chosen_vs: np.ndarray
    load: np.ndarray
    load_range: np.ndarray
    heldout: np.ndarray
    notes: list[str] = field(default_factory=list)
    flags: list[str] = field(default_factory=list)
    selection: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    ripple: dict[str, dict[str, float]] = field(default_factory=dict)

    @classmethod
    def empty(cls, robot: Robot, opts: _Options) -> _Accumulator:
        n = robot.n
        estimate = np.zeros((n, len(PARAMETERS)))
        estimate[:, 4] = robot.J
        return cls(
            estimate=estimate,
            std=np.full((n, len(PARAMETERS)), np.nan),
            fitted=np.zeros((n, len(PARAMETERS)), dtype=bool),
            joints_fitted=np.zeros(n, dtype=bool),
            n_eff=np.zeros(n),
            before=[[] for _ in range(n)],
            after=[[] for _ in range(n)],
            stribeck_grid=opts.vs[:, None]
            if opts.stribeck_velocity is not None
            else np.tile(STRIBECK_GRID, (n, 1)),
            chosen_vs=opts.vs.copy(),
            load=np.zeros(n),
            load_range=np.zeros(n),
            heldout=np.full(n, np.nan),
        )


def _base_columns(
    name: str, v: np.ndarray, phi: np.ndarray, pd: np.ndarray, opts: _Options, notes: list[str]
) -> tuple[list[tuple[str, np.ndarray]], bool]:
    """The Coulomb (or offset), viscous and `J` columns of one joint, and whether it moves."""
    eps, min_dir = opts.eps, opts.min_dir
    pos = int(np.sum(v > 3 * eps))
    neg = int(np.sum(v < -3 * eps))
    columns: list[tuple[str, np.ndarray]] = []
    if pos >= min_dir and neg >= min_dir:
        columns += [("level_pos", phi[:, 0]), ("level_neg", phi[:, 1])]
    elif pos >= min_dir:
        columns.append(("level_pos_sym", phi[:, 0] - phi[:, 1]))
        notes.append(
            f"{name}: only {neg} samples with v < -{3 * eps:g} rad/s: level_neg fixed at -level_pos "
            f"(symmetric Coulomb, no offset), not identified"
        )
    elif neg >= min_dir:
        columns.append(("level_neg_sym", phi[:, 1] - phi[:, 0]))
        notes.append(
            f"{name}: only {pos} samples with v > {3 * eps:g} rad/s: level_pos fixed at -level_neg "
            f"(symmetric Coulomb, no offset), not identified"
        )
    else:
        columns.append(("offset", np.ones_like(v)))
        notes.append(f"{name}: does not move ({pos} + {neg} moving samples): only an offset is fitted")
    moving = pos >= min_dir or neg >= min_dir
    if moving:
        columns.append(("viscous", phi[:, 2]))
    if opts.inertia:
        if moving:
            columns.append(("J", pd))
        else:
            notes.append(f"{name}: J not fitted (the joint does not move); the robot's J is used")
    return columns, moving


def _candidates(
    moving: bool,
    opts: _Options,
    grid: np.ndarray,
    v: np.ndarray,
    th: np.ndarray,
    tj: np.ndarray,
    qq: np.ndarray,
) -> dict[str, list[list[tuple[str, np.ndarray]]]]:
    """The optional terms of one joint, each with its candidate columns (one list per option)."""
    wanted = opts.wanted
    candidates: dict[str, list[list[tuple[str, np.ndarray]]]] = {}
    if moving and "load" in wanted:
        candidates["load"] = [[("load", th * np.abs(tj))]]
    if "scale" in wanted:
        candidates["scale"] = [[("scale", tj)]]
    if moving and "stribeck" in wanted:
        candidates["stribeck"] = [[("stribeck", th * np.exp(-((v / float(g)) ** 2)))] for g in grid]
    if moving and "ripple" in wanted:
        candidates["ripple"] = [
            [
                *((f"ripple_cos{h}", np.cos(h * qq)) for h in opts.harmonics),
                *((f"ripple_sin{h}", np.sin(h * qq)) for h in opts.harmonics),
            ]
        ]
    return candidates


def _choose_terms(
    robot: Robot,
    i: int,
    columns: list[tuple[str, np.ndarray]],
    candidates: dict[str, list[list[tuple[str, np.ndarray]]]],
    data: tuple[np.ndarray, np.ndarray, np.ndarray, list[Any]],
    opts: _Options,
    acc: _Accumulator,
) -> tuple[list[tuple[str, np.ndarray]], dict[str, int]]:
    """Test each optional term on held-out blocks (module docstring); the columns kept."""
    name = robot.joint_names[i]
    y, pd, folds, used = data
    grid = acc.stribeck_grid[i]
    chosen: dict[str, int] = {}
    records: list[dict[str, Any]] = []
    for term, options in candidates.items():
        if term in opts.forced and term == "ripple":
            pick_forced: int | None = 0
        else:
            pick_forced = None
        if term in opts.forced and pick_forced is None:
            chosen[term] = 0
            columns = columns + options[0]
            records.append(
                {"term": term, "kept": True, "reason": "asked for (`terms` or `stribeck_velocity`)"}
            )
            continue
        record: dict[str, Any]
        pick: int | None
        if pick_forced is not None:  # a ripple asked for: reported beside the model, as below
            record, pick = {"term": term, "kept": True, "reason": "asked for (`terms`)"}, pick_forced
        else:
            record, pick = _select(term, columns, options, y, pd, robot.J[i], folds)
        if term == "stribeck" and pick is not None:
            record["stribeck_velocity"] = float(grid[pick])
        if term == "load" and pick is not None:
            trial = _fit(columns + options[pick], y, pd, robot.J[i], used)
            coefficient = float(trial.theta[trial.names.index("load")])
            if coefficient < 0:
                # Friction that falls as the transmitted torque grows is not a drive's: refused here,
                # so that the terms after it are tested without it.
                record.update(kept=False, reason=f"{record['reason']}; coefficient {coefficient:.4g} < 0")
                acc.flags.append(
                    f"{name}: load-dependent Coulomb coefficient {coefficient:.4g} < 0 (friction falling "
                    "with the transmitted torque is non-physical): refused, the term is left out"
                )
                pick = None
        records.append(record)
        if pick is not None and term == "ripple":
            # Reported, not part of the model: the detectors have no position term, and the
            # other parameters must be those of the model they compensate.
            with_ripple = _fit(columns + options[pick], y, pd, robot.J[i], used)
            acc.ripple[name] = {
                c.removeprefix("ripple_"): float(th_)
                for c, th_ in zip(with_ripple.names, with_ripple.theta, strict=True)
                if c.startswith("ripple_")
            }
        elif pick is not None:
            chosen[term] = pick
            columns = columns + options[pick]
    acc.selection[name] = records
    return columns, chosen


def _physical_fit(
    name: str,
    columns: list[tuple[str, np.ndarray]],
    y: np.ndarray,
    pd: np.ndarray,
    J: float,
    used: list[Any],
    flags: list[str],
) -> tuple[_Fit, list[tuple[str, np.ndarray]]]:
    """The fit of the kept columns, refitted without a non-physical `J` or load term (flagged)."""
    fit = _fit(columns, y, pd, J, used)
    if "J" in fit.names and fit.theta[fit.names.index("J")] <= 0:
        bad = fit.theta[fit.names.index("J")]
        columns = [c for c in columns if c[0] != "J"]
        fit = _fit(columns, y, pd, J, used)
        flags.append(
            f"{name}: fitted J = {bad:.4g} kg m^2 is not positive (non-physical): refused, the robot's "
            f"J = {J:.4g} kg m^2 is used"
        )
    if "load" in fit.names and fit.theta[fit.names.index("load")] < 0:
        bad = fit.theta[fit.names.index("load")]
        columns = [c for c in columns if c[0] != "load"]
        fit = _fit(columns, y, pd, J, used)
        flags.append(
            f"{name}: load-dependent Coulomb coefficient {bad:.4g} < 0 (friction falling with the "
            "transmitted torque is non-physical): refused, the term is left out"
        )
    return fit, columns


def _store(i: int, fit: _Fit, acc: _Accumulator) -> None:
    """Write one joint's fitted parameters and their standard errors into the accumulator."""
    estimate, std, fitted = acc.estimate, acc.std, acc.fitted
    idx = {name_: k for k, name_ in enumerate(PARAMETERS)}
    for k, cname in enumerate(fit.names):
        if cname == "level_pos_sym":
            estimate[i, 0], estimate[i, 1] = fit.theta[k], -fit.theta[k]
            std[i, 0], fitted[i, 0] = fit.se[k], True
        elif cname == "level_neg_sym":
            estimate[i, 1], estimate[i, 0] = fit.theta[k], -fit.theta[k]
            std[i, 1], fitted[i, 1] = fit.se[k], True
        elif cname == "offset":
            estimate[i, 0] = estimate[i, 1] = fit.theta[k]
            std[i, 0] = std[i, 1] = fit.se[k]
            fitted[i, 0] = fitted[i, 1] = True
        else:
            estimate[i, idx[cname]] = fit.theta[k]
            std[i, idx[cname]] = fit.se[k]
            fitted[i, idx[cname]] = True


def _flag_signs(name: str, i: int, acc: _Accumulator) -> None:
    """Flag (keep) a negative viscous coefficient or Coulomb levels in the wrong order."""
    estimate, std, fitted = acc.estimate, acc.std, acc.fitted
    if fitted[i, 2] and estimate[i, 2] < -2 * std[i, 2]:
        acc.flags.append(
            f"{name}: viscous coefficient {estimate[i, 2]:.4g} +- {std[i, 2]:.2g} N m s/rad is negative "
            "(non-physical: friction that feeds energy in); kept, but check the data"
        )
    if fitted[i, 0] and fitted[i, 1] and estimate[i, 0] < estimate[i, 1] - 2 * np.hypot(std[i, 0], std[i, 1]):
        acc.flags.append(
            f"{name}: Coulomb levels L+ = {estimate[i, 0]:.4g} < L- = {estimate[i, 1]:.4g} N m "
            "(negative Coulomb friction, non-physical); kept, but check the data"
        )


def _result(robot: Robot, opts: _Options, acc: _Accumulator) -> Identification:
    """The `Identification` of what `identify` gathered."""
    n = robot.n
    settings = opts.settings
    settings["stribeck_velocity"] = (
        None if opts.stribeck_velocity is None and not np.any(acc.fitted[:, 3]) else acc.chosen_vs.tolist()
    )
    friction = FrictionModel.from_parameters(
        acc.estimate[:, :4],
        stribeck_velocity=acc.chosen_vs,
        smoothing_velocity=np.full(n, opts.eps),
        joint_names=robot.joint_names,
    )
    if np.any(acc.load != 0) or np.any(acc.fitted[:, 6]):
        friction = dataclasses.replace(
            friction, load=acc.load, load_range=acc.load_range, scale=acc.estimate[:, 6].copy()
        )
    J_model = np.where(acc.fitted[:, 4], acc.estimate[:, 4], robot.J)
    acc.estimate[:, 4] = J_model
    return Identification(
        friction=friction,
        J=J_model.copy(),
        estimate=acc.estimate,
        std=acc.std,
        fitted=acc.fitted,
        joints_fitted=acc.joints_fitted,
        effective_samples=acc.n_eff,
        fit=_stats(robot.joint_names, acc.before, acc.after),
        settings=settings,
        notes=tuple(acc.notes),
        flags=tuple(acc.flags),
        heldout_mse=acc.heldout,
        selection=acc.selection,
        ripple=acc.ripple,
    )


def _identify_joint(robot: Robot, i: int, used: list[Any], opts: _Options, acc: _Accumulator) -> None:
    """Fit joint `i` on its usable samples `used` ((signals, mask) per log) into `acc`."""
    name = robot.joint_names[i]
    eps = opts.eps
    v = np.concatenate([s.v[m, i] for s, m in used])
    y = np.concatenate([s.y[m, i] for s, m in used])
    pd = np.concatenate([s.pdot[m, i] for s, m in used])
    tj = np.concatenate([s.tau_J[m, i] for s, m in used])
    qq = np.concatenate([s.q[m, i] for s, m in used])
    # Held-out blocks: each log cut into FOLDS contiguous parts in time.
    folds = np.concatenate([(np.flatnonzero(m) * FOLDS) // max(m.size, 1) for _, m in used])
    one = FrictionModel(stribeck_velocity=opts.vs[i : i + 1], smoothing_velocity=np.array([eps]))
    phi = one.regressor(v[:, None])[:, 0, :]  # (K, 4): s+, s-, v, Stribeck shape
    th = np.tanh(v / eps)
    columns, moving = _base_columns(name, v, phi, pd, opts, acc.notes)
    candidates = _candidates(moving, opts, acc.stribeck_grid[i], v, th, tj, qq)
    columns, chosen = _choose_terms(robot, i, columns, candidates, (y, pd, folds, used), opts, acc)
    if "stribeck" in chosen:
        acc.chosen_vs[i] = float(acc.stribeck_grid[i][chosen["stribeck"]])
    fit, columns = _physical_fit(name, columns, y, pd, robot.J[i], used, acc.flags)
    if fit.rank < len(fit.names):
        acc.notes.append(
            f"{name}: regressor rank {fit.rank} < {len(fit.names)} (columns {list(fit.names)}); "
            f"standard errors are not finite"
        )
    acc.n_eff[i] = v.size / fit.tau
    acc.joints_fitted[i] = True
    blocks = _heldout(
        np.column_stack([c for _, c in columns]), y if "J" in fit.names else y - robot.J[i] * pd, folds
    )
    acc.heldout[i] = float(np.nanmean(blocks)) if np.isfinite(blocks).any() else math.nan
    _store(i, fit, acc)
    if "load" in fit.names:
        acc.load[i] = acc.estimate[i, 5]
        acc.load_range[i] = float(np.max(np.abs(tj)))
    _flag_signs(name, i, acc)
    if acc.ripple.get(name):
        acc.notes.append(
            f"{name}: a position ripple lowers the held-out residual (`Identification.ripple`); "
            "the detectors do not compensate it (FrictionModel has no position term)"
        )
    acc.before[i].append(y)
    acc.after[i].append(fit.resid)


@dataclass(frozen=True)
class _Fit:
    names: tuple[str, ...]
    theta: np.ndarray
    se: np.ndarray
    resid: np.ndarray
    rank: int
    tau: float


def _fit(
    columns: list[tuple[str, np.ndarray]],
    y: np.ndarray,
    pd: np.ndarray,
    J: float,
    used: list[tuple[_Signals, np.ndarray]],
) -> _Fit:
    """Least squares of one joint; standard errors corrected by the residual's autocorrelation time."""
    names = tuple(c for c, _ in columns)
    target = y if "J" in names else y - J * pd
    X = np.column_stack([c for _, c in columns])
    scale = np.sqrt(np.mean(X**2, axis=0))
    scale[scale == 0] = 1.0
    theta_s, _, rank, _ = np.linalg.lstsq(X / scale, target, rcond=None)
    theta = theta_s / scale
    resid = target - X @ theta
    dof = max(y.size - X.shape[1], 1)
    sigma2 = float(resid @ resid) / dof
    if rank < X.shape[1]:
        cov = np.full((X.shape[1], X.shape[1]), np.inf)
    else:
        Xs = X / scale
        cov = np.linalg.inv(Xs.T @ Xs) / np.outer(scale, scale) * sigma2
    series = []
    offset = 0
    for _, m in used:
        e = np.zeros(m.size)
        e[m] = resid[offset : offset + int(m.sum())]
        offset += int(m.sum())
        series.append((e, m))
    tau = _autocorrelation_time(series)
    return _Fit(names, theta, np.sqrt(np.diag(cov) * tau), resid, int(rank), tau)


def _heldout(X: np.ndarray, y: np.ndarray, folds: np.ndarray) -> np.ndarray:
    """(FOLDS,) mean square of each block's residual under the fit on the other blocks (NaN: empty)."""
    out = np.full(FOLDS, np.nan)
    for f in range(FOLDS):
        test = folds == f
        if not test.any() or test.all():
            continue
        train = ~test
        scale = np.sqrt(np.mean(X[train] ** 2, axis=0))
        scale[scale == 0] = 1.0
        theta = np.linalg.lstsq(X[train] / scale, y[train], rcond=None)[0] / scale
        e = y[test] - X[test] @ theta
        out[f] = float(np.mean(e**2))
    return out


def _select(
    term: str,
    columns: list[tuple[str, np.ndarray]],
    options: list[list[tuple[str, np.ndarray]]],
    y: np.ndarray,
    pd: np.ndarray,
    J: float,
    folds: np.ndarray,
) -> tuple[dict[str, Any], int | None]:
    """Whether `term` (its best option) lowers the held-out mean square (module docstring)."""
    names = [c for c, _ in columns]
    target = y if "J" in names else y - J * pd
    base = _heldout(np.column_stack([c for _, c in columns]), target, folds)
    best: tuple[float, int, np.ndarray] | None = None
    for k, extra in enumerate(options):
        X = np.column_stack([c for _, c in columns + extra])
        cand = _heldout(X, target, folds)
        d = base - cand
        ok = np.isfinite(d)
        if ok.sum() < 2:
            continue
        gain = float(np.mean(d[ok]))
        if best is None or gain > best[0]:
            best = (gain, k, d[ok])
    record: dict[str, Any] = {"term": term, "statistic": f"held-out mean square, {FOLDS} contiguous blocks"}
    ok_base = np.isfinite(base)
    if best is None or not ok_base.any():
        record.update(kept=False, reason="too few held-out blocks with data")
        return record, None
    gain, k, d = best
    mse = float(np.mean(base[ok_base]))
    se = float(np.std(d, ddof=1) / math.sqrt(d.size))
    kept = gain > MIN_GAIN * mse and gain > 2.0 * se
    record.update(
        kept=bool(kept),
        heldout_mse_without=mse,
        heldout_mse_with=mse - gain,
        gain=gain,
        gain_se=se,
        reason=(
            f"held-out mean square {mse:.4g} -> {mse - gain:.4g} N m^2 (gain {gain:.3g} +- {se:.2g})"
            + ("" if kept else f": not more than {MIN_GAIN:g} of it and 2 standard errors")
        ),
    )
    return record, (k if kept else None)


def _json_list(x: np.ndarray) -> list[Any]:
    return [None if isinstance(v, float) and not math.isfinite(v) else v for v in np.asarray(x).tolist()]


# --------------------------------------------------------------------------- timing
@dataclass(frozen=True, eq=False)
class TorqueLag:
    """Lag of the measured `tau_J` behind the motor torque `tau_m`, per joint (`estimate_lag`).

    Attributes:
        joint_names: (n,) joint names.
        samples: (n,) lag [samples]: `tau_J[t + d]` pairs with `tau_m[t]`.
        dt: the sample period [s].
        candidates: (L,) the lags tried [samples].
        heldout_mse: (L, n) the friction fit's held-out mean square at each lag [N m^2].
    """

    joint_names: tuple[str, ...]
    samples: np.ndarray
    dt: float
    candidates: np.ndarray
    heldout_mse: np.ndarray

    @property
    def seconds(self) -> np.ndarray:
        """(n,) the lag [s]."""
        return self.samples * self.dt

    @property
    def cost(self) -> float:
        """Detection delay compensation costs a monitor running on line [s].

        Pairing `tau_m[t]` with `tau_J[t + d_i]` means waiting for the later reading: every
        other signal is delayed by `max(d)` samples (and `tau_J_i` by `max(d) - d_i`), so
        each alarm comes `max(d) dt` later than on the aligned log's time axis.
        """
        return float(np.max(self.samples, initial=0)) * self.dt

    def align(self, log: Log) -> Log:
        """`log` with each joint's `tau_J` moved earlier by its lag (`align_torque`)."""
        return align_torque(log, self.samples)

    def __str__(self) -> str:
        lags = ", ".join(
            f"{j} {d * self.dt * 1e3:.0f} ms" for j, d in zip(self.joint_names, self.samples, strict=True)
        )
        return (
            f"tau_J lag behind tau_m: {lags} (compensation costs {self.cost * 1e3:.0f} ms of delay on line)"
        )


def align_torque(log: Log, samples: object) -> Log:
    """A copy of `log` with `tau_J[:, i]` moved earlier by `samples[i]` rows (torque-sensor lag).

    Row `t` of the result holds every signal of row `t` but `tau_J_i`, which is row
    `t + samples[i]`'s; the last `max(samples)` rows are dropped (times kept: the time axis
    is `tau_m`'s). A per-sample `extra` column is cut the same way; the lag is written to
    `metadata["tau_J_lag_samples"]`.

    Args:
        log: a uniformly sampled log with `tau_J`.
        samples: (n,) non-negative integer lags [samples], or one for every joint.

    Raises:
        InputError: negative or non-integer lags, or lags as long as the log.
    """
    if not isinstance(log, Log):
        raise InputError(f"`log` must be a jtfdi.Log, got {type(log).__name__}")
    d = np.broadcast_to(np.asarray(samples), (log.n,))
    if d.dtype.kind not in "iu" and not (d.dtype.kind == "f" and np.all(d == np.round(d))):
        raise InputError(f"`samples` must be integer lags, got {samples!r}")
    d = d.astype(int)
    if np.any(d < 0):
        raise InputError(f"`samples` must be >= 0 (tau_J lags tau_m), got {d.tolist()}")
    D = int(d.max(initial=0))
    T = len(log)
    if D >= T:
        raise InputError(f"a lag of {D} samples leaves nothing of a log of {T} samples")
    if log.tau_J is None:
        raise InputError("`log` has no `tau_J` to align")
    keep = T - D
    tau_J = np.column_stack([log.tau_J[d[i] : d[i] + keep, i] for i in range(log.n)])
    cut: dict[str, Any] = {}
    for f in dataclasses.fields(log):
        value = getattr(log, f.name)
        if f.name == "tau_J":
            continue
        if isinstance(value, np.ndarray) and value.ndim >= 1 and value.shape[0] == T:
            cut[f.name] = value[:keep]
    extra = {
        k: (np.asarray(v)[:keep] if np.ndim(v) >= 1 and np.shape(v)[0] == T else v)
        for k, v in log.extra.items()
    }
    meta = {**log.metadata, "tau_J_lag_samples": d.tolist()}
    return dataclasses.replace(log, tau_J=tau_J, extra=extra, metadata=meta, **cut)


def estimate_lag(
    robot: Robot,
    logs: Log | Sequence[Log],
    *,
    max_lag: float = 0.02,
    exclude: object = None,
    **identify_options: Any,
) -> TorqueLag:
    """Estimate the lag of the torque sensor behind the motor torque, joint by joint.

    For each lag `d = 0 .. max_lag / dt` samples, every log is aligned (`align_torque`, all
    joints by `d`) and the friction identified (`identify`, the same options); the lag of
    joint i is the `d` with the smallest held-out mean square of its residual
    (`Identification.heldout_mse`: blocks predicted by the fit on the others, so a lag
    is never chosen by how well a fit matches its own samples). Compensate with
    `TorqueLag.align`; on line it costs `TorqueLag.cost` of detection delay.

    Args:
        robot: the robot.
        logs: fault-free logs with `tau_m` and `tau_J`, one sample period.
        max_lag: longest lag tried [s].
        exclude: masks of samples to leave out, as in `identify` (cut with the logs).
        **identify_options: keywords of `identify`.

    Returns:
        The lags.

    Raises:
        InputError: bad arguments, logs of different periods.
    """
    logs_ = _as_logs(logs)
    masks = _as_masks(exclude, logs_)
    dts = {float(log.dt) for log in logs_}
    dt = float(logs_[0].dt)
    if any(abs(x - dt) > 1e-9 * dt for x in dts):
        raise InputError(f"the logs have different sample periods {sorted(dts)}: estimate the lag per rate")
    top = math.floor(positive(max_lag, "max_lag") / dt + 1e-9)
    candidates = np.arange(top + 1)
    scores = np.full((candidates.size, robot.n), np.nan)
    for row, d in enumerate(candidates.tolist()):
        aligned = [align_torque(log, d) for log in logs_]
        cut = [None if m is None else m[: len(log) - d] for m, log in zip(masks, logs_, strict=True)]
        ident = identify(robot, aligned, exclude=cut, **identify_options)
        scores[row] = ident.heldout_mse
    best = np.zeros(robot.n, dtype=int)
    for i in range(robot.n):
        col = scores[:, i]
        best[i] = int(candidates[int(np.nanargmin(col))]) if np.isfinite(col).any() else 0
    return TorqueLag(
        joint_names=robot.joint_names, samples=best, dt=dt, candidates=candidates, heldout_mse=scores
    )
