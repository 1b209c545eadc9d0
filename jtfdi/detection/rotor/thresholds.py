"""Guaranteed thresholds of the residuals: eqs. (29), (32), (39), (40), corrected as in ERRATA section 4.

With `P = T^T J T`, `lam_lo <= eig(P) <= lam_hi`, `||T|| <= T_max`,
`||T^T J Td(q, y)|| <= c' ||y||`, the velocity bound `||qd|| <= alpha` and a
bound `c` on every unmodelled rotor-side torque (sensor noise `c_n` plus the
sampled observer's discretisation error `c_d`):

- `V = 1/2 s^T P s` decays as `Vd <= -beta ||s||^2 + s^T T^T n` while
  `||s|| <= (k lam_lo - beta)/c' - alpha` (eq. 21, corrected);
- `||s(t)|| <= rho s0 e^{-gamma t} + A (1 - e^{-gamma t})`, eq. (39), with
  `rho = sqrt(lam_hi/lam_lo)`, `s0 = ||s(0)|| <= 2 alpha`, `gamma = beta/lam_hi`,
  `A = c T_max lam_hi / (beta lam_lo)`;
- `|q_tilde_i(t)| <= l_i(t)`, eq. (40), integrating (39) through
  `q_tilde_i' = -L_i q_tilde_i + s_i` from `q_tilde(0) = 0`.

`beta` is the largest value for which the whole predicted trajectory of
`||s||` (at most `rho s0 + A`) stays inside the region of eq. (21):
`beta = k lam_lo - c' (alpha + rho s0 + A(beta))`, a quadratic in `beta`.
For the paper's wrist with `c_n = 1e-4` N m it gives the settled threshold
0.040 rad of ERRATA section 4.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Any

import numpy as np
from scipy.signal import lfilter

from ..._checks import positive
from ...exceptions import GainError, InputError
from ...model.bounds import Bounds


@dataclass(frozen=True)
class ThresholdConstants:
    """Constants of the thresholds of one detector (ERRATA section 4).

    Attributes:
        k: observer gain k [1/s].
        L: (n,) observer gains L_i [1/s].
        alpha: joint velocity bound ||qd|| <= alpha [rad/s].
        s0: bound of ||s(0)|| [rad/s] (2 alpha with the paper's choice of v(0)).
        noise_bound: c_n, bound of the torque-sensor noise norm [N m].
        sample_torque_bound: c_d, equivalent torque bound of the discretisation [N m].
        lam_lo: lower eigenvalue bound of T^T J T [kg m^2].
        lam_hi: upper eigenvalue bound of T^T J T [kg m^2].
        T_max: bound of ||T|| [-].
        c_prime: c' of ERRATA section 4 [kg m^2].
        beta: decay constant of V [N m s].
        gamma: decay rate of ||s||, beta / lam_hi [1/s].
        rho: sqrt(lam_hi / lam_lo) [-].
        A: settled bound of ||s|| from the torque bound c = c_n + c_d [rad/s].
        J: (n,) joint-side rotor inertias [kg m^2].
        q_resolution: (n,) encoder resolution of the measured angles [rad] (0: exact).
        q_gain: (n,) peak gain from an angle error to q_tilde, the L1 norm of the impulse
            response of s^2 / ((s + k)(s + L_i)) [-].
    """

    k: float
    L: np.ndarray
    alpha: float
    s0: float
    noise_bound: float
    sample_torque_bound: float
    lam_lo: float
    lam_hi: float
    T_max: float
    c_prime: float
    beta: float
    gamma: float
    rho: float
    A: float
    J: np.ndarray
    q_resolution: np.ndarray
    q_gain: np.ndarray
    dt: float | None = None

    kind = "paper"

    @property
    def complete(self) -> bool:
        """Whether c_d is known (the sample period was, or c_d was given)."""
        return self.dt is not None or self.sample_torque_bound > 0

    @property
    def quantisation_term(self) -> np.ndarray:
        """(n,) part of the threshold from encoder quantisation, q_gain q_resolution / 2 [rad]."""
        return 0.5 * self.q_gain * self.q_resolution

    @property
    def torque_bound(self) -> float:
        """C = c_n + c_d, the bound on every unmodelled rotor-side torque [N m]."""
        return self.noise_bound + self.sample_torque_bound

    @property
    def settled(self) -> np.ndarray:
        """(n,) limit of l_i(t) for t -> inf, A / L_i plus the quantisation term [rad]."""
        return self.A / self.L + self.quantisation_term

    @property
    def amplitude_error(self) -> np.ndarray:
        """(n,) bound of the error of the amplitude estimate J_i k L_i q_tilde_i once settled [N m].

        For the lowest-index faulty joint, row i of the error dynamics is eq. (23)
        driven by `((J T)^-1 (f + n))_i`; `||(J T)^-1|| = ||P^-1 T^T|| <= T_max / lam_lo`
        bounds the torque-bound part: `J_i T_max c / lam_lo`.
        """
        return self.J * self.T_max * self.torque_bound / self.lam_lo

    @property
    def min_detectable(self) -> np.ndarray:
        """(n,) smallest step fault guaranteed to be detected and isolated once settled [N m].

        The settled residual of the lowest-index faulty joint is `f/(J_i k L_i)`
        give or take `amplitude_error / (J_i k L_i)` and the quantisation term; it
        must exceed the settled threshold `A/L_i` plus that term:
        `f > J_i k A + 2 J_i k L_i quantisation_term_i + amplitude_error_i`.
        """
        return self.J * self.k * (self.A + 2.0 * self.L * self.quantisation_term) + self.amplitude_error

    @property
    def region(self) -> float:
        """Radius of the region of eq. (21) in which V decays at rate beta [rad/s]."""
        if self.c_prime == 0.0:
            return math.inf
        return (self.k * self.lam_lo - self.beta) / self.c_prime - self.alpha

    @cached_property
    def schedule(self) -> ThresholdSchedule:
        """The thresholds of these constants as a function of time, precomputed (see `ThresholdSchedule`)."""
        return ThresholdSchedule(self)

    def residual_threshold(self, tau: np.ndarray | float) -> np.ndarray:
        """l_i(t), eq. (40) (corrected): the bound of |q_tilde_i| a time `tau` after reset.

        Args:
            tau: time since the reset, scalar or (T,) [s] (>= 0).

        Returns:
            (n,) or (T, n) thresholds [rad].
        """
        return self.schedule.residual(tau)

    def velocity_threshold(self, tau: np.ndarray | float) -> np.ndarray:
        """Bound of ||s||, eqs. (29) and (39), for a detector with measured velocity.

        Args:
            tau: time since the reset, scalar or (T,) [s].

        Returns:
            Scalar or (T,) bound [rad/s], the same for every joint.
        """
        return self.schedule.velocity(tau)


class ThresholdSchedule:
    """Eq. (40) and eq. (39) of one `ThresholdConstants` as functions of the time since the reset.

    Eq. (40) is rewritten as `l_i(t) = c1_i K_i(t) + c2_i (1 - e^{-L_i t}) + q_i` with
    `K_i(t) = (e^{-gamma t} - e^{-L_i t}) / (L_i - gamma)` (its limit `t e^{-gamma t}`
    at `L_i = gamma`), `c1 = rho s0 - A`, `c2 = A / L` and `q` the quantisation
    term. When every joint has the same `L_i` and `q_i` (the usual case) one
    float serves all joints: `uniform` is True and `residual_scalar` is the
    per-sample fast path of the streaming detector.

    Args:
        constants: the constants.

    Attributes:
        uniform: one threshold serves every joint.
    """

    def __init__(self, constants: ThresholdConstants) -> None:
        c = constants
        self._c = c
        L, g = c.L, c.gamma
        diff = L - g
        self._close = np.abs(diff) < 1e-9 * np.maximum(L, 1.0)
        self._inv_diff = 1.0 / np.where(self._close, 1.0, diff)
        self._c1 = c.rho * c.s0 - c.A
        self._c2 = c.A / L
        self._q = c.quantisation_term
        self.uniform = bool(np.all(L[0] == L) and np.all(self._q == self._q[0]) and not self._close[0])
        self._L0 = float(L[0])
        self._g = float(g)
        self._c1_0 = float(self._c1 * self._inv_diff[0])
        self._c2_0 = float(self._c2[0])
        self._q0 = float(self._q[0])

    def residual_scalar(self, tau: float) -> float:
        """l(tau) of every joint when `uniform` [rad] (the streaming fast path)."""
        eL = math.exp(-self._L0 * tau)
        return self._c1_0 * (math.exp(-self._g * tau) - eL) + self._c2_0 * (1.0 - eL) + self._q0

    def residual(self, tau: np.ndarray | float) -> np.ndarray:
        """(n,) or (T, n) thresholds l_i(tau), eq. (40) [rad]."""
        t = np.asarray(tau, dtype=float)[..., None]
        eg, eL = np.exp(-self._g * t), np.exp(-self._c.L * t)
        kernel = np.where(self._close, t * eg, (eg - eL) * self._inv_diff)
        return self._c1 * kernel + self._c2 * (1.0 - eL) + self._q

    def velocity(self, tau: np.ndarray | float) -> np.ndarray:
        """Scalar or (T,) bound of ||s||, eqs. (29) and (39) [rad/s]."""
        c = self._c
        eg = np.exp(-self._g * np.asarray(tau, dtype=float))
        return c.rho * c.s0 * eg + c.A * (1.0 - eg)

    def __call__(self, tau: np.ndarray, *, measured: bool = False) -> np.ndarray:
        """(T, n) thresholds at times `tau` (T,) after the reset, of q_tilde (eq. 40) or of s (eq. 39)."""
        tau = np.asarray(tau, dtype=float)
        if measured:
            return np.repeat(np.asarray(self.velocity(tau))[:, None], self._c.L.size, axis=1)
        return self.residual(tau)


def threshold_constants(
    bounds: Bounds,
    J: np.ndarray,
    *,
    k: float,
    L: np.ndarray,
    alpha: float,
    noise_bound: float,
    sample_torque_bound: float,
    s0: float | None = None,
    q_resolution: np.ndarray | float = 0.0,
) -> ThresholdConstants:
    """The constants of eqs. (29)-(40) for given gains and bounds.

    Args:
        bounds: workspace bounds (`Robot.bounds()`).
        J: (n,) joint-side rotor inertias [kg m^2].
        k: observer gain [1/s].
        L: (n,) observer gains [1/s].
        alpha: joint velocity bound [rad/s].
        noise_bound: c_n [N m].
        sample_torque_bound: c_d [N m].
        s0: bound of ||s(0)|| [rad/s] (default 2 alpha).
        q_resolution: encoder resolution, scalar or (n,) [rad] (0: exact angles).

    Returns:
        The constants.

    Raises:
        GainError: if no beta > 0 keeps the trajectory inside the region of eq. (21);
            the message gives the smallest `k` that works.
    """
    k = positive(k, "k")
    alpha = positive(alpha, "alpha")
    L = np.asarray(L, dtype=float)
    s0 = 2.0 * alpha if s0 is None else float(s0)
    lam_lo, lam_hi, T_max, cp = bounds.lam_lo, bounds.lam_hi, bounds.T_max, bounds.c_prime
    rho = math.sqrt(lam_hi / lam_lo)
    c = noise_bound + sample_torque_bound
    # beta^2 - B beta + C = 0 with B = k lam_lo - c'(alpha + rho s0), C = c' c T_max lam_hi / lam_lo.
    drift = cp * (alpha + rho * s0)
    B = k * lam_lo - drift
    C = cp * c * T_max * lam_hi / lam_lo
    disc = B * B - 4.0 * C
    if B <= 0.0 or disc < 0.0:
        k_min = (drift + 2.0 * math.sqrt(C)) / lam_lo
        raise GainError(
            f"gains too low: with k = {k:g} no beta > 0 satisfies eq. (21) for alpha = {alpha:g} rad/s "
            f"and torque bound {c:g} N m; raise `k` above {k_min:.4g} (or lower `alpha` or `noise_bound`)"
        )
    beta = 0.5 * (B + math.sqrt(disc))
    gamma = beta / lam_hi
    A = c * T_max * lam_hi / (beta * lam_lo)
    return ThresholdConstants(
        k=k,
        L=L,
        alpha=alpha,
        s0=s0,
        noise_bound=float(noise_bound),
        sample_torque_bound=float(sample_torque_bound),
        lam_lo=lam_lo,
        lam_hi=lam_hi,
        T_max=T_max,
        c_prime=cp,
        beta=beta,
        gamma=gamma,
        rho=rho,
        A=A,
        J=np.asarray(J, dtype=float),
        q_resolution=np.broadcast_to(np.asarray(q_resolution, dtype=float), L.shape).copy(),
        q_gain=np.array([quantisation_gain(k, float(Li)) for Li in L]),
    )


@lru_cache(maxsize=256)
def quantisation_gain(k: float, L: float) -> float:
    """Peak-to-peak gain from an error of the measured angle to q_tilde [-].

    The observer is linear in the measured `q` (through `k^2 q`, `(k + L) q` and
    `q_tilde = q - q_hat`): an angle error `d` reaches `q_tilde` through
    `s^2 / ((s + k)(s + L))`, whose impulse response is `delta(t) - h(t)` with
    `h = (L^2 e^{-L t} - k^2 e^{-k t}) / (L - k)` (`k (2 - k t) e^{-k t}` at k = L).
    Its L1 norm, `1 + int |h|`, bounds |q_tilde| per unit of `max |d|`. `h` changes
    sign once, at `t*`; with its antiderivative `H` (`H(0) = -1`, `H(inf) = 0`),
    `int |h| = |H(t*) + 1| + |H(t*)|`.

    Args:
        k: observer gain [1/s].
        L: observer gain of the joint [1/s].

    Returns:
        The gain (between 2 and 3).
    """
    if abs(L - k) < 1e-9 * max(L, k):
        H = math.exp(-2.0)  # t* = 2/k, H = (k t - 1) e^{-k t}
    else:
        ts = 2.0 * math.log(L / k) / (L - k)
        H = (k * math.exp(-k * ts) - L * math.exp(-L * ts)) / (L - k)
    return 1.0 + abs(H + 1.0) + abs(H)


def sample_torque_bound(
    J: np.ndarray, T_max: float, alpha: float, k: float, L: np.ndarray, dt: float
) -> float:
    """Equivalent rotor torque bound `c_d` of the discretisation error for a sample period `dt` [N m].

    Over one sample the observer's velocity estimate moves at the rate of its
    fastest pole, `k + max(L)`; at the velocity bound `alpha` the held and
    interpolated inputs then differ from the true ones by at most about
    `alpha (k + max L) dt` in velocity per unit time, an equivalent torque of
    `max(J) T_max alpha (k + max L) dt`. This is an engineering bound (it
    assumes motion slower than the observer), checked in the tests to exceed
    the discretisation error actually seen by more than an order of magnitude.

    Args:
        J: (n,) joint-side rotor inertias [kg m^2].
        T_max: bound of ||T|| [-].
        alpha: velocity bound [rad/s].
        k: observer gain [1/s].
        L: (n,) gains [1/s].
        dt: sample period [s].

    Returns:
        c_d [N m].
    """
    return float(np.max(J) * T_max * alpha * (k + np.max(L)) * dt)


def constants_for_period(
    bounds: Bounds,
    J: np.ndarray,
    *,
    k: float,
    L: np.ndarray,
    alpha: float,
    noise_bound: float | np.ndarray,
    dt: float | None,
    c_d: float | np.ndarray | None = None,
    s0: float | np.ndarray | None = None,
    q_resolution: np.ndarray | float = 0.0,
    method: str = "paper",
    coupling: Any = None,
    gear_ratio: np.ndarray | None = None,
    friction_lipschitz: np.ndarray | None = None,
) -> ThresholdConstants | CascadeConstants:
    """The constants of the guaranteed thresholds, with `c_d` from the sample period `dt`.

    Args:
        bounds: workspace bounds.
        J: (n,) joint-side rotor inertias [kg m^2].
        k: observer gain [1/s].
        L: (n,) observer gains [1/s].
        alpha: joint velocity bound [rad/s].
        noise_bound: c_n [N m]; (n,) per joint with the cascade thresholds.
        dt: sample period [s]; None or 0: c_d = 0 (unknown yet).
        c_d: the discretisation bound [N m], overriding the one of `dt`.
        s0: bound of the initial composite error: ||s(0)|| (paper, default 2 alpha) or
            |s_i(0)| per joint (cascade, default alpha) [rad/s].
        q_resolution: encoder resolution, scalar or (n,) [rad].
        method: "paper" (eq. 40, `threshold_constants`) or "cascade" (`cascade_constants`).
        coupling: `Robot.coupling()` (cascade only).
        gear_ratio: (n,) gear ratios (cascade only).
        friction_lipschitz: (n,) Lipschitz constants of a friction model evaluated at the
            estimated velocity (cascade only; the paper's bound has no such term).

    Returns:
        The constants.

    Raises:
        GainError: paper thresholds and no beta > 0 exists; with a sample period, the
            message proposes the `k` that works with the c_d it brings (c_d grows with k).
    """
    if method == "cascade":
        if coupling is None or gear_ratio is None:
            raise InputError("cascade thresholds need `coupling` and `gear_ratio`")
        return cascade_constants(
            bounds,
            coupling,
            J,
            gear_ratio,
            k=k,
            L=L,
            alpha=alpha,
            noise_bound=noise_bound,
            dt=dt,
            c_d=c_d,
            s0=None if s0 is None else np.asarray(s0, dtype=float),
            q_resolution=q_resolution,
            friction_lipschitz=friction_lipschitz,
        )
    if method != "paper":
        raise InputError(f"`thresholds` must be 'cascade' or 'paper', got {method!r}")
    if np.ndim(noise_bound) != 0:
        raise InputError(
            "the paper's thresholds (eq. 40) take one noise bound for all joints: give a number, "
            "or use thresholds='cascade' for per-joint bounds"
        )
    if c_d is not None:
        cd = float(np.max(c_d))
    else:
        cd = sample_torque_bound(J, bounds.T_max, alpha, k, L, dt) if dt else 0.0
    options: dict[str, Any] = {
        "alpha": alpha,
        "noise_bound": noise_bound,
        "s0": None if s0 is None else float(np.max(s0)),
        "q_resolution": q_resolution,
    }
    try:
        c = threshold_constants(bounds, J, k=k, L=L, sample_torque_bound=cd, **options)
        object.__setattr__(c, "dt", float(dt) if dt else None)
        return c
    except GainError as err:
        if c_d is not None or not dt:
            raise
        k_ok = None
        for k_try in np.geomspace(k, 1e7 * k, 141)[1:].tolist():
            cd_try = sample_torque_bound(J, bounds.T_max, alpha, k_try, L, dt)
            try:
                threshold_constants(bounds, J, k=k_try, L=L, sample_torque_bound=cd_try, **options)
            except GainError:
                continue
            k_ok = k_try
            break
        hint = (
            f"raise `k` to about {k_ok:.4g} (c_d of the sample period grows with k)"
            if k_ok is not None
            else "no k up to 1e7 times the given one works: the rotor data span too wide a "
            f"range (sqrt(lam_hi/lam_lo) = {math.sqrt(bounds.lam_hi / bounds.lam_lo):.3g}) "
            "for the thresholds of ERRATA section 4"
        )
        raise GainError(
            f"gains too low for the sample period {dt:g} s: {hint}, or use the per-joint "
            "thresholds (thresholds='cascade'), which need no region condition"
        ) from err


# ------------------------------------------------------------------------------------------------
# The cascade bound: per-joint thresholds from the triangular structure of the error dynamics.
# ------------------------------------------------------------------------------------------------
#
# With p = T(q) s (s = qd - v, v the observer's velocity estimate), the plant (5) and the
# observer (10) give, exactly (tests/detection/test_cascade.py checks it against a simulation):
#
#     pd = -k p - Td(q, s) v + J^-1 (f + n)                                          (C1)
#
# since d/dt(T qd) = J^-1 (u + f) and d/dt(T v) = J^-1 u - Td(q, s) v + k T s for the observer's
# input u = tau_m - tau_J, with Td linear in its second argument. Row i of Td(q, s) v is
# (1/N_i) sum_{j<m<i} s_m v_j z_m . (z_i x z_j): it involves only the joints before i. Bounding
# |s_m| <= S_m, |v_j| <= |qd_j| + S_j and ||qd|| <= alpha, each row obeys the comparison system
#
#     P_i' = -k P_i + g_i(S) + c_i / J_i,     g_i(S) = (1/|N_i|) sum_m S_m (alpha ||G_im.|| + sum_j G_imj S_j)
#     S_i  = P_i + sum_{l<i} A_il S_l,         A_il = sup |T_il|  (s = T^-1 p, forward substitution)
#     Q_i' = -L_i Q_i + S_i,  Q_i(0) = 0      (q_tilde' = -L q_tilde + s)
#
# with G_imj = sup |z_m . (z_i x z_j)| and c_i >= |n_i| (noise c_n plus discretisation c_d,i).
# The right sides are nondecreasing in the bounds of the earlier rows and every row is a stable
# first-order system, so |p_i| <= P_i, |s_i| <= S_i and |q_tilde_i| <= Q_i for all t (comparison
# lemma, row by row), for any k > 0 and any spread of J: there is no region condition and no
# GainError. For the lowest-index faulty joint i, rows before i stay fault free, so a constant
# f_i settles q_tilde_i at f_i / (J_i k L_i) within Q_i(inf) (ERRATA section 5, per joint).


def cascade_sample_torque_bound(
    J: np.ndarray, T_max: float, alpha: float, k: float, L: np.ndarray, dt: float
) -> np.ndarray:
    """(n,) per-joint discretisation bound `c_d,i = J_i T_max alpha (k + L_i) dt` [N m].

    The equivalent rotor torque of `sample_torque_bound`, joint by joint: the error of the
    interpolated inputs is an acceleration `T_max alpha (k + L_i) dt`, which joint i's rotor
    turns into a torque through its own `J_i`. An engineering bound, as `sample_torque_bound`.
    """
    return np.asarray(J, dtype=float) * T_max * alpha * (k + np.asarray(L, dtype=float)) * dt


@dataclass(frozen=True)
class CascadeConstants:
    """Per-joint guaranteed thresholds of the cascade bound (the comparison system above).

    Attributes:
        k: observer gain [1/s].
        L: (n,) observer gains [1/s].
        alpha: joint velocity bound ||qd|| <= alpha [rad/s].
        J: (n,) joint-side rotor inertias [kg m^2].
        gear_ratio: (n,) gear ratios N [-].
        noise_bound: c_n, bound of every unmodelled rotor-side torque [N m]: one for all
            joints (float) or (n,) per joint.
        sample_torque_bound: (n,) c_d,i, discretisation bound per joint [N m].
        T_max: bound of ||T|| (for c_d) [-].
        q_resolution: (n,) encoder resolution [rad].
        q_gain: (n,) peak gain from an angle error to q_tilde [-].
        s0: (n,) bound of |s_i(0)| = |qd_i(0) - v_i(0)| [rad/s].
        A: (n, n) bound of |T_il| below the diagonal [-].
        G: (n, n, n) bound of |z_m . (z_i x z_j)| at [i, m, j] [-].
        P_settled: (n,) limit of P_i, the bound of |(T s)_i| [rad/s].
        S_settled: (n,) limit of S_i, the bound of |s_i| [rad/s].
        Q_settled: (n,) limit of Q_i, the bound of |q_tilde_i| without quantisation [rad].
        dt: the period c_d was computed for [s] (None: c_d = 0, not known yet).
        friction_lipschitz: (n,) Lipschitz constant of a friction model the observer
            evaluates at its own velocity estimate [N m s/rad], or None.
    """

    k: float
    L: np.ndarray
    alpha: float
    J: np.ndarray
    gear_ratio: np.ndarray
    noise_bound: float | np.ndarray
    sample_torque_bound: np.ndarray
    T_max: float
    q_resolution: np.ndarray
    q_gain: np.ndarray
    s0: np.ndarray
    A: np.ndarray
    G: np.ndarray
    P_settled: np.ndarray
    S_settled: np.ndarray
    Q_settled: np.ndarray
    dt: float | None
    friction_lipschitz: np.ndarray | None = None

    kind = "cascade"

    @property
    def friction_gain(self) -> np.ndarray:
        """(n,) `Lip_i / J_i`: the feedback of a friction model evaluated at the estimated velocity [1/s].

        `|f(v) - f(qd)| <= Lip |s|` enters row i of (C1) as `Lip_i |s_i| / J_i`: the
        row's decay rate drops from k to `k - Lip_i / J_i` (zero without friction).
        """
        if self.friction_lipschitz is None:
            return np.zeros_like(self.J)
        return self.friction_lipschitz / self.J

    @property
    def complete(self) -> bool:
        """Whether c_d is known (the sample period was)."""
        return self.dt is not None or bool(np.any(self.sample_torque_bound > 0))

    @property
    def torque_bound(self) -> np.ndarray:
        """(n,) c_i = c_n + c_d,i, the bound of the unmodelled rotor-side torque of each joint [N m]."""
        return self.noise_bound + self.sample_torque_bound

    @property
    def quantisation_term(self) -> np.ndarray:
        """(n,) part of the threshold from encoder quantisation, q_gain q_resolution / 2 [rad]."""
        return 0.5 * self.q_gain * self.q_resolution

    @property
    def settled(self) -> np.ndarray:
        """(n,) limit of the threshold of q_tilde_i: Q_i(inf) plus the quantisation term [rad]."""
        return self.Q_settled + self.quantisation_term

    @property
    def velocity_settled(self) -> np.ndarray:
        """(n,) limit of the threshold of s_i with measured velocity: S_i(inf) [rad/s]."""
        return self.S_settled

    @property
    def amplitude_error(self) -> np.ndarray:
        """(n,) bound of the error of the estimate J_i k L_i q_tilde_i of a settled step [N m].

        For the lowest-index faulty joint the rows before it stay fault free, so
        `q_tilde_i` settles at `f_i / (J_i k L_i)` within `Q_i(inf)` plus the quantisation term.
        """
        return self.J * self.k * self.L * self.settled

    @property
    def min_detectable(self) -> np.ndarray:
        """(n,) smallest step fault guaranteed to be detected and isolated once settled [N m].

        The settled residual `f_i/(J_i k L_i)` minus its error must exceed the settled
        threshold: `|f_i| > 2 J_i k L_i (Q_i(inf) + quantisation term)`.
        """
        return 2.0 * self.amplitude_error

    @cached_property
    def schedule(self) -> CascadeSchedule:
        """The thresholds as functions of the time since the reset (see `CascadeSchedule`)."""
        return CascadeSchedule(self)

    def residual_threshold(self, tau: np.ndarray | float) -> np.ndarray:
        """(n,) or (T, n) bound Q_i(tau) of |q_tilde_i| plus the quantisation term [rad]."""
        return self.schedule.residual(tau)

    def velocity_threshold(self, tau: np.ndarray | float) -> np.ndarray:
        """(n,) or (T, n) bound S_i(tau) of |s_i| (measured velocity) [rad/s]."""
        return self.schedule.velocity(tau)


def _coupling_input(c: CascadeConstants, i: int, S: np.ndarray) -> np.ndarray:
    """g_i(S) of the comparison system for the bounds S (..., n) of the rows before i."""
    out = np.zeros(S.shape[:-1])
    N_i = abs(float(c.gear_ratio[i]))
    for m in range(1, i):
        Gm = c.G[i, m, :m]
        if not np.any(Gm):
            continue
        out = out + S[..., m] * (c.alpha * float(np.linalg.norm(Gm)) + S[..., :m] @ Gm)
    return out / N_i


def _settle(c: CascadeConstants) -> tuple[np.ndarray, np.ndarray]:
    """The fixed point (P, S) of the comparison system at t -> inf, row by row."""
    n = c.J.size
    P = np.zeros(n)
    S = np.zeros(n)
    fg = c.friction_gain
    for i in range(n):
        leak = float(c.A[i, :i] @ S[:i])
        u = float(_coupling_input(c, i, S)) + float(c.torque_bound[i]) / c.J[i] + fg[i] * leak
        P[i] = u / (c.k - fg[i])
        S[i] = P[i] + leak
    return P, S


def cascade_constants(
    bounds: Bounds,
    coupling: Any,
    J: np.ndarray,
    gear_ratio: np.ndarray,
    *,
    k: float,
    L: np.ndarray,
    alpha: float,
    noise_bound: float | np.ndarray,
    dt: float | None,
    c_d: float | np.ndarray | None = None,
    s0: np.ndarray | None = None,
    q_resolution: np.ndarray | float = 0.0,
    friction_lipschitz: np.ndarray | None = None,
) -> CascadeConstants:
    """The per-joint constants of the cascade bound.

    Args:
        bounds: workspace bounds (`Robot.bounds()`; T_max for c_d).
        coupling: `Robot.coupling()`, the bounds of |T_il| and of the triple products.
        J: (n,) joint-side rotor inertias [kg m^2].
        gear_ratio: (n,) gear ratios [-].
        k: observer gain [1/s].
        L: (n,) observer gains [1/s].
        alpha: joint velocity bound [rad/s].
        noise_bound: c_n [N m], one for all joints or (n,) per joint.
        dt: sample period [s] for c_d (None or 0: c_d = 0, not known yet).
        c_d: the discretisation bound, scalar or (n,) [N m], overriding the one of `dt`.
        s0: (n,) bound of |s_i(0)| [rad/s] (default alpha, the observer started at v = 0).
        q_resolution: encoder resolution, scalar or (n,) [rad].
        friction_lipschitz: (n,) Lipschitz constants of a friction model evaluated at the
            observer's velocity estimate [N m s/rad] (see `CascadeConstants.friction_gain`).

    Raises:
        GainError: with friction at the estimated velocity, `k <= Lip_i / J_i` on a joint.
    """
    k = positive(k, "k")
    alpha = positive(alpha, "alpha")
    L = np.asarray(L, dtype=float)
    J = np.asarray(J, dtype=float)
    n = J.size
    if c_d is not None:
        cd = np.broadcast_to(np.asarray(c_d, dtype=float), (n,)).copy()
    elif dt:
        cd = cascade_sample_torque_bound(J, bounds.T_max, alpha, k, L, dt)
    else:
        cd = np.zeros(n)
    s0_arr = np.full(n, alpha) if s0 is None else np.broadcast_to(np.asarray(s0, dtype=float), (n,)).copy()
    c = CascadeConstants(
        k=k,
        L=L,
        alpha=alpha,
        J=J,
        gear_ratio=np.asarray(gear_ratio, dtype=float),
        noise_bound=float(noise_bound)
        if np.ndim(noise_bound) == 0
        else np.asarray(noise_bound, dtype=float).copy(),
        sample_torque_bound=cd,
        T_max=float(bounds.T_max),
        q_resolution=np.broadcast_to(np.asarray(q_resolution, dtype=float), (n,)).copy(),
        q_gain=np.array([quantisation_gain(k, float(Li)) for Li in L]),
        s0=s0_arr,
        A=coupling.T_abs(gear_ratio),
        G=coupling.triple,
        P_settled=np.zeros(n),
        S_settled=np.zeros(n),
        Q_settled=np.zeros(n),
        dt=float(dt) if dt else None,
        friction_lipschitz=None
        if friction_lipschitz is None
        else np.asarray(friction_lipschitz, dtype=float),
    )
    fg = c.friction_gain
    if np.any(fg >= k):
        bad = int(np.argmax(fg))
        raise GainError(
            f"friction evaluated at the estimated velocity feeds back Lip/J = {fg[bad]:.4g} 1/s on joint "
            f"{bad}, more than k = {k:g} 1/s: evaluate it at the measured velocity "
            "(friction_velocity='measured'), widen its smoothing, or raise k"
        )
    P, S = _settle(c)
    object.__setattr__(c, "P_settled", P)
    object.__setattr__(c, "S_settled", S)
    object.__setattr__(c, "Q_settled", S / L)
    return c


class CascadeSchedule:
    """The cascade bounds Q_i(t), S_i(t) of one `CascadeConstants`, tabulated once.

    The comparison system is integrated on a grid of step `h` (a divisor of the
    sample period when it is known, so that regular samples fall on grid points, and
    at most 1/(50 max(k, L))): each row as a stable first-order filter of its input held
    at the larger of its two grid values over each step, rows in cascade order, until
    `horizon` = 30 / min(k, L) (after which the bounds equal their limits to 1e-12).
    Between grid points the threshold is the larger of the two neighbours.

    Args:
        constants: the constants.

    Attributes:
        h: grid step [s].
        horizon: time after which the thresholds are their settled values [s].
        uniform: always False (the thresholds differ joint by joint).
    """

    uniform = False

    def __init__(self, constants: CascadeConstants) -> None:
        c = self._c = constants
        n = c.J.size
        fast = max(c.k, float(np.max(c.L)))
        h = 1.0 / (50.0 * fast)
        if c.dt:
            h = c.dt / math.ceil(c.dt / h)
        self.h = h
        self.horizon = 30.0 / min(c.k - float(np.max(c.friction_gain)), float(np.min(c.L)))
        M = math.ceil(self.horizon / h) + 1
        P = np.empty((M, n))
        S = np.empty((M, n))
        Q = np.empty((M, n))
        fg = c.friction_gain
        for i in range(n):
            u = _coupling_input(c, i, S[:, :i] if i else np.zeros((M, 0))) if i > 1 else np.zeros(M)
            leak = S[:, :i] @ c.A[i, :i]
            u = u + float(c.torque_bound[i]) / c.J[i] + fg[i] * leak
            u_hi = np.maximum(u[:-1], u[1:])
            p0 = float(c.s0[i] + c.A[i, :i] @ c.s0[:i])
            # P[j+1] = ek P[j] + (1 - ek)/k_i u_hi[j], with the row's rate k_i = k - Lip_i/J_i.
            ki = c.k - float(fg[i])
            ek = math.exp(-ki * h)
            P[0, i] = p0
            P[1:, i] = lfilter([(1.0 - ek) / ki], [1.0, -ek], u_hi, zi=[ek * p0])[0]
            S[:, i] = P[:, i] + leak
            eL = math.exp(-float(c.L[i]) * h)
            s_hi = np.maximum(S[:-1, i], S[1:, i])
            Q[0, i] = 0.0
            Q[1:, i] = lfilter([(1.0 - eL) / float(c.L[i])], [1.0, -eL], s_hi, zi=[0.0])[0]
        self._S = S
        self._Q = Q + c.quantisation_term
        self._S_settled = c.S_settled.copy()
        self._Q_settled = c.settled.copy()
        self._S_settled.setflags(write=False)
        self._Q_settled.setflags(write=False)
        self._last = M - 1

    def _lookup(self, table: np.ndarray, settled: np.ndarray, tau: np.ndarray | float) -> np.ndarray:
        t = np.asarray(tau, dtype=float)
        # A time within 1e-9 of a grid step is on it (sample times carry rounding).
        if t.ndim == 0:
            xs = float(t) / self.h
            if xs >= self._last:
                return settled
            j = round(xs)
            if abs(xs - j) <= 1e-9 * max(1.0, xs):
                return table[j].copy()
            j = int(xs)
            return np.maximum(table[j], table[j + 1])
        x = t / self.h
        near = np.round(x)
        on = np.abs(x - near) <= 1e-9 * np.maximum(1.0, x)
        lo = np.where(on, near, np.floor(x)).astype(int)
        idx = np.minimum(lo, self._last)
        idx1 = np.minimum(np.where(on, lo, lo + 1), self._last)
        out = np.maximum(table[idx], table[idx1])
        out[x >= self._last] = settled
        return out

    def residual(self, tau: np.ndarray | float) -> np.ndarray:
        """(n,) or (T, n) thresholds of q_tilde, Q_i(tau) plus the quantisation term [rad]."""
        return self._lookup(self._Q, self._Q_settled, tau)

    def velocity(self, tau: np.ndarray | float) -> np.ndarray:
        """(n,) or (T, n) thresholds of s with measured velocity, S_i(tau) [rad/s]."""
        return self._lookup(self._S, self._S_settled, tau)

    def __call__(self, tau: np.ndarray, *, measured: bool = False) -> np.ndarray:
        """(T, n) thresholds at times `tau` (T,) after the reset, of q_tilde or of s (measured)."""
        return self.velocity(tau) if measured else self.residual(tau)

    @property
    def table(self) -> np.ndarray:
        """(M, n) thresholds of q_tilde on the grid `t = j h`, j < M (read-only view) [rad]."""
        view = self._Q.view()
        view.flags.writeable = False
        return view

    @property
    def last(self) -> int:
        """Last grid index of `table`: from `last * h` on the thresholds are settled."""
        return self._last

    @property
    def peak(self) -> np.ndarray:
        """(n,) largest value of the threshold of q_tilde over all t [rad]."""
        return np.maximum(self._Q.max(axis=0), self._Q_settled)

    @property
    def velocity_peak(self) -> np.ndarray:
        """(n,) largest value of the bound S_i(t) over all t [rad/s]."""
        return np.maximum(self._S.max(axis=0), self._S_settled)


class MonitoredSchedule:
    """A `CascadeSchedule` whose unmonitored joints have infinite thresholds (never flagged).

    Thanks to the lower-triangular `T`, row i of the error dynamics involves the
    inputs of joints `<= i` only: when a joint's torque channel is missing, the
    rows before it keep their bounds, and the rows from it on bound nothing. Those
    rows keep running (their numbers are returned) but are not tested.

    Args:
        schedule: the schedule of every joint.
        monitored: (n,) True where the joint is tested.
    """

    uniform = False

    def __init__(self, schedule: CascadeSchedule, monitored: np.ndarray) -> None:
        self._s = schedule
        self._inf = np.where(np.asarray(monitored, dtype=bool), 0.0, math.inf)
        self.h = schedule.h
        self.horizon = schedule.horizon
        self.last = schedule.last

    def residual(self, tau: np.ndarray | float) -> np.ndarray:
        """(n,) or (T, n) thresholds of q_tilde, inf on unmonitored joints [rad]."""
        return self._s.residual(tau) + self._inf

    def velocity(self, tau: np.ndarray | float) -> np.ndarray:
        """(n,) or (T, n) thresholds of s with measured velocity, inf on unmonitored joints [rad/s]."""
        return self._s.velocity(tau) + self._inf

    def __call__(self, tau: np.ndarray, *, measured: bool = False) -> np.ndarray:
        """(T, n) thresholds at times `tau` (T,) after the reset, of q_tilde or of s (measured)."""
        return self.velocity(tau) if measured else self.residual(tau)

    @property
    def table(self) -> np.ndarray:
        """(M, n) thresholds of q_tilde on the grid, inf on unmonitored joints [rad]."""
        return self._s.table + self._inf

    @property
    def peak(self) -> np.ndarray:
        """(n,) largest threshold of q_tilde, inf on unmonitored joints [rad]."""
        return self._s.peak + self._inf

    @property
    def velocity_peak(self) -> np.ndarray:
        """(n,) largest bound of |s_i|, inf on unmonitored joints [rad/s]."""
        return self._s.velocity_peak + self._inf


class JumpBound:
    """The observer error that a jump of its input inside a sample brings, bounded from the data.

    The observer integrates its input `u = J^-1 (tau_m - tau_J)` as linear between
    samples (first-order hold). Where the input jumps inside a sample (a fault that
    starts, a contact, a command step) the hold errs: the integrated error over that
    sample is at most `|u_i[k] - u_i[k-1]| dt / 2` in row i of `d/dt(T s)`; of that
    jump, `2 c_n,i / J_i` may be the measurement noise, which `c_n` already bounds (its
    hold stays within the bound), so only the excess counts. The
    continuous theory and `c_d` (which assumes smooth motion) do not cover it: on the
    wrist, a step on joint 2 makes joint 0's `tau_J` jump by 0.4 times the fault and,
    with measured velocity, `|s_0|` cross its threshold for three samples, which
    isolated the wrong joint. This bound follows the cascade of the error dynamics
    from the measured jumps: per row `P_i` decays at the row's rate `k - Lip_i/J_i`
    and takes each jump's `|du_i| dt / 2`, `S_i = P_i + sum_{l<i} |T_il| S_l`, and
    `Q_i` filters `S_i` at rate `L_i` (the larger of its two sample values over each
    step, as `CascadeSchedule`). It is added to the thresholds. Any change of the
    input over one sample larger than `2 c_n,i / J_i` counts, so with a noise bound
    that is too small (or none declared) it grows with the motion's torque rate.

    An engineering bound, like `c_d`: its source is `u = J^-1 (tau_m - tau_J)`, not
    the friction-compensated input (a friction sign change inside a sample at the
    measured velocity is not counted), and with friction at the estimated velocity
    the rows' decay takes `Lip_i / J_i` off but not the coupling of that feedback
    through the other rows' errors.

    A jump beyond what any torque within the joints' limits can make (`2 tau_max,i / J_i`,
    e.g. a sensor glitch of 1e8 N m) counts only up to that: it cannot be a real input,
    and the residual it drives stays visible.

    Args:
        constants: the cascade constants (their `A`, `k`, `friction_gain` and `L`).
        torque_limit: (n,) largest joint torque [N m] (the URDF's effort limits); None,
            0 or inf on a joint: no cap there.
    """

    def __init__(self, constants: CascadeConstants, torque_limit: np.ndarray | None = None) -> None:
        self.A = np.tril(np.asarray(constants.A, dtype=float), -1)
        self.k_row = constants.k - np.asarray(constants.friction_gain, dtype=float)
        self.L = np.asarray(constants.L, dtype=float)
        n = self.L.size
        c_n = np.broadcast_to(np.asarray(constants.noise_bound, dtype=float), (n,))
        self.envelope = 2.0 * c_n / constants.J
        lim = np.full(n, math.inf) if torque_limit is None else np.asarray(torque_limit, dtype=float)
        lim = np.where(np.isfinite(lim) & (lim > 0), lim, math.inf)
        self.cap_limit = lim
        self.cap = np.maximum(2.0 * lim / constants.J - self.envelope, 0.0)
        self.P = np.zeros(n)
        self.S = np.zeros(n)
        self.Q = np.zeros(n)
        self.u_prev: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the input and the bound (the observer restarted)."""
        self.P[...] = 0.0
        self.S[...] = 0.0
        self.Q[...] = 0.0
        self.u_prev = None

    def step(self, u: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Take the input `u` (n,) of a sample `dt` after the previous one; return (S, Q) [rad/s, rad]."""
        if self.u_prev is not None and dt > 0.0:
            n = self.L.size
            self.P *= np.exp(-self.k_row * dt)
            excess = np.minimum(np.maximum(np.abs(u - self.u_prev) - self.envelope, 0.0), self.cap)
            self.P += 0.5 * dt * excess
            S = self.P.copy()
            for i in range(1, n):
                S[i] += self.A[i, :i] @ S[:i]
            eL = np.exp(-self.L * dt)
            self.Q *= eL
            self.Q += (1.0 - eL) / self.L * np.maximum(S, self.S)
            self.S = S
        self.u_prev = np.array(u, dtype=float)
        return self.S, self.Q

    def batch(self, U: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(S, Q), each (T, n), of a regularly sampled input `U` (T, n) from a reset, as `step` gives."""
        from scipy.signal import lfilter

        T, n = U.shape
        d = np.zeros((T, n))
        d[1:] = 0.5 * dt * np.minimum(np.maximum(np.abs(np.diff(U, axis=0)) - self.envelope, 0.0), self.cap)
        P = np.empty((T, n))
        for i in range(n):
            P[:, i] = lfilter([1.0], [1.0, -math.exp(-float(self.k_row[i]) * dt)], d[:, i])
        S = P.copy()
        for i in range(1, n):
            S[:, i] += S[:, :i] @ self.A[i, :i]
        hi = np.vstack([S[:1], np.maximum(S[1:], S[:-1])])
        hi[0] = 0.0
        Q = np.empty((T, n))
        for i in range(n):
            eL = math.exp(-float(self.L[i]) * dt)
            Q[:, i] = lfilter([(1.0 - eL) / float(self.L[i])], [1.0, -eL], hi[:, i])
        return S, Q
