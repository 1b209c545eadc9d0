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
4. A delay target `max_delay` (default `DEFAULT_MAX_DELAY` = 50 ms): k is at least
   `1.68 / max_delay`: faster, at the price of a larger minimum detectable step where
   the noise rule gave a smaller k (a small declared noise makes rule 2 slow: the Panda
   at c_n = 1e-3 N m and 1 kHz gets k = 2.05 1/s, 0.82 s; Baxter with gear ratios
   100/10 gets k = 1.1 1/s). `Design.traded` says what the target cost (the minimum
   detectable step with and without it). `max_delay=None` turns the target off. The
   default target beyond the sampling limit (slow logs) gives the sampling limit and
   says so; a target given explicitly beyond it is a `GainError`.

`calibrated_gain` is the rule for thresholds learned from data (`jtfdi.calibrate`),
where the sensitivity is set by the noise the residual actually carries, not by a
bound: see its docstring.

With the paper's thresholds (eq. 40) the same rule applies, and k is raised to
the smallest value that satisfies the region condition of eq. (21) if it has to be.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..._checks import describe_bound, per_joint, positive
from ...exceptions import GainError, InputError
from ...model.robot import Robot
from .thresholds import CascadeConstants, ThresholdConstants, constants_for_period

#: `k dt` at most this: the observer's time constant spans at least 10 samples.
MAX_K_DT = 0.1
#: Slowest designed gain [1/s].
MIN_K = 1.0
#: Default share of the noise bound the discretisation bound may take.
TOLERANCE = 0.25
#: Time for eq. (23) with a double pole at -k to reach half its final value, times k.
HALF_RISE = 1.6783469900166608
#: Default delay target of the designed gains [s]: a step of twice the printed minimum
#: detectable step is detected within it (rule 4).
DEFAULT_MAX_DELAY = 0.05


@dataclass(frozen=True)
class Design:
    """Observer gains designed for one robot, sample period and noise bound, and why.

    Attributes:
        k: observer gain [1/s].
        L: (n,) observer gains L_i [1/s].
        constants: the thresholds' constants with these gains.
        dt: the sample period designed for [s].
        noise_bound: c_n [N m], one for all joints or (n,) per joint.
        limit: which rule set k: "noise" (c_d <= tolerance c_n), "sampling" (k dt <= 0.1),
            "slowest" (k >= 1 1/s), "friction" (twice the feedback of a friction model at the
            estimated velocity), "delay" (the delay target `max_delay`) or "region" (the
            paper's eq. (21) needed more).
        delay: time for a step of twice `min_detectable` to be detected once settled,
            1.68 / k for L = k [s].
        rule: the rule, in words.
        k_without_target: the gain rules 1-3 give without the delay target [1/s].
        traded: what the delay target cost, in words: the minimum detectable step with and
            without it (empty when the target did not change k).
    """

    k: float
    L: np.ndarray
    constants: CascadeConstants | ThresholdConstants
    dt: float
    noise_bound: float | np.ndarray
    limit: str
    delay: float
    rule: str
    k_without_target: float = math.nan
    traded: str = ""

    def table(self, joint_names: tuple[str, ...]) -> str:
        """A text table: per joint the gains, J, the settled threshold and the minimum detectable step."""
        c = self.constants
        lines = [
            f"designed gains: k = {self.k:.4g} 1/s, L = {self.L[0]:.4g} 1/s (limit: {self.limit}); "
            f"sample period {self.dt:g} s, noise bound {describe_bound(self.noise_bound, 'N m')}, "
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
        if self.traded:
            lines.append(f"  traded: {self.traded}")
        return "\n".join(lines)


def design(
    robot: Robot,
    dt: float,
    *,
    noise_bound: float | np.ndarray,
    q_resolution: float | np.ndarray = 0.0,
    alpha: float = 0.1,
    thresholds: str = "cascade",
    tolerance: float = TOLERANCE,
    bounds: Any = None,
    friction_lipschitz: np.ndarray | None = None,
    max_delay: float | None = DEFAULT_MAX_DELAY,
) -> Design:
    """Design the observer gains of a robot for a sample period and a noise bound (module rule).

    Args:
        robot: the robot.
        dt: the sample period of the data [s].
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
        max_delay: delay target [s]: k is at least `1.68 / max_delay` (rule 4); default
            `DEFAULT_MAX_DELAY` (50 ms); None: no target.

    Returns:
        The design.

    Raises:
        InputError: bad arguments.
        GainError: paper thresholds and no k up to the sampling limit meets eq. (21); a
            delay target given explicitly (not the default) or a friction feedback that
            needs k beyond the sampling limit.
    """
    dt = positive(dt, "dt")
    cn = per_joint(noise_bound, robot.n, "noise_bound")
    alpha = positive(alpha, "alpha")
    tol = positive(tolerance, "tolerance")
    if thresholds not in ("cascade", "paper"):
        raise InputError(f"`thresholds` must be 'cascade' or 'paper', got {thresholds!r}")
    bounds = robot.bounds() if bounds is None else bounds
    n = robot.n
    k_sampling = MAX_K_DT / dt
    k, limit, rule = _gain_rules_1_to_3(robot, bounds, cn, alpha, dt, tol, k_sampling, friction_lipschitz)
    k_free = k
    if max_delay is not None:
        k, limit, delay_rule = _delay_target(k, limit, max_delay, k_sampling)
        rule += delay_rule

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

    c, k, limit = _meeting_the_region(constants, k, limit, k_sampling)
    traded = _traded(constants, c, k, k_free) if limit in ("delay", "sampling") and k != k_free else ""
    return Design(
        k=float(k),
        L=np.full(n, float(k)),
        constants=c,
        dt=dt,
        noise_bound=cn,
        limit=limit,
        delay=HALF_RISE / k,
        rule=rule,
        k_without_target=float(k_free),
        traded=traded,
    )


def _gain_rules_1_to_3(
    robot: Robot,
    bounds: Any,
    cn: float | np.ndarray,
    alpha: float,
    dt: float,
    tol: float,
    k_sampling: float,
    friction_lipschitz: np.ndarray | None,
) -> tuple[float, str, str]:
    """`(k, limit, rule)` of rules 1-3 (noise, sampling, slowest) and the friction feedback."""
    n = robot.n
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
    return k, limit, rule


def _delay_target(k: float, limit: str, max_delay: float, k_sampling: float) -> tuple[float, str, str]:
    """`(k, limit, rule added)` of rule 4: k at least `HALF_RISE / max_delay`, within the sampling limit.

    The default target beyond the sampling limit is capped there (and said in the rule); a
    target given explicitly beyond it is a `GainError`.
    """
    target = positive(max_delay, "max_delay")
    k_delay = HALF_RISE / target
    capped = ""
    if k_delay > k_sampling * (1.0 + 1e-12) and max_delay is DEFAULT_MAX_DELAY:
        capped = (
            f"the default delay target {target:g} s needs k = {k_delay:.4g} 1/s, beyond the sampling "
            f"limit {k_sampling:.4g} 1/s: k at that limit, delay {HALF_RISE / k_sampling:.3g} s"
        )
        k_delay = k_sampling
    elif k_delay > k_sampling * (1.0 + 1e-12):
        raise GainError(
            f"a delay of {target:g} s needs k >= {k_delay:.4g} 1/s, beyond the sampling limit "
            f"{k_sampling:.4g} 1/s (k dt <= {MAX_K_DT:g}): the fastest delay at this rate is "
            f"{HALF_RISE / k_sampling:.3g} s"
        )
    rule = f"; at least {HALF_RISE:.3g} / max_delay = {k_delay:.4g} 1/s (delay target {target:g} s)"
    if k < k_delay:
        k, limit = min(k_delay, k_sampling), ("sampling" if capped else "delay")
    if capped:
        rule += f" ({capped})"
    return k, limit, rule


def _meeting_the_region(
    constants: Any, k: float, limit: str, k_sampling: float
) -> tuple[CascadeConstants | ThresholdConstants, float, str]:
    """`(constants, k, limit)` at k, or at the smallest k meeting the paper's region condition.

    When eq. (21) fails at k: the smallest k of a fine grid up to ten times the sampling
    limit that meets it (limit "region").

    Raises:
        GainError: no k of the grid meets it.
    """
    try:
        return constants(k), k, limit
    except GainError:
        for k_try in np.geomspace(k, max(k_sampling, k) * 10, 200)[1:].tolist():
            try:
                return constants(k_try), k_try, "region"
            except GainError:
                continue
        raise


def _traded(constants: Any, c: CascadeConstants | ThresholdConstants, k: float, k_free: float) -> str:
    """What the delay target cost, in words: the minimum detectable step at k and at `k_free`."""
    free = constants(k_free).min_detectable
    worst = int(np.argmax(c.min_detectable / np.maximum(free, 1e-300)))
    return (
        f"the delay target raised k from {k_free:.4g} to {k:.4g} 1/s (delay {HALF_RISE / k_free:.3g} s "
        f"-> {HALF_RISE / k:.3g} s); the minimum detectable step grew from {_range(free)} to "
        f"{_range(c.min_detectable)} N m (at most x{c.min_detectable[worst] / free[worst]:.3g}, "
        f"joint {worst}); max_delay=None keeps the slower, more sensitive gains"
    )


def _range(x: np.ndarray) -> str:
    lo, hi = float(np.min(x)), float(np.max(x))
    return f"{lo:.3g}" if lo == hi else f"{lo:.3g}..{hi:.3g}"


@dataclass(frozen=True)
class GainChoice:
    """The gain of the calibrated mode (`calibrated_gain`): the trade-off sensitivity against delay.

    Attributes:
        k: observer gain, L = k [1/s].
        limit: what set k: "delay" (the slowest gain that meets the delay target),
            "sampling" (k dt <= 0.1 caps a target the rate cannot meet) or "slowest"
            (no target: k = 1 1/s).
        delay: 1.68 / k, the delay of a step of twice the minimum detectable [s].
        k_quantisation: the fastest gain at which the encoder's part of the residual stays
            within `tolerance` of the noise's on every joint [1/s] (inf without encoder).
        noise_part: (n,) the white torque noise's part of the predicted minimum detectable
            step at k [N m].
        quantisation_part: (n,) the encoder's part [N m].
        min_detectable: (n,) the predicted calibrated minimum detectable step from these
            two parts, `sqrt(noise_part^2 + quantisation_part^2)` [N m].
        rule: the rule and the numbers, in words.
    """

    k: float
    limit: str
    delay: float
    k_quantisation: float
    noise_part: np.ndarray
    quantisation_part: np.ndarray
    min_detectable: np.ndarray
    rule: str


def calibrated_gain(
    robot: Robot,
    dt: float,
    *,
    noise_bound: float | np.ndarray,
    q_resolution: float | np.ndarray = 0.0,
    max_delay: float | None = DEFAULT_MAX_DELAY,
    tolerance: float = TOLERANCE,
    margin: float = 4.0,
) -> GainChoice:
    """The observer gain for thresholds learned from data (`jtfdi.calibrate`), per noise and encoder.

    A learned threshold is a multiple `margin` of the spread of `q_tilde` in fault-free
    data, and a step `f` on joint i moves `q_tilde_i` by `f / (J_i k L_i)` once settled, so
    the minimum detectable step is `J_i k^2 margin std(q_tilde_i)` (L = k). With white torque
    noise of standard deviation `sigma_i = noise_bound_i / 3` (the bound read as 3 sigma)
    and encoder steps `r_i` (uniform error, `r_i / sqrt(12)`), eq. (23)'s double pole gives

        std(q_tilde_i)^2 = sigma_i^2 dt / (4 J_i^2 k^3) + r_i^2 / 12,

    (the impulse response `t e^{-k t}` has energy `1 / (4 k^3)`), i.e. a noise part
    `margin sigma_i sqrt(k dt / 4)` growing as `sqrt(k)` and an encoder part
    `margin J_i k^2 r_i / sqrt(12)` growing as `k^2`, while the delay falls as `1.68 / k`.
    Both parts grow with k, so the rule is: the slowest k that meets the delay target
    (`max_delay`), within the sampling limit. The encoder's part stays within
    `tolerance` of the noise's up to `k_quantisation = (3 tolerance^2 sigma_i^2 dt /
    (J_i^2 r_i^2))^(1/3)` (the smallest over joints); a delay target that needs more
    is met, and `rule` says how much the encoder then costs. Unmodelled torque that
    varies slowly (friction left over, model error) passes at its own size whatever k,
    so it is not part of the choice.

    Args:
        robot: the robot (its J).
        dt: sample period [s].
        noise_bound: bound of the white rotor-side torque noise [N m], scalar or (n,).
        q_resolution: encoder step [rad], scalar or (n,); 0: none.
        max_delay: delay target [s]; None: no target (k = 1 1/s, the most sensitive).
        tolerance: share of the noise part the encoder part may take.
        margin: the learned threshold over the residual's standard deviation [-] (only
            scales `min_detectable`).

    Returns:
        The gain and its trade-off.

    Raises:
        InputError: bad arguments.
    """
    dt = positive(dt, "dt")
    n = robot.n
    cn = np.broadcast_to(np.asarray(per_joint(noise_bound, n, "noise_bound"), dtype=float), (n,))
    res = np.broadcast_to(np.asarray(q_resolution, dtype=float), (n,))
    if not np.all(np.isfinite(res) & (res >= 0)):
        raise InputError(f"`q_resolution` must be finite and >= 0, scalar or ({n},), got {q_resolution!r}")
    tol = positive(tolerance, "tolerance")
    m = positive(margin, "margin")
    J = np.asarray(robot.J, dtype=float)
    sigma = cn / 3.0
    k_sampling = MAX_K_DT / dt
    with np.errstate(divide="ignore"):
        kq = np.where(
            res > 0, np.cbrt(3.0 * tol**2 * sigma**2 * dt / (J**2 * np.maximum(res, 1e-300) ** 2)), np.inf
        )
    k_quant = float(np.min(kq))
    if max_delay is None:
        k, limit = MIN_K, "slowest"
        rule = f"no delay target: k = {MIN_K:g} 1/s, the most sensitive"
    else:
        target = positive(max_delay, "max_delay")
        k, limit = max(HALF_RISE / target, MIN_K), "delay"
        rule = f"the slowest k meeting the delay target {target:g} s: k = {HALF_RISE:.3g} / {target:g}"
        if k > k_sampling:
            k, limit = k_sampling, "sampling"
            rule += (
                f", capped at the sampling limit {k_sampling:.4g} 1/s (delay {HALF_RISE / k_sampling:.3g} s)"
            )
    noise_part = m * sigma * math.sqrt(k * dt / 4.0)
    quant_part = m * J * k**2 * res / math.sqrt(12.0)
    md = np.sqrt(noise_part**2 + quant_part**2)
    if k > k_quant:
        worst = int(np.argmax(quant_part / np.maximum(noise_part, 1e-300)))
        rule += (
            f"; the encoder dominates above k = {k_quant:.4g} 1/s: at k = {k:.4g} its part is "
            f"{quant_part[worst]:.3g} N m against the noise's {noise_part[worst]:.3g} N m on joint {worst} "
            f"(a slower target, max_delay = {HALF_RISE / max(k_quant, MIN_K):.3g} s, keeps it within {tol:g})"
        )
    else:
        rule += f"; the encoder stays within {tol:g} of the noise up to k = {k_quant:.4g} 1/s"
    return GainChoice(
        k=float(k),
        limit=limit,
        delay=HALF_RISE / k,
        k_quantisation=k_quant,
        noise_part=noise_part,
        quantisation_part=quant_part,
        min_detectable=md,
        rule=rule,
    )
