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
from threadpoolctl import threadpool_limits

from .kinematics import T_from_axes, Tdot_basis, Tdot_from_axes, lower_mask

AxesFn = Callable[[np.ndarray], np.ndarray]
ProgressFn = Callable[[float], None]

#: The constants, in the order `workspace_bounds` finds them.
QUANTITIES = ("lam_lo", "lam_hi", "T_max", "c_prime")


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


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """`a x b` of (S, 3, n) stacks, components along axis 1 (np.cross costs 10x more in overhead)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    np.multiply(a1, b2, out=out[:, 0])
    out[:, 0] -= a2 * b1
    np.multiply(a2, b0, out=out[:, 1])
    out[:, 1] -= a0 * b2
    np.multiply(a0, b1, out=out[:, 2])
    out[:, 2] -= a1 * b0
    return out


def _prefix(X: np.ndarray) -> np.ndarray:
    """`out[..., m] = sum_{j < m} X[..., j]` (the last axis)."""
    out = np.zeros_like(X)
    np.cumsum(X[..., :-1], axis=-1, out=out[..., 1:])
    return out


def _suffix(X: np.ndarray) -> np.ndarray:
    """`out[..., m] = sum_{i > m} X[..., i]` (the last axis)."""
    out = np.zeros_like(X)
    np.cumsum(X[..., :0:-1], axis=-1, out=out[..., -2::-1])
    return out


#: Subspace iteration for the top singular pair: steps tried before the SVD decides, the
#: residual accepted, and when it is used (below, one SVD is cheaper than its numpy calls).
BLOCK_STEPS = 40
BLOCK_RTOL = 1e-13
BLOCK_MIN_N = 16
BLOCK_MIN_WORK = 2e5  # samples x n^3: one 60 x 60 matrix, or 16 of 23 x 23
#: Up to this n, c' uses the direct (S, n, n, n) form: cheaper in numpy calls, and the
#: shipped arms' bounds stay bit for bit what they were.
DIRECT_MAX_N = 12
#: From this n on, the local searches warm-start their c' ascents and take the axes of one
#: configuration from `axes_one` (see `workspace_bounds`); below, they are as they always were.
WARM_REFINE_N = 16


def _top_pair(M: np.ndarray, V0: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Top singular pair `(u, w)` of each matrix of a stack, `M w = sigma u`, `M^T u = sigma w`.

    With a warm start `V0` (two orthonormal vectors spanning the top right
    singular vectors of a nearby matrix: the previous ascent step's), subspace
    iteration on `M^T M` with a closed-form 2 x 2 Rayleigh-Ritz step, until the
    top Ritz pair's residual `|M^T u - sigma w|` is below `BLOCK_RTOL sigma`: it
    is then the pair LAPACK's SVD gives, to rounding, at O(n^2) a step instead of
    O(n^3) and without a LAPACK call per matrix. It converges as
    `(sigma_3 / sigma_1)^2` per step. Matrices without a warm start or that do
    not converge within `BLOCK_STEPS` go to `np.linalg.svd`.

    Args:
        M: (S, n, n) matrices.
        V0: (S, n, 2) orthonormal warm starts, or None.

    Returns:
        (S, n) unit `u`, (S, n) unit `w`, and (S, n, 2) the basis to warm-start the next call.
    """
    S, n = M.shape[0], M.shape[1]
    u = np.empty((S, n))
    w = np.empty((S, n))
    V = np.empty((S, n, 2))
    todo = np.arange(S)
    svd_rows: list[np.ndarray] = []  # zero or rank-1 matrices: the SVD decides
    if V0 is not None and n >= 2:
        Ma, Va = M, V0
        pending = np.ones(S, dtype=bool)  # rows of `todo` still iterating
        for _ in range(BLOCK_STEPS):
            X = np.matmul(Ma, Va)
            Y = np.matmul(Ma.transpose(0, 2, 1), X)  # M^T M V
            X0, X1, Y0, Y1 = X[:, :, 0], X[:, :, 1], Y[:, :, 0], Y[:, :, 1]
            a = np.einsum("si,si->s", X0, X0)
            c = np.einsum("si,si->s", X0, X1)
            d = np.einsum("si,si->s", X1, X1)
            # Top eigenpair of the Ritz matrix [[a, c], [c, d]], from its better-conditioned column.
            lam = 0.5 * (a + d) + np.sqrt((0.5 * (a - d)) ** 2 + c * c)
            first = a >= d
            e0 = np.where(first, lam - d, c)
            e1 = np.where(first, c, lam - a)
            en = np.sqrt(e0 * e0 + e1 * e1)
            live = (lam > 0) & (en > 0)
            en[~live] = 1.0
            e0 /= en
            e1 /= en
            sigma = np.sqrt(np.clip(lam, 0.0, None))
            inv_s = 1.0 / np.where(live, sigma, 1.0)
            E0, E1 = e0[:, None], e1[:, None]
            y0 = Y0 * E0 + Y1 * E1  # M^T M V e: sigma times M^T u
            wa = Va[:, :, 0] * E0 + Va[:, :, 1] * E1
            r = y0 * inv_s[:, None] - sigma[:, None] * wa
            ok = pending & live & (np.einsum("si,si->s", r, r) <= (BLOCK_RTOL * sigma) ** 2)
            if ok.any():
                idx = todo[ok]
                w[idx] = wa[ok]
                u[idx] = (X0[ok] * E0[ok] + X1[ok] * E1[ok]) * inv_s[ok, None]
            # The next basis: M^T M V orthonormalised, the Ritz direction first.
            y1 = Y1 * E0 - Y0 * E1
            y0 *= (1.0 / np.where(live, np.sqrt(np.einsum("si,si->s", y0, y0)), 1.0))[:, None]
            y1 -= np.einsum("si,si->s", y0, y1)[:, None] * y0
            n1 = np.sqrt(np.einsum("si,si->s", y1, y1))
            live &= n1 > 1e-300
            y1 *= (1.0 / np.where(live, n1, 1.0))[:, None]
            if ok.any():
                V[idx, :, 0], V[idx, :, 1] = y0[ok], y1[ok]
            svd_rows.append(todo[pending & ~live & ~ok])
            pending &= live & ~ok
            left = int(np.count_nonzero(pending))
            if not left:
                todo = todo[:0]
                break
            if left < 0.75 * pending.size:  # drop the finished rows (a copy of their matrices)
                todo, Ma, y0, y1, pending = (
                    todo[pending],
                    Ma[pending],
                    y0[pending],
                    y1[pending],
                    pending[pending],
                )
            Va = np.stack((y0, y1), axis=2)
        else:
            todo = todo[pending]
    todo = np.concatenate([todo, *svd_rows])
    if todo.size:
        U, _, Vt = np.linalg.svd(M[todo])
        u[todo], w[todo] = U[:, :, 0], Vt[:, 0, :]
        V[todo] = Vt[:, :2, :].transpose(0, 2, 1)
    return u, w, V


def _direction_norms(Z: np.ndarray, T: np.ndarray, c: np.ndarray) -> np.ndarray:
    """`||A[s, m]||_2` for every sample s and direction m, without forming A, in O(n^2) per sample.

    `A[m] = T^T J Td(q, e_m)` and `Td(q, e_m)_ij = z_m . (z_i x z_j) / N_i` for
    `j < m < i` (`Tdot_basis`), so `A[m] = -L_m R_m` with the (n, 3) factor
    `L_m = sum_{i > m} T[i, :]^T c_i z_i^T` (`c = J / N`) and the (3, n) factor
    `R_m = [z_m]x [z_j for j < m]`: a rank-2 product. Its norm is
    `sqrt(lam_max(G_L G_R))` with the 3 x 3 Gram matrices `G_L = L_m^T L_m`
    (from `H = T T^T`) and `G_R = R_m R_m^T`, both running sums over the joints.

    Args:
        Z: (S, 3, n) axes.
        T: (S, n, n) `T(q)`.
        c: (n,) `J / N` [kg m^2].

    Returns:
        (S, n) norms [kg m^2].
    """
    Y = Z * c  # columns y_i = c_i z_i, (S, 3, n)
    H = np.matmul(T, T.transpose(0, 2, 1))
    U = np.matmul(Y, np.triu(H, 1).transpose(0, 2, 1))  # U_i = sum_{k > i} H_ik y_k, (S, 3, n)
    # G_L[m] = sum_{i, k > m} H_ik y_i y_k^T = sum_{i > m} (H_ii y_i y_i^T + y_i U_i^T + U_i y_i^T).
    E = (np.diagonal(H, axis1=1, axis2=2)[:, None, None, :] * Y[:, :, None, :]) * Y[:, None, :, :]
    YU = Y[:, :, None, :] * U[:, None, :, :]
    E += YU
    E += YU.transpose(0, 2, 1, 3)
    GL = _suffix(E).transpose(0, 3, 1, 2)  # (S, n, 3, 3)
    C = _prefix(Z[:, :, None, :] * Z[:, None, :, :]).transpose(0, 3, 1, 2)  # sum_{j < m} z_j z_j^T
    X = np.zeros((*Z.shape[:1], Z.shape[2], 3, 3))  # [z_m]x
    z0, z1, z2 = Z[:, 0], Z[:, 1], Z[:, 2]
    X[..., 0, 1], X[..., 0, 2], X[..., 1, 2] = -z2, z1, -z0
    X[..., 1, 0], X[..., 2, 0], X[..., 2, 1] = z2, -z1, z0
    GR = X @ C @ X.swapaxes(-1, -2)
    lam, V = np.linalg.eigh(GR)
    F = V * np.sqrt(np.clip(lam, 0.0, None))[..., None, :]  # G_R = F F^T
    top = np.linalg.eigvalsh(F.swapaxes(-1, -2) @ GL @ F)[..., -1]
    return np.sqrt(np.clip(top, 0.0, None))


def _c_prime_direct(A: np.ndarray, iterations: int = 40, starts: int = 3) -> np.ndarray:
    """Max over unit y of sigma_max(sum_m y_m A[s, m]) for each s, by alternating ascent.

    The form for small n: it builds the (S, n, n, n) stack, O(n^4) per sample,
    and stops when every sample has stopped climbing. `_c_prime_batch` uses it
    up to n = `DIRECT_MAX_N`, so the shipped arms' c' is what it always was.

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


def _c_prime_batch(
    Z: np.ndarray,
    T: np.ndarray,
    J: np.ndarray,
    N: np.ndarray,
    iterations: int = 40,
    starts: int = 3,
    y_start: np.ndarray | None = None,
    direct: bool | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Max over unit y of sigma_max(T^T J Td(q_s, y)) for each sample s, by alternating ascent.

    Up to n = `DIRECT_MAX_N` (and without `y_start`) this is `_c_prime_direct` on the
    (S, n, n, n) stack; above, the O(n^3) form described next gives the same values
    to rounding (tested against each other).

    The ascent alternates the top singular pair (u, w) of `M(y) = T^T J Td(q, y)`
    and `y = g / |g|` with `g_m = u^T T^T J Td(q, e_m) w`, from three starts:
    the best single direction, the Cauchy-Schwarz direction, a fixed mix. No
    (n, n, n) stack is formed: `Td(q, y)` comes from the axes' rates
    (`zd_i = omega_{i-1} x z_i`, `Tdot_from_axes`) and
    `g_m = z_m . (P_m x Q_m)` with `P_m = sum_{i > m} p_i z_i / N_i`,
    `p = J T u`, and `Q_m = sum_{j < m} w_j z_j`; so an iteration costs O(n^3)
    per sample (the product and the SVD), not O(n^4). A sample stops when its
    value grows by no more than 1e-12 of itself, or, from the second start on,
    when its direction comes within 1e-7 of where the first start's ended (the
    same maximum: the first start has its value). For n >= `BLOCK_MIN_N` the top
    singular pair of each step comes from subspace iteration warm-started at the
    previous step's singular vectors (`_top_pair`), exact to rounding; the
    first step of each start, smaller n and small stacks use the SVD.

    Args:
        Z: (S, 3, n) axes.
        T: (S, n, n) `T(q)`.
        J: (n,) joint-side rotor inertias [kg m^2].
        N: (n,) gear ratios [-].
        iterations: maximum ascent steps per start.
        starts: how many of the three starting directions to use.
        y_start: (S, n) unit directions to start from instead (a warm start).
        direct: force the direct form (True) or the O(n^3) form (False); default by n.

    Returns:
        (S,) values [kg m^2] and (S, n) the unit directions y that reached them
        (None from the direct form).
    """
    S, n = T.shape[0], T.shape[1]
    if direct or (direct is None and y_start is None and n <= DIRECT_MAX_N):
        A = np.einsum("ski,k,smkj->smij", T, J, Tdot_basis(Z, 1.0 / N))
        return _c_prime_direct(A, iterations, starts), None
    mask = lower_mask(N)
    inv_N = 1.0 / N
    norms = _direction_norms(Z, T, J * inv_N)
    best = norms.max(axis=1)
    y_best = np.eye(n)[np.argmax(norms, axis=1)]
    mix = np.linspace(1.0, 2.0, n) / np.linalg.norm(np.linspace(1.0, 2.0, n))
    first = (
        [
            y_best,
            norms / np.maximum(np.linalg.norm(norms, axis=1, keepdims=True), 1e-300),
            np.broadcast_to(mix, (S, n)),
        ][:starts]
        if y_start is None
        else [y_start]
    )
    TtJ = T.transpose(0, 2, 1) * J[None, None, :]  # T^T J: M = (T^T J) Td
    JNT = T * (J * inv_N)[None, :, None]  # rows J_i T[i, :] / N_i: p = J T u / N
    reached: np.ndarray | None = None  # where the first start's ascents ended
    for y0 in first:
        y = np.array(y0, dtype=float)
        val = np.zeros(S)
        active = np.arange(S)  # rows computed; those of them still climbing are `climbing`
        climbing = np.ones(S, dtype=bool)
        Za, A1, A2 = Z, TtJ, JNT
        basis: np.ndarray | None = None  # the previous step's right singular vectors
        warm = n >= BLOCK_MIN_N and S * n**3 >= BLOCK_MIN_WORK
        for _ in range(iterations):
            ya = y[active]
            # Td(q, y) from the axes' rates along y: zd_i = (sum_{l < i} y_l z_l) x z_i.
            Td = Tdot_from_axes(Za, _cross(_prefix(Za * ya[:, None, :]), Za), mask)
            u, w, V = _top_pair(np.matmul(A1, Td), basis if warm else None)
            p = np.matmul(A2, u[:, :, None])[:, :, 0]
            g = np.sum(Za * _cross(_suffix(Za * p[:, None, :]), _prefix(Za * w[:, None, :])), axis=1)
            gn = np.sqrt(np.sum(g * g, axis=1))
            rows = active[climbing]
            previous = val[rows]
            now = np.maximum(previous, gn[climbing])
            val[rows] = now
            gc, gnc = g[climbing], gn[climbing, None]
            y[rows] = np.where(gnc > 0, gc / np.maximum(gnc, 1e-300), ya[climbing])
            still = now - previous > 1e-12 * np.maximum(now, 1e-300)
            if reached is not None:
                # Within 1e-7 of (+-) where the first start ended: the same maximum, whose value
                # the first start has (to ~1e-14: the value is flat there to second order).
                yr, ye = y[rows], reached[rows]
                gap = np.minimum(np.sum((yr - ye) ** 2, axis=1), np.sum((yr + ye) ** 2, axis=1))
                still &= gap > 1e-14
            climbing[climbing] = still
            left = int(np.count_nonzero(climbing))
            if not left:
                break
            basis = V
            if left < 0.75 * climbing.size:  # drop the rows that stopped (a copy of their matrices)
                active, basis, climbing = active[climbing], V[climbing], climbing[climbing]
                Za, A1, A2 = Z[active], TtJ[active], JNT[active]
        if reached is None:
            reached = y.copy()
        better = val > best
        y_best[better] = y[better]
        best = np.maximum(best, val)
    return best, y_best


def _chunk(n: int) -> int:
    """Samples evaluated together.

    The (chunk, n, n, n) stacks of the direct form stay near 64 MB, the (chunk, n, n)
    temporaries of the O(n^3) form near 16 MB each.
    """
    return max(1, int(2**23 // n**3 if n <= DIRECT_MAX_N else 2**21 // (n * n)))


def _evaluate(
    axes: AxesFn,
    Q: np.ndarray,
    J: np.ndarray,
    N: np.ndarray,
    quantities: tuple[str, ...] = QUANTITIES,
    starts: int = 3,
    memory: dict[str, np.ndarray] | None = None,
) -> dict[str, np.ndarray]:
    """`{quantity: (S,) values at the rows of Q}` for the asked quantities of `QUANTITIES`.

    With `memory` (one row of Q), c' starts its ascent at `memory["y"]` when present and
    stores the direction it reached there (a warm start for the next, nearby point).
    """
    count, n = Q.shape
    chunk = _chunk(n)
    if count > chunk:
        parts = [_evaluate(axes, Q[i : i + chunk], J, N, quantities, starts) for i in range(0, count, chunk)]
        return {k: np.concatenate([p[k] for p in parts]) for k in quantities}
    Z = axes(Q)
    T = T_from_axes(Z, lower_mask(N))
    out: dict[str, np.ndarray] = {}
    if "lam_lo" in quantities or "lam_hi" in quantities:
        P = np.einsum("ski,k,skj->sij", T, J, T)
        eig = np.linalg.eigvalsh(P)
        out["lam_lo"], out["lam_hi"] = eig[:, 0], eig[:, -1]
    if "T_max" in quantities:
        out["T_max"] = np.linalg.norm(T, ord=2, axis=(1, 2))
    if "c_prime" in quantities:
        warm = None if memory is None else memory.get("y")
        out["c_prime"], y = _c_prime_batch(Z, T, J, N, starts=starts, y_start=warm)
        if memory is not None and y is not None:
            memory["y"] = y
    return {k: out[k] for k in quantities}


def workspace_sample(
    lower: np.ndarray, upper: np.ndarray, samples: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """The configurations the workspace bounds are sampled on, and the joints that vary.

    `T`, `Td` do not change when the chain turns about `z_1`, and `z_n` moves no axis,
    so only joints 1..n-2 (0-based) vary: a scrambled Sobol sample of `2^ceil(log2
    samples)` points of their range, the others at 0 clipped into their range, plus
    that configuration itself (all free joints at 0 too).

    Args:
        lower: (n,) lower joint limits [rad].
        upper: (n,) upper joint limits [rad].
        samples: number of Sobol points (rounded up to a power of 2).
        seed: the Sobol scrambling seed.

    Returns:
        `(Q, free)`: (S, n) configurations [rad] and the indices of the sampled joints.
    """
    n = lower.size
    free = np.arange(1, n - 1) if n > 2 else np.arange(0)
    q_fixed = np.clip(np.zeros(n), lower, upper)
    if not free.size:
        return q_fixed[None, :], free
    m = int(np.ceil(np.log2(max(samples, 2))))
    unit = qmc.Sobol(d=free.size, scramble=True, seed=seed).random_base2(m)
    Q = np.tile(q_fixed, (unit.shape[0], 1))
    Q[:, free] = lower[free] + unit * (upper[free] - lower[free])
    return np.vstack([Q, q_fixed]), free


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
    progress: ProgressFn | None = None,
    axes_one: Callable[[np.ndarray], np.ndarray] | None = None,
) -> Bounds:
    """Bounds of ERRATA section 4 over the box `lower <= q <= upper`.

    Cost: O(n^3) per sample and per ascent step (no (n, n, n) stacks), so about
    n^3 overall; `benchmarks/bench_model.py` measures it. From n = `WARM_REFINE_N`
    on, each c' ascent of a local search starts at the direction where the
    previous evaluation's ascent ended (it then takes a few steps, not ~35);
    below, every evaluation starts cold, as the shipped arms' bounds always did. BLAS runs on one
    thread meanwhile (`threadpoolctl`): the work is many small matrices, which
    threaded BLAS slows down, badly so on a busy machine (7x for a 50 x 50 SVD).

    Args:
        axes: `(S, n) joint angles -> (S, 3, n)` joint axes in the world frame.
        J: (n,) joint-side rotor inertias [kg m^2].
        N: (n,) gear ratios [-].
        lower: (n,) lower joint limits [rad] (finite).
        upper: (n,) upper joint limits [rad] (finite).
        samples: number of Sobol samples (rounded up to a power of two).
        seed: seed of the scrambled sequence.
        refine: number of best samples refined by bounded Powell, per quantity.
        progress: called with the fraction of the work done, 0 first and 1 last.
        axes_one: `(n,) joint angles -> (3, n)` axes of one configuration (e.g. Pinocchio's,
            faster than `axes` on one row); the local searches use it from n = `WARM_REFINE_N`.

    Returns:
        The bounds and where they were attained.
    """
    with threadpool_limits(limits=1, user_api="blas"):
        return _workspace_bounds(axes, J, N, lower, upper, samples, seed, refine, progress, axes_one)


def _workspace_bounds(
    axes: AxesFn,
    J: np.ndarray,
    N: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    samples: int,
    seed: int,
    refine: int,
    progress: ProgressFn | None,
    axes_one: Callable[[np.ndarray], np.ndarray] | None,
) -> Bounds:
    report = progress if progress is not None else (lambda _f: None)
    report(0.0)
    n = len(J)
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    Q, free = workspace_sample(lower, upper, samples, seed)
    q_fixed = Q[-1].copy()  # every joint at 0 (clipped into its range): the sample's last row
    runs = len(QUANTITIES) * refine if free.size else 0
    # The sample takes about as long as the refinement runs together: half of the bar each.
    sample_share = 0.5 if runs else 1.0
    parts = []
    step = _chunk(n)
    for i in range(0, Q.shape[0], step):
        parts.append(_evaluate(axes, Q[i : i + step], J, N))
        report(sample_share * min(i + step, Q.shape[0]) / Q.shape[0])
    values = {k: np.concatenate([p[k] for p in parts]) for k in QUANTITIES}

    local_axes: AxesFn = axes
    if axes_one is not None and n >= WARM_REFINE_N:
        one = axes_one

        def local_axes(Q: np.ndarray) -> np.ndarray:
            return np.array(one(Q[0]))[None]

    # (name, sign): refine towards the extreme, sign +1 maximises.
    signs = {"lam_lo": -1.0, "lam_hi": 1.0, "T_max": 1.0, "c_prime": 1.0}
    result: dict[str, float] = {}
    where: dict[str, np.ndarray] = {}
    done = 0
    for name in QUANTITIES:
        vals, sign = values[name], signs[name]
        order = np.argsort(-sign * vals)
        best_val = float(vals[order[0]])
        best_q = Q[order[0]].copy()
        if free.size and refine > 0:
            for s in order[:refine]:
                # Large chains: each c' ascent of the local search starts where the previous
                # (nearby) one ended, which takes a few steps instead of ~35 from the cold start.
                memory: dict[str, np.ndarray] | None = {} if n >= WARM_REFINE_N else None

                def objective(
                    x: np.ndarray, name: str = name, sign: float = sign, memory: dict | None = memory
                ) -> float:
                    q = q_fixed.copy()
                    q[free] = x
                    # One start in the local search (the sample already used three).
                    value = _evaluate(local_axes, q[None, :], J, N, (name,), starts=1, memory=memory)[name][0]
                    return -sign * float(value)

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
                done += 1
                report(sample_share + (1.0 - sample_share) * done / runs)
        result[name] = best_val
        where[name] = best_q
    method = (
        "scrambled Sobol sample of the angles of joints 1..n-2 (0-based; the paper's q_2..q_n-1) "
        f"({Q.shape[0]} configurations, seed {seed}) "
        f"+ bounded Powell refinement of the {refine} best per quantity; "
        f"c' by alternating ascent over (u, w, y)"
    )
    report(1.0)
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
