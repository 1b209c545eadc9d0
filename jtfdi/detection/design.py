"""Gain design: observer gains k, L for a robot, a sample period and a noise bound, by a written rule.

The rule (for the cascade thresholds, the default):

1. `L_i = k` for every joint: eq. (23) then has a double pole at `-k`, the fastest
   response for a given bandwidth without overshoot.
2. The guaranteed minimum detectable step is `2 J_i k L_i Q_i(inf)`
   (`CascadeConstants.min_detectable`), about `2 (c_n + c_d,i(k))` times the
   leaks of the joints before i: it does not fall with k, while the
   discretisation bound `c_d,i = J_i T_max alpha (k + L_i) dt` grows with it, and the
   detection delay of a step falls as `1.68 / k`. So k is the largest value that
   keeps `c_d,i <= tolerance * c_n` on every joint (the sampled observer costs at
   most `tolerance` of the sensitivity the noise leaves),
3. within `k dt <= 0.1` (the observer's time constant spans at least ten samples)
   and `k >= 1 1/s` (a delay under 1.7 s). With `c_n = 0` the sampling limit decides.
4. With a delay target `max_delay`, k is at least `1.68 / max_delay`: faster, at the
   price of a larger minimum detectable step where the noise rule gave a smaller k
   (a small declared noise makes rule 2 slow: the Panda at c_n = 1e-3 N m and 1 kHz
   gets k = 2.05 1/s, 0.82 s). A target beyond the sampling limit is a `GainError`.

With the paper's thresholds (eq. 40) the same rule applies, and k is raised to
the smallest value that satisfies the region condition of eq. (21) if it has to be.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._checks import describe_bound, per_joint, positive
from ..exceptions import GainError, InputError
from ..model.robot import Robot
from .thresholds import CascadeConstants, ThresholdConstants, constants_for_period

#: `k dt` at most this: the observer's time constant spans at least 10 samples.
MAX_K_DT = 0.1
#: Slowest designed gain [1/s].
MIN_K = 1.0
#: Default share of the noise bound the discretisation bound may take.
TOLERANCE = 0.25
#: Time for eq. (23) with a double pole at -k to reach half its final value, times k.
HALF_RISE = 1.6783469900166608


@dataclass(frozen=True)
class Design:
    """Observer gains designed for one robot, sample period and noise bound, and why.

    Attributes:
        k: observer gain [1/s].
        L: (n,) observer gains L_i [1/s].
        constants: the thresholds' constants with these gains.
        sample_period: the sample period designed for [s].
        noise_bound: c_n [N m], one for all joints or (n,) per joint.
        limit: which rule set k: "noise" (c_d <= tolerance c_n), "sampling" (k dt <= 0.1),
            "slowest" (k >= 1 1/s), "friction" (twice the feedback of a friction model at the
            estimated velocity), "delay" (the delay target `max_delay`) or "region" (the
            paper's eq. (21) needed more).
        delay: time for a step of twice `min_detectable` to be detected once settled,
            1.68 / k for L = k [s].
        rule: the rule, in words.
    """

    k: float
    L: np.ndarray
    constants: CascadeConstants | ThresholdConstants
    sample_period: float
    noise_bound: float | np.ndarray
    limit: str
    delay: float
    rule: str

    def table(self, joint_names: tuple[str, ...]) -> str:
        """A text table: per joint the gains, J, the settled threshold and the minimum detectable step."""
        c = self.constants
        lines = [
            f"designed gains: k = {self.k:.4g} 1/s, L = {self.L[0]:.4g} 1/s (limit: {self.limit}); "
            f"sample period {self.sample_period:g} s, noise bound {describe_bound(self.noise_bound, 'N m')}, "
            f"delay at 2x min_detectable {self.delay:.3g} s",
            f"  {'#':>2} {'joint':<22} {'L [1/s]':>8} {'J [kg m^2]':>11} {'threshold [rad]':>16} "
            f"{'min_detectable [N m]':>21}",
        ]
        for i, name in enumerate(joint_names):
            lines.append(
                f"  {i:>2} {name:<22} {self.L[i]:>8.4g} {c.J[i]:>11.4g} {c.settled[i]:>16.4g} "
                f"{c.min_detectable[i]:>21.4g}"
            )
        lines.append(f"  rule: {self.rule}")
        return "\n".join(lines)


def design(
    robot: Robot,
    sample_period: float,
    *,
    noise_bound: float | np.ndarray,
    q_resolution: float | np.ndarray = 0.0,
    alpha: float = 0.1,
    thresholds: str = "cascade",
    tolerance: float = TOLERANCE,
    bounds: Any = None,
    friction_lipschitz: np.ndarray | None = None,
    max_delay: float | None = None,
) -> Design:
    """Design the observer gains of a robot for a sample period and a noise bound (module rule).

    Args:
        robot: the robot.
        sample_period: the sample period of the data [s].
        noise_bound: c_n, bound of every unmodelled rotor-side torque [N m]: one for all
            joints, or (n,) per joint (cascade thresholds).
        q_resolution: encoder resolution, scalar or (n,) [rad].
        alpha: joint velocity bound of the fault-free motion [rad/s].
        thresholds: "cascade" (per-joint, the default) or "paper" (eq. 40).
        tolerance: share of c_n the discretisation bound may take (> 0).
        bounds: workspace bounds (default `robot.bounds()`).
        friction_lipschitz: (n,) Lipschitz constants of a friction model evaluated at the
            estimated velocity [N m s/rad]: k is then at least twice the largest feedback
            `Lip_i / J_i` (`CascadeConstants.friction_gain`), so each row keeps half its rate.
        max_delay: delay target [s]: k is at least `1.68 / max_delay` (rule 4); None: none.

    Returns:
        The design.

    Raises:
        InputError: bad arguments.
        GainError: paper thresholds and no k up to the sampling limit meets eq. (21); a
            delay target or a friction feedback that needs k beyond the sampling limit.
    """
    dt = positive(sample_period, "sample_period")
    cn = per_joint(noise_bound, robot.n, "noise_bound")
    alpha = positive(alpha, "alpha")
    tol = positive(tolerance, "tolerance")
    if thresholds not in ("cascade", "paper"):
        raise InputError(f"`thresholds` must be 'cascade' or 'paper', got {thresholds!r}")
    bounds = robot.bounds() if bounds is None else bounds
    n = robot.n
    k_sampling = MAX_K_DT / dt
    # c_d,i = J_i T_max alpha (k + L_i) dt with L_i = k, at most tol c_n,i on every joint.
    per_k = 2.0 * np.asarray(robot.J, dtype=float) * bounds.T_max * alpha * dt
    cn_i = np.broadcast_to(np.asarray(cn, dtype=float), (n,))
    k_noise = float(np.min(np.where(cn_i > 0, tol * cn_i / per_k, math.inf)))
    k, limit = (k_sampling, "sampling") if k_sampling <= k_noise else (k_noise, "noise")
    if k < MIN_K:
        k, limit = MIN_K, "slowest"
    if friction_lipschitz is not None:
        k_friction = 2.0 * float(np.max(np.asarray(friction_lipschitz, dtype=float) / robot.J))
        if k < k_friction:
            if k_friction > k_sampling:
                raise GainError(
                    f"friction at the estimated velocity needs k >= {k_friction:.4g} 1/s (twice its feedback "
                    f"Lip/J), beyond the sampling limit {k_sampling:.4g} 1/s: evaluate it at the measured "
                    "velocity (friction_velocity='measured') or widen its smoothing"
                )
            k, limit = k_friction, "friction"
    rule = (
        f"L = k; k the largest value with c_d,i <= {tol:g} c_n on every joint (k = {k_noise:.4g}), "
        f"k dt <= {MAX_K_DT:g} (k = {k_sampling:.4g}) and k >= {MIN_K:g} 1/s"
    )
    if max_delay is not None:
        target = positive(max_delay, "max_delay")
        k_delay = HALF_RISE / target
        if k_delay > k_sampling * (1.0 + 1e-12):
            raise GainError(
                f"a delay of {target:g} s needs k >= {k_delay:.4g} 1/s, beyond the sampling limit "
                f"{k_sampling:.4g} 1/s (k dt <= {MAX_K_DT:g}): the fastest delay at this rate is "
                f"{HALF_RISE / k_sampling:.3g} s"
            )
        rule += f"; at least {HALF_RISE:.3g} / max_delay = {k_delay:.4g} 1/s (delay target {target:g} s)"
        if k < k_delay:
            k, limit = min(k_delay, k_sampling), "delay"

    def constants(k_: float) -> CascadeConstants | ThresholdConstants:
        lip = friction_lipschitz if thresholds == "cascade" else None
        return constants_for_period(
            bounds,
            robot.J,
            k=k_,
            L=np.full(n, k_),
            alpha=alpha,
            noise_bound=cn,
            dt=dt,
            q_resolution=q_resolution,
            method=thresholds,
            coupling=robot.coupling() if thresholds == "cascade" else None,
            gear_ratio=robot.gear_ratio,
            friction_lipschitz=lip,
        )

    try:
        c = constants(k)
    except GainError:
        # The paper's region condition: the smallest k on a fine grid up to the sampling limit.
        for k_try in np.geomspace(k, max(k_sampling, k) * 10, 200)[1:].tolist():
            try:
                c = constants(k_try)
            except GainError:
                continue
            k, limit = k_try, "region"
            break
        else:
            raise
    return Design(
        k=float(k),
        L=np.full(n, float(k)),
        constants=c,
        sample_period=dt,
        noise_bound=cn,
        limit=limit,
        delay=HALF_RISE / k,
        rule=rule,
    )
