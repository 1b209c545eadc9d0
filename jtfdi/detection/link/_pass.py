"""Compiled link-side pass: the whole per-sample loop of `LinkObserver`, over many rows or one, in one call.

One call runs, per row: the absurd-sample rule, the gap rule (a step longer than
`max_gap` restarts the residual, as on the rotor side), `p = (M - J T) qd` and
`beta = C^T qd - g` (`_link_kernel.terms_batch`), the residual recursion and the
guaranteed bound's filters (`LinkObserver._advance`), the start-up window, the slow
bias (`BiasTracker.update`) and the alarm test. The batch path (`LinkObserver.residual`)
calls it once over the whole log, the streaming path (`LinkObserver.update`) once per
sample with the same state arrays, so the two are the same arithmetic by construction;
the reference is the Pinocchio and numpy path (`kernel="python"`), which the tests hold
this one to.

State (`st`, float64 scalars, `S_*` indices; `js`, (JS_ROWS, n) per-joint rows, `J_*`),
constants (`cfg`, `G_*`; `jc`, (JC_ROWS, n), `C_*`), the bias tracker's window
(`wt` (W,), `wx` (W, n)), and the outputs (`out` (T, 4, n): r, bound, bias, alarm as
0/1; `flags` (T, FLAGS): frozen, ready, absurd, restarted, settled, any alarm). "None" is NaN.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from . import _kernel as _link_kernel
from . import _norms as _link_norms

AVAILABLE = _link_kernel.AVAILABLE

# scalar state
S_HAS_PREV, S_T_PREV, S_M_PREV, S_S_PREV, S_T0, S_T_START, S_SETTLE, S_H = range(8)
S_T_LAST, S_PERIOD, S_REST = 8, 9, 10
S_B_T0, S_B_TPREV, S_B_COUNT, S_B_LAST_ALARM, S_B_FROZEN_SINCE = 11, 12, 13, 14, 15
S_B_FROZEN, S_B_READY, S_B_RELEASES, S_W_HEAD, S_W_TAIL, S_STARTED = 16, 17, 18, 19, 20, 21
STATE_SIZE = 22
# per-joint state rows
J_R, J_FM, J_FS, J_START, J_PPREV, J_TPREV, J_BPREV, J_A, J_LASTBOUND, J_BIAS = range(10)
J_XP, J_XC = 10, 11  # start vectors of the power iterations of ||P||, ||C|| (`_norms.norm2`)
JS_ROWS = 12
# scalar constants
G_HELD, G_SETTLE, G_SETTLE_GAP, G_MAX_GAP, G_GAP_PERIODS, G_MODEL_ERROR, G_NOISE = range(7)
G_DETECT, G_FREEZE, G_BIAS, G_TB, G_HOLD, G_INIT, G_STEADY, G_BAND = range(7, 15)
G_DIFFERENCE = 15  # 1: the velocity is a backward difference of q (`LinkObserver` velocity "difference")
# 1 (the default with a model error): p and beta from the bound's matrices (`_norms.terms_from`),
# 0: from their own pass (`_kernel.terms_into`, as without a model error). Equal to rounding.
G_SHARED = 16
CFG_SIZE = 17
# per-joint constant rows
C_K, C_DETECT, C_FREEZE, C_BIAS, C_OFFSET, C_ABSURD = range(6)
JC_ROWS = 6
# modes: thresholds (G_DETECT, G_FREEZE) and bias (G_BIAS)
NONE, FIXED, BOUND = 0.0, 1.0, 2.0
SLOW = 1.0
#: Flags per row: frozen, ready, absurd, restarted, settled, any alarm.
FLAGS = 6
#: `link_step`'s return value, the row done: 1 plus these bits of its flags.
STEP_FROZEN, STEP_READY, STEP_ABSURD, STEP_RESTARTED, STEP_ALARM = 2, 4, 8, 16, 32
#: With any alarm and at most `MASK_JOINTS` joints, bit `STEP_MASK + i` of it: joint i alarms.
STEP_MASK, MASK_JOINTS = 6, 56


def new_state(n: int, rest: bool) -> tuple[np.ndarray, np.ndarray]:
    """A fresh `(st, js)`: no sample seen (`LinkObserver.reset`)."""
    st = np.zeros(STATE_SIZE)
    st[S_H] = math.nan
    st[S_PERIOD] = math.nan
    st[S_T_LAST] = math.nan
    st[S_REST] = 1.0 if rest else 0.0
    st[S_B_T0] = math.nan
    st[S_B_TPREV] = -math.inf
    st[S_B_LAST_ALARM] = -math.inf
    st[S_B_FROZEN_SINCE] = math.nan
    js = np.zeros((JS_ROWS, n))
    js[J_A] = 1.0
    return st, js


def link_pass(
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
    t: np.ndarray,
    Q: np.ndarray,
    V: np.ndarray,
    TJ: np.ndarray,
    norms: np.ndarray,
    cfg: np.ndarray,
    jc: np.ndarray,
    st: np.ndarray,
    js: np.ndarray,
    wt: np.ndarray,
    wx: np.ndarray,
    out: np.ndarray,
    flags: np.ndarray,
    work: np.ndarray,
) -> int:
    """Run the rows of `t`, `Q`, `V`, `TJ` (raw `tau_J`); returns the rows done.

    `norms` (T, 2): filled with `m = ||P|| ||qd||` and `s = ||C|| ||qd|| + ||g||` per row
    (`_norms.bound_norms`; zeros without a model error). Fewer rows than given are done
    when the bias window is full: the caller grows `wt`, `wx` and calls again from there (the
    state is that of the row not done).
    `work`: scratch of `work_size(n)` (no allocation here: the streaming step runs it per sample).
    """
    T, n = Q.shape
    P = work[:n].reshape((1, n))  # p and beta of the row (the previous row's are in `js`)
    B = work[n : 2 * n].reshape((1, n))
    tau = work[2 * n : 3 * n]
    thr = work[3 * n : 4 * n]
    twork = work[4 * n : 4 * n + 93 + 21 * n]  # the terms' scratch (`_link_kernel.work_size`)
    nwork = work[4 * n + 93 + 21 * n :]
    chain = (R0, p0, axis, mass, com, inertia, armature, gravity, J, Ninv)
    held = cfg[G_HELD] != 0.0
    bounded = not math.isnan(cfg[G_MODEL_ERROR])
    shared = bounded and cfg[G_SHARED] != 0.0
    slow = cfg[G_BIAS] == SLOW
    steady = cfg[G_STEADY]
    W = wt.shape[0]
    K = jc[C_K]
    r = js[J_R]
    bias = js[J_BIAS]
    for k in range(T):
        if slow and st[S_W_TAIL] == W and st[S_W_TAIL] - st[S_W_HEAD] > W // 2:
            return k  # the window may need to grow at this row
        tk = t[k]
        restarted = _gap_rule(tk, cfg, st)
        absurd = False
        for i in range(n):
            if abs(TJ[k, i]) > jc[C_ABSURD, i]:
                absurd = True
        if st[S_REST] == 3.0 and st[S_HAS_PREV] == 0.0:
            st[S_REST] = 2.0  # the sample after a short gap, velocity differenced over it: r holds
        elif not absurd:
            for i in range(n):
                tau[i] = TJ[k, i] - jc[C_OFFSET, i]
            m = 0.0
            s = 0.0
            if bounded:
                m, s = _norms(*chain, Q[k], V[k], js[J_XP], js[J_XC], nwork)
            norms[k, 0] = m
            norms[k, 1] = s
            if shared:
                _terms_from(V[k], nwork, P[0], B[0])
            else:
                _terms(*chain, Q[k : k + 1], V[k : k + 1], P, B, twork)
            _observe(0, tk, P, B, tau, m, s, held, bounded, K, cfg, st, js)
        settled = tk - st[S_T_START] >= st[S_SETTLE]
        frozen = False
        ready = False
        if slow:
            if settled:
                for i in range(n):
                    if cfg[G_FREEZE] == FIXED:
                        thr[i] = jc[C_FREEZE, i]
                    elif cfg[G_FREEZE] == BOUND:
                        thr[i] = js[J_LASTBOUND, i]
                    else:
                        thr[i] = 0.0
                _bias(tk, r, thr, cfg, st, bias, wt, wx, steady)
                frozen = st[S_B_FROZEN] != 0.0
                ready = st[S_B_READY] != 0.0
                for i in range(n):
                    out[k, 2, i] = bias[i]
            else:
                for i in range(n):
                    out[k, 2, i] = r[i]
        else:
            ready = settled
            for i in range(n):
                out[k, 2, i] = jc[C_BIAS, i]
        flags[k, 5] = 1.0 if _emit(out[k], js, jc, cfg, ready) else 0.0
        flags[k, 0] = 1.0 if frozen else 0.0
        flags[k, 1] = 1.0 if ready else 0.0
        flags[k, 2] = 1.0 if absurd else 0.0
        flags[k, 3] = 1.0 if restarted else 0.0
        flags[k, 4] = 1.0 if settled else 0.0
    return T


def _emit(row: np.ndarray, js: np.ndarray, jc: np.ndarray, cfg: np.ndarray, ready: bool) -> bool:
    """The output row (4, n): r, the bound, (the bias, already there), the alarm test; whether any alarm."""
    n = row.shape[1]
    some = False
    for i in range(n):
        row[0, i] = js[J_R, i]
        row[1, i] = js[J_LASTBOUND, i]
        alarm = 0.0
        if ready and cfg[G_DETECT] != NONE:
            limit = jc[C_DETECT, i] if cfg[G_DETECT] == FIXED else js[J_LASTBOUND, i]
            if abs(row[0, i] - row[2, i]) > limit:
                alarm = 1.0
                some = True
        row[3, i] = alarm
    return some


def _gap_rule(tk: float, cfg: np.ndarray, st: np.ndarray) -> bool:
    """The gap rule at the sample at `tk` (`LinkObserver._gap`): whether the residual restarts there."""
    restarted = False
    if st[S_STARTED] == 0.0:
        st[S_STARTED] = 1.0
        st[S_T_START] = tk
        st[S_SETTLE] = cfg[G_SETTLE]
    else:
        dt = tk - st[S_T_LAST]
        max_gap = cfg[G_MAX_GAP]
        if math.isnan(max_gap):
            if math.isnan(st[S_PERIOD]):
                st[S_PERIOD] = dt  # the first step is the nominal period, as on the rotor side
            max_gap = cfg[G_GAP_PERIODS] * st[S_PERIOD]
        if dt > max_gap:
            # Restart; the bias (a property of the sensors) is kept. A gap within the
            # start-up window (`LinkObserver`, `max_gap`) holds the residual over it
            # (S_REST = 2: the momentum re-anchored at this sample), tested at once; a
            # longer one starts it from zero (nothing says the arm is at rest here) with
            # the start-up window again.
            restarted = True
            st[S_HAS_PREV] = 0.0
            if dt <= cfg[G_SETTLE_GAP]:
                # A differenced velocity at this sample spans the gap (the mean over it, not the
                # velocity here): the momentum is re-anchored at the next sample (S_REST = 3).
                st[S_REST] = 3.0 if cfg[G_DIFFERENCE] != 0.0 else 2.0
            else:
                st[S_REST] = 0.0
                st[S_T_START] = tk
                st[S_SETTLE] = cfg[G_SETTLE_GAP]
    st[S_T_LAST] = tk
    return restarted


def _observe(
    k: int,
    tk: float,
    P: np.ndarray,
    B: np.ndarray,
    tau: np.ndarray,
    m: float,
    s: float,
    held: bool,
    bounded: bool,
    K: np.ndarray,
    cfg: np.ndarray,
    st: np.ndarray,
    js: np.ndarray,
) -> None:
    """One step of the residual recursion and of the bound's filters (`LinkObserver._advance`), row k."""
    n = tau.shape[0]
    r = js[J_R]
    if st[S_HAS_PREV] == 0.0:
        rest = st[S_REST] == 1.0
        held = st[S_REST] == 2.0  # after a short gap: r and the bound's filters held over it
        st[S_T0] = tk
        for i in range(n):
            if not held:
                r[i] = -(tau[i] + B[k, i]) if rest else 0.0
                js[J_FM, i] = 0.0
                js[J_FS, i] = 0.0
            js[J_START, i] = K[i] * m + (s if rest else 0.0)
    else:
        h = tk - st[S_T_PREV]
        if h != st[S_H]:
            st[S_H] = h
            for i in range(n):
                js[J_A, i] = math.exp(-K[i] * h)
        mm = max(m, st[S_M_PREV])
        ss = max(s, st[S_S_PREV])
        for i in range(n):
            a = js[J_A, i]
            tp = js[J_TPREV, i]
            torque = tp if held else 0.5 * (tau[i] + tp)
            r[i] = a * r[i] + (1.0 - a) * (
                (P[k, i] - js[J_PPREV, i]) / h - torque - 0.5 * (B[k, i] + js[J_BPREV, i])
            )
            if bounded:
                js[J_FM, i] = a * js[J_FM, i] + (1.0 - a) * mm
                js[J_FS, i] = a * js[J_FS, i] + (1.0 - a) * ss
    st[S_HAS_PREV] = 1.0
    st[S_T_PREV] = tk
    st[S_M_PREV] = m
    st[S_S_PREV] = s
    for i in range(n):
        js[J_PPREV, i] = P[k, i]
        js[J_TPREV, i] = tau[i]
        js[J_BPREV, i] = B[k, i]
    if bounded:
        me, noise = cfg[G_MODEL_ERROR], cfg[G_NOISE]
        for i in range(n):
            decay = math.exp(-K[i] * (tk - st[S_T0]))
            js[J_LASTBOUND, i] = (
                me * (K[i] * (m + js[J_FM, i]) + js[J_FS, i] + decay * js[J_START, i]) + noise
            )


# The one-sample workspace (`link_step`): a header (n, the bias window's length W, the scratch's
# length), then its blocks, in order (`step_layout`), the bias window last so that it grows at the end.
BLOCKS: tuple[str, ...] = ("R0", "p0", "axis", "mass", "com", "inertia", "armature", "gravity", "J", "Ninv")
# "more" follows "out": `r - bias` and the alarm ratio of the sample (`link_step`), so that one copy of
# the (6, n) rows gives every array of the step (`LinkObserver._compiled_step`).
BLOCKS += ("t", "Q", "V", "TJ", "norms", "cfg", "jc", "st", "js", "out", "more", "flags", "work", "wt", "wx")
HEADER = 3  # n, W, the scratch's length
WINDOW = 256  # the bias window's first length (`_bias`; doubled when full, `grown_workspace`)


def step_layout(n: int, nw: int, W: int) -> tuple[int, ...]:
    """Offsets of `BLOCKS` in a workspace of n joints, scratch `nw`, window W; then its length.

    Plain integer arithmetic, compiled with `link_step`: the one source of the layout for
    `new_workspace` and the compiled step, which checks the length against the array's.
    """
    o0 = HEADER
    o1 = o0 + 9 * n  # R0 (n, 3, 3)
    o2 = o1 + 3 * n  # p0 (n, 3)
    o3 = o2 + 3 * n  # axis (n, 3)
    o4 = o3 + n  # mass
    o5 = o4 + 3 * n  # com (n, 3)
    o6 = o5 + 9 * n  # inertia (n, 3, 3)
    o7 = o6 + n  # armature
    o8 = o7 + 3  # gravity
    o9 = o8 + n  # J
    o10 = o9 + n  # Ninv
    o11 = o10 + 1  # t (1,)
    o12 = o11 + n  # Q (1, n)
    o13 = o12 + n  # V (1, n)
    o14 = o13 + n  # TJ (1, n)
    o15 = o14 + 2  # norms (1, 2)
    o16 = o15 + CFG_SIZE  # cfg
    o17 = o16 + JC_ROWS * n  # jc
    o18 = o17 + STATE_SIZE  # st
    o19 = o18 + JS_ROWS * n  # js
    o20 = o19 + 4 * n  # out (1, 4, n)
    o21 = o20 + 2 * n  # more (2, n)
    o22 = o21 + FLAGS  # flags (1, FLAGS)
    o23 = o22 + nw  # work
    o24 = o23 + W  # wt (W,)
    end = o24 + W * n  # wx (W, n)
    chain = (o0, o1, o2, o3, o4, o5, o6, o7, o8, o9)
    return (*chain, o10, o11, o12, o13, o14, o15, o16, o17, o18, o19, o20, o21, o22, o23, o24, end)


_SHAPES = {
    "R0": (-1, 3, 3),
    "p0": (-1, 3),
    "axis": (-1, 3),
    "com": (-1, 3),
    "inertia": (-1, 3, 3),
    "Q": (1, -1),
    "V": (1, -1),
    "TJ": (1, -1),
    "norms": (1, 2),
    "jc": (JC_ROWS, -1),
    "js": (JS_ROWS, -1),
    "out": (1, 4, -1),
    "more": (2, -1),
    "flags": (1, FLAGS),
}


def new_workspace(n: int, W: int = WINDOW) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A zeroed workspace of `link_step` and the views of its blocks (`workspace_views`)."""
    nw = work_size(n)
    ws = np.zeros(step_layout(n, nw, W)[-1])
    ws[0], ws[1], ws[2] = n, W, nw
    return ws, workspace_views(ws)


def workspace_views(ws: np.ndarray) -> dict[str, np.ndarray]:
    """Views of the blocks of a workspace (shaped as `link_pass` takes them), by name.

    Besides the blocks, `"rows"`: "out" and "more" as one (6, n) block (`_ratio`).
    """
    n, W = int(ws[0]), int(ws[1])
    at = step_layout(n, int(ws[2]), W)
    views = {}
    for i, name in enumerate(BLOCKS):
        shape = (W, n) if name == "wx" else _SHAPES.get(name, (-1,))
        views[name] = ws[at[i] : at[i + 1]].reshape(shape)
    views["rows"] = ws[at[19] : at[21]].reshape(6, n)
    return views


def grown_workspace(ws: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The workspace with the bias window twice as long, everything else as it was (`_grown`)."""
    n, W = int(ws[0]), int(ws[1])
    at = step_layout(n, int(ws[2]), W)
    new, views = new_workspace(n, 2 * W)
    new[HEADER : at[23]] = ws[HEADER : at[23]]
    views["wt"][:W] = ws[at[23] : at[24]]
    views["wx"][:W] = ws[at[24] :].reshape(W, n)
    return new, views


def link_step(ws: np.ndarray, q: np.ndarray, v: np.ndarray, tau: np.ndarray, t: float) -> int:
    """`link_pass` over one sample `(t, q, v, tau)`, the rest in the workspace `ws` (`new_workspace`).

    Returns 0 (the bias window is full: grow it, `grown_workspace`, and call again), -1 (refused,
    nothing done, the state untouched: a length other than n, a non-finite input, `t` not after
    the previous sample, or a workspace whose length is not its header's), or, the row done,
    `1 + ` its flags as bits (`STEP_FROZEN`, ...: frozen 2, ready 4, absurd 8, restarted 16, any
    alarm 32), with an alarm on at most `MASK_JOINTS` joints also the joints that alarm (bit
    `STEP_MASK + i` for joint i; `LinkObserver` shares one read-only array per pattern). One
    array for the rest (the dispatch of a compiled call costs per argument), the sample copied
    into it here. The blocks are passed to `link_pass` as arrays over the
    workspace's memory (`_block`: no slicing, reshaping or reference counting per call; the
    layout is checked against the array's length first). Besides `link_pass`'s row, the "more"
    block gets `r - bias` and the alarm ratio (`_ratio`): the caller's numpy work per sample done here.
    """
    n, W, nw = int(ws[0]), int(ws[1]), int(ws[2])
    o = step_layout(n, nw, W)
    if not (o[25] == ws.shape[0] and q.shape[0] == v.shape[0] == tau.shape[0] == n and math.isfinite(t)):
        return -1
    for i in range(n):
        if not (math.isfinite(q[i]) and math.isfinite(v[i]) and math.isfinite(tau[i])):
            return -1
    if ws[o[17] + S_STARTED] != 0.0 and not t > ws[o[17] + S_T_LAST]:
        return -1
    ws[o[10]] = t
    for i in range(n):
        ws[o[11] + i] = q[i]
        ws[o[12] + i] = v[i]
        ws[o[13] + i] = tau[i]
    done = link_pass(
        _block(ws, o[0], (n, 3, 3)),
        _block(ws, o[1], (n, 3)),
        _block(ws, o[2], (n, 3)),
        _block(ws, o[3], (n,)),
        _block(ws, o[4], (n, 3)),
        _block(ws, o[5], (n, 3, 3)),
        _block(ws, o[6], (n,)),
        _block(ws, o[7], (3,)),
        _block(ws, o[8], (n,)),
        _block(ws, o[9], (n,)),
        _block(ws, o[10], (1,)),
        _block(ws, o[11], (1, n)),
        _block(ws, o[12], (1, n)),
        _block(ws, o[13], (1, n)),
        _block(ws, o[14], (1, 2)),
        _block(ws, o[15], (CFG_SIZE,)),
        _block(ws, o[16], (JC_ROWS, n)),
        _block(ws, o[17], (STATE_SIZE,)),
        _block(ws, o[18], (JS_ROWS, n)),
        _block(ws, o[23], (W,)),
        _block(ws, o[24], (W, n)),
        _block(ws, o[19], (1, 4, n)),
        _block(ws, o[21], (1, FLAGS)),
        _block(ws, o[22], (nw,)),
    )
    if done == 0:
        return 0
    cfg, jc = _block(ws, o[15], (CFG_SIZE,)), _block(ws, o[16], (JC_ROWS, n))
    _ratio(_block(ws, o[19], (6, n)), ws[o[21] + 1] != 0.0, cfg, jc)
    code = 1  # the row's flags as bits (`STEP_FROZEN`, ...): the caller reads one integer, not the block
    for i in range(4):
        if ws[o[21] + i] != 0.0:
            code += 2 << i
    if ws[o[21] + 5] != 0.0:
        code += STEP_ALARM
        if n <= MASK_JOINTS:
            for i in range(n):  # the joints that alarm, bit i of `code >> STEP_MASK`
                if ws[o[19] + 3 * n + i] != 0.0:
                    code += 1 << (STEP_MASK + i)
    return code


def _block(ws: np.ndarray, at: int, shape: tuple[int, ...]) -> np.ndarray:
    """`ws[at:at + prod(shape)]` as a C array of that shape (compiled: `carray` over its memory)."""
    size = 1
    for d in shape:
        size *= d
    return ws[at : at + size].reshape(shape)


def _ratio(rows: np.ndarray, ready: bool, cfg: np.ndarray, jc: np.ndarray) -> None:
    """Rows 4, 5 of a step's (6, n) rows: `r - bias` and `|r - bias| / threshold` (0 where not tested).

    The threshold is the detection threshold of `_emit` (the fixed one, else the bound); where it
    is 0 the ratio is inf if `r != bias`, else 0 (`LinkStep.ratio`).
    """
    n = rows.shape[1]
    tested = ready and cfg[G_DETECT] != NONE
    for i in range(n):
        x = rows[0, i] - rows[2, i]
        rows[4, i] = x
        ratio = 0.0
        if tested:
            limit = jc[C_DETECT, i] if cfg[G_DETECT] == FIXED else rows[1, i]
            if limit > 0:
                ratio = abs(x) / limit
            elif x != 0:
                ratio = math.inf
        rows[5, i] = ratio


def _bias(
    t: float,
    r: np.ndarray,
    thr: np.ndarray,
    cfg: np.ndarray,
    st: np.ndarray,
    bias: np.ndarray,
    wt: np.ndarray,
    wx: np.ndarray,
    steady: float,
) -> None:
    """`BiasTracker.update` on the state arrays (the window has room: checked by the caller)."""
    n = r.shape[0]
    if math.isnan(st[S_B_T0]):
        st[S_B_T0] = t
    if t - st[S_B_T0] < cfg[G_INIT] or st[S_B_COUNT] == 0.0:
        st[S_B_COUNT] += 1.0
        count = st[S_B_COUNT]
        for i in range(n):
            bias[i] = bias[i] + (r[i] - bias[i]) / count
        st[S_B_TPREV] = t
        st[S_B_READY] = 0.0
        return
    st[S_B_READY] = 1.0
    h = t - st[S_B_TPREV]
    st[S_B_TPREV] = t
    for i in range(n):
        if abs(r[i] - bias[i]) > thr[i]:
            st[S_B_LAST_ALARM] = t
            break
    frozen = t - st[S_B_LAST_ALARM] < cfg[G_HOLD]
    st[S_B_FROZEN] = 1.0 if frozen else 0.0
    if not frozen:
        st[S_B_FROZEN_SINCE] = math.nan
        st[S_W_HEAD] = 0.0
        st[S_W_TAIL] = 0.0
        gain = -math.expm1(-h / cfg[G_TB])
        for i in range(n):
            bias[i] = bias[i] + gain * (r[i] - bias[i])
        return
    if math.isnan(st[S_B_FROZEN_SINCE]):
        st[S_B_FROZEN_SINCE] = t
    positive = False
    for i in range(n):
        if thr[i] > 0:
            positive = True
    if math.isnan(steady) or not positive:
        return
    # The window of the last `steady` seconds (`_Window.append`).
    head, tail = int(st[S_W_HEAD]), int(st[S_W_TAIL])
    W = wt.shape[0]
    if tail == W:
        count = tail - head
        for w in range(count):
            wt[w] = wt[head + w]
            for i in range(n):
                wx[w, i] = wx[head + w, i]
        head, tail = 0, count
    wt[tail] = t
    for i in range(n):
        wx[tail, i] = r[i]
    tail += 1
    while wt[head] < t - steady:
        head += 1
    st[S_W_HEAD] = head
    st[S_W_TAIL] = tail
    if t - st[S_B_FROZEN_SINCE] < steady:
        return
    band = cfg[G_BAND]
    for i in range(n):  # peak-to-peak of each joint within its band (stops at the first that is not)
        lo = hi = wx[head, i]
        limit = band * thr[i]
        for w in range(head + 1, tail):
            x = wx[w, i]
            if x < lo:
                lo = x
            elif x > hi:
                hi = x
            if hi - lo > limit:
                return
        if not hi - lo <= limit:
            return
    count = tail - head
    for i in range(n):
        total = 0.0
        for w in range(head, tail):
            total += wx[w, i]
        bias[i] = total / count
    st[S_B_RELEASES] += 1.0
    st[S_B_LAST_ALARM] = -math.inf
    st[S_B_FROZEN_SINCE] = math.nan
    st[S_B_FROZEN] = 0.0
    st[S_W_HEAD] = 0.0
    st[S_W_TAIL] = 0.0


def work_size(n: int) -> int:
    """Length of the scratch array of `link_pass` for n joints (any number of rows)."""
    return 4 * n + _link_kernel.work_size(n) + _link_norms.work_size(n)


def _terms(*args: Any) -> None:  # replaced by the compiled `terms_into` when compiled
    _link_kernel.terms_into(*args)


def _norms(*args: Any) -> tuple[float, float]:  # replaced by the compiled `bound_norms` when compiled
    return _link_norms.bound_norms(*args)


def _terms_from(*args: Any) -> None:  # replaced by the compiled `terms_from` when compiled
    _link_norms.terms_from(*args)


_COMPILED: list[Any] = []
_carray: Any = None  # numba's `carray` and the `address` intrinsic, set by `_set_block`
_address: Any = None


def compiled() -> Any:
    """The numba-compiled `link_pass` (compiled on first use, cached on disk)."""
    if not _COMPILED:
        from numba import njit

        globals()["_terms"] = _link_kernel.compiled_into()
        globals()["_norms"] = _link_norms.compiled()
        globals()["_terms_from"] = _link_norms.terms_from
        for name in ("_bias", "_gap_rule", "_observe", "_emit", "_ratio"):
            globals()[name] = njit(cache=True, nogil=True)(globals()[name])
        globals()["step_layout"] = njit(cache=True, nogil=True, inline="always")(step_layout)
        _set_block()
        _COMPILED.append(njit(cache=True, nogil=True)(link_pass))
        globals()["link_pass"] = _COMPILED[0]  # resolved when link_step compiles
        # Explicit types: another dtype or rank is a TypeError at dispatch (`LinkObserver.update`
        # then checks and converts), never a new compilation in the loop.
        from numba import types

        vec = types.Array(types.float64, 1, "A", readonly=True)  # any float64 vector, read-only or not
        ws = types.Array(types.float64, 1, "C")
        signature = types.int64(ws, vec, vec, vec, types.float64)
        _COMPILED.append(njit(signature, cache=True, nogil=True)(link_step))
    return _COMPILED[0]


def _carray_block(ws: np.ndarray, at: int, shape: tuple[int, ...]) -> np.ndarray:
    """The compiled `_block`: `numba.carray` at the address of `ws[at]` (no reference count, no copy)."""
    return _carray(_address(ws, at), shape)


def _set_block() -> None:
    """Compile `_block` (`_carray_block`); `link_step` checks the layout against the array's length first."""
    from numba import carray, njit, types
    from numba.extending import intrinsic

    def address(typingctx: Any, ws: Any, at: Any) -> Any:  # a pointer to ws[at]
        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            array = context.make_array(sig.args[0])(context, builder, args[0])
            return builder.gep(array.data, [args[1]])

        return types.CPointer(types.float64)(ws, at), codegen

    globals()["_carray"], globals()["_address"] = carray, intrinsic(address)
    globals()["_block"] = njit(cache=True, nogil=True, inline="always")(_carray_block)


def compiled_step() -> Any:
    """The numba-compiled `link_step`."""
    compiled()
    return _COMPILED[1]
