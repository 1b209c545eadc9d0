"""The settings of the rotor-side `Detector`: one validated, immutable object.

`Detector(robot, settings)` takes a `DetectorSettings`; the keyword form
`Detector(robot, k=..., L=..., dt=...)` builds one from its keywords (as
qpsolvers' `solve_qp` wraps `solve_problem`), and `Detector(robot, settings, k=...)`
replaces some fields of a given one. Everything that can be checked without the
robot is checked here, each error naming the setting and what it must be; what
needs the robot (the number of joints, the calibration's inertias, the designed
gains) is checked by the `Detector`.

A setting left at its default means "not given": `k=None` designs the gains
(`jtfdi.design`), `dt=None` takes the first step seen as the sample period,
`noise_bound=None` assumes zero (with a `ModelWarning`), and `max_delay` counts
as given only when it is not the default object (`design.DEFAULT_MAX_DELAY`).
"""

from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._checks import integer, nonnegative, positive
from ..exceptions import InputError
from .rotor.design import DEFAULT_MAX_DELAY

#: `velocity`: None (the residual q_tilde) or "measured" (`update` takes `qd`; residual s).
VELOCITY_MODES = (None, "measured")
#: Guaranteed thresholds a detector can use (`jtfdi.detection.thresholds`).
THRESHOLD_KINDS = ("cascade", "paper")
#: Implementations of the per-sample step (`_kernel` is the compiled one).
KERNELS = ("auto", "numba", "python")
#: When the torque sensor of a sample is read relative to that sample's command.
TORQUE_TIMINGS = ("after", "before")
#: Where the friction model is evaluated.
FRICTION_VELOCITIES = ("estimated", "measured")
#: Old names of settings, and the name they have now (docs/NAMING.md).
RENAMED = {"sample_period": "dt"}


def _per_joint(value: object, name: str, *, strict: bool = False, inf: bool = False) -> None:
    """`value` is a number or a 1-D sequence of numbers, each >= 0 (> 0 with `strict`), finite unless `inf`.

    The number of joints is the robot's: the `Detector` checks the shape.
    """
    if isinstance(value, (bool, str)):
        raise InputError(f"`{name}` must be a number or one number per joint, got {value!r}")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise InputError(f"`{name}` must be a number or one number per joint, got {value!r}") from err
    if arr.ndim > 1:
        raise InputError(f"`{name}` must be a number or one number per joint, got shape {arr.shape}")
    ok = (arr > 0) if strict else (arr >= 0)  # NaN fails
    if not inf:
        ok &= np.isfinite(arr)
    if not np.all(ok):
        what = f"{'> 0' if strict else '>= 0'}" if inf else f"finite and {'> 0' if strict else '>= 0'}"
        raise InputError(f"`{name}` must be {what} on every joint, got {value!r}")


def _one_of(value: object, name: str, choices: tuple, shown: str) -> None:
    if not any(value is c or (isinstance(value, str) and value == c) for c in choices):
        raise InputError(f"`{name}` must be {shown}, got {value!r}")


@dataclass(frozen=True, kw_only=True)
class DetectorSettings:
    """Every option of the rotor-side `Detector`, validated when built.

    Attributes:
        k: observer gain k > 0 [1/s]; None (with `L` None): designed by `jtfdi.design`
            for `dt` and `noise_bound` (the design is `Detector.design`).
        L: observer gains L_i > 0, scalar or (n,) [1/s]; None: `L = k`.
        alpha: joint velocity bound of the fault-free motion, ||qd|| <= alpha [rad/s].
        noise_bound: c_n >= 0, bound of every unmodelled rotor-side torque on each joint
            (sensor noise, friction left after compensation) [N m]: one number for all
            joints, or (n,) per joint (cascade thresholds). None: not declared; zero is
            assumed, with a `ModelWarning`.
        velocity: None (velocity not measured: residual q_tilde) or "measured" (`update`
            takes `qd`; residual s = qd - v).
        dt: nominal sample period [s]: the discretisation bound c_d, the gain design and
            `max_gap` use it. None: the first step seen (the constants are then
            incomplete until the second sample: `constants.complete` is False).
        sample_torque_bound: c_d [N m], overriding the default bound from the period.
        q_resolution: encoder resolution of the measured angles, scalar or (n,) [rad]
            (e.g. 2 pi / counts); its effect on q_tilde is added to the thresholds.
        torque_timing: "after": `tau_J` of a sample is read with that sample's command
            `tau_m` already applied (`jtfdi.simulate`'s logs); "before": it is read before
            the command is applied (the usual read-compute-command loop), so it pairs with
            the previous sample's command.
        bounds: workspace bounds (`jtfdi.model.bounds.Bounds`; default `robot.bounds()`).
        thresholds: "cascade" (per-joint bounds of the triangular error dynamics, any k > 0)
            or "paper" (eq. (40) corrected, one norm bound).
        max_gap: a step longer than this is a gap in the data: the observer restarts at the
            sample after it [s]. Default 3 sample periods.
        kernel: "auto" (the compiled step when numba is installed and the detector uses
            the cascade thresholds without measured velocity, else the reference),
            "numba" (that step, or an error if it cannot run) or "python" (the reference).
        calibration: thresholds learned from fault-free logs (`jtfdi.calibrate`, a
            `Calibration` or its rotor part): it brings its gains, sample period, velocity
            bound, noise bound and friction model; needs the cascade thresholds and
            `velocity=None`.
        friction: a rotor-side `jtfdi.FrictionModel` (`jtfdi.identify`), a known input of
            eq. (5). Default: the calibration's, else none.
        friction_velocity: where the friction is evaluated: "estimated" (the observer's own
            clipped estimate) or "measured" (`update` takes `qd`).
        monitored: how many leading joints are tested (default all); needs the cascade
            thresholds.
        absurd_torque: scalar or (n,) [N m], > 0 (inf: no check): a sample with a torque
            beyond it restarts the observer without its input. Default: 1000 x the URDF's
            effort limit, 1e6 N m where there is none.
        max_delay: delay target of the designed gains [s] (`jtfdi.design`'s rule 4; None:
            no target); only without `k`.

    Raises:
        InputError: a setting of the wrong type or out of its range, an unknown choice,
            `L` without `k`, `max_delay` with `k`, or a calibration with the paper's
            thresholds or a measured velocity; the message names the setting.
    """

    k: float | None = None
    L: float | np.ndarray | None = None
    alpha: float = 0.1
    noise_bound: float | np.ndarray | None = None
    velocity: str | None = None
    dt: float | None = None
    sample_torque_bound: float | None = None
    q_resolution: float | np.ndarray = 0.0
    torque_timing: str = "after"
    bounds: Any = None
    thresholds: str = "cascade"
    max_gap: float | None = None
    kernel: str = "auto"
    calibration: Any = None
    friction: Any = None
    friction_velocity: str = "estimated"
    monitored: int | None = None
    absurd_torque: float | np.ndarray | None = None
    max_delay: float | None = DEFAULT_MAX_DELAY

    def __post_init__(self) -> None:
        _one_of(self.velocity, "velocity", VELOCITY_MODES, "None or 'measured'")
        _one_of(self.torque_timing, "torque_timing", TORQUE_TIMINGS, "'after' or 'before'")
        _one_of(self.thresholds, "thresholds", THRESHOLD_KINDS, f"one of {', '.join(THRESHOLD_KINDS)}")
        _one_of(self.kernel, "kernel", KERNELS, f"one of {', '.join(KERNELS)}")
        _one_of(self.friction_velocity, "friction_velocity", FRICTION_VELOCITIES, "'estimated' or 'measured'")
        if self.k is not None:
            positive(self.k, "k")
        elif self.L is not None:
            raise InputError("`L` given without `k`: give both, `k` alone (L = k), or neither (designed)")
        if self.L is not None:
            _per_joint(self.L, "L", strict=True)
        positive(self.alpha, "alpha")
        if self.noise_bound is not None:
            _per_joint(self.noise_bound, "noise_bound")
        for name in ("dt", "max_gap"):
            if getattr(self, name) is not None:
                positive(getattr(self, name), name)
        if self.sample_torque_bound is not None:
            nonnegative(self.sample_torque_bound, "sample_torque_bound")
        _per_joint(self.q_resolution, "q_resolution")
        if self.absurd_torque is not None:
            _per_joint(self.absurd_torque, "absurd_torque", strict=True, inf=True)
        if self.monitored is not None:
            integer(self.monitored, "monitored", 1)
            if self.thresholds != "cascade":
                raise InputError(
                    "`monitored`: monitoring the leading joints only needs the cascade thresholds (the "
                    "paper's norm bound covers every joint at once)"
                )
        if self.k is not None and self.max_delay is not None and self.max_delay is not DEFAULT_MAX_DELAY:
            raise InputError("`max_delay` is a target of the designed gains: give it without `k`")
        if self.calibration is not None and (self.velocity is not None or self.thresholds != "cascade"):
            raise InputError("a calibration works with the cascade thresholds and velocity=None")

    @classmethod
    def from_options(
        cls, options: Mapping[str, Any], base: DetectorSettings | None = None
    ) -> DetectorSettings:
        """Settings from keyword options (over `base` when given); an unknown name is an `InputError`.

        The error names the option and, for an old name (`sample_period`), the new one.
        """
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = [name for name in options if name not in fields]
        if unknown:
            name = unknown[0]
            if name in RENAMED:
                raise InputError(f"`{name}` is now `{RENAMED[name]}` (docs/NAMING.md)")
            close = difflib.get_close_matches(name, sorted(fields), n=1)
            hint = f" (did you mean `{close[0]}`?)" if close else ""
            raise InputError(
                f"`{name}` is not a Detector setting{hint}; the settings are {', '.join(sorted(fields))}"
            )
        if base is None:
            return cls(**options)
        if not isinstance(base, DetectorSettings):
            raise InputError(f"`settings` must be a DetectorSettings, got {type(base).__name__}")
        return dataclasses.replace(base, **options) if options else base
