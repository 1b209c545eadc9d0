"""The design table: per robot and sample rate, the designed gains, `min_detectable` per joint and the
detection delay of a step of twice it, measured by simulation; then the paper's thresholds against the
per-joint (cascade) ones on two arms with mixed gear ratios. Writes studies/DESIGN.md.

    python studies/design_table.py [--quick] [--output PATH]

A script, not a `bench_*.py` module: it times nothing (so RESULTS.md, whose subject is speed, is the
wrong home), its tables are per joint rather than the `benchmark`/`case`/`value` rows `run.py`
collects, and it simulates for minutes, which `run.py` would add to every timing run. It is run by
hand and its output committed.

Settings, for every robot: noise bound `c_n = 0.1 max_i J_i` [N m] (a tenth of the largest
joint-side rotor inertia, read as a torque: a bound that scales with the arm), `alpha = 0.1` rad/s
(the defaults of `jtfdi.design`, `jtfdi.diagnose` and `jtfdi.simulate`), no encoder quantisation,
sample rates 1 kHz and 250 Hz. Gains: `jtfdi.design(robot, dt, noise_bound=c_n)`. Delay: for each
joint j, `jtfdi.simulate` of the default motion with bounded torque noise `Noise(torque_bound=c_n)`
and one step fault of `2 min_detectable_j` on joint j from t0 = 1 s; `jtfdi.diagnose` without gains
(designed, the same as above: checked) and with the noise bound the log declares; delay = time of
the first event of joint j at or after t0, minus t0. "isolated" = the first episode from t0 on is
isolated to joint j; "false alarms" = episodes before t0.
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import platform
import re
import subprocess
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import jtfdi

HERE = Path(__file__).resolve().parent
RATES = (1000.0, 250.0)  # [Hz]
T0 = 1.0  # fault onset [s]
MULTIPLE = 2.0  # step amplitude / min_detectable
K_PAPER = 10.0  # the paper's example gains, k = L [1/s]


def rise_time_k(fraction: float) -> float:
    """`k t` at which eq. (23)'s step response with L = k, 1 - (1 + k t) e^{-k t}, reaches `fraction`."""
    from scipy.optimize import brentq

    return float(brentq(lambda x: 1.0 - (1.0 + x) * math.exp(-x) - fraction, 0.0, 50.0))


#: A step of 2 min_detectable settles at 4 settled thresholds: without noise it crosses at a quarter
#: of its final value; the design's worst case (`Design.delay`) is half of it.
QUARTER = rise_time_k(0.25)


# ------------------------------------------------------------------------------------------- robots
def erd_path(relative: str) -> Path:
    return jtfdi.model.example_robot_data_dir() / relative


BAXTER = "baxter_description/urdf/baxter.urdf"


def make_robot(key: str) -> jtfdi.Robot:
    """The robot of a row key (built in the worker process: Robots do not pickle)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        if key.startswith("load:"):
            return jtfdi.load(key.removeprefix("load:"))
        if key == "double_pendulum":
            return jtfdi.from_urdf(
                erd_path("double_pendulum_description/urdf/double_pendulum.urdf"),
                rotor_inertia=1e-3,
                gear_ratio=1,
            )
        if key in ("baxter_N100", "baxter_mixed"):
            ratio = 100 if key == "baxter_N100" else [100] * 4 + [10] * 3
            return jtfdi.from_urdf(
                erd_path(BAXTER),
                base="right_arm_mount",
                tip="right_hand_link",
                rotor_inertia=5e-5,
                gear_ratio=ratio,
            )
        if key.startswith("random_chain:"):
            n = int(key.removeprefix("random_chain:"))
            return jtfdi.model.random_chain(n, seed=n, rotor_inertia=np.linspace(5e-4, 2e-3, n), gear_ratio=1)
        if key == "random_chain_mixed":
            return jtfdi.model.random_chain(
                6, seed=1, rotor_inertia=3e-5, gear_ratio=[1, 100, 1, 100, 1, 100]
            )
    raise KeyError(key)


DESCRIPTIONS = {
    "double_pendulum": "example-robot-data double pendulum, Jr = 1e-3 kg m^2, N = 1 (parallel axes)",
    "baxter_N100": "Baxter right arm (right_arm_mount -> right_hand_link), Jr = 5e-5 kg m^2, N = 100",
    "baxter_mixed": "Baxter right arm, Jr = 5e-5 kg m^2, N = 100 (joints 0-3) and 10 (joints 4-6)",
    "random_chain_mixed": "random_chain(6, seed=1), Jr = 3e-5 kg m^2, N = 1, 100, 1, 100, 1, 100",
}


def robot_keys() -> list[str]:
    known = jtfdi.known_robots()
    arms = [f"load:{name}" for name, note in known.items() if not note.startswith("alias of")]
    return [
        *arms,
        "double_pendulum",
        "baxter_N100",
        "baxter_mixed",
        *(f"random_chain:{n}" for n in (3, 5, 8)),
    ]


LABELS = {
    "double_pendulum": "double_pendulum",
    "baxter_N100": "baxter, N = 100",
    "baxter_mixed": "baxter, N = 100/10",
    "random_chain_mixed": "random_chain(6), N = 1/100",
}


def label(key: str, robot: jtfdi.Robot) -> str:
    """The robot's name in the tables (two Baxters differ by their gear ratios)."""
    if key.startswith("random_chain:"):
        return f"random_chain({robot.n}, seed={robot.n})"
    return LABELS.get(key, robot.name)


def describe(key: str, robot: jtfdi.Robot) -> str:
    if key.startswith("load:"):
        return f"`jtfdi.load({robot.name!r})`, rotor data: {jtfdi.known_robots()[robot.name]}"
    if key.startswith("random_chain:"):
        n = robot.n
        return f"random_chain({n}, seed={n}), Jr = linspace(5e-4, 2e-3, {n}) kg m^2, N = 1"
    return DESCRIPTIONS[key]


# ------------------------------------------------------------------------------------------- design rows
@dataclass
class RateResult:
    """One robot at one sample rate."""

    rate: float
    k: float
    L: float
    limit: str
    predicted_delay: float  # 1.68 / k [s]
    min_detectable: list[float]  # [N m]
    delays: list[float]  # [s], inf if the joint's step was not detected
    isolated: list[bool]
    false_alarms: list[int]


@dataclass
class RobotResult:
    key: str
    name: str
    description: str
    joint_names: tuple[str, ...]
    J: list[float]
    noise_bound: float
    rates: list[RateResult] = field(default_factory=list)
    seconds: float = 0.0


def run_robot(key: str, quick: bool = False) -> RobotResult:
    start = time.perf_counter()
    robot = make_robot(key)
    cn = 0.1 * float(np.max(robot.J))
    out = RobotResult(key, label(key, robot), describe(key, robot), robot.joint_names, robot.J.tolist(), cn)
    for rate in RATES:
        period = 1.0 / rate
        des = jtfdi.design(robot, period, noise_bound=cn)
        md = des.constants.min_detectable
        duration = T0 + 4.0 * des.delay + 0.25
        duration = math.ceil(duration / period) * period
        delays, isolated, false_alarms = [], [], []
        joints = range(robot.n) if not quick else range(min(robot.n, 2))
        for j in joints:
            log = jtfdi.simulate(
                robot,
                duration,
                period,
                faults=[jtfdi.StepFault(j, MULTIPLE * float(md[j]), T0)],
                noise=jtfdi.Noise(torque_bound=cn),
                seed=100 + j,
            )
            d = jtfdi.diagnose(robot, log)
            # The same design (the log's median step equals dt to rounding).
            assert d.design is not None and math.isclose(d.design.k, des.k, rel_tol=1e-9), (key, rate)
            hits = [e.t for e in d.events if e.joint == j and e.t >= T0 - 1e-9]
            delays.append(hits[0] - T0 if hits else math.inf)
            after = [ep for ep in d.episodes if ep.t_start >= T0 - 1e-9]
            isolated.append(bool(after) and after[0].joint == j)
            false_alarms.append(sum(ep.t_start < T0 - 1e-9 for ep in d.episodes))
        out.rates.append(
            RateResult(
                rate=rate,
                k=des.k,
                L=float(des.L[0]),
                limit=des.limit,
                predicted_delay=des.delay,
                min_detectable=md.tolist(),
                delays=delays,
                isolated=isolated,
                false_alarms=false_alarms,
            )
        )
    out.seconds = time.perf_counter() - start
    return out


# ------------------------------------------------------------------------------------------- before/after
@dataclass
class Comparison:
    """Paper thresholds against cascade thresholds on one robot at one rate."""

    key: str
    name: str
    description: str
    joint_names: tuple[str, ...]
    J: list[float]
    noise_bound: float
    rate: float
    paper_k10_error: str | None  # the GainError at k = L = 10, None if the gains work
    paper_k10_asks: float | None  # the k that error asks for [1/s]
    paper_k10_md: list[float] | None
    paper_design_k: float | None
    paper_design_limit: str | None
    paper_design_md: list[float] | None
    paper_design_error: str | None
    cascade_k10_md: list[float]
    cascade_design_k: float
    cascade_design_limit: str
    cascade_design_md: list[float]


def compare(key: str, rate: float) -> Comparison:
    robot = make_robot(key)
    cn = 0.1 * float(np.max(robot.J))
    period = 1.0 / rate
    k10 = {"k": K_PAPER, "L": K_PAPER, "noise_bound": cn, "dt": period}
    err = asks = md10 = None
    try:
        md10 = jtfdi.Detector(robot, **k10, thresholds="paper").constants.min_detectable.tolist()
    except jtfdi.GainError as e:
        err = str(e)
        m = re.search(r"raise `k` to about ([0-9.eE+-]+)", err)
        asks = float(m.group(1)) if m else None
    pk = plimit = pmd = perr = None
    try:
        pd = jtfdi.design(robot, period, noise_bound=cn, thresholds="paper")
        pk, plimit, pmd = pd.k, pd.limit, pd.constants.min_detectable.tolist()
    except jtfdi.GainError as e:
        perr = str(e)
    cd = jtfdi.design(robot, period, noise_bound=cn)
    return Comparison(
        key=key,
        name=label(key, robot),
        description=describe(key, robot),
        joint_names=robot.joint_names,
        J=robot.J.tolist(),
        noise_bound=cn,
        rate=rate,
        paper_k10_error=err,
        paper_k10_asks=asks,
        paper_k10_md=md10,
        paper_design_k=pk,
        paper_design_limit=plimit,
        paper_design_md=pmd,
        paper_design_error=perr,
        cascade_k10_md=jtfdi.Detector(robot, **k10).constants.min_detectable.tolist(),
        cascade_design_k=cd.k,
        cascade_design_limit=cd.limit,
        cascade_design_md=cd.constants.min_detectable.tolist(),
    )


# ------------------------------------------------------------------------------------------- markdown
def g(x: float | None, spec: str = ".3g") -> str:
    if x is None:
        return "-"
    if not math.isfinite(x):
        return "not detected"
    return format(x, spec)


def median_delay(r: RateResult) -> float:
    return float(np.median(r.delays)) if r.delays else math.nan


def summary_table(results: list[RobotResult]) -> list[str]:
    lines = [
        "| robot | n | c_n [N m] | rate | k = L [1/s] | limit | min_detectable [N m], min .. max | "
        f"median delay [s] | {QUARTER:.2f}/k [s] | 1.68/k [s] | max delay [s] | isolated | false alarms |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for res in results:
        for r in res.rates:
            iso = sum(r.isolated)
            lines.append(
                f"| {res.name} | {len(res.joint_names)} | {res.noise_bound:.3g} | {r.rate:g} Hz | "
                f"{r.k:.4g} | {r.limit} | {min(r.min_detectable):.3g} .. {max(r.min_detectable):.3g} | "
                f"{g(median_delay(r))} | {QUARTER / r.k:.3g} | {r.predicted_delay:.3g} | "
                f"{g(max(r.delays))} | "
                f"{'all' if iso == len(r.isolated) else f'{iso} of {len(r.isolated)}'} | "
                f"{sum(r.false_alarms)} |"
            )
    return lines


def robot_section(res: RobotResult) -> list[str]:
    r1, r2 = res.rates
    lines = [
        f"### {res.name}",
        "",
        f"{res.description}; c_n = 0.1 max J = {res.noise_bound:.4g} N m. "
        f"{r1.rate:g} Hz: k = L = {r1.k:.4g} 1/s ({r1.limit} limit), median delay {g(median_delay(r1))} s; "
        f"{r2.rate:g} Hz: k = L = {r2.k:.4g} 1/s ({r2.limit} limit), median delay {g(median_delay(r2))} s.",
        "",
        f"| # | joint | J [kg m^2] | min_detectable {r1.rate:g} Hz [N m] | delay {r1.rate:g} Hz [s] | "
        f"min_detectable {r2.rate:g} Hz [N m] | delay {r2.rate:g} Hz [s] |",
        "|---|---|---|---|---|---|---|",
    ]
    for i, name in enumerate(res.joint_names):

        def cell(r: RateResult, i: int = i) -> str:
            if i >= len(r.delays):
                return "-"
            mark = "" if r.isolated[i] else " (not isolated)"
            return g(r.delays[i]) + mark

        lines.append(
            f"| {i} | {name} | {res.J[i]:.3g} | {r1.min_detectable[i]:.3g} | {cell(r1)} | "
            f"{r2.min_detectable[i]:.3g} | {cell(r2)} |"
        )
    return [*lines, ""]


def comparison_section(cs: list[Comparison]) -> list[str]:
    lines: list[str] = []
    for key in dict.fromkeys(c.key for c in cs):
        rows = [c for c in cs if c.key == key]
        c0 = rows[0]
        lines += [
            f"### {c0.name}",
            "",
            f"{c0.description}; J from {min(c0.J):.3g} to {max(c0.J):.3g} kg m^2, "
            f"c_n = 0.1 max J = {c0.noise_bound:.4g} N m.",
            "",
        ]
        for c in rows:
            if c.paper_k10_error is not None:
                asks = f"k = {c.paper_k10_asks:.4g} 1/s" if c.paper_k10_asks is not None else "no k"
                k10 = f"GainError: the region condition of eq. (21) fails; it asks for {asks}"
            else:
                k10 = "the gains work"
            paper = (
                f"designed k = L = {c.paper_design_k:.4g} 1/s ({c.paper_design_limit} limit)"
                if c.paper_design_k is not None
                else f"no design: {c.paper_design_error}"
            )
            lines += [
                f"{c.rate:g} Hz. Paper thresholds (eq. 40) at k = L = {K_PAPER:g}: {k10}. Paper thresholds, "
                f"{paper}. Cascade thresholds: designed k = L = {c.cascade_design_k:.4g} 1/s "
                f"({c.cascade_design_limit} limit).",
                "",
                f"| # | joint | J [kg m^2] | paper, k = {K_PAPER:g} | paper, designed | "
                f"cascade, k = {K_PAPER:g} | cascade, designed | paper / cascade (designed) |",
                "|---|---|---|---|---|---|---|---|",
            ]
            for i, name in enumerate(c.joint_names):
                p10 = "GainError" if c.paper_k10_md is None else f"{c.paper_k10_md[i]:.3g}"
                pd = "-" if c.paper_design_md is None else f"{c.paper_design_md[i]:.3g}"
                ratio = (
                    "-"
                    if c.paper_design_md is None
                    else f"{c.paper_design_md[i] / c.cascade_design_md[i]:.3g}"
                )
                lines.append(
                    f"| {i} | {name} | {c.J[i]:.3g} | {p10} | {pd} | {c.cascade_k10_md[i]:.3g} | "
                    f"{c.cascade_design_md[i]:.3g} | {ratio} |"
                )
            lines.append("")
    return lines


def header(seconds: float, command: str) -> list[str]:
    try:
        commit = subprocess.run(
            ["git", "-C", str(HERE), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    return [
        "# Designed gains, minimum detectable steps and detection delays",
        "",
        f"Written by `{command}` on {dt.date.today().isoformat()} in {seconds / 60:.1f} min "
        f"(jtfdi {jtfdi.__version__}, git {commit}, Python {platform.python_version()}, "
        f"numpy {np.__version__}). Method: the docstring of `studies/design_table.py`, in short:",
        "",
        "- noise bound **c_n = 0.1 max_i J_i** [N m] for every robot (J = N^2 Jr, the joint-side rotor "
        "inertia), alpha = 0.1 rad/s, no encoder quantisation;",
        "- gains `jtfdi.design(robot, dt, noise_bound=c_n)` (per-joint cascade thresholds, L = k), at "
        "1 kHz and 250 Hz; `min_detectable` is the guaranteed minimum detectable step "
        "(`CascadeConstants.min_detectable`) [N m];",
        f"- delay: one simulation per joint (`jtfdi.simulate`, default motion, `Noise(torque_bound=c_n)`), "
        f"a step of {MULTIPLE:g} x min_detectable on that joint from t0 = {T0:g} s, `jtfdi.diagnose` "
        "with designed gains; delay = first event of that joint minus t0. `1.68/k` is the design's "
        "stated delay (`Design.delay`, the half-rise time of eq. (23) with L = k: when the fault's part "
        "of the residual beats the threshold whatever the noise does); the simulated noise is not the "
        "worst case, so the measured delays come sooner: a step of 2 min_detectable settles at four "
        f"settled thresholds, and without noise its residual crosses one at a quarter of its rise, "
        f"`{QUARTER:.2f}/k` (then rounded up to a sample). *isolated*: the first episode after "
        "t0 names the faulty joint; *false alarms*: episodes before t0, all joints' runs summed.",
        "",
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="two joints per robot, a smoke run")
    parser.add_argument("--output", default=str(HERE / "DESIGN.md"))
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    start = time.perf_counter()
    keys = robot_keys()
    compared = ["baxter_mixed", "random_chain_mixed"]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        futures = [pool.submit(run_robot, key, args.quick) for key in keys]
        comparisons = [pool.submit(compare, key, rate) for key in compared for rate in RATES]
        results = []
        for key, fut in zip(keys, futures, strict=True):
            res = fut.result()
            print(f"{key}: {res.seconds:.0f} s", file=sys.stderr, flush=True)
            results.append(res)
        cs = [c.result() for c in comparisons]
    seconds = time.perf_counter() - start
    command = "python studies/design_table.py" + (" --quick" if args.quick else "")
    md = [
        *header(seconds, command),
        "## Summary",
        "",
        *summary_table(results),
        "",
        "## Before / after: the paper's thresholds against the per-joint (cascade) ones",
        "",
        "The paper's thresholds (eq. 40, ERRATA 4) bound every joint by one norm, so their minimum "
        "detectable step grows with sqrt(lam_hi / lam_lo) of the whole arm, and their region "
        "condition (eq. 21) may reject the paper's k = L = 10 outright. The cascade thresholds bound "
        "each joint from the joints before it. min_detectable per joint [N m]:",
        "",
        *comparison_section(cs),
        "## Per robot",
        "",
    ]
    for res in results:
        md += robot_section(res)
    Path(args.output).write_text("\n".join(md).rstrip() + "\n")
    print(f"wrote {args.output} in {seconds / 60:.1f} min", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
