"""Real-time factor of `jtfdi.simulate` (Panda, exact rotors, 10 s at 1 kHz) beside a naive exact plant.

Run: `python benchmarks/bench_simulate.py [--repeats 5] [--duration 10]`. Prints a markdown table.

The naive implementation is the textbook one: at each of RK4's four stages,
the dense mass matrix of the rotor-augmented model (each rotor its own body,
`G^T M_aug G`), its bias forces `G^T b_aug`, and `np.linalg.solve`. It runs
the same default controller (computed torque, here also by `M a + b` of the
augmented model) on the same reference, so both produce the same trajectory
(the table reports the largest difference).
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import numpy as np
import pinocchio as pin

import jtfdi
from jtfdi.simulation.control import SineReference
from jtfdi.simulation.plant import AugmentedModel


def simulate_naive(robot: jtfdi.Robot, duration: float, dt: float, seed: int = 0) -> dict[str, np.ndarray]:
    """Same sampling, controller and reference as `jtfdi.simulate`; dense augmented dynamics."""
    aug = AugmentedModel(robot)
    model, data, G = aug.model, aug.data, aug.G
    GT = G.T.copy()
    n, N, J = robot.n, robot.gear_ratio, robot.J
    rotor_q, joint_q = aug._rotor_q, aug._joint_q
    assert not robot.continuous.any(), "the naive benchmark plant handles revolute joints only"

    def config(q: np.ndarray) -> np.ndarray:
        qa = np.empty(model.nq)
        qa[rotor_q] = N * q
        qa[joint_q] = q
        return qa

    def M_b(q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        qa = config(q)
        Ma = pin.crba(model, data, qa)
        Ma = np.triu(Ma) + np.triu(Ma, 1).T
        b = GT @ pin.nonLinearEffects(model, data, qa, G @ v)
        return GT @ Ma @ G, b

    def fd(q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        M, b = M_b(q, v)
        return np.linalg.solve(M, tau - b)

    K = round(duration / dt)
    t = np.arange(K) * dt
    q = robot.neutral()
    v = np.zeros(n)
    reference = SineReference.random(
        robot, q0=q, rng=np.random.default_rng(np.random.SeedSequence(seed).spawn(2)[1])
    )
    kp, kd = 100.0, 20.0
    Q, V, TAU, TJ = (np.empty((K, n)) for _ in range(4))
    h, h2, h6 = dt, dt / 2, dt / 6
    for k in range(K):
        Q[k], V[k] = q, v
        q_r, qd_r, qdd_r = reference(float(t[k]))
        M, b = M_b(q, v)
        tau = M @ (qdd_r + kd * (qd_r - v) + kp * (q_r - q)) + b
        TAU[k] = tau
        a1 = np.linalg.solve(M, tau - b)
        T, Td = robot.T_and_Tdot(q, v)
        TJ[k] = tau - J * (T @ a1 + Td @ v)
        if k == K - 1:
            break
        q2, v2 = q + h2 * v, v + h2 * a1
        a2 = fd(q2, v2, tau)
        q3, v3 = q + h2 * v2, v + h2 * a2
        a3 = fd(q3, v3, tau)
        q4, v4 = q + h * v3, v + h * a3
        a4 = fd(q4, v4, tau)
        q = q + h6 * (v + 2.0 * (v2 + v3) + v4)
        v = v + h6 * (a1 + 2.0 * (a2 + a3) + a4)
    return {"q_true": Q, "v_true": V, "tau_m": TAU, "tau_J": TJ}


def timed(fn, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="runs per implementation (median reported)")
    parser.add_argument("--naive-repeats", type=int, default=3, help="runs of the naive implementation")
    parser.add_argument("--duration", type=float, default=10.0, help="simulated time [s]")
    parser.add_argument("--dt", type=float, default=1e-3, help="sample period [s]")
    args = parser.parse_args(argv)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        panda = jtfdi.load("panda")
    D, dt = args.duration, args.dt
    fast_s, fast = timed(lambda: jtfdi.simulate(panda, D, dt=dt), args.repeats)
    arm_s, _ = timed(lambda: jtfdi.simulate(panda, D, dt=dt, rotor_model="armature"), args.repeats)
    naive_s, naive = timed(lambda: simulate_naive(panda, D, dt), args.naive_repeats)
    assert isinstance(fast, jtfdi.Log) and isinstance(naive, dict)
    dq = float(np.abs(fast.q_true - naive["q_true"]).max())
    dtau = float(np.abs(fast.tau_J - naive["tau_J"]).max())
    print(f"Panda, {D:g} s at {1 / dt:g} Hz, RK4, default computed-torque controller; median of the runs.\n")
    print("| implementation | runs | median wall time [s] | real-time factor | speed-up vs naive |")
    print("|---|---|---|---|---|")
    rows = [
        ("jtfdi.simulate, exact rotors (split-inertia ABA)", args.repeats, fast_s),
        ("naive exact (augmented CRBA + np.linalg.solve per stage)", args.naive_repeats, naive_s),
        ("jtfdi.simulate, armature approximation (not exact)", args.repeats, arm_s),
    ]
    for label, runs, s in rows:
        print(f"| {label} | {runs} | {s:.3f} | {D / s:.1f}x | {naive_s / s:.1f}x |")
    print(f"\nSame trajectory: max |q_fast - q_naive| = {dq:.2e} rad, max |tau_J diff| = {dtau:.2e} N m.")
    print(f"Goal >= 20x real time: {'met' if D / fast_s >= 20 else 'NOT met'} ({D / fast_s:.1f}x).")
    return 0


def run(quick: bool) -> list[dict]:
    """Rows of the harness protocol (benchmarks/README.md): simulate's speed on three arms."""
    D, dt = (2.0 if quick else 10.0), 1e-3
    repeats, naive_repeats = (2, 1) if quick else (5, 3)
    rows = []
    for name in ("wrist3", "ur5", "panda"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", jtfdi.ModelWarning)
            robot = jtfdi.load(name)
        fast_s, fast = timed(lambda robot=robot: jtfdi.simulate(robot, D, dt=dt), repeats)
        naive_s, naive = timed(lambda robot=robot: simulate_naive(robot, D, dt), naive_repeats)
        assert isinstance(fast, jtfdi.Log) and isinstance(naive, dict)
        dq = float(np.abs(fast.q_true - naive["q_true"]).max())
        rows.append(
            {
                "benchmark": "simulate: wall time per run (exact rotors, RK4, 1 kHz)",
                "case": name,
                "median_us": fast_s * 1e6,
                "baseline": "naive exact (augmented CRBA + np.linalg.solve per RK4 stage)",
                "baseline_median_us": naive_s * 1e6,
                "unit": f"run of {D:g} s",
                "note": f"real-time factor {D / fast_s:.1f}x (naive {D / naive_s:.1f}x); same "
                f"trajectory to {dq:.1e} rad; {repeats} runs (naive {naive_repeats})",
            }
        )
    return rows


if __name__ == "__main__":
    raise SystemExit(main())
