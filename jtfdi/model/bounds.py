"""Workspace constants of ERRATA section 4: eigenvalue bounds of T^T J T, ||T||, and c'.

`lam_lo <= eig(T^T J T) <= lam_hi`, `||T|| <= T_max` and
`||T^T J Td(q, y)|| <= c' ||y||` over the joint range, found by a scrambled
Sobol sample of the joints that matter and a bounded Powell refinement of the
best samples. `T`, `Td` are built from dot and triple products of world axes,
which do not change when the whole chain turns about `z_1`, and `z_n` moves
no axis: only `q_2 .. q_{n-1}` are sampled.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize
from scipy.stats import qmc

from .kinematics import T_from_axes, Tdot_basis, lower_mask

AxesFn = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Bounds:
    """Workspace constants over the joint range (ERRATA section 4).

    Attributes:
        lam_lo: lower bound of the eigenvalues of `P = T^T J T` [kg m^2].
        lam_hi: upper bound of the eigenvalues of `P` [kg m^2].
        T_max: bound of the spectral norm `||T||` [-].
        c_prime: `c'` with `||T^T J Td(q, y)|| <= c' ||y||` [kg m^2].
        samples: number of configurations sampled.
        seed: seed of the sample.
        method: how the bounds were found.
        q_extreme: `{quantity: (n,) configuration where it was found}` [rad].
    """

    lam_lo: float
    lam_hi: float
    T_max: float
    c_prime: float
    samples: int
    seed: int
    method: str
    q_extreme: dict[str, np.ndarray]


def _c_prime_batch(A: np.ndarray, iterations: int = 40, starts: int = 3) -> np.ndarray:
    """Max over unit y of sigma_max(sum_m y_m A[s, m]) for each s, by alternating ascent.

    Args:
        A: (S, n, n, n) stack, A[s, m] = T^T J Td(q_s, e_m).
        iterations: maximum ascent steps per start.
        starts: how many of the three starting directions to use.

    Returns:
        (S,) values [same unit as A].
    """
    S, n = A.shape[0], A.shape[1]
    norms = np.linalg.norm(A, ord=2, axis=(2, 3))  # (S, n)
    best = norms.max(axis=1)
    # Several starts: the best single direction, the Cauchy-Schwarz direction, a fixed mix.
    first = [
        np.eye(n)[np.argmax(norms, axis=1)],
        norms / np.maximum(np.linalg.norm(norms, axis=1, keepdims=True), 1e-300),
        np.broadcast_to(np.linspace(1.0, 2.0, n) / np.linalg.norm(np.linspace(1.0, 2.0, n)), (S, n)),
    ]
    for y0 in first[:starts]:
        y = np.array(y0, dtype=float)
        val = np.zeros(S)
        for _ in range(iterations):
            previous = val
            M = np.einsum("sm,smij->sij", y, A)
            U, _, Vt = np.linalg.svd(M)
            u, w = U[:, :, 0], Vt[:, 0, :]
            g = np.einsum("si,smij,sj->sm", u, A, w)
            gn = np.linalg.norm(g, axis=1)
            val = np.maximum(val, gn)
            y = np.where(gn[:, None] > 0, g / np.maximum(gn[:, None], 1e-300), y)
            if np.all(val - previous <= 1e-12 * np.maximum(val, 1e-300)):
                break
        best = np.maximum(best, val)
    return best


def _evaluate(
    axes: AxesFn, Q: np.ndarray, J: np.ndarray, N: np.ndarray, c_prime: bool = True, starts: int = 3
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """lam_lo, lam_hi, ||T||, c' at each row of Q, shape (S,) each (c' NaN if not asked)."""
    count, n = Q.shape
    chunk = max(1, int(2**23 // max(n**3, 1)))  # keep the (chunk, n, n, n) stacks near 64 MB
    if count > chunk:
        parts = [_evaluate(axes, Q[i : i + chunk], J, N, c_prime, starts) for i in range(0, count, chunk)]
        return tuple(np.concatenate([p[k] for p in parts]) for k in range(4))  # type: ignore[return-value]
    Z = axes(Q)
    T = T_from_axes(Z, lower_mask(N))
    D = Tdot_basis(Z, 1.0 / N)
    P = np.einsum("ski,k,skj->sij", T, J, T)
    eig = np.linalg.eigvalsh(P)
    tnorm = np.linalg.norm(T, ord=2, axis=(1, 2))
    if c_prime:
        A = np.einsum("ski,k,smkj->smij", T, J, D)
        cp = _c_prime_batch(A, starts=starts)
    else:
        cp = np.full(count, np.nan)
    return eig[:, 0], eig[:, -1], tnorm, cp


def workspace_bounds(
    *,
    axes: AxesFn,
    J: np.ndarray,
    N: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    samples: int = 2048,
    seed: int = 0,
    refine: int = 4,
) -> Bounds:
    """Bounds of ERRATA section 4 over the box `lower <= q <= upper`.

    Args:
        axes: `(S, n) joint angles -> (S, 3, n)` joint axes in the world frame.
        J: (n,) joint-side rotor inertias [kg m^2].
        N: (n,) gear ratios [-].
        lower: (n,) lower joint limits [rad] (finite).
        upper: (n,) upper joint limits [rad] (finite).
        samples: number of Sobol samples (rounded up to a power of two).
        seed: seed of the scrambled sequence.
        refine: number of best samples refined by bounded Powell, per quantity.

    Returns:
        The bounds and where they were attained.
    """
    n = len(J)
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    free = np.arange(1, n - 1) if n > 2 else np.arange(0)
    q_fixed = np.clip(np.zeros(n), lower, upper)
    if free.size:
        m = int(np.ceil(np.log2(max(samples, 2))))
        unit = qmc.Sobol(d=free.size, scramble=True, seed=seed).random_base2(m)
        Q = np.tile(q_fixed, (unit.shape[0], 1))
        Q[:, free] = lower[free] + unit * (upper[free] - lower[free])
        # Include the box's corners of each free joint at 0 and the limits: common extremes.
        Q = np.vstack([Q, q_fixed])
    else:
        Q = q_fixed[None, :]
    lam_lo, lam_hi, tnorm, cp = _evaluate(axes, Q, J, N)

    # (name, values, sign): refine towards the extreme, sign +1 maximises.
    quantities = {
        "lam_lo": (lam_lo, -1.0),
        "lam_hi": (lam_hi, 1.0),
        "T_max": (tnorm, 1.0),
        "c_prime": (cp, 1.0),
    }
    index = {"lam_lo": 0, "lam_hi": 1, "T_max": 2, "c_prime": 3}
    result: dict[str, float] = {}
    where: dict[str, np.ndarray] = {}
    for name, (vals, sign) in quantities.items():
        order = np.argsort(-sign * vals)
        best_val = float(vals[order[0]])
        best_q = Q[order[0]].copy()
        if free.size and refine > 0:
            for s in order[:refine]:

                def objective(x: np.ndarray, name: str = name, sign: float = sign) -> float:
                    q = q_fixed.copy()
                    q[free] = x
                    # One start in the local search (the sample already used three).
                    values = _evaluate(axes, q[None, :], J, N, c_prime=name == "c_prime", starts=1)
                    return -sign * float(values[index[name]][0])

                res = minimize(
                    objective,
                    Q[s, free],
                    method="Powell",
                    bounds=list(zip(lower[free], upper[free], strict=True)),
                    options={"maxfev": min(60 * free.size, 400), "xtol": 1e-5, "ftol": 1e-10},
                )
                val = -sign * float(res.fun)
                if sign * val > sign * best_val:
                    best_val = val
                    best_q = q_fixed.copy()
                    best_q[free] = res.x
        result[name] = best_val
        where[name] = best_q
    method = (
        f"scrambled Sobol sample of q_2..q_{{n-1}} ({Q.shape[0]} configurations, seed {seed}) "
        f"+ bounded Powell refinement of the {refine} best per quantity; "
        f"c' by alternating ascent over (u, w, y)"
    )
    return Bounds(
        lam_lo=result["lam_lo"],
        lam_hi=result["lam_hi"],
        T_max=result["T_max"],
        c_prime=result["c_prime"],
        samples=int(Q.shape[0]),
        seed=seed,
        method=method,
        q_extreme=where,
    )
