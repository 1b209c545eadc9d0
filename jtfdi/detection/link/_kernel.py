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
    """`terms_batch` with its scratch arrays carved from `work` (`work_size`): no allocation.

    The streaming step calls it once per sample.
    """
    T, n = Q.shape
    R = work[0:9].reshape((3, 3))
    Bm = work[9:18].reshape((3, 3))
    Rn = work[18:27].reshape((3, 3))
    Rot = work[27:36].reshape((3, 3))
    tmp = work[36:45].reshape((3, 3))
    at = 45
    step = 3 * n
    o = work[at : at + step].reshape((n, 3))
    z = work[at + step : at + 2 * step].reshape((n, 3))
    w = work[at + 2 * step : at + 3 * step].reshape((n, 3))
    vo = work[at + 3 * step : at + 4 * step].reshape((n, 3))  # velocity of the point of body i at the origin
    hw = work[at + 4 * step : at + 5 * step].reshape((n, 3))  # angular momentum of body i about the origin
    hl = work[at + 5 * step : at + 6 * step].reshape((n, 3))  # linear momentum of body i
    mx = work[at + 6 * step : at + 7 * step].reshape((n, 3))  # m_i x_i
    at += 7 * step
    po = work[at : at + 3]
    wp = work[at + 3 : at + 6]
    vp = work[at + 6 : at + 9]
    d = work[at + 9 : at + 12]
    xc = work[at + 12 : at + 15]
    r = work[at + 15 : at + 18]
    c3 = work[at + 18 : at + 21]
    vc = work[at + 21 : at + 24]
    Iw = work[at + 24 : at + 27]
    Hw = work[at + 27 : at + 30]
    Hl = work[at + 30 : at + 33]
    MX = work[at + 33 : at + 36]
    sv = work[at + 36 : at + 39]
    ang = work[at + 39 : at + 42]
    lin = work[at + 42 : at + 45]
    e = work[at + 45 : at + 48]
    for k in range(T):
        for a in range(3):
            po[a] = 0.0
            wp[a] = 0.0
            vp[a] = 0.0
            for b in range(3):
                R[a, b] = 1.0 if a == b else 0.0
        for i in range(n):
            x, y, zz = axis[i, 0], axis[i, 1], axis[i, 2]
            c, s = np.cos(Q[k, i]), np.sin(Q[k, i])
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
            qd = V[k, i]
            for a in range(3):
                # o_i = o_{i-1} + R_{i-1} p0_i; B = R_{i-1} R0_i
                o[i, a] = po[a] + R[a, 0] * p0[i, 0] + R[a, 1] * p0[i, 1] + R[a, 2] * p0[i, 2]
                for b in range(3):
                    Bm[a, b] = R[a, 0] * R0[i, 0, b] + R[a, 1] * R0[i, 1, b] + R[a, 2] * R0[i, 2, b]
            for a in range(3):
                z[i, a] = Bm[a, 0] * x + Bm[a, 1] * y + Bm[a, 2] * zz
                for b in range(3):
                    Rn[a, b] = Bm[a, 0] * Rot[0, b] + Bm[a, 1] * Rot[1, b] + Bm[a, 2] * Rot[2, b]
                d[a] = o[i, a] - po[a]
                w[i, a] = wp[a] + z[i, a] * qd
            # Velocity of o_i: that of o_{i-1} plus w_{i-1} x (o_i - o_{i-1}) (joint i does not move it).
            _cross(wp, d, c3)
            for a in range(3):
                vp[a] = vp[a] + c3[a]  # now the velocity of o_i
                r[a] = Rn[a, 0] * com[i, 0] + Rn[a, 1] * com[i, 1] + Rn[a, 2] * com[i, 2]
                xc[a] = o[i, a] + r[a]
            _cross(w[i], r, c3)
            for a in range(3):
                vc[a] = vp[a] + c3[a]
                hl[i, a] = mass[i] * vc[a]
                mx[i, a] = mass[i] * xc[a]
            # Angular momentum about the centre: Rn I Rn^T w.
            for a in range(3):
                for b in range(3):
                    tmp[a, b] = (
                        Rn[a, 0] * inertia[i, 0, b]
                        + Rn[a, 1] * inertia[i, 1, b]
                        + Rn[a, 2] * inertia[i, 2, b]
                    )
            for a in range(3):
                e[a] = Rn[0, a] * w[i, 0] + Rn[1, a] * w[i, 1] + Rn[2, a] * w[i, 2]
            for a in range(3):
                Iw[a] = tmp[a, 0] * e[0] + tmp[a, 1] * e[1] + tmp[a, 2] * e[2]
            _cross(xc, hl[i], c3)
            for a in range(3):
                hw[i, a] = Iw[a] + c3[a]
            _cross(w[i], o[i], c3)
            for a in range(3):
                vo[i, a] = vp[a] - c3[a]
                po[a] = o[i, a]
                wp[a] = w[i, a]
                for b in range(3):
                    R[a, b] = Rn[a, b]
        for a in range(3):
            Hw[a] = 0.0
            Hl[a] = 0.0
            MX[a] = 0.0
        Mt = 0.0
        for i in range(n - 1, -1, -1):
            for a in range(3):
                Hw[a] += hw[i, a]
                Hl[a] += hl[i, a]
                MX[a] += mx[i, a]
            Mt += mass[i]
            _cross(o[i], z[i], sv)  # linear part of S_i
            momentum = armature[i] * V[k, i]
            coupling = 0.0  # z_i . w_{i-1}: (T v)_i = v_i + coupling / N_i
            for a in range(3):
                momentum += z[i, a] * Hw[a] + sv[a] * Hl[a]
                if i > 0:
                    coupling += z[i, a] * w[i - 1, a]
            P[k, i] = momentum - J[i] * (V[k, i] + coupling * Ninv[i])
            # S_i x V_i = (z x w, z x vo + sv x w); (C^T v)_i = -(S_i x V_i) . H_i.
            _cross(z[i], w[i], ang)
            _cross(z[i], vo[i], lin)
            _cross(sv, w[i], c3)
            ctv = 0.0
            for a in range(3):
                ctv -= ang[a] * Hw[a] + (lin[a] + c3[a]) * Hl[a]
                d[a] = MX[a] - Mt * o[i, a]
            _cross(d, gravity, c3)
            g = -(z[i, 0] * c3[0] + z[i, 1] * c3[1] + z[i, 2] * c3[2])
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
