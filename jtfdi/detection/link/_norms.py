"""Compiled norms of the link side's guaranteed bound: `||P||`, `||C||` (spectral) and `||g||` per sample.

`LinkObserver`'s bound (threshold (a)) needs, per sample, the spectral norms of
`P = M - J T` and of Pinocchio's Coriolis matrix `C` (the factorisation of
`computeCoriolisMatrix`, `Md = C + C^T`) and the norm of `g`. This builds the
matrices in the world frame (Pinocchio's conventions: spatial vectors linear then
angular; per body the spatial inertia `Y`, its twist `ov`, `S` and `dS = ov x S`,
`B = ov/2 x* Y - Y ov/2 x + (Y ov / 2) x-bar`, composites over the subtree; then
`C_ij = S_i . (Y_j dS_j + B_j S_j)` for `j >= i`, `(Y_i S_i) . dS_j + S_i . (B_i S_j)`
for `j < i`, Pinocchio's two passes written out) and takes `||A||_2 = sqrt(lambda_max(A^T A))`
by power iteration from the previous sample's vector, certified: the iterate's Rayleigh
quotient `theta` is a lower bound, and a Cholesky factorisation of `theta (1 + 1e-11) I - A^T A`
proves the upper one; when it fails after `POWER_STEPS` steps, Jacobi's eigenvalue method
(exact to round-off). Tested against Pinocchio and `numpy.linalg.norm(., 2)`
(tests/detection/test_link_pass.py).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

#: Power steps before the certified estimate gives way to Jacobi's method.
POWER_STEPS = 40
#: Relative slack of the certificate (the norm is exact to half of it).
SLACK = 1e-11


def work_size(n: int) -> int:
    """Length of the scratch of `bound_norms` (and of `matrices`, its first `156 + 99 n`) for n joints."""
    return 156 + 99 * n + 5 * n * n + 2 * n


def _skew_add(A: np.ndarray, r0: int, c0: int, x0: float, x1: float, x2: float) -> None:
    """A[r0:r0+3, c0:c0+3] += skew(x) (skew(x) y = x cross y)."""
    A[r0 + 0, c0 + 1] -= x2
    A[r0 + 0, c0 + 2] += x1
    A[r0 + 1, c0 + 0] += x2
    A[r0 + 1, c0 + 2] -= x0
    A[r0 + 2, c0 + 0] -= x1
    A[r0 + 2, c0 + 1] += x0


def _motion_cross(m: np.ndarray, X: np.ndarray) -> None:
    """X = the 6x6 matrix of `m x .` for a motion m = (v, w): (w x v' + v x w', w x w')."""
    for a in range(6):
        for b in range(6):
            X[a, b] = 0.0
    _skew_add(X, 0, 0, m[3], m[4], m[5])
    _skew_add(X, 0, 3, m[0], m[1], m[2])
    _skew_add(X, 3, 3, m[3], m[4], m[5])


def _rotation(x: float, y: float, zz: float, angle: float, Rot: np.ndarray) -> None:
    """Rot = the rotation by `angle` about the unit axis (x, y, zz) (Rodrigues), as `_link_kernel`."""
    c, s = np.cos(angle), np.sin(angle)
    t = 1.0 - c
    Rot[0, 0] = c + x * x * t
    Rot[0, 1] = x * y * t - zz * s
    Rot[0, 2] = x * zz * t + y * s
    Rot[1, 0] = y * x * t + zz * s
    Rot[1, 1] = c + y * y * t
    Rot[1, 2] = y * zz * t - x * s
    Rot[2, 0] = zz * x * t - y * s
    Rot[2, 1] = zz * y * t + x * s
    Rot[2, 2] = c + zz * zz * t


def _variation(Xs: np.ndarray, Y: np.ndarray, B: np.ndarray) -> None:
    """B = Xs Y - Y X, Pinocchio's `Inertia.variation`, with Xs = -X^T: as A + A^T, A = Xs Y (Y symmetric)."""
    for a in range(6):
        for b in range(6):
            acc = 0.0
            for k in range(6):
                acc += Xs[a, k] * Y[k, b]
            B[a, b] = acc
    for a in range(6):
        B[a, a] *= 2.0
        for b in range(a + 1, 6):
            sym = B[a, b] + B[b, a]
            B[a, b] = sym
            B[b, a] = sym


def _variation_of(Xs: np.ndarray, Y: np.ndarray, B: np.ndarray) -> None:
    """`_variation` on the structural zeros of `Xs` (the force cross product of a motion): the same bits.

    `Xs = [[w x, 0], [v x, w x]]`: row a < 3 has its nonzeros in columns `{0, 1, 2} - {a}`,
    row a >= 3 in `{0, 1, 2} - {a - 3}` and `{3, 4, 5} - {a}`. The terms are added in the
    order of `_variation`'s loop, which only adds exact zeros besides, so every entry is
    the same double (up to the sign of a zero).
    """
    for a in range(6):
        r = a if a < 3 else a - 3
        k1 = 1 if r == 0 else 0
        k2 = 1 if r == 2 else 2
        x1 = Xs[a, k1]
        x2 = Xs[a, k2]
        if a < 3:
            for b in range(6):
                acc = 0.0
                acc += x1 * Y[k1, b]
                acc += x2 * Y[k2, b]
                B[a, b] = acc
        else:
            x3 = Xs[a, k1 + 3]
            x4 = Xs[a, k2 + 3]
            for b in range(6):
                acc = 0.0
                acc += x1 * Y[k1, b]
                acc += x2 * Y[k2, b]
                acc += x3 * Y[k1 + 3, b]
                acc += x4 * Y[k2 + 3, b]
                B[a, b] = acc
    for a in range(6):
        B[a, a] *= 2.0
        for b in range(a + 1, 6):
            sym = B[a, b] + B[b, a]
            B[a, b] = sym
            B[b, a] = sym


def _inertia_times(Yi: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
    """`out = Yi x` on the structural zeros of a spatial inertia (`[[m I, -m cx], [m cx, I_o]]`).

    Row a < 3 skips the off-diagonal zeros of `m I` and the zero diagonal of `-m cx`, row
    a >= 3 that of `m cx`; the remaining terms in the order of the dense loop: the same bits.
    """
    for a in range(6):
        r = a if a < 3 else a - 3
        k1 = 1 if r == 0 else 0
        k2 = 1 if r == 2 else 2
        acc = 0.0
        if a < 3:
            acc += Yi[a, a] * x[a]
            acc += Yi[a, k1 + 3] * x[k1 + 3]
            acc += Yi[a, k2 + 3] * x[k2 + 3]
        else:
            acc += Yi[a, k1] * x[k1]
            acc += Yi[a, k2] * x[k2]
            acc += Yi[a, 3] * x[3]
            acc += Yi[a, 4] * x[4]
            acc += Yi[a, 5] * x[5]
        out[a] = acc


def _motion_times(X: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
    """`out = X x` on the structural zeros of a motion cross product (`[[w x, v x], [0, w x]]`)."""
    for a in range(6):
        r = a if a < 3 else a - 3
        k1 = 1 if r == 0 else 0
        k2 = 1 if r == 2 else 2
        acc = 0.0
        if a < 3:
            acc += X[a, k1] * x[k1]
            acc += X[a, k2] * x[k2]
        acc += X[a, k1 + 3] * x[k1 + 3]
        acc += X[a, k2 + 3] * x[k2 + 3]
        out[a] = acc


def _forward(
    R0: np.ndarray,
    p0: np.ndarray,
    axis: np.ndarray,
    mass: np.ndarray,
    com: np.ndarray,
    inertia: np.ndarray,
    q: np.ndarray,
    v: np.ndarray,
    work: np.ndarray,
    S: np.ndarray,
    dS: np.ndarray,
    z: np.ndarray,
    cms: np.ndarray,
    oo: np.ndarray,
    Y: np.ndarray,
    Bb: np.ndarray,
) -> None:
    """Forward pass of `matrices`: per body `S`, `dS`, `Y`, `B` (world frame), the axes, centres, origins."""
    n = q.shape[0]
    R = work[0:9].reshape((3, 3))
    Rn = work[9:18].reshape((3, 3))
    Bm = work[18:27].reshape((3, 3))
    Rot = work[27:36].reshape((3, 3))
    Ic = work[36:45].reshape((3, 3))
    X = work[45:81].reshape((6, 6))
    Xs = work[81:117].reshape((6, 6))
    o = work[117:120]
    on = work[120:123]
    ov = work[123:129]
    h = work[129:135]
    half = work[135:141]
    for a in range(3):
        o[a] = 0.0
        for b in range(3):
            R[a, b] = 1.0 if a == b else 0.0
    for a in range(6):
        ov[a] = 0.0
    for i in range(n):
        for a in range(6):
            for b in range(6):
                Y[i, a, b] = 0.0
    for i in range(n):
        x, y, zz = axis[i, 0], axis[i, 1], axis[i, 2]
        _rotation(x, y, zz, q[i], Rot)
        for a in range(3):
            on[a] = o[a] + R[a, 0] * p0[i, 0] + R[a, 1] * p0[i, 1] + R[a, 2] * p0[i, 2]
            for b in range(3):
                Bm[a, b] = R[a, 0] * R0[i, 0, b] + R[a, 1] * R0[i, 1, b] + R[a, 2] * R0[i, 2, b]
        for a in range(3):
            z[i, a] = Bm[a, 0] * x + Bm[a, 1] * y + Bm[a, 2] * zz
            for b in range(3):
                Rn[a, b] = Bm[a, 0] * Rot[0, b] + Bm[a, 1] * Rot[1, b] + Bm[a, 2] * Rot[2, b]
        # S_i = (o x z, z); the twist of body i at the origin.
        S[i, 0] = on[1] * z[i, 2] - on[2] * z[i, 1]
        S[i, 1] = on[2] * z[i, 0] - on[0] * z[i, 2]
        S[i, 2] = on[0] * z[i, 1] - on[1] * z[i, 0]
        for a in range(3):
            S[i, 3 + a] = z[i, a]
        for a in range(6):
            ov[a] += S[i, a] * v[i]
        # Spatial inertia in the world frame: [[m I, -m cx], [m cx, Ic - m cx cx]].
        m = mass[i]
        cm = cms[i]
        for a in range(3):
            cm[a] = on[a] + Rn[a, 0] * com[i, 0] + Rn[a, 1] * com[i, 1] + Rn[a, 2] * com[i, 2]
            oo[i, a] = on[a]
        for a in range(3):
            for b in range(3):
                acc = 0.0
                for k in range(3):
                    acc += Rn[a, k] * (
                        inertia[i, k, 0] * Rn[b, 0]
                        + inertia[i, k, 1] * Rn[b, 1]
                        + inertia[i, k, 2] * Rn[b, 2]
                    )
                Ic[a, b] = acc
        Yi = Y[i]
        for a in range(3):
            Yi[a, a] = m
        _skew_add(Yi, 0, 3, -m * cm[0], -m * cm[1], -m * cm[2])
        _skew_add(Yi, 3, 0, m * cm[0], m * cm[1], m * cm[2])
        cc = cm[0] * cm[0] + cm[1] * cm[1] + cm[2] * cm[2]
        for a in range(3):
            for b in range(3):
                # -m cx cx = m (|c|^2 I - c c^T)
                Yi[3 + a, 3 + b] = Ic[a, b] + m * ((cc if a == b else 0.0) - cm[a] * cm[b])
        # dS_i = ov x S_i; B_i = X*(ov/2) Y - Y X(ov/2) + forcecross(Y ov / 2).
        # (The products skip the structural zeros of X, Xs and Y: the same bits as dense loops.)
        _motion_cross(ov, X)
        _motion_times(X, S[i], dS[i])
        for a in range(6):
            half[a] = 0.5 * ov[a]
        _motion_cross(half, X)
        for a in range(6):
            for b in range(6):
                Xs[a, b] = -X[b, a]
        _inertia_times(Yi, half, h)
        _variation_of(Xs, Yi, Bb[i])
        Bi = Bb[i]
        _skew_add(Bi, 0, 3, -h[0], -h[1], -h[2])
        _skew_add(Bi, 3, 0, -h[0], -h[1], -h[2])
        _skew_add(Bi, 3, 3, -h[3], -h[4], -h[5])
        for a in range(3):
            o[a] = on[a]
            for b in range(3):
                R[a, b] = Rn[a, b]


def matrices(
    R0: np.ndarray,
    p0: np.ndarray,
    axis: np.ndarray,
    mass: np.ndarray,
    com: np.ndarray,
    inertia: np.ndarray,
    armature: np.ndarray,
    gravity: np.ndarray,
    J: np.ndarray,
    Ninv: np.ndarray,
    q: np.ndarray,
    v: np.ndarray,
    P: np.ndarray,
    C: np.ndarray,
    g: np.ndarray,
    work: np.ndarray,
) -> None:
    """Fill `P = M - J T` (n, n), Pinocchio's `C` (n, n) and `g` (n,) at one sample (module docstring).

    `work`: scratch of `work_size(n)`.
    """
    n = q.shape[0]
    # Scratch from `work` (`work_size`): no allocation per sample.
    Ag = work[141:147]
    SB = work[147:153]
    MXc = work[153:156]
    at = 156
    S = work[at : at + 6 * n].reshape((n, 6))
    dS = work[at + 6 * n : at + 12 * n].reshape((n, 6))
    F = work[at + 12 * n : at + 18 * n].reshape((n, 6))
    z = work[at + 18 * n : at + 21 * n].reshape((n, 3))
    cms = work[at + 21 * n : at + 24 * n].reshape((n, 3))
    oo = work[at + 24 * n : at + 27 * n].reshape((n, 3))
    Y = work[at + 27 * n : at + 63 * n].reshape((n, 6, 6))
    Bb = work[at + 63 * n : at + 99 * n].reshape((n, 6, 6))
    for a in range(3):
        MXc[a] = 0.0
    _forward(R0, p0, axis, mass, com, inertia, q, v, work, S, dS, z, cms, oo, Y, Bb)
    # Backward pass: composites, C and M (P), g.
    Mt = 0.0
    for i in range(n - 1, -1, -1):
        Yi, Bi = Y[i], Bb[i]
        for a in range(6):
            acc = 0.0
            for b in range(6):
                acc += Yi[a, b] * dS[i, b] + Bi[a, b] * S[i, b]
            F[i, a] = acc
        for j in range(i, n):
            acc = 0.0
            for a in range(6):
                acc += S[i, a] * F[j, a]
            C[i, j] = acc
        # Y_i, a composite of spatial inertias, keeps their structural zeros.
        _inertia_times(Yi, S[i], Ag)
        for a in range(6):
            sb = 0.0
            for b in range(6):
                sb += S[i, b] * Bi[b, a]
            SB[a] = sb
        for j in range(i):
            acc = 0.0
            for a in range(6):
                acc += Ag[a] * dS[j, a] + SB[a] * S[j, a]
            C[i, j] = acc
        # M_ji = S_j . (Y_i S_i) for j <= i (Y_i the composite of i's subtree).
        for j in range(i + 1):
            acc = 0.0
            for a in range(6):
                acc += S[j, a] * Ag[a]
            P[j, i] = acc
            P[i, j] = acc
        Mt += mass[i]
        for a in range(3):
            MXc[a] += mass[i] * cms[i, a]
        d0 = MXc[0] - Mt * oo[i, 0]
        d1 = MXc[1] - Mt * oo[i, 1]
        d2 = MXc[2] - Mt * oo[i, 2]
        c0 = d1 * gravity[2] - d2 * gravity[1]
        c1 = d2 * gravity[0] - d0 * gravity[2]
        c2 = d0 * gravity[1] - d1 * gravity[0]
        g[i] = -(z[i, 0] * c0 + z[i, 1] * c1 + z[i, 2] * c2)
        if i > 0:
            for a in range(6):
                for b in range(6):
                    Y[i - 1, a, b] += Yi[a, b]
                    Bb[i - 1, a, b] += Bi[a, b]
    for i in range(n):
        P[i, i] += armature[i] - J[i]
        for j in range(i):
            P[i, j] -= J[i] * Ninv[i] * (z[i, 0] * z[j, 0] + z[i, 1] * z[j, 1] + z[i, 2] * z[j, 2])


def _positive_definite(A: np.ndarray, L: np.ndarray) -> bool:
    """Whether the symmetric A (n, n) is positive definite: its Cholesky factorisation exists (L: scratch)."""
    n = A.shape[0]
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return False
        d = math.sqrt(d)
        L[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
    return True


def _jacobi_max(G: np.ndarray, A: np.ndarray) -> float:
    """The largest eigenvalue of the symmetric G by cyclic Jacobi rotations (A: scratch)."""
    n = G.shape[0]
    for a in range(n):
        for b in range(n):
            A[a, b] = G[a, b]
    for _ in range(100):
        off = 0.0
        diag = 0.0
        for a in range(n):
            diag += A[a, a] * A[a, a]
            for b in range(a + 1, n):
                off += A[a, b] * A[a, b]
        if off <= 1e-32 * diag:
            break
        for p in range(n - 1):
            for r in range(p + 1, n):
                apr = A[p, r]
                if apr == 0.0:
                    continue
                theta = (A[r, r] - A[p, p]) / (2.0 * apr)
                t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(n):
                    akp, akr = A[k, p], A[k, r]
                    A[k, p] = c * akp - s * akr
                    A[k, r] = s * akp + c * akr
                for k in range(n):
                    apk, ark = A[p, k], A[r, k]
                    A[p, k] = c * apk - s * ark
                    A[r, k] = s * apk + c * ark
    best = A[0, 0]
    for a in range(1, n):
        if A[a, a] > best:
            best = A[a, a]
    return best


def norm2(A: np.ndarray, x: np.ndarray, G: np.ndarray, W: np.ndarray, L: np.ndarray, y: np.ndarray) -> float:
    """Spectral norm of A (n, n), certified to `SLACK / 2` relative (module docstring).

    `x` (n,): the start vector, left at the iterate (the next sample's start); `G`, `W`, `L`
    (n, n) and `y` (n,): scratch.
    """
    n = A.shape[0]
    big = 0.0
    for a in range(n):
        for b in range(a + 1):
            s = 0.0
            for k in range(n):
                s += A[k, a] * A[k, b]
            G[a, b] = s
            G[b, a] = s
            if abs(s) > big:
                big = abs(s)
    if big == 0.0:
        return 0.0
    nx = 0.0
    for a in range(n):
        nx += x[a] * x[a]
    if not nx > 0.0:
        for a in range(n):
            x[a] = 1.0
        nx = float(n)
    nx = math.sqrt(nx)
    for a in range(n):
        x[a] /= nx
    for _ in range(POWER_STEPS):
        theta = 0.0
        ny = 0.0
        for a in range(n):
            s = 0.0
            for b in range(n):
                s += G[a, b] * x[b]
            y[a] = s
            theta += x[a] * s
            ny += s * s
        if not ny > 0.0:
            break
        ny = math.sqrt(ny)
        for a in range(n):
            x[a] = y[a] / ny
        sigma = theta * (1.0 + SLACK)
        # For a unit x, theta <= ||G x|| <= ||G x||^2 / theta <= lambda_max (the last a mean of
        # the eigenvalues weighted by c_i^2 lambda_i): a sigma below ny^2 / theta (by far more than
        # the factorisation's rounding, ~n^2 eps (sigma + n big)) cannot be certified; skip the
        # factorisation that would fail (the same steps and result, fewer Cholesky attempts).
        if theta > 0.0 and not sigma + 1e-12 * (sigma + n * big) < ny * (ny / theta):
            for a in range(n):
                for b in range(n):
                    W[a, b] = -G[a, b]
                W[a, a] += sigma
            if _positive_definite(W, L):
                return math.sqrt(theta)
    return math.sqrt(max(_jacobi_max(G, W), 0.0))


def bound_norms(
    R0: np.ndarray,
    p0: np.ndarray,
    axis: np.ndarray,
    mass: np.ndarray,
    com: np.ndarray,
    inertia: np.ndarray,
    armature: np.ndarray,
    gravity: np.ndarray,
    J: np.ndarray,
    Ninv: np.ndarray,
    q: np.ndarray,
    v: np.ndarray,
    xP: np.ndarray,
    xC: np.ndarray,
    work: np.ndarray,
) -> tuple[float, float]:
    """`(m, s) = (||P|| ||qd||, ||C|| ||qd|| + ||g||)` at one sample (`LinkObserver.terms`'s norms).

    `xP`, `xC` (n,): the power iterations' start vectors, updated; `work`: scratch of `work_size(n)`.
    """
    n = q.shape[0]
    at = 156 + 99 * n
    nn = n * n
    P = work[at : at + nn].reshape((n, n))
    C = work[at + nn : at + 2 * nn].reshape((n, n))
    G = work[at + 2 * nn : at + 3 * nn].reshape((n, n))
    W = work[at + 3 * nn : at + 4 * nn].reshape((n, n))
    L = work[at + 4 * nn : at + 5 * nn].reshape((n, n))
    g = work[at + 5 * nn : at + 5 * nn + n]
    y = work[at + 5 * nn + n : at + 5 * nn + 2 * n]
    matrices(R0, p0, axis, mass, com, inertia, armature, gravity, J, Ninv, q, v, P, C, g, work)
    speed = 0.0
    gg = 0.0
    for i in range(n):
        speed += v[i] * v[i]
        gg += g[i] * g[i]
    speed = math.sqrt(speed)
    m = norm2(P, xP, G, W, L, y) * speed
    c = norm2(C, xC, G, W, L, y) * speed
    return m, c + math.sqrt(gg)


def terms_from(v: np.ndarray, work: np.ndarray, p: np.ndarray, beta: np.ndarray) -> None:
    """`p = P qd`, `beta = C^T qd - g` from the matrices the last `bound_norms` left in `work`.

    The same quantities as `_link_kernel.terms_into` (equal to rounding, ~1e-15 relative;
    tests/detection/test_link_pass.py), without a second pass over the chain.
    """
    n = v.shape[0]
    at = 156 + 99 * n
    nn = n * n
    P = work[at : at + nn].reshape((n, n))
    C = work[at + nn : at + 2 * nn].reshape((n, n))
    g = work[at + 5 * nn : at + 5 * nn + n]
    for i in range(n):
        acc = 0.0
        ctv = 0.0
        for j in range(n):
            acc += P[i, j] * v[j]
            ctv += C[j, i] * v[j]
        p[i] = acc
        beta[i] = ctv - g[i]


_COMPILED: list[Any] = []


def compiled() -> Any:
    """The numba-compiled `bound_norms` (compiled on first use, cached on disk)."""
    if not _COMPILED:
        from numba import njit

        names = (
            "_skew_add",
            "_motion_cross",
            "_rotation",
            "_variation",
            "_variation_of",
            "_inertia_times",
            "_motion_times",
            "_forward",
            "matrices",
            "_positive_definite",
            "_jacobi_max",
            "norm2",
        )
        for name in names:
            globals()[name] = njit(cache=True, nogil=True)(globals()[name])
        _COMPILED.append(njit(cache=True, nogil=True)(bound_norms))
        globals()["terms_from"] = njit(cache=True, nogil=True)(terms_from)
    return _COMPILED[0]
