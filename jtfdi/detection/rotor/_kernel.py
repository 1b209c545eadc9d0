"""The compiled per-sample step of the streaming detector (numba), the same arithmetic as the reference.

`Detector.update` runs this kernel when numba is installed (`kernel="numba"`,
the default "auto"); `kernel="python"` runs the reference path (Pinocchio
kinematics and numpy), which the tests hold this kernel to, sample for
sample, to 1e-12. One call does all of a sample's work: the joint axes by
forward kinematics of the chain (`model.kinematics.AxisChain`'s recursion),
`Td(q, v) v` and the solve with `T` in O(n) (`Tdot_times`, `solve_T`), the
exact first-order-hold step of every joint (`foh_matrices`), the threshold
lookup (`CascadeSchedule`), the signature (eq. 27) and the amplitude windows
of the open events (`events.EventTracker`, Welford's update): its cost does
not depend on how many events are open.

Workspace layout (`ws`, float64): `w`, `q_hat`, `v`, `e_prev`, `q_prev`, `u_prev`
(n each), the (9, n) event state of `EventTracker` and that of the episode that
just ended, then the scalars `t_prev`, `t0`, `has_a` (0/1), the episode's
`chain_end`, a new-episode flag, `has_u` and an exclusion flag, then (n) the joints not
tested at the next sample (`Detector.update(..., exclude=)`: read only when the flag is
set, which the step clears; a restart leaves both alone). Constants (`kc`, float64): `k`,
`k^2`, the threshold grid step, its last index, the episode hold, whether a
calibration is in force, then per joint `1/N`, `1/J`, the velocity clip, the
settled guaranteed threshold, the amplitude gain `J k L`, twice the amplitude
error bound, the settling time, the calibrated level and the three coefficients
of its scale, and the chain matrices (n x 3 x 10).
"""

from __future__ import annotations

import importlib.util
import math
from typing import Any

import numpy as np

#: Whether numba can be imported (checked without importing it: `import jtfdi` stays light).
AVAILABLE = importlib.util.find_spec("numba") is not None
_COMPILED: list[Any] = []


def compiled_step() -> Any:
    """`step` compiled by numba (on first use; numba caches the machine code on disk)."""
    if not _COMPILED:
        from numba import njit

        _COMPILED.append(njit(cache=True, nogil=True)(step))
        _COMPILED.append(njit(cache=True, nogil=True)(restart))
    return _COMPILED[0]


def compiled_restart() -> Any:
    """`restart` compiled by numba (with `step`)."""
    compiled_step()
    return _COMPILED[1]


def restart(ws: np.ndarray, q: np.ndarray, v0: np.ndarray, k: float, t: float) -> None:
    """Start the observer's workspace afresh at `(t, q)` with v = v0 (`Detector.reset`'s part in `ws`).

    `w = v0 - k q`, `q_hat = q`, `v = v0`, no previous input, the input-jump bound zeroed;
    the event state is kept (events outlive a restart). In place, no allocation: the
    sample that restarts after a gap is the real-time worst case.
    """
    n = q.shape[0]
    for i in range(n):
        ws[i] = v0[i] - k * q[i]
        ws[n + i] = q[i]
        ws[2 * n + i] = v0[i]
        ws[3 * n + i] = 0.0
        ws[4 * n + i] = q[i]
        ws[5 * n + i] = 0.0
    for j in range(W_JUMP * n, W_BLOCKS * n):
        ws[j] = 0.0
    sc = W_BLOCKS * n
    ws[sc + S_TPREV] = t
    ws[sc + S_T0] = t
    ws[sc + S_HASA] = 0.0
    ws[sc + S_HASU] = 0.0


#: Per-joint blocks of `ws`: the observer's six, the event state (9 rows) and that of the
#: episode that just ended (9 rows); the scalars follow.
W_OBSERVER = 6
EV_ROWS = 9
W_EVENTS = W_OBSERVER
W_PREV = W_OBSERVER + EV_ROWS
#: The state of the input-jump bound (thresholds.JumpBound): P, S and Q.
W_JUMP = W_OBSERVER + 2 * EV_ROWS
W_BLOCKS = W_JUMP + 3
S_TPREV, S_T0, S_HASA, S_CHAIN, S_NEWCHAIN, S_HASU, S_EXCLUDE = range(7)
#: The scalars' count; the (n) exclusion mask follows them (1.0: the joint is not tested).
S_COUNT = 7
#: Offsets of the scalars at the head of `kc`.
K_K, K_K2, K_H, K_LAST, K_HOLD, K_CAL, K_FRIC, K_JMP = range(8)
K_HEAD = 8
#: Per-joint blocks of `kc` after the head.
(
    K_INVN,
    K_JINV,
    K_VMAX,
    K_SETTLED,
    K_GAIN,
    K_LIMIT,
    K_SETTLE,
    K_LEVEL,
    K_SA,
    K_SB,
    K_SC,
    K_FBASE,
    K_FSLOPE,
    K_FVISC,
    K_FSTRIB,
    K_FVS,
    K_FEPS,
    K_KROW,
    K_LROW,
    K_JENV,
    K_JCAP,
    K_ABSURD,
    K_FLOAD,
    K_FSCALE,
) = range(24)
K_BLOCKS = 24  # then the (n, n) coupling bound A of the jump bound, then the axis chain


def workspace(n: int) -> np.ndarray:
    """A zeroed workspace for n joints."""
    return np.zeros(W_BLOCKS * n + S_COUNT + n)


def constants(
    *,
    n: int,
    k: float,
    grid: float,
    last: int,
    hold: float,
    inv_N: np.ndarray,
    Jinv: np.ndarray,
    vmax: np.ndarray,
    settled: np.ndarray,
    gain: np.ndarray,
    limit: np.ndarray,
    settle: np.ndarray,
    chain: np.ndarray,
    level: np.ndarray | None = None,
    scale: np.ndarray | None = None,
    friction: Any = None,
    friction_measured: bool = False,
    jump: Any = None,
    absurd: np.ndarray | None = None,
) -> np.ndarray:
    """Pack the constants of the kernel (see the module docstring); `chain` is (n, 3, 10).

    `level` (n,) and `scale` (n, 3) are a calibration's (`Calibration.level`, `.scale`);
    `friction` a `FrictionModel`, evaluated at the measured velocity (the kernel's `qf`)
    or at the clipped estimate; `jump` a `thresholds.JumpBound` (its `A`, `k_row`, `L`),
    None for none; `absurd` (n,) the torque [N m] beyond which a sample is absurd
    (`Detector.absurd_torque`; None: none is).
    """
    cal = level is not None and scale is not None
    fric = 0.0 if friction is None else (2.0 if friction_measured else 1.0)
    jmp = 0.0 if jump is None else 1.0
    head = np.array([k, k * k, grid, float(last), hold, 1.0 if cal else 0.0, fric, jmp])
    lv = np.zeros(n) if level is None else np.asarray(level, dtype=float)
    sc = np.zeros((n, 3)) if scale is None else np.asarray(scale, dtype=float)
    zero, one = np.zeros(n), np.ones(n)
    if friction is None:
        fr = [zero, zero, zero, zero, one, one]
        fload = fscale = zero
    else:
        fload = np.asarray(friction.load, dtype=float)
        fscale = np.asarray(friction.scale, dtype=float)
        fr = [
            friction.offset + 0.5 * (friction.coulomb_pos - friction.coulomb_neg),
            0.5 * (friction.coulomb_pos + friction.coulomb_neg),
            friction.viscous,
            friction.stribeck,
            friction.stribeck_velocity,
            friction.smoothing_velocity,
        ]
    if jump is None:
        jr, jl, je, jc, jA = one, one, zero, zero, np.zeros((n, n))
    else:
        jr, jl, je, jc = jump.k_row, jump.L, jump.envelope, np.minimum(jump.cap, 1e300)
        jA = np.asarray(jump.A, dtype=float)
    per_joint = [inv_N, Jinv, vmax, settled, gain, limit, settle, lv, sc[:, 0], sc[:, 1], sc[:, 2]]
    ab = np.full(n, np.inf) if absurd is None else np.asarray(absurd, dtype=float)
    per_joint += [*fr, jr, jl, je, jc, ab, fload, fscale]
    blocks = np.concatenate(per_joint)
    return np.concatenate([head, blocks, jA.ravel(), np.ascontiguousarray(chain, dtype=float).ravel()])


def step(
    ws: np.ndarray,
    kc: np.ndarray,
    fm: np.ndarray,
    table: np.ndarray,
    q: np.ndarray,
    tau_m: np.ndarray,
    tau_J: np.ndarray,
    qf: np.ndarray,
    t: float,
    fresh: bool = False,
    v0: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, int]:
    """One sample: (out, flags, code) with out (4n,) and flags (3n,).

    `fresh`: the observer restarts at this sample first (`restart(ws, q, v0, k, t)`, after a
    gap; `v0` the measured velocity or zeros): one compiled call for the sample that
    restarts, the real-time worst case.

    `out` holds q_tilde, v, the threshold in force and the guaranteed threshold;
    `flags` holds h, the signature r and h of the guaranteed threshold.

    Written for numba (`compiled_step`); as plain Python it computes the same, slowly.

    With the exclusion flag set in `ws` (`S_EXCLUDE`, by `Detector.update(..., exclude=)`),
    the joints of the exclusion mask are not tested at this sample: both thresholds are inf
    there (as `diagnose` sets them on the samples it skips), so they flag nothing and open
    no event; the observer runs through. The step clears the flag.

    `code` is the joint of an event opened at this sample, -1 if none, -2 if the new
    state is not finite, -3 if a torque of the sample is absurd (beyond `absurd`); the
    state is then left unchanged. `fm` is (n, 2, 6), the FOH
    matrices of the step `t - t_prev` (unused at the first sample).
    """
    n = q.shape[0]
    k = kc[K_K]
    k2 = kc[K_K2]
    if fresh:
        # `restart`, inline (numba compiles `step` alone).
        for i in range(n):
            vi = 0.0 if v0 is None else v0[i]
            ws[i] = vi - k * q[i]  # as `restart` computes v0 - k q
            ws[n + i] = q[i]
            ws[2 * n + i] = vi
            ws[3 * n + i] = 0.0
            ws[4 * n + i] = q[i]
            ws[5 * n + i] = 0.0
        for j in range(W_JUMP * n, W_BLOCKS * n):
            ws[j] = 0.0
        ws[W_BLOCKS * n + S_TPREV] = t
        ws[W_BLOCKS * n + S_T0] = t
        ws[W_BLOCKS * n + S_HASA] = 0.0
        ws[W_BLOCKS * n + S_HASU] = 0.0
    base = K_HEAD
    inv_N = kc[base + K_INVN * n : base + (K_INVN + 1) * n]
    Jinv = kc[base + K_JINV * n : base + (K_JINV + 1) * n]
    vmax = kc[base + K_VMAX * n : base + (K_VMAX + 1) * n]
    settled = kc[base + K_SETTLED * n : base + (K_SETTLED + 1) * n]
    gain = kc[base + K_GAIN * n : base + (K_GAIN + 1) * n]
    limit = kc[base + K_LIMIT * n : base + (K_LIMIT + 1) * n]
    settle = kc[base + K_SETTLE * n : base + (K_SETTLE + 1) * n]
    level = kc[base + K_LEVEL * n : base + (K_LEVEL + 1) * n]
    sa = kc[base + K_SA * n : base + (K_SA + 1) * n]
    sb = kc[base + K_SB * n : base + (K_SB + 1) * n]
    scc = kc[base + K_SC * n : base + (K_SC + 1) * n]
    fbase = kc[base + K_FBASE * n : base + (K_FBASE + 1) * n]
    fslope = kc[base + K_FSLOPE * n : base + (K_FSLOPE + 1) * n]
    fvisc = kc[base + K_FVISC * n : base + (K_FVISC + 1) * n]
    fstrib = kc[base + K_FSTRIB * n : base + (K_FSTRIB + 1) * n]
    fvs = kc[base + K_FVS * n : base + (K_FVS + 1) * n]
    feps = kc[base + K_FEPS * n : base + (K_FEPS + 1) * n]
    fric = kc[K_FRIC]
    krow = kc[base + K_KROW * n : base + (K_KROW + 1) * n]
    lrow = kc[base + K_LROW * n : base + (K_LROW + 1) * n]
    jenv = kc[base + K_JENV * n : base + (K_JENV + 1) * n]
    jcap = kc[base + K_JCAP * n : base + (K_JCAP + 1) * n]
    absurd = kc[base + K_ABSURD * n : base + (K_ABSURD + 1) * n]
    fload = kc[base + K_FLOAD * n : base + (K_FLOAD + 1) * n]
    fscale = kc[base + K_FSCALE * n : base + (K_FSCALE + 1) * n]
    jA = kc[base + K_BLOCKS * n : base + K_BLOCKS * n + n * n]
    chain = kc[base + K_BLOCKS * n + n * n :]
    w = ws[0:n]
    qh = ws[n : 2 * n]
    v = ws[2 * n : 3 * n]
    e_prev = ws[3 * n : 4 * n]
    q_prev = ws[4 * n : 5 * n]
    u_prev = ws[5 * n : 6 * n]
    ev = ws[W_EVENTS * n : W_PREV * n]  # (9, n) rows of EventTracker.state, flattened
    ev_prev = ws[W_PREV * n : W_JUMP * n]  # the same, of the episode a new one ends
    jP = ws[W_JUMP * n : (W_JUMP + 1) * n]
    jS = ws[(W_JUMP + 1) * n : (W_JUMP + 2) * n]
    jQ = ws[(W_JUMP + 2) * n : (W_JUMP + 3) * n]
    sc = W_BLOCKS * n
    t_prev = ws[sc + S_TPREV]
    has_a = ws[sc + S_HASA]
    excluding = ws[sc + S_EXCLUDE] != 0.0
    if excluding:
        ws[sc + S_EXCLUDE] = 0.0  # for this sample only, whatever it returns
    for i in range(n):
        if abs(tau_m[i]) > absurd[i] or abs(tau_J[i]) > absurd[i]:
            return np.zeros(4 * n), np.zeros(3 * n, dtype=np.bool_), -3

    # Joint axes z_i, by the recursion of AxisChain: R_{i-1} C_i = [B, B[a]x, B[a]x^2, z_i].
    Z = np.empty((3, n))
    R = np.eye(3)
    Y = np.empty((3, 10))
    for i in range(n):
        for a in range(3):
            for c in range(10):
                acc = 0.0
                for b in range(3):
                    acc += R[a, b] * chain[i * 30 + b * 10 + c]
                Y[a, c] = acc
        for a in range(3):
            Z[a, i] = Y[a, 9]
        if i < n - 1:
            s_ = math.sin(q[i])
            c_ = 1.0 - math.cos(q[i])
            for a in range(3):
                for b in range(3):
                    R[a, b] = Y[a, b] + Y[a, 3 + b] * s_ + Y[a, 6 + b] * c_

    # a = T^-1 (u - Td(q, v) v) with v clipped (as `Detector.update`), in O(n).
    vt = np.empty(n)
    for i in range(n):
        x = v[i]
        if x > vmax[i]:
            x = vmax[i]
        elif x < -vmax[i]:
            x = -vmax[i]
        vt[i] = x
    W0 = W1 = W2 = 0.0
    P0 = P1 = P2 = 0.0
    rhs = np.empty(n)
    ui = np.empty(n)
    for i in range(n):
        z0, z1, z2 = Z[0, i], Z[1, i], Z[2, i]
        W0 += z0 * vt[i]
        W1 += z1 * vt[i]
        W2 += z2 * vt[i]
        # zd_i = omega_i x z_i
        d0 = W1 * z2 - W2 * z1
        d1 = W2 * z0 - W0 * z2
        d2 = W0 * z1 - W1 * z0
        P0 += d0 * vt[i]
        P1 += d1 * vt[i]
        P2 += d2 * vt[i]
        ui[i] = (tau_m[i] - tau_J[i]) * Jinv[i]
        uo = ui[i]
        if fric != 0.0:
            # f_fric (friction.FrictionModel.torque) at the measured or the clipped estimated velocity.
            vf = qf[i] if fric == 2.0 else vt[i]
            th = math.tanh(vf / feps[i])
            ff = fbase[i] + (fslope[i] + fload[i] * abs(tau_J[i])) * th + fvisc[i] * vf + fscale[i] * tau_J[i]
            if fstrib[i] != 0.0:
                x = vf / fvs[i]
                ff += fstrib[i] * th * math.exp(-(x * x))
            uo -= ff * Jinv[i]
        rhs[i] = uo - (z0 * P0 + z1 * P1 + z2 * P2) * inv_N[i]
    e1 = np.empty(n)
    S0 = S1 = S2 = 0.0
    for i in range(n):
        z0, z1, z2 = Z[0, i], Z[1, i], Z[2, i]
        ai = rhs[i] - inv_N[i] * (z0 * S0 + z1 * S1 + z2 * S2) if i else rhs[i]
        S0 += z0 * ai
        S1 += z1 * ai
        S2 += z2 * ai
        e1[i] = ai - k2 * q[i]

    out = np.empty(4 * n)
    flags = np.zeros(3 * n, dtype=np.bool_)
    dt_u = 0.0
    if has_a == 0.0 and t == t_prev:
        # First sample at the reset time: it only sets the inputs.
        for i in range(n):
            e_prev[i] = e1[i]
            q_prev[i] = q[i]
            out[i] = q[i] - qh[i]
            out[n + i] = v[i]
        ws[sc + S_HASA] = 1.0
    else:
        if has_a == 0.0:  # no input at the reset sample: hold this sample's e over the step
            for i in range(n):
                e_prev[i] = e1[i]
        finite = True
        for i in range(n):
            w1 = (
                fm[i, 0, 0] * w[i]
                + fm[i, 0, 1] * qh[i]
                + fm[i, 0, 2] * e_prev[i]
                + fm[i, 0, 3] * q_prev[i]
                + fm[i, 0, 4] * e1[i]
                + fm[i, 0, 5] * q[i]
            )
            qh1 = (
                fm[i, 1, 0] * w[i]
                + fm[i, 1, 1] * qh[i]
                + fm[i, 1, 2] * e_prev[i]
                + fm[i, 1, 3] * q_prev[i]
                + fm[i, 1, 4] * e1[i]
                + fm[i, 1, 5] * q[i]
            )
            out[i] = q[i] - qh1
            out[n + i] = w1 + k * q[i]
            if not (math.isfinite(w1) and math.isfinite(qh1)):
                finite = False
        if not finite:
            return out, flags, -2
        for i in range(n):
            w[i] = out[n + i] - k * q[i]
            qh[i] = q[i] - out[i]
            v[i] = out[n + i]
            e_prev[i] = e1[i]
            q_prev[i] = q[i]
        ws[sc + S_HASA] = 1.0
        dt_u = t - t_prev
        ws[sc + S_TPREV] = t

    # Input jumps inside the sample: their first-order-hold error (thresholds.JumpBound).
    if kc[K_JMP] != 0.0 and dt_u > 0.0 and ws[sc + S_HASU] != 0.0:
        for i in range(n):
            excess = min(max(abs(ui[i] - u_prev[i]) - jenv[i], 0.0), jcap[i])
            jP[i] = math.exp(-krow[i] * dt_u) * jP[i] + 0.5 * dt_u * excess
        for i in range(n):
            si = jP[i]
            for m in range(i):
                si += jA[i * n + m] * out[3 * n + m]  # out[3n..] holds the new S until the thresholds
            out[3 * n + i] = si
        for i in range(n):
            eL = math.exp(-lrow[i] * dt_u)
            jQ[i] = eL * jQ[i] + (1.0 - eL) / lrow[i] * max(out[3 * n + i], jS[i])
            jS[i] = out[3 * n + i]

    # Threshold l_i(tau): the tabulated cascade bound, settled past the table (CascadeSchedule).
    tau = t - ws[sc + S_T0]
    xs = tau / kc[K_H]
    last = kc[K_LAST]
    g = 3 * n  # the guaranteed threshold
    if xs >= last:
        for i in range(n):
            out[g + i] = settled[i]
    else:
        j = math.floor(xs + 0.5)
        if abs(xs - j) <= 1e-9 * max(1.0, xs):
            jj = int(j)
            for i in range(n):
                out[g + i] = table[jj, i]
        else:
            jj = int(math.floor(xs))  # noqa: RUF046 (numba's floor of a float)
            for i in range(n):
                out[g + i] = max(table[jj, i], table[jj + 1, i])
    if kc[K_JMP] != 0.0:
        for i in range(n):
            out[g + i] += jQ[i]
    if kc[K_CAL] != 0.0:
        # Calibrated: x_i sigma_i(||v||^2, ||du/dt||^2) plus the start-up part of the guaranteed bound.
        speed2 = 0.0
        rate2 = 0.0
        for i in range(n):
            speed2 += out[n + i] * out[n + i]
            if dt_u > 0.0 and ws[sc + S_HASU] != 0.0:
                du = (ui[i] - u_prev[i]) / dt_u
                rate2 += du * du
        for i in range(n):
            # The start-up part of the guaranteed bound: columns n..2n-1 of the table, 0 past it.
            start = 0.0
            if xs < last:
                j = math.floor(xs + 0.5)
                if abs(xs - j) <= 1e-9 * max(1.0, xs):
                    start = table[int(j), n + i]
                else:
                    jj = int(math.floor(xs))  # noqa: RUF046 (numba's floor of a float)
                    start = max(table[jj, n + i], table[jj + 1, n + i])
            out[2 * n + i] = level[i] * math.sqrt(sa[i] + sb[i] * speed2 + scc[i] * rate2) + start
            if kc[K_JMP] != 0.0:
                out[2 * n + i] += jQ[i]
    else:
        for i in range(n):
            out[2 * n + i] = out[g + i]
    for i in range(n):
        u_prev[i] = ui[i]
    ws[sc + S_HASU] = 1.0

    if excluding:
        for i in range(n):
            if ws[sc + S_COUNT + i] != 0.0:
                out[2 * n + i] = math.inf
                out[g + i] = math.inf

    # h, signature r (eq. 27), events (the rule of events.py).
    code = -1
    any_h = False
    lowest = -1
    for i in range(n):
        if abs(out[i]) > out[2 * n + i]:
            flags[i] = True
            if not any_h:
                lowest = i
                flags[n + i] = True
            any_h = True
        if abs(out[i]) > out[g + i]:
            flags[2 * n + i] = True
    ws[sc + S_NEWCHAIN] = 0.0
    if any_h:
        hold = kc[K_HOLD]
        if t - ws[sc + S_CHAIN] <= hold:
            ws[sc + S_CHAIN] = t
        else:
            # A new episode: the events of the last one move aside, the state starts afresh.
            opened = False
            for i in range(n):
                if ev[i] != 0.0:
                    opened = True
            if opened:
                for i in range(EV_ROWS * n):
                    ev_prev[i] = ev[i]
                    ev[i] = 0.0
                for i in range(n):
                    ev[2 * n + i] = math.nan
                ws[sc + S_NEWCHAIN] = 1.0
        if ev[0 * n + lowest] == 0.0:
            # Open it here; the caller places it in its episode (that bookkeeping stays in Python).
            ev[0 * n + lowest] = 1.0
            ev[1 * n + lowest] = t
            code = lowest
    for i in range(n):
        if ev[0 * n + i] == 1.0 and flags[2 * n + i]:
            ev[8 * n + i] = 1.0  # certified: the guaranteed threshold was crossed too
        if ev[0 * n + i] != 1.0 or ev[6 * n + i] != 0.0:
            continue
        est = gain[i] * out[i]
        if t - ev[1 * n + i] >= settle[i]:
            if math.isnan(ev[2 * n + i]):
                ev[2 * n + i] = est
            lower = False
            for m in range(i):
                if flags[m]:
                    lower = True
            if abs(est - ev[2 * n + i]) > limit[i] or lower:
                ev[6 * n + i] = 1.0
                continue
            cnt = ev[5 * n + i] + 1.0
            ev[5 * n + i] = cnt
            delta = est - ev[3 * n + i]
            ev[3 * n + i] += delta / cnt
            ev[4 * n + i] += delta * (est - ev[3 * n + i])
        ev[7 * n + i] = est
    return out, flags, code
