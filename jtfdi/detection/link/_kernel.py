"""Compiled link-side terms `p = (M - J T) qd`, `beta = C^T qd - g` of a serial revolute chain, per sample.

One forward pass per sample (numba, no Pinocchio call), with the spatial
algebra in the world frame (Featherstone's conventions, force and motion
vectors about the world origin). Per joint i: axis `z_i`, origin `o_i`,
motion subspace `S_i = (z_i, o_i x z_i)`; per body j: twist `V_j`, momentum
`h_j` (angular about the origin, linear); `H_i = sum_{j >= i} h_j`. Then

    (M qd)_i   = S_i . H_i + armature_i qd_i                       (the joint's share of the momentum)
    (C^T qd)_i = -(S_i x V_i) . H_i                                (= d/dq_i of the kinetic energy, for
                                                                    Pinocchio's C, Md = C + C^T)
    g_i        = -z_i . ((sum_{j >= i} m_j x_j - o_i sum m_j) x g_vec)

and the rotor term `(J T qd)_i = J_i (qd_i + z_i . w_{i-1} / N_i)` (`T = I + (Z^T Z) * mask`,
model/kinematics.py), `w_{i-1}` the angular velocity of body i-1. Tested against Pinocchio's CRBA,
Coriolis matrix and gravity and `Robot.T` (tests/detection/test_link.py).
"""

from __future__ import annotations

import importlib.util
from typing import Any

import numpy as np
import pinocchio as pin

from ...model.kinematics import local_axes

AVAILABLE = importlib.util.find_spec("numba") is not None


def chain_arrays(model: pin.Model) -> tuple[np.ndarray, ...]:
    """The constants of the kernel from a Pinocchio model of n revolute joints, joint i child of i-1.

    Returns:
        `(R0, p0, axis, mass, com, inertia, armature, gravity)`: (n, 3, 3) placement rotations,
        (n, 3) placement translations, (n, 3) local axes, (n,) masses [kg], (n, 3) centres of mass
        in the joint frames [m], (n, 3, 3) inertias about them [kg m^2], (n,) armatures [kg m^2],
        (3,) gravity [m/s^2].
    """
    n = model.njoints - 1
    R0 = np.array([model.jointPlacements[i].rotation for i in range(1, n + 1)])
    p0 = np.array([model.jointPlacements[i].translation for i in range(1, n + 1)])
    mass = np.array([model.inertias[i].mass for i in range(1, n + 1)])
    com = np.array([model.inertias[i].lever for i in range(1, n + 1)])
    inertia = np.array([model.inertias[i].inertia for i in range(1, n + 1)])
    return (
        np.ascontiguousarray(R0),
        np.ascontiguousarray(p0),
        np.ascontiguousarray(local_axes(model)),
        mass,
        np.ascontiguousarray(com),
        np.ascontiguousarray(inertia),
        np.asarray(model.armature, dtype=float).copy(),
        np.asarray(model.gravity.linear, dtype=float).copy(),
    )


def _cross(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


def terms_batch(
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
    Q: np.ndarray,
    V: np.ndarray,
    P: np.ndarray,
    B: np.ndarray,
) -> None:
    """Fill `P[k] = (M - J T)(q_k) v_k` and `B[k] = C^T(q_k, v_k) v_k - g(q_k)` per row k (module docstring).

    Written out in scalars into preallocated buffers: no allocation inside the loop.
    """
    work = np.empty(93 + 21 * Q.shape[1])  # work_size(n)
    terms_into(R0, p0, axis, mass, com, inertia, armature, gravity, J, Ninv, Q, V, P, B, work)


def work_size(n: int) -> int:
    """Length of the scratch array of `terms_into` for n joints."""
    return 93 + 21 * n  # 5 (3, 3), 7 (n, 3) and 16 (3,) arrays


def terms_into(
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
    Q: np.ndarray,
    V: np.ndarray,
    P: np.ndarray,
    B: np.ndarray,
    work: np.ndarray,
) -> None:
    """`terms_batch` with its per-joint rows carved from `work` (`work_size`): no allocation.

    The streaming step calls it once per sample. The 3-vectors and 3x3 matrices carried from
    joint to joint are scalars (registers, not stores through arrays that might alias), each
    written out in the order of the loops it replaces (`_cross(a, b)` is
    `(a1 b2 - a2 b1, a2 b0 - a0 b2, a0 b1 - a1 b0)`): the same operations, the same bits.
    """
    T, n = Q.shape
    at = 45  # (the first 45 and the last 48 entries of `work` are unused: the old 3x3 and 3-vectors)
    step = 3 * n
    o = work[at : at + step].reshape((n, 3))
    z = work[at + step : at + 2 * step].reshape((n, 3))
    w = work[at + 2 * step : at + 3 * step].reshape((n, 3))
    vo = work[at + 3 * step : at + 4 * step].reshape((n, 3))  # velocity of the point of body i at the origin
    hw = work[at + 4 * step : at + 5 * step].reshape((n, 3))  # angular momentum of body i about the origin
    hl = work[at + 5 * step : at + 6 * step].reshape((n, 3))  # linear momentum of body i
    mx = work[at + 6 * step : at + 7 * step].reshape((n, 3))  # m_i x_i
    for k in range(T):
        # R = R_{i-1} (world rotation of the previous body), po = o_{i-1}, wp = w_{i-1}, vp = v(o_{i-1})
        R00, R01, R02, R10, R11, R12, R20, R21, R22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
        po0 = po1 = po2 = 0.0
        wp0 = wp1 = wp2 = 0.0
        vp0 = vp1 = vp2 = 0.0
        for i in range(n):
            x, y, zz = axis[i, 0], axis[i, 1], axis[i, 2]
            c, s = np.cos(Q[k, i]), np.sin(Q[k, i])
            t = 1.0 - c
            T00 = c + x * x * t
            T01 = x * y * t - zz * s
            T02 = x * zz * t + y * s
            T10 = y * x * t + zz * s
            T11 = c + y * y * t
            T12 = y * zz * t - x * s
            T20 = zz * x * t - y * s
            T21 = zz * y * t + x * s
            T22 = c + zz * zz * t
            qd = V[k, i]
            # o_i = o_{i-1} + R_{i-1} p0_i; B = R_{i-1} R0_i
            px, py, pz = p0[i, 0], p0[i, 1], p0[i, 2]
            o0 = po0 + R00 * px + R01 * py + R02 * pz
            o1 = po1 + R10 * px + R11 * py + R12 * pz
            o2 = po2 + R20 * px + R21 * py + R22 * pz
            A00, A01, A02 = R0[i, 0, 0], R0[i, 0, 1], R0[i, 0, 2]
            A10, A11, A12 = R0[i, 1, 0], R0[i, 1, 1], R0[i, 1, 2]
            A20, A21, A22 = R0[i, 2, 0], R0[i, 2, 1], R0[i, 2, 2]
            B00 = R00 * A00 + R01 * A10 + R02 * A20
            B01 = R00 * A01 + R01 * A11 + R02 * A21
            B02 = R00 * A02 + R01 * A12 + R02 * A22
            B10 = R10 * A00 + R11 * A10 + R12 * A20
            B11 = R10 * A01 + R11 * A11 + R12 * A21
            B12 = R10 * A02 + R11 * A12 + R12 * A22
            B20 = R20 * A00 + R21 * A10 + R22 * A20
            B21 = R20 * A01 + R21 * A11 + R22 * A21
            B22 = R20 * A02 + R21 * A12 + R22 * A22
            z0 = B00 * x + B01 * y + B02 * zz
            z1 = B10 * x + B11 * y + B12 * zz
            z2 = B20 * x + B21 * y + B22 * zz
            # Rn = B Rot: the world rotation of body i
            R00 = B00 * T00 + B01 * T10 + B02 * T20
            R01 = B00 * T01 + B01 * T11 + B02 * T21
            R02 = B00 * T02 + B01 * T12 + B02 * T22
            R10 = B10 * T00 + B11 * T10 + B12 * T20
            R11 = B10 * T01 + B11 * T11 + B12 * T21
            R12 = B10 * T02 + B11 * T12 + B12 * T22
            R20 = B20 * T00 + B21 * T10 + B22 * T20
            R21 = B20 * T01 + B21 * T11 + B22 * T21
            R22 = B20 * T02 + B21 * T12 + B22 * T22
            d0, d1, d2 = o0 - po0, o1 - po1, o2 - po2
            w0, w1, w2 = wp0 + z0 * qd, wp1 + z1 * qd, wp2 + z2 * qd
            # Velocity of o_i: that of o_{i-1} plus w_{i-1} x (o_i - o_{i-1}) (joint i does not move it).
            vp0 = vp0 + (wp1 * d2 - wp2 * d1)
            vp1 = vp1 + (wp2 * d0 - wp0 * d2)
            vp2 = vp2 + (wp0 * d1 - wp1 * d0)
            cx, cy, cz = com[i, 0], com[i, 1], com[i, 2]
            r0 = R00 * cx + R01 * cy + R02 * cz
            r1 = R10 * cx + R11 * cy + R12 * cz
            r2 = R20 * cx + R21 * cy + R22 * cz
            xc0, xc1, xc2 = o0 + r0, o1 + r1, o2 + r2
            vc0 = vp0 + (w1 * r2 - w2 * r1)
            vc1 = vp1 + (w2 * r0 - w0 * r2)
            vc2 = vp2 + (w0 * r1 - w1 * r0)
            m = mass[i]
            hl0, hl1, hl2 = m * vc0, m * vc1, m * vc2
            mx[i, 0], mx[i, 1], mx[i, 2] = m * xc0, m * xc1, m * xc2
            # Angular momentum about the centre: Rn I Rn^T w.
            I00, I01, I02 = inertia[i, 0, 0], inertia[i, 0, 1], inertia[i, 0, 2]
            I10, I11, I12 = inertia[i, 1, 0], inertia[i, 1, 1], inertia[i, 1, 2]
            I20, I21, I22 = inertia[i, 2, 0], inertia[i, 2, 1], inertia[i, 2, 2]
            M00 = R00 * I00 + R01 * I10 + R02 * I20
            M01 = R00 * I01 + R01 * I11 + R02 * I21
            M02 = R00 * I02 + R01 * I12 + R02 * I22
            M10 = R10 * I00 + R11 * I10 + R12 * I20
            M11 = R10 * I01 + R11 * I11 + R12 * I21
            M12 = R10 * I02 + R11 * I12 + R12 * I22
            M20 = R20 * I00 + R21 * I10 + R22 * I20
            M21 = R20 * I01 + R21 * I11 + R22 * I21
            M22 = R20 * I02 + R21 * I12 + R22 * I22
            e0 = R00 * w0 + R10 * w1 + R20 * w2
            e1 = R01 * w0 + R11 * w1 + R21 * w2
            e2 = R02 * w0 + R12 * w1 + R22 * w2
            hw[i, 0] = M00 * e0 + M01 * e1 + M02 * e2 + (xc1 * hl2 - xc2 * hl1)
            hw[i, 1] = M10 * e0 + M11 * e1 + M12 * e2 + (xc2 * hl0 - xc0 * hl2)
            hw[i, 2] = M20 * e0 + M21 * e1 + M22 * e2 + (xc0 * hl1 - xc1 * hl0)
            hl[i, 0], hl[i, 1], hl[i, 2] = hl0, hl1, hl2
            vo[i, 0] = vp0 - (w1 * o2 - w2 * o1)
            vo[i, 1] = vp1 - (w2 * o0 - w0 * o2)
            vo[i, 2] = vp2 - (w0 * o1 - w1 * o0)
            o[i, 0], o[i, 1], o[i, 2] = o0, o1, o2
            z[i, 0], z[i, 1], z[i, 2] = z0, z1, z2
            w[i, 0], w[i, 1], w[i, 2] = w0, w1, w2
            po0, po1, po2 = o0, o1, o2
            wp0, wp1, wp2 = w0, w1, w2
        Hw0 = Hw1 = Hw2 = 0.0
        Hl0 = Hl1 = Hl2 = 0.0
        MX0 = MX1 = MX2 = 0.0
        Mt = 0.0
        g0, g1, g2 = gravity[0], gravity[1], gravity[2]
        for i in range(n - 1, -1, -1):
            Hw0 += hw[i, 0]
            Hw1 += hw[i, 1]
            Hw2 += hw[i, 2]
            Hl0 += hl[i, 0]
            Hl1 += hl[i, 1]
            Hl2 += hl[i, 2]
            MX0 += mx[i, 0]
            MX1 += mx[i, 1]
            MX2 += mx[i, 2]
            Mt += mass[i]
            o0, o1, o2 = o[i, 0], o[i, 1], o[i, 2]
            z0, z1, z2 = z[i, 0], z[i, 1], z[i, 2]
            w0, w1, w2 = w[i, 0], w[i, 1], w[i, 2]
            sv0 = o1 * z2 - o2 * z1  # linear part of S_i: o_i x z_i
            sv1 = o2 * z0 - o0 * z2
            sv2 = o0 * z1 - o1 * z0
            qd = V[k, i]
            momentum = armature[i] * qd
            momentum += z0 * Hw0 + sv0 * Hl0
            momentum += z1 * Hw1 + sv1 * Hl1
            momentum += z2 * Hw2 + sv2 * Hl2
            coupling = 0.0  # z_i . w_{i-1}: (T v)_i = v_i + coupling / N_i
            if i > 0:
                coupling += z0 * w[i - 1, 0]
                coupling += z1 * w[i - 1, 1]
                coupling += z2 * w[i - 1, 2]
            P[k, i] = momentum - J[i] * (qd + coupling * Ninv[i])
            # S_i x V_i = (z x w, z x vo + sv x w); (C^T v)_i = -(S_i x V_i) . H_i.
            u0, u1, u2 = vo[i, 0], vo[i, 1], vo[i, 2]
            ctv = 0.0
            ctv -= (z1 * w2 - z2 * w1) * Hw0 + ((z1 * u2 - z2 * u1) + (sv1 * w2 - sv2 * w1)) * Hl0
            ctv -= (z2 * w0 - z0 * w2) * Hw1 + ((z2 * u0 - z0 * u2) + (sv2 * w0 - sv0 * w2)) * Hl1
            ctv -= (z0 * w1 - z1 * w0) * Hw2 + ((z0 * u1 - z1 * u0) + (sv0 * w1 - sv1 * w0)) * Hl2
            d0, d1, d2 = MX0 - Mt * o0, MX1 - Mt * o1, MX2 - Mt * o2
            g = -(z0 * (d1 * g2 - d2 * g1) + z1 * (d2 * g0 - d0 * g2) + z2 * (d0 * g1 - d1 * g0))
            B[k, i] = ctv - g


def advance_batch(
    t: np.ndarray,
    P: np.ndarray,
    TJ: np.ndarray,
    B: np.ndarray,
    K: np.ndarray,
    held: bool,
    rest: bool,
    skip: np.ndarray,
    r: np.ndarray,
) -> None:
    """The residual recursion of `LinkObserver._advance` along rows (without the bound's filters).

    Rows with `skip` (absurd samples) hold the residual and are not used; `r` (T, n) is filled.
    """
    T, n = P.shape
    cur = np.zeros(n)
    prev = -1
    for k in range(T):
        if not skip[k]:
            if prev < 0:
                for i in range(n):
                    cur[i] = -(TJ[k, i] + B[k, i]) if rest else 0.0
            else:
                h = t[k] - t[prev]
                for i in range(n):
                    a = np.exp(-K[i] * h)
                    torque = TJ[prev, i] if held else 0.5 * (TJ[k, i] + TJ[prev, i])
                    cur[i] = a * cur[i] + (1.0 - a) * (
                        (P[k, i] - P[prev, i]) / h - torque - 0.5 * (B[k, i] + B[prev, i])
                    )
            prev = k
        for i in range(n):
            r[k, i] = cur[i]


_COMPILED: list[Any] = []


def compiled() -> Any:
    """The numba-compiled `terms_batch` (compiled on first use, cached on disk)."""
    if not _COMPILED:
        from numba import njit

        cross = njit(cache=True, nogil=True, inline="always")(_cross)
        globals()["_cross"] = cross  # resolved when terms_into compiles: the compiled helper
        into = njit(cache=True, nogil=True)(terms_into)
        globals()["terms_into"] = into
        _COMPILED.append(njit(cache=True, nogil=True)(terms_batch))
        _COMPILED.append(njit(cache=True, nogil=True)(advance_batch))
        _COMPILED.append(into)
    return _COMPILED[0]


def compiled_into() -> Any:
    """The numba-compiled `terms_into`."""
    compiled()
    return _COMPILED[2]


def compiled_advance() -> Any:
    """The numba-compiled `advance_batch`."""
    compiled()
    return _COMPILED[1]
