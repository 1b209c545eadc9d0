"""Text reports of a robot model: chain, axes, rotor data, the structure of T(q), bounds."""

from __future__ import annotations

import numpy as np

from ..model.robot import Robot


def T_pattern(robot: Robot, *, samples: int = 16, seed: int = 0, tol: float = 1e-9) -> list[list[str]]:
    """Which entries of `T(q)` are constant and which joints each one depends on.

    Found numerically: entry `(i, j)` depends on joint `m` when moving `q_m`
    alone (over `samples` random configurations) changes it by more than `tol`.

    Args:
        robot: the robot.
        samples: random configurations tried per joint.
        seed: seed of the configurations.
        tol: change below which an entry counts as unchanged.

    Returns:
        (n, n) table of strings: `"0"`, `"1"`, a constant value, or `"f(q1,q2)"`, which
        lists the joints the entry depends on by their 0-based index (`q1` is joint 1, the
        second joint, as in `robot.joint_names[1]`).
    """
    n = robot.n
    rng = np.random.default_rng(seed)
    deps = np.zeros((n, n, n), dtype=bool)
    base = [robot.random_q(rng) for _ in range(samples)]
    for q in base:
        T0 = robot.T(q)
        for m in range(n):
            q2 = q.copy()
            q2[m] = robot.random_q(rng)[m]
            deps[:, :, m] |= np.abs(robot.T(q2) - T0) > tol
    T0 = robot.T(base[0])
    table = []
    for i in range(n):
        row = []
        for j in range(n):
            ms = np.flatnonzero(deps[i, j])
            if ms.size:
                row.append("f(" + ",".join(f"q{m}" for m in ms) + ")")
            else:
                val = T0[i, j]
                row.append("0" if abs(val) < tol else "1" if abs(val - 1) < tol else f"{val:.4g}")
        table.append(row)
    return table


def info_text(robot: Robot, *, bounds: bool = True) -> str:
    """A readable summary of a robot model, as `jtfdi info` prints it."""
    lines = [f"robot {robot.name}: {robot.n} joints, {robot.base} -> {robot.tip}"]
    lines.append(f"  URDF: {robot.urdf_path}")
    if robot.locked:
        locked = ", ".join(f"{k}={v:g}" for k, v in robot.locked.items())
        lines.append(f"  locked off the chain: {locked}")
    Z = robot.axes(np.zeros(robot.n))
    lo, hi = robot.limits.lower, robot.limits.upper
    header = (
        f"  {'#':>2} {'joint':<22} {'type':<10} {'axis z_k at q=0':<24} {'limits [rad]':<18} "
        f"{'Jr [kg m^2]':>11} {'N':>7} {'J=N^2 Jr':>10}  source (Jr / N)"
    )
    lines += ["", header]
    for k, name in enumerate(robot.joint_names):
        kind = "continuous" if robot.continuous[k] else "revolute"
        axis = "(" + ", ".join(f"{c:+.3f}" for c in Z[:, k]) + ")"
        lim = "unbounded" if not np.isfinite(lo[k]) else f"[{lo[k]:+.3f}, {hi[k]:+.3f}]"
        src = robot.rotor.inertia_source[k]
        if robot.rotor.ratio_source[k] != src:
            src += " / " + robot.rotor.ratio_source[k]
        lines.append(
            f"  {k:>2} {name:<22} {kind:<10} {axis:<24} {lim:<18} "
            f"{robot.rotor_inertia[k]:>11.3g} {robot.gear_ratio[k]:>7.4g} {robot.J[k]:>10.4g}  {src}"
        )
    lines += [
        "",
        "  T(q) pattern (row i, column j; joints by 0-based index, as in # above; "
        "f(q1,q2) depends on joints 1 and 2):",
    ]
    table = T_pattern(robot)
    width = max(len(c) for row in table for c in row)
    index = len(str(robot.n - 1))
    lines.append("    " + " " * (index + 2) + "  ".join(str(j).rjust(width) for j in range(robot.n)))
    for i, row in enumerate(table):
        lines.append(f"    {i:>{index}} [" + "  ".join(c.rjust(width) for c in row) + "]")
    const = all(c in ("0", "1") or not c.startswith("f(") for row in table for c in row)
    lines.append(f"  T is {'constant (the rotor model is LTI)' if const else 'configuration dependent'}")
    if bounds:
        b = robot.bounds()
        lines += [
            "",
            "  workspace bounds over the joint limits (ERRATA section 4):",
            f"    lam_lo  = {b.lam_lo:.4g} kg m^2   (min eigenvalue of T^T J T)",
            f"    lam_hi  = {b.lam_hi:.4g} kg m^2   (max eigenvalue of T^T J T)",
            f"    T_max   = {b.T_max:.4g}          (max ||T||)",
            f"    c_prime = {b.c_prime:.4g} kg m^2   (||T^T J Td(q, y)|| <= c' ||y||)",
            f"    method: {b.method}",
        ]
    return "\n".join(lines)
