"""Robot model speed: `Robot.T`, `Robot.Tdot` against a plain reference, their scaling with n, and bounds().

The reference is what one writes first from ERRATA section 1: validate the
inputs with numpy, call Pinocchio for a fresh Jacobian (or its time
variation), and build the matrix with per-call numpy work
(`np.eye(n) + np.tril(Z.T @ Z, -1) / N[:, None]`). Both are timed in the
same run, interleaved, and checked equal before timing.

`Robot.bounds()` on `random_chain(n, seed=0)` for n = 10, 20, 30, 50 (one run
each: a run takes seconds), its fitted cost exponent, beside the direct
(S, n, n, n) form of c' (`DIRECT_MAX_N` raised, what every n used before
issue 14) where it is affordable; and the memory a 200-joint Robot holds.
"""

from __future__ import annotations

import gc
import os
import time
import warnings
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np
import pinocchio as pin
from run import measure

import jtfdi

HERE = Path(__file__).resolve().parent
ROBOTS = ("wrist3", "ur5", "panda")
SIZES = (2, 4, 8, 16, 32)
FIGURE = "scaling_model.png"
BOUNDS_SIZES = (10, 20, 30, 50)
BOUNDS_DIRECT = (20,)  # above DIRECT_MAX_N (below, both are the same code); at n = 50 it takes minutes


def _check(x: object, n: int) -> np.ndarray:
    """The plain input check: a float (n,) array of finite values."""
    arr = np.asarray(x, dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError("bad input")
    return arr


def reference(robot: jtfdi.Robot) -> tuple[Callable, Callable]:
    """Plain `T(q)` and `Td(q, v)` on the robot's Pinocchio model (no continuous joints)."""
    model = robot.model
    data = model.createData()
    n, N = robot.n, robot.gear_ratio.copy()
    if robot.continuous.any():
        raise ValueError("the reference takes Pinocchio configurations equal to q: no continuous joints")

    def T(q: np.ndarray) -> np.ndarray:
        q = _check(q, n)
        Z = pin.computeJointJacobians(model, data, q)[3:6].reshape(3, n)
        return np.eye(n) + np.tril(Z.T @ Z, -1) / N[:, None]

    def Tdot(q: np.ndarray, v: np.ndarray) -> np.ndarray:
        q, v = _check(q, n), _check(v, n)
        pin.computeJointJacobiansTimeVariation(model, data, q, v)
        Z = data.J[3:6].reshape(3, n)
        Zd = data.dJ[3:6].reshape(3, n)
        return np.tril(Zd.T @ Z + Z.T @ Zd, -1) / N[:, None]

    return T, Tdot


def _inputs(robot: jtfdi.Robot, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return robot.random_q(rng), rng.normal(size=robot.n)


def _verify(robot: jtfdi.Robot, ref_T: Callable, ref_Td: Callable, q: np.ndarray, v: np.ndarray) -> None:
    # Timing two functions that disagree would be meaningless.
    np.testing.assert_allclose(robot.T(q), ref_T(q), rtol=0, atol=1e-14)
    np.testing.assert_allclose(robot.Tdot(q, v), ref_Td(q, v), rtol=0, atol=1e-14)


def speed(quick: bool) -> list[dict]:
    rows = []
    for name in ROBOTS:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", jtfdi.ModelWarning)
            robot = jtfdi.load(name)
        ref_T, ref_Td = reference(robot)
        q, v = _inputs(robot)
        _verify(robot, ref_T, ref_Td, q, v)
        t = measure(
            {
                # partial: the same (small, C-level) call wrapper around every candidate.
                "T": partial(robot.T, q),
                "ref T": partial(ref_T, q),
                "Tdot": partial(robot.Tdot, q, v),
                "ref Tdot": partial(ref_Td, q, v),
                "T_and_Tdot": partial(robot.T_and_Tdot, q, v),
            },
            quick=quick,
        )
        for fn, ref in (("T", "ref T"), ("Tdot", "ref Tdot"), ("T_and_Tdot", "ref T")):
            note = "goal < 5 us (issue 2)" if name == "panda" and fn in ("T", "Tdot") else ""
            if fn == "T_and_Tdot":
                note = "one kinematics pass; baseline: ref T + ref Tdot"
                base_med = t["ref T"].median_us + t["ref Tdot"].median_us
                base_iqr = None
            else:
                base_med, base_iqr = t[ref].median_us, t[ref].iqr_us
            rows.append(
                {
                    "benchmark": "T and Tdot per call",
                    "case": f"{name} (n={robot.n}) Robot.{fn}",
                    "median_us": t[fn].median_us,
                    "iqr_us": t[fn].iqr_us,
                    "baseline": "plain reference",
                    "baseline_median_us": base_med,
                    "baseline_iqr_us": base_iqr,
                    "unit": "call",
                    "note": note,
                }
            )
    return rows


def fit_exponent(ns: np.ndarray, times: np.ndarray) -> tuple[float, float]:
    """Least squares of log t = log c + p log n: returns (p, c)."""
    A = np.column_stack((np.ones(len(ns)), np.log(ns)))
    (logc, p), *_ = np.linalg.lstsq(A, np.log(times), rcond=None)
    return float(p), float(np.exp(logc))


def scaling(quick: bool) -> list[dict]:
    rows = []
    meds, base_meds, iqrs, base_iqrs = [], [], [], []
    for n in SIZES:
        robot = jtfdi.model.random_chain(n, seed=0)
        ref_T, ref_Td = reference(robot)
        q, v = _inputs(robot)
        _verify(robot, ref_T, ref_Td, q, v)

        def ours(r: jtfdi.Robot = robot, q: np.ndarray = q, v: np.ndarray = v) -> None:
            r.T(q)
            r.Tdot(q, v)

        def plain(fT: Callable = ref_T, fTd: Callable = ref_Td, q: np.ndarray = q, v: np.ndarray = v) -> None:
            fT(q)
            fTd(q, v)

        t = measure({"ours": ours, "plain": plain}, quick=quick)
        meds.append(t["ours"].median_us)
        iqrs.append(t["ours"].iqr_us)
        base_meds.append(t["plain"].median_us)
        base_iqrs.append(t["plain"].iqr_us)
    ns = np.array(SIZES, dtype=float)
    p, c = fit_exponent(ns, np.array(meds))
    pb, cb = fit_exponent(ns, np.array(base_meds))
    for n, m, iq, bm, biq in zip(SIZES, meds, iqrs, base_meds, base_iqrs, strict=True):
        rows.append(
            {
                "benchmark": "scaling: T + Tdot per sample on random_chain(n, seed=0)",
                "case": f"n={n}",
                "median_us": m,
                "iqr_us": iq,
                "baseline": "plain reference",
                "baseline_median_us": bm,
                "baseline_iqr_us": biq,
                "unit": "T(q) and Tdot(q, v)",
                "figure": FIGURE,
            }
        )
    fit = "least squares of log median on log n, n = " + ", ".join(map(str, SIZES))
    rows += [
        {
            "benchmark": "scaling: fitted exponent p of cost ~ c n^p",
            "case": "Robot.T + Robot.Tdot",
            "value": round(p, 3),
            "note": f"c = {c:.3g} us; {fit}",
        },
        {
            "benchmark": "scaling: fitted exponent p of cost ~ c n^p",
            "case": "plain reference",
            "value": round(pb, 3),
            "note": f"c = {cb:.3g} us",
        },
        {
            "benchmark": "scaling: fitted exponent p of cost ~ c n^p",
            "case": f"Robot.T + Robot.Tdot, local, n = {SIZES[-2]} to {SIZES[-1]}",
            "value": round(float(np.log(meds[-1] / meds[-2]) / np.log(SIZES[-1] / SIZES[-2])), 3),
            "note": "a fixed per-call overhead (Python, numpy dispatch) flattens the global fit at small n",
        },
    ]
    _plot(ns, np.array(meds), np.array(iqrs), np.array(base_meds), np.array(base_iqrs), (p, c), (pb, cb))
    return rows


def _plot(
    ns: np.ndarray,
    meds: np.ndarray,
    iqrs: np.ndarray,
    base: np.ndarray,
    base_iqrs: np.ndarray,
    fit: tuple[float, float],
    fit_base: tuple[float, float],
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    grid = np.geomspace(ns[0], ns[-1], 50)
    for y, dy, (p, c), label, colour in (
        (meds, iqrs, fit, "Robot.T + Robot.Tdot", "C0"),
        (base, base_iqrs, fit_base, "plain reference", "C1"),
    ):
        ax.errorbar(ns, y, yerr=dy / 2, fmt="o", color=colour, capsize=3, label=f"{label} (median, IQR)")
        ax.plot(grid, c * grid**p, "--", color=colour, lw=1, label=f"fit: {c:.2g} n^{p:.2f} us")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xticks(ns, [str(int(n)) for n in ns])
    ax.set_xlabel("number of joints n (random_chain, seed 0)")
    ax.set_ylabel("time per sample [us]")
    ax.set_title("Cost of T(q) and Td(q, v) per sample")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(HERE / FIGURE)
    plt.close(fig)


def _bounds_time(n: int, samples: int, direct: bool, refine: int = 4) -> tuple[float, float]:
    """Seconds of one `bounds()` on a fresh `random_chain(n, seed=0)`, and its c'."""
    import jtfdi.model.bounds as bounds_module

    robot = jtfdi.model.random_chain(n, seed=0)
    saved = bounds_module.DIRECT_MAX_N
    bounds_module.DIRECT_MAX_N = 10**6 if direct else saved
    try:
        t0 = time.perf_counter()
        b = robot.bounds(samples=samples, refine=refine)
        return time.perf_counter() - t0, b.c_prime
    finally:
        bounds_module.DIRECT_MAX_N = saved


def bounds_scaling(quick: bool) -> list[dict]:
    # Quick: the sample alone (no local refinement), small.
    sizes = BOUNDS_SIZES[:2] if quick else BOUNDS_SIZES
    samples, refine = (128, 0) if quick else (2048, 4)
    rows, times = [], []
    for n in sizes:
        seconds, c_prime = _bounds_time(n, samples, direct=False, refine=refine)
        times.append(seconds)
        row: dict = {
            "benchmark": f"bounds(): Robot.bounds(samples={samples}, refine={refine}) on "
            f"random_chain(n, seed=0), one run",
            "case": f"n={n}",
            "median_us": seconds * 1e6,
            "unit": "bounds() call",
            "note": f"c' = {c_prime:.6g}" + ("; goal n = 30 under 10 s (issue 14)" if n == 30 else ""),
        }
        if n in BOUNDS_DIRECT:
            base, base_c = _bounds_time(n, samples, direct=True, refine=refine)
            row.update(baseline="direct (S, n, n, n) form of c'", baseline_median_us=base * 1e6)
            row["note"] += f"; direct form's c' = {base_c:.6g}"
        rows.append(row)
    ns = np.array(sizes, dtype=float)
    p, c = fit_exponent(ns, np.array(times) * 1e6)
    rows.append(
        {
            "benchmark": "bounds(): fitted exponent p of cost ~ c n^p",
            "case": "Robot.bounds(), n = " + ", ".join(map(str, sizes)),
            "value": round(p, 3),
            "note": f"c = {c:.3g} us; goal p <= 3 (issue 14); local p between the last two sizes: "
            f"{np.log(times[-1] / times[-2]) / np.log(ns[-1] / ns[-2]):.2f}",
        }
    )
    return rows


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def robot_memory(quick: bool) -> list[dict]:
    n = 50 if quick else 200
    jtfdi.model.random_chain_urdf(n, seed=0)  # imports and first allocations outside the measure
    gc.collect()
    base = _rss_mb()
    robot = jtfdi.model.random_chain(n, seed=0)
    held = _rss_mb() - base
    robot.T(np.zeros(n))
    with_data = _rss_mb() - base
    return [
        {
            "benchmark": "memory of a Robot (RSS growth)",
            "case": f"random_chain({n}) built",
            "value": round(held, 1),
            "unit": "MB",
            "note": "before issue 14: 555 MB at n = 200 (two Pinocchio Data made eagerly)",
        },
        {
            "benchmark": "memory of a Robot (RSS growth)",
            "case": f"random_chain({n}) after its first T(q)",
            "value": round(with_data, 1),
            "unit": "MB",
            "note": "one Pinocchio Data: four (n, n, n) tensors of second derivatives",
        },
    ]


def run(quick: bool) -> list[dict]:
    """Rows of the harness protocol (benchmarks/README.md)."""
    return speed(quick) + scaling(quick) + bounds_scaling(quick) + robot_memory(quick)
