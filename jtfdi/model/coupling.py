"""Workspace bounds of the entries of T and Td, joint by joint: the couplings the cascade bound uses.

The per-joint (cascade) thresholds of `jtfdi.detection.rotor.thresholds` bound the
observer error row by row of the unit lower-triangular structure. They need,
over the joint range, the largest

- `|T_ij| = |z_i . z_j| / |N_i|` (i > j): how much of joint j's error leaks into
  joint i through `s = T^-1 p`, and
- `|z_m . (z_i x z_j)|` (i > m > j): the entries of `Td(q, e_m)` times `N_i`, which
  couple joint i to the product of the errors and velocities of the joints before it
  (ERRATA section 1: `Td_ij = (1/N_i) sum_{m=j+1}^{i-1} v_m z_m . (z_i x z_j)`).

Both are found on the same scrambled Sobol sample of `q_2 .. q_{n-1}` as
`Robot.bounds()`. An entry that is constant over the sample (parallel or
perpendicular axes: a structural 0 or 1) is taken as that constant; any other
is the sampled maximum plus a margin of 5 % of it, and never more than the
exact bound 1 of a product of unit vectors.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .bounds import workspace_sample

AxesFn = Callable[[np.ndarray], np.ndarray]

#: Relative margin on an entry that varies over the sample.
MARGIN = 0.05


@dataclass(frozen=True)
class CouplingBounds:
    """Joint-by-joint bounds of the couplings in T and Td over the joint range.

    Attributes:
        dot: (n, n) bound of `|z_i . z_j|` for i > j (zero on and above the diagonal) [-].
        triple: (n, n, n) bound of `|z_m . (z_i x z_j)|` at `[i, m, j]` for i > m > j,
            zero elsewhere [-].
        samples: number of configurations sampled.
        seed: seed of the sample.
        method: how the bounds were found.
    """

    dot: np.ndarray
    triple: np.ndarray
    samples: int
    seed: int
    method: str

    def T_abs(self, gear_ratio: np.ndarray) -> np.ndarray:
        """(n, n) bound of `|T_ij|` = `dot / |N_i|` below the diagonal [-]."""
        return self.dot / np.abs(np.asarray(gear_ratio, dtype=float))[:, None]


def _finish(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Bounds of |x| from the sampled range [lo, hi] of x (see the module docstring)."""
    top = np.maximum(np.abs(lo), np.abs(hi))
    constant = (hi - lo) <= 1e-12
    return np.where(constant, top, np.minimum(1.0, top * (1.0 + MARGIN)))


def coupling_bounds(
    *, axes: AxesFn, n: int, lower: np.ndarray, upper: np.ndarray, samples: int = 2048, seed: int = 0
) -> CouplingBounds:
    """Bounds of the couplings of T and Td over the box `lower <= q <= upper`.

    Args:
        axes: `(S, n) joint angles -> (S, 3, n)` joint axes in the world frame.
        n: number of joints.
        lower: (n,) lower joint limits [rad] (finite).
        upper: (n,) upper joint limits [rad] (finite).
        samples: number of Sobol samples (rounded up to a power of two).
        seed: seed of the scrambled sequence.

    Returns:
        The bounds.
    """
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    Q, _ = workspace_sample(lower, upper, samples, seed)  # the sample of Robot.bounds()
    idx = np.arange(n)
    below = idx[:, None] > idx[None, :]
    # between[i, m, j] = i > m > j
    between = (idx[:, None, None] > idx[None, :, None]) & (idx[None, :, None] > idx[None, None, :])
    dot_lo = np.full((n, n), np.inf)
    dot_hi = np.full((n, n), -np.inf)
    tri_lo = np.full((n, n, n), np.inf)
    tri_hi = np.full((n, n, n), -np.inf)
    # Chunks keep the (chunk, n, n, n) stack near 32 MB.
    chunk = max(1, int(2**22 // max(n**3, 1)))
    for start in range(0, Q.shape[0], chunk):
        Z = axes(Q[start : start + chunk])  # (S, 3, n)
        G = np.einsum("sai,saj->sij", Z, Z)
        dot_lo = np.minimum(dot_lo, G.min(axis=0))
        dot_hi = np.maximum(dot_hi, G.max(axis=0))
        cross = np.cross(Z[:, :, :, None], Z[:, :, None, :], axis=1)  # (S, 3, n, n): z_i x z_j
        D = np.einsum("sam,saij->simj", Z, cross)  # [s, i, m, j] = z_m . (z_i x z_j)
        tri_lo = np.minimum(tri_lo, D.min(axis=0))
        tri_hi = np.maximum(tri_hi, D.max(axis=0))
    dot = np.where(below, _finish(dot_lo, dot_hi), 0.0)
    triple = np.where(between, _finish(tri_lo, tri_hi), 0.0)
    method = (
        "scrambled Sobol sample of the angles of joints 1..n-2 (0-based; the paper's q_2..q_n-1) "
        f"({Q.shape[0]} configurations, seed {seed}); "
        f"constant entries exact, others the sampled maximum + {100 * MARGIN:g} %, at most 1"
    )
    return CouplingBounds(dot=dot, triple=triple, samples=int(Q.shape[0]), seed=seed, method=method)
