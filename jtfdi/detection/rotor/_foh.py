"""Closed form of the observer's first-order-hold step (`observer.foh_matrices`) without a matrix exponential.

Per joint the observer is `x' = A x + B p` with `A = [[-k, 0], [1, -L]]`,
`B = diag(1, k + L)` and the input `p` linear over a step h. With `a = k h`,
`b = L h`, every entry of `[Phi, Ga - Gb, Gb]` is an integral of exponentials
over a simplex, and these have series in `a` and `b` (Dirichlet's integrals
`int_{0<=S<=T<=1} (T - S)^i S^j = i! j! / (i + j + 2)!`):

    g0(x) = int_0^1 e^(-x u) du     = sum_m (-x)^m / (m + 1)!
    g1(x) = int_0^1 u e^(-x u) du   = sum_m (m + 1) (-x)^m / (m + 2)!
    P(a, b) = int int e^(-a (T - S) - b S)     = sum_N h_N(-a, -b) / (N + 2)!
    Q(a, b) = int int T e^(-a (T - S) - b S)   = sum_N (N + 2) h_N(-a, -b) / (N + 3)!

(`h_N` the complete homogeneous polynomial of degree N), and

    Phi = [[e^-a, 0], [h e^-a psi(a - b), e^-b]],  psi(y) = expm1(y) / y
    Ga  = [[h g0(a), 0], [h^2 P, (k + L) h g0(b)]]
    Ga - Gb = [[h g1(a), 0], [h^2 Q, (k + L) h g1(b)]]

The series serve `a, b <= 1` (the usual k h of a designed observer; terms fall
as 1 / N!, summed until they no longer change the sum), the closed forms
`g0 = -expm1(-x) / x`, `g1 = (g0 - e^-x) / x`, `P = (g0(b) - g0(a)) / (a - b)`,
`Q = (g1(b) - g1(a)) / (a - b)` larger arguments when `|a - b| >= 1/4`. Outside
both (`fill` returns False) the caller takes the matrix exponential. The result
matches `scipy.linalg.expm` of the augmented system to 1e-12 of each block's
largest entry (`tests/detection/test_foh.py`): one call costs well under a
microsecond compiled, against some 100 us for `expm`, so a jittered time stamp
(a new step every sample) costs the step no more than a regular one.
"""

from __future__ import annotations

import importlib.util
import math
from typing import Any

import numpy as np

#: Largest `k h` and `L h` the series serve.
SERIES_MAX = 1.0
#: Smallest `|k - L| h` the closed-form divided differences serve above `SERIES_MAX`.
SPLIT_MIN = 0.25
TERMS = 40
_COMPILED: list[Any] = []


def fill(fm: np.ndarray, k: float, L: np.ndarray, dt: float) -> bool:
    """Write `foh_matrices(k, L, dt)` into `fm` ((n, 2, 6)) in closed form; False if it cannot.

    One self-contained function (numba compiles and caches it as it is, `compiled_fill`).

    Args:
        fm: (n, 2, 6) output `[Phi, Ga - Gb, Gb]` per joint.
        k: observer gain [1/s].
        L: (n,) gains [1/s].
        dt: step h [s] (> 0).

    Returns:
        True when every joint was written; False (fm partly written) when some `(k h, L h)`
        lies outside the series and the closed form: take the matrix exponential then.
    """
    a = k * dt
    ea = math.exp(-a)
    g = np.empty(4)  # g0(a), g1(a), g0(b), g1(b)
    for i in range(L.shape[0]):
        li = L[i]
        b = li * dt
        for j in range(2):
            x = a if j == 0 else b
            if x <= SERIES_MAX:
                g0 = 0.0
                g1 = 0.0
                term = 1.0  # (-x)^m / (m + 1)!
                for m in range(TERMS):
                    g0 += term
                    g1 += term * (m + 1) / (m + 2)
                    if m > 2 and abs(term) <= 1e-18 * abs(g0):
                        break
                    term *= -x / (m + 2)
            else:
                g0 = -math.expm1(-x) / x
                g1 = (g0 - math.exp(-x)) / x
            g[2 * j] = g0
            g[2 * j + 1] = g1
        if a <= SERIES_MAX and b <= SERIES_MAX:
            p = 0.0
            q = 0.0
            hN = 1.0  # h_N(-a, -b)
            yN = 1.0  # (-b)^N
            fact = 2.0  # (N + 2)!
            for N in range(TERMS):
                tp = hN / fact
                p += tp
                q += tp * (N + 2) / (N + 3)
                if N > 2 and abs(tp) <= 1e-18 * abs(p):
                    break
                yN *= -b
                hN = -a * hN + yN
                fact *= N + 3
        elif abs(a - b) >= SPLIT_MIN:
            p = (g[2] - g[0]) / (a - b)
            q = (g[3] - g[1]) / (a - b)
        else:
            return False
        y = a - b
        psi = 1.0 if y == 0.0 else math.expm1(y) / y
        kl = (k + li) * dt
        d00 = dt * g[1]
        d10 = dt * dt * q
        d11 = kl * g[3]
        fm[i, 0, 0] = ea
        fm[i, 0, 1] = 0.0
        fm[i, 0, 2] = d00
        fm[i, 0, 3] = 0.0
        fm[i, 0, 4] = dt * g[0] - d00
        fm[i, 0, 5] = 0.0
        fm[i, 1, 0] = dt * ea * psi
        fm[i, 1, 1] = math.exp(-b)
        fm[i, 1, 2] = d10
        fm[i, 1, 3] = d11
        fm[i, 1, 4] = dt * dt * p - d10
        fm[i, 1, 5] = kl * g[2] - d11
    return True


def compiled_fill() -> Any:
    """`fill` compiled by numba when it is installed (cached on disk), else the Python function."""
    if not _COMPILED:
        if importlib.util.find_spec("numba") is None:
            _COMPILED.append(fill)
        else:
            from numba import njit

            _COMPILED.append(njit(cache=True, nogil=True)(fill))
    return _COMPILED[0]
