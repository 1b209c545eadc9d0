"""The paper's section 5 example on the shipped wrist: three step faults and a fault-free run."""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..detection.diagnose import Diagnosis, diagnose
from ..detection.events import settling_time
from ..exceptions import ModelWarning
from ..io.files import atomic_write_text
from ..model.registry import load
from ..model.robot import Robot
from ..simulation.faults import StepFault
from ..simulation.noise import Noise
from ..simulation.simulate import simulate


@dataclass(frozen=True)
class ExampleSettings:
    """Settings of the paper's example (section 5), with the ERRATA's corrections.

    Attributes:
        robot: robot name (the shipped 3-DOF spherical wrist).
        k: observer gain [1/s].
        L: observer gain, all joints [1/s].
        alpha: velocity bound of the fault-free motion [rad/s].
        noise_bound: c_n of the bounded torque-sensor noise [N m].
        amplitude: step fault amplitude [N m].
        t_fault: fault onset [s].
        duration: length of each run [s].
        dt: sample period [s].
        start_speed: ||qd(0)|| of the plant, with the observer started at v(0) = 0 [rad/s].
        seed: seed of the first run (run r uses seed + r).
    """

    robot: str = "wrist3"
    k: float = 10.0
    L: float = 10.0
    alpha: float = 0.1
    noise_bound: float = 1e-4
    amplitude: float = 1e-2
    t_fault: float = 2.0
    duration: float = 6.0
    dt: float = 1e-3
    start_speed: float = 0.05
    seed: int = 0


@dataclass(frozen=True)
class RunSummary:
    """One run of the example (one object of `summary.json`).

    Attributes:
        faulty_joint: 0-based index of the faulty joint, None for the fault-free run.
        isolated_joint: joint of the first event, None if none.
        detection_delay_s: first event time minus fault onset [s], None without event.
        settled_residual: mean q_tilde of the faulty joint once settled [rad], None if fault-free.
        expected_settled: f / (J k L) of ERRATA section 5 [rad], None if fault-free.
        max_fault_free_ratio: largest |q_tilde_i| / l_i before the fault (whole run if fault-free).
        estimated_amplitude: the event's amplitude estimate [N m], None without event.
        events: number of events raised.
        figure: file of the run's figure.
    """

    faulty_joint: int | None
    isolated_joint: int | None
    detection_delay_s: float | None
    settled_residual: float | None
    expected_settled: float | None
    max_fault_free_ratio: float
    estimated_amplitude: float | None
    events: int
    figure: str


def run_example(
    settings: ExampleSettings | None = None, robot: Robot | None = None
) -> list[tuple[RunSummary, Diagnosis]]:
    """Simulate and diagnose the paper's four runs.

    Args:
        settings: the example's settings (default: the paper's).
        robot: the robot (default: `load(settings.robot)`).

    Returns:
        For runs "fault on joint 0, 1, 2" and "fault-free": the summary and the diagnosis.
    """
    s = settings or ExampleSettings()
    robot = robot or load(s.robot)
    n = robot.n
    out = []
    runs: list[int | None] = [*range(n), None]
    for r, joint in enumerate(runs):
        rng = np.random.default_rng(s.seed + r)
        direction = rng.normal(size=n)
        v0 = s.start_speed * direction / np.linalg.norm(direction)
        faults = () if joint is None else (StepFault(joint, s.amplitude, s.t_fault),)
        log = simulate(
            robot,
            s.duration,
            s.dt,
            faults=faults,
            noise=Noise(torque_bound=s.noise_bound),
            v0=v0,
            seed=s.seed + r,
            alpha=s.alpha,
        )
        # The paper's thresholds, eq. (40) corrected (the per-joint ones are jtfdi's default).
        with warnings.catch_warnings():
            # A step fault speeds the arm up after t_fault (to 0.5 rad/s on joint 3); the paper's
            # alpha bounds the fault-free motion, and the fault-free run stays within it (no warning).
            if joint is not None:
                warnings.filterwarnings("ignore", "the log moves at up to", ModelWarning)
            d = diagnose(
                robot, log, k=s.k, L=s.L, alpha=s.alpha, noise_bound=s.noise_bound, thresholds="paper"
            )
        before = d.t < s.t_fault if joint is not None else np.ones(d.t.size, dtype=bool)
        ratio = float(np.max(d.ratio[before][1:])) if before.sum() > 1 else 0.0
        first = d.events[0] if d.events else None
        settled = expected = delay = None
        if joint is not None:
            expected = s.amplitude / (robot.J[joint] * s.k * s.L)
            t_settle = s.t_fault + settling_time(s.k, s.L)
            window = d.t >= t_settle
            settled = float(np.mean(d.q_tilde[window, joint]))
            if first is not None:
                delay = first.t - s.t_fault
        figure = f"fig{joint + 2}.png" if joint is not None else "fig_fault_free.png"
        out.append(
            (
                RunSummary(
                    faulty_joint=joint,
                    isolated_joint=None if first is None else first.joint,
                    detection_delay_s=delay,
                    settled_residual=settled,
                    expected_settled=expected,
                    max_fault_free_ratio=ratio,
                    estimated_amplitude=None if first is None else first.amplitude,
                    events=len(d.events),
                    figure=figure,
                ),
                d,
            )
        )
    return out


def _fmt(x: float | int | None, spec: str) -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return format(x, spec)


def summary_table(rows: list[RunSummary]) -> str:
    """The summary as a markdown table."""
    head = (
        "| run | faulty joint | isolated joint | delay [s] | settled q_tilde [rad] | expected f/(JkL) "
        "[rad] | f estimate [N m] | max fault-free |q_tilde|/l | events |\n"
        "|---|---|---|---|---|---|---|---|---|"
    )
    lines = [head]
    for i, r in enumerate(rows):
        lines.append(
            f"| {i + 1} | {_fmt(r.faulty_joint, 'd')} | {_fmt(r.isolated_joint, 'd')} | "
            f"{_fmt(r.detection_delay_s, '.3f')} | {_fmt(r.settled_residual, '.5f')} | "
            f"{_fmt(r.expected_settled, '.5f')} | {_fmt(r.estimated_amplitude, '.4g')} | "
            f"{r.max_fault_free_ratio:.3f} | {r.events} |"
        )
    return "\n".join(lines)


def reproduce(out: str | Path = "jtfdi-out", settings: ExampleSettings | None = None) -> list[RunSummary]:
    """Run the paper's example, write figures, `summary.md` and `summary.json` to `out`.

    Args:
        out: output folder (created).
        settings: the example's settings (default: the paper's).

    Returns:
        One summary per run.
    """
    from ..views.labels import joint_label
    from ..views.plots import close

    s = settings or ExampleSettings()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    robot = load(s.robot)
    results = run_example(s, robot)
    for summary, d in results:
        j = summary.faulty_joint
        title = (
            f"Detection and isolation of a fault on {joint_label(j, robot.joint_names[j])}: "
            f"step f_{j} = {s.amplitude:g} N m at t = {s.t_fault:g} s"
            if j is not None
            else "Fault-free run"
        )
        fig = d.plot(out / summary.figure, title=title, fault_time=None if j is None else s.t_fault)
        close(fig)
    rows = [r for r, _ in results]
    c = results[0][1].constants
    atomic_write_text(out / "summary.json", json.dumps([asdict(r) for r in rows], indent=2) + "\n")
    md = [
        "# The paper's example (section 5), reproduced by jtfdi",
        "",
        f"Robot `{s.robot}` (T = [[1,0,0],[0,1,0],[cos q2,0,1]], J = {robot.J[0]:g} kg m^2), "
        f"k = {s.k:g}, L = {s.L:g}, alpha = {s.alpha:g} rad/s, bounded torque noise c_n = "
        f"{s.noise_bound:g} N m, step faults of {s.amplitude:g} N m at t = {s.t_fault:g} s, "
        f"dt = {s.dt:g} s, ||qd(0)|| = {s.start_speed:g} rad/s with v(0) = 0.",
        "",
        f"Bounds: lam_lo = {c.lam_lo:.4g}, lam_hi = {c.lam_hi:.4g} kg m^2, T_max = {c.T_max:.4g}, "
        f"c' = {c.c_prime:.4g} kg m^2; beta = {c.beta:.4g}, gamma = {c.gamma:.4g} 1/s, "
        f"A = {c.A:.4g} rad/s; settled threshold {c.settled[0]:.4g} rad; minimum detectable step "
        f"fault {c.min_detectable[0]:.4g} N m.",
        "",
        summary_table(rows),
        "",
    ]
    atomic_write_text(out / "summary.md", "\n".join(md))
    return rows
