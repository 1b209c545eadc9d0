"""The rotor coupling matrix T(q) and its derivative Td(q, v): the one home of their arithmetic.

ERRATA section 1, with `Z = [z_1 .. z_n]` the joint axes in the world frame
(3, n) and `Zd` their time derivative along the joint velocity:

    T  = I + tril(Z^T Z, -1) row-scaled by 1/N_i
    Td = tril(Zd^T Z + Z^T Zd, -1) row-scaled by 1/N_i

Three forms, each for the caller that needs it:

- dense matrices from axes (`T_from_axes`, `Tdot_from_axes`), for one sample
  (3, n) or a stack (..., 3, n);
- O(n) products per sample on stacks with the samples last (`Tdot_times`,
  `solve_T`, `Tdot_basis`), for batch diagnosis and the workspace bounds;
- `Kinematics`, one Pinocchio Data with cached views of its Jacobians, for
  the per-sample path (`Robot.T`, `Robot.Tdot`, the streaming observer), and
  `AxisChain`, vectorised forward kinematics of the axes for many samples.

Every function here is an unchecked fast path: the public, checked entry
points are `Robot.axes`, `Robot.T`, `Robot.Tdot` and `Robot.T_and_Tdot`.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from scipy.linalg.blas import dtrsv as _dtrsv


def lower_mask(gear_ratio: np.ndarray) -> np.ndarray:
    """(n, n) strict lower triangle of ones, row i scaled by `1/N_i` (ERRATA section 1)."""
    n = gear_ratio.shape[0]
    return np.tril(np.ones((n, n)), -1) / gear_ratio[:, None]


def _add_identity(G: np.ndarray) -> np.ndarray:
    n = G.shape[-1]
    G.reshape(*G.shape[:-2], n * n)[..., :: n + 1] += 1.0
    return G


def T_from_axes(Z: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """T from joint axes: `I + (Z^T Z) * mask`.

    Args:
        Z: (3, n) axes of one sample, or (..., 3, n) a stack.
        mask: (n, n) `lower_mask(N)`.

    Returns:
        (n, n) or (..., n, n) unit lower-triangular matrices (fresh arrays).
    """
    G = np.matmul(np.swapaxes(Z, -1, -2), Z)
    G *= mask
    return _add_identity(G)


def Tdot_from_axes(Z: np.ndarray, Zd: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Td from joint axes and their derivatives: `(Zd^T Z + Z^T Zd) * mask`.

    Args:
        Z: (3, n) or (..., 3, n) axes.
        Zd: same shape, their time derivatives [1/s].
        mask: (n, n) `lower_mask(N)`.

    Returns:
        (n, n) or (..., n, n) strictly lower-triangular matrices [1/s].
    """
    H = np.matmul(np.swapaxes(Zd, -1, -2), Z)
    # H^T + H in C order: adding a transposed view directly is twice as slow.
    G = np.swapaxes(H, -1, -2).copy()
    G += H
    G *= mask
    return G


def Tdot_times(Z: np.ndarray, V: np.ndarray, inv_N: np.ndarray) -> np.ndarray:
    """`Td(q_j, v_j) v_j` for many samples in O(n) each, samples last.

    `zd_i = omega_{i-1} x z_i` with `omega_{i-1} = sum_{l<i} v_l z_l`. Applied
    to `v`, the `Zd^T Z` part of `Td` gives `zd_i . omega_{i-1} = 0`, so
    `(Td v)_i = z_i . (sum_{j<i} v_j zd_j) / N_i`. The sums may include
    `j = i` (`z_i x z_i = 0`, `z_i . zd_i = 0`).

    Args:
        Z: (3, n, m) axes of m samples.
        V: (n, m) joint velocities [rad/s].
        inv_N: (n,) `1/N`.

    Returns:
        (n, m) products [rad/s^2].
    """
    n = V.shape[0]
    # Running sums over joints as in-place adds: numpy's cumsum along a middle axis is 10x slower.
    W = Z * V
    for i in range(1, n):
        W[:, i] += W[:, i - 1]
    Zd = np.empty_like(Z)
    np.multiply(W[1], Z[2], out=Zd[0])
    Zd[0] -= W[2] * Z[1]
    np.multiply(W[2], Z[0], out=Zd[1])
    Zd[1] -= W[0] * Z[2]
    np.multiply(W[0], Z[1], out=Zd[2])
    Zd[2] -= W[1] * Z[0]
    Zd *= V
    for i in range(1, n):
        Zd[:, i] += Zd[:, i - 1]
    Zd *= Z
    P = Zd[0] + Zd[1]
    P += Zd[2]
    P *= inv_N[:, None]
    return P


def solve_T(Z: np.ndarray, B: np.ndarray, inv_N: np.ndarray) -> np.ndarray:
    """Solve `T(q_j) x_j = b_j` for many samples in O(n) each, samples last.

    Forward substitution with the running vector `S_i = sum_{j<i} x_j z_j`,
    since `sum_{j<i} T_ij x_j = z_i . S_i / N_i`.

    Args:
        Z: (3, n, m) axes.
        B: (n, m) right-hand sides.
        inv_N: (n,) `1/N`.

    Returns:
        (n, m) solutions.
    """
    n = B.shape[0]
    X = np.empty_like(B)
    X[0] = B[0]
    S = Z[:, 0] * X[0]
    for i in range(1, n):
        z = Z[:, i]
        X[i] = B[i] - inv_N[i] * np.einsum("am,am->m", z, S)
        if i < n - 1:
            S += z * X[i]
    return X


def Tdot_basis(Z: np.ndarray, inv_N: np.ndarray) -> np.ndarray:
    """`D[s, m] = Td(q_s, e_m)` for a stack of axes, closed form.

    `Td_ij(e_m) = z_m . (z_i x z_j) / N_i` for `j < m < i`, zero elsewhere, so
    that `Td(q, y) = sum_m y_m D[m]`.

    Args:
        Z: (S, 3, n) axes.
        inv_N: (n,) `1/N`.

    Returns:
        (S, n, n, n) array; `D[s, m]` is an (n, n) strictly lower-triangular matrix [-].
    """
    n = Z.shape[2]
    idx = np.arange(n)
    cross = np.cross(Z[:, :, :, None], Z[:, :, None, :], axis=1)  # (S, 3, n, n): z_i x z_j
    D = np.einsum("sam,saij->smij", Z, cross)
    # between[m, i, j] = (i > m > j)
    between = (idx[None, :, None] > idx[:, None, None]) & (idx[:, None, None] > idx[None, None, :])
    D *= between[None] * inv_N[None, None, :, None]
    return D


def local_axes(model: pin.Model) -> np.ndarray:
    """Axis of each joint in its own frame (the angular part of its motion subspace).

    Args:
        model: a Pinocchio model of 1-DOF revolute joints.

    Returns:
        (njoints - 1, 3) unit axes; row i-1 is joint i's axis in frame i (and,
        rotated by `jointPlacements[i]`, in frame i-1).
    """
    data = model.createData()
    pin.computeJointJacobians(model, data, pin.neutral(model))
    axes = np.empty((model.njoints - 1, 3))
    for i in range(1, model.njoints):
        # eigenpy hands a 6 x 1 Jacobian (a 1-joint model) over as a (6,) vector: reshape.
        J = np.asarray(pin.getJointJacobian(model, data, i, pin.ReferenceFrame.LOCAL)).reshape(6, -1)
        axes[i - 1] = J[3:6, model.joints[i].idx_v]
    return axes


class AxisChain:
    """Vectorised forward kinematics of the joint axes of a serial chain, for many samples.

    Per joint i, `C_i^T` with `C_i = [P_i, P_i [a]x, P_i [a]x^2, P_i a]` (3, 10), `a`
    its local axis and `P_i` its placement rotation. With `B = R_{i-1} P_i`,
    `R_{i-1} C_i = [B, B [a]x, B [a]x^2, z_i]`, and Rodrigues' formula gives
    `R_i = B Rot(a, q_i) = B + sin(q_i) B [a]x + (1 - cos(q_i)) B [a]x^2`.

    Args:
        model: the chain's Pinocchio model (joint i the child of joint i-1).
    """

    def __init__(self, model: pin.Model) -> None:
        local = local_axes(model)
        self._C: list[np.ndarray] = []
        for i in range(1, model.njoints):
            P = model.jointPlacements[i].rotation
            a = local[i - 1]
            ax = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
            C = np.concatenate((P, P @ ax, P @ ax @ ax, (P @ a)[:, None]), axis=1)
            self._C.append(np.ascontiguousarray(C.T))

    def matrices(self) -> np.ndarray:
        """(n, 3, 10) the matrices `C_i` of the recursion (for a compiled per-sample step)."""
        return np.stack([CT.T for CT in self._C])

    def axes(self, Q: np.ndarray) -> np.ndarray:
        """Joint axes for many configurations, samples last.

        Rotations are kept as (3, 3, m) arrays: a product with a constant matrix is one
        BLAS product per row, and the products with sin q, cos q run along contiguous samples.

        Args:
            Q: (n, m) joint angles [rad], one column per sample.

        Returns:
            (3, n, m) axes: `[:, i, j]` is z_i at sample j.
        """
        n, m = Q.shape
        Z = np.empty((3, n, m))
        R = np.zeros((3, 3, m))
        for a in range(3):
            R[a, a] = 1.0
        for i, CT in enumerate(self._C):
            Y = np.matmul(CT, R)  # (3, 10, m): row a of [B, B [a]x, B [a]x^2, z_i] per sample
            Z[:, i] = Y[:, 9]
            if i == n - 1:
                break
            R = Y[:, 3:6] * np.sin(Q[i])
            R += Y[:, 0:3]
            R += Y[:, 6:9] * (1.0 - np.cos(Q[i]))
        return Z


class Kinematics:
    """One Pinocchio Data of a chain with numpy views of its Jacobians: T and Td per sample.

    `Z`, `Zd` are (3, n) views of the angular rows of `data.J`, `data.dJ`
    (Pinocchio updates them in place); reading them costs nothing, where
    `data.J` costs a fresh wrapper and a slice per call. The views alias
    memory owned by `data`, so copying or pickling rebuilds the whole object
    from the model (`__reduce__`): a copy never reads the buffers of the original.
    The Data is not safe to share between threads: give each thread its own
    `Kinematics` (`Robot.new_kinematics()`).

    Args:
        model: the chain's Pinocchio model (n 1-DOF revolute or continuous joints).
        gear_ratio: (n,) signed gear ratios `N`.
        continuous: (n,) bool, joints Pinocchio stores as (cos, sin).

    Attributes:
        model: the model.
        data: its Data, written by every call.
        mask: (n, n) `lower_mask(N)`.
        Z: (3, n) axes of the latest pass (a view into `data`).
        Zd: (3, n) their time derivatives of the latest `Tdot`-type pass.
    """

    __slots__ = (
        "Z",
        "ZT",
        "Zd",
        "ZdT",
        "_cont_idx",
        "_idx_q",
        "continuous",
        "data",
        "eye",
        "gear_ratio",
        "mask",
        "model",
    )

    def __init__(self, model: pin.Model, gear_ratio: np.ndarray, continuous: np.ndarray) -> None:
        self.model = model
        self.gear_ratio = np.asarray(gear_ratio, dtype=float)
        self.continuous = np.asarray(continuous, dtype=bool)
        self.data = model.createData()
        self.Z = self._view(self.data.J, model.nv)
        self.Zd = self._view(self.data.dJ, model.nv)
        self.ZT = self.Z.T
        self.ZdT = self.Zd.T
        self.mask = lower_mask(self.gear_ratio)
        self.eye = np.eye(model.nv)
        self._idx_q = np.array([model.joints[i].idx_q for i in range(1, model.njoints)], dtype=int)
        self._cont_idx = (
            [(k, int(self._idx_q[k])) for k in np.flatnonzero(self.continuous)]
            if self.continuous.any()
            else None
        )

    @staticmethod
    def _view(J: np.ndarray, nv: int) -> np.ndarray:
        # eigenpy hands a 6 x 1 matrix over as a (6,) vector: reshape, and make sure no copy was made.
        Z = J[3:6].reshape(3, nv)
        if not np.shares_memory(Z, J):
            raise RuntimeError("cannot view the Pinocchio Jacobian without a copy")  # pragma: no cover
        return Z

    def __reduce__(self) -> tuple[type[Kinematics], tuple[pin.Model, np.ndarray, np.ndarray]]:
        return (Kinematics, (self.model, self.gear_ratio, self.continuous))

    def configuration(self, q: np.ndarray) -> np.ndarray:
        """Pinocchio configuration of joint angles `q` (n,) (continuous joints as cos, sin); unchecked."""
        if self._cont_idx is None:
            return q
        out = np.empty(self.model.nq)
        out[self._idx_q] = q
        for k, i in self._cont_idx:
            out[i] = math.cos(q[k])
            out[i + 1] = math.sin(q[k])
        return out

    def axes(self, q: np.ndarray) -> np.ndarray:
        """(3, n) joint axes at `q` [rad] (a view, overwritten by the next call)."""
        pin.computeJointJacobians(self.model, self.data, self.configuration(q))
        return self.Z

    def T(self, q: np.ndarray) -> np.ndarray:
        """(n, n) `T(q)`, a fresh array."""
        pin.computeJointJacobians(self.model, self.data, self.configuration(q))
        G = self.ZT.dot(self.Z)
        G *= self.mask
        G += self.eye
        return G

    def Tdot(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(n, n) `Td(q, v)` [1/s], a fresh array."""
        pin.computeJointJacobiansTimeVariation(self.model, self.data, self.configuration(q), v)
        return self._Tdot()

    def _Tdot(self) -> np.ndarray:
        H = self.ZdT.dot(self.Z)
        G = H.T.copy()
        G += H
        G *= self.mask
        return G

    def T_and_Tdot(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`T(q)` and `Td(q, v)` from one kinematics pass, fresh arrays."""
        pin.computeJointJacobiansTimeVariation(self.model, self.data, self.configuration(q), v)
        T = self.ZT.dot(self.Z)
        T *= self.mask
        T += self.eye
        return T, self._Tdot()

    def acceleration_input(self, q: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """`T(q)^-1 (u - Td(q, v) v)`: the observer's input of eq. (10) solved for `wd`.

        The products of `T_and_Tdot`, in the same order (so the same bits), less
        the work the solve does not need: only T's strict lower triangle is read.

        Args:
            q: (n,) joint angles [rad].
            u: (n,) `J^-1 (tau_m - tau_J)` [rad/s^2].
            v: (n,) velocity estimate [rad/s].

        Returns:
            (n,) fresh array [rad/s^2].
        """
        pin.computeJointJacobiansTimeVariation(self.model, self.data, self.configuration(q), v)
        T = self.ZT.dot(self.Z)
        T *= self.mask
        Td = self._Tdot()
        # T is unit lower triangular: BLAS dtrsv on T.T (Fortran order, no copy) with trans=1
        # reads T's strict lower triangle only. Positional flags (incx, offx, lower, trans,
        # diag): f2py's keyword parsing costs as much as the solve.
        return _dtrsv(T.T, u - Td.dot(v), 1, 0, 0, 1, 1)
