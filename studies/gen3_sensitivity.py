"""Sensitivity on a real Kinova Gen3: steps of 10 % of rated torque on every joint, on held-out data.

    python studies/gen3_sensitivity.py [--data DIR] [--out studies/GEN3_SENSITIVITY.md]

`DIR` is the folder of the Gen3 recordings (`opti_traj_testing1.csv.gz`,
`RunTrajectory1.csv.gz`; github.com/wissem01chiha/dynamic-identification, MIT), or a
folder holding it as `kinova-gen3/`; default: the environment variable `JTFDI_DATA`.
Only the public API is used: `jtfdi.load_log`, `jtfdi.identify`,
`jtfdi.detection.estimate_lag`, `jtfdi.diagnose`.

Protocol. Only `opti_traj_testing1` has a torque sensor on every joint (`RunTrajectory1`
lacks joint 1, so none of its rows can be monitored), so the scoring is a time split:
`opti_traj_testing1` in `PARTS` consecutive parts, each scored with everything
(lag, friction, noise bound, velocity bound) learned on `RunTrajectory1` and the other
parts only. On each scored part: the untouched recording (any event is a false alarm),
then one step of `SHARE` of the joint's rated torque (the URDF effort) added to the
logged motor torque of one joint at each onset of `ONSETS` (both signs): it works when
the first event after the onset comes within `WINDOW` on that joint, with none before.
Two pipelines are compared, the same detector otherwise:

- "before": `identify(..., terms=())` (levels and viscous friction only), no lag;
- "terms": `identify` with the terms the held-out blocks support (load-dependent
  Coulomb, torque scale, Stribeck; a ripple is reported, not compensated), no lag;
- "after": `estimate_lag` (per joint, held-out), then as "terms" on the aligned logs.

Each joint's own stale or skipped samples (`extra["stale_sample"]`) and `BLANK_ROWS`
after are not tested (`diagnose(..., exclude=)`).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import math
import os
import sys
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import jtfdi
from jtfdi.detection import estimate_lag

FILES = ("opti_traj_testing1", "RunTrajectory1")
PARTS = 3
MIN_SPEED = 0.05
SHARE = 0.10
ONSETS = (0.3, 0.7, 1.1)
WINDOW = 0.3
BLANK_ROWS = 10
BLANK_BEFORE = 12
ALPHA_MARGIN = 1.1
#: The noise bound starts at this times the largest unmodelled torque of the identification data,
#: then is tuned (`TUNE_ROUNDS` rounds) until the detector's largest |q_tilde| / threshold on the
#: identification data is 1 / TUNED_MARGIN.
NOISE_MARGIN = 1.0
TUNED_MARGIN = 1.25
TUNE_ROUNDS = 2
MAX_LAG = 0.012
EDGE_ROWS = 15


def data_folder(given: str | None) -> Path:
    """The Gen3 folder from `--data` or `JTFDI_DATA` (error if neither has the recordings)."""
    root = given or os.environ.get("JTFDI_DATA")
    if not root:
        raise SystemExit("give the data folder: --data DIR or the environment variable JTFDI_DATA")
    for folder in (Path(root), Path(root) / "kinova-gen3"):
        if (folder / f"{FILES[0]}.csv.gz").is_file():
            return folder
    raise SystemExit(f"no {FILES[0]}.csv.gz in {root} or {root}/kinova-gen3")


def rows(log: jtfdi.Log, a: int, b: int) -> jtfdi.Log:
    """Rows a..b-1 of a log (every per-sample array and `extra` column cut)."""
    T = len(log)
    cut = {
        f.name: getattr(log, f.name)[a:b]
        for f in dataclasses.fields(log)
        if isinstance(getattr(log, f.name), np.ndarray) and getattr(log, f.name).shape[:1] == (T,)
    }
    extra = {k: np.asarray(v)[a:b] for k, v in log.extra.items()}
    return dataclasses.replace(log, extra=extra, metadata={**log.metadata, "rows": [a, b]}, **cut)


def blank(log: jtfdi.Log) -> np.ndarray:
    """(T, n) samples not tested: each joint's stale or skipped sample, and rows around it.

    `BLANK_BEFORE` rows before it (a lag-aligned `tau_J` brings the reading disturbed by it
    that many rows earlier) and `BLANK_ROWS` after.
    """
    events = np.asarray(log.extra["stale_sample"]) != 0
    out = events.copy()
    for k in range(1, BLANK_ROWS + 1):
        out[k:] |= events[:-k]
    for k in range(1, BLANK_BEFORE + 1):
        out[:-k] |= events[k:]
    return out


def missing(log: jtfdi.Log) -> np.ndarray:
    """(n,) True on the joints whose `tau_J` the reader found missing."""
    names = set(log.metadata.get("missing_channels", {}).get("tau_J", []))
    return np.array([j in names for j in log.joint_names])


@dataclass(frozen=True)
class Setup:
    """What one fold learned on its identification data."""

    fit: jtfdi.detection.Identification
    lag: np.ndarray
    noise: np.ndarray
    alpha: float
    train_ratio: np.ndarray


def unmodelled(robot: jtfdi.Robot, fit: jtfdi.detection.Identification, log: jtfdi.Log) -> np.ndarray:
    """(T, n) |residual| of the friction model, NaN where not tested (stale, edges, missing)."""
    r = np.abs(np.asarray(fit.residual(robot, log), dtype=float))
    r[blank(log)] = np.nan
    r[:EDGE_ROWS] = np.nan
    r[len(log) - EDGE_ROWS :] = np.nan
    r[:, missing(log)] = np.nan
    return r


def options(setup: Setup, dt: float) -> dict[str, object]:
    """Options of `jtfdi.diagnose` for a fold."""
    return {
        "friction": setup.fit.friction,
        "friction_velocity": "measured",
        "noise_bound": setup.noise,
        "alpha": setup.alpha,
        "sample_period": dt,
    }


def run(robot: jtfdi.Robot, log: jtfdi.Log, setup: Setup) -> jtfdi.Diagnosis:
    """`jtfdi.diagnose` with each joint's stale samples (and missing joints) not tested."""
    exclude = blank(log) | missing(log)[None, :]
    extra = {"monitored": log.n} if missing(log).any() else {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        return jtfdi.diagnose(robot, log, exclude=exclude, **options(setup, float(log.dt)), **extra)


def learn(robot: jtfdi.Robot, train: Sequence[jtfdi.Log], variant: str) -> tuple[Setup, list[jtfdi.Log]]:
    """Lag, friction, noise and velocity bounds from the identification logs only."""
    if variant == "terms":
        samples = np.zeros(robot.n, dtype=int)
        fit = jtfdi.identify(robot, list(train), min_speed=MIN_SPEED)
    elif variant == "after":
        lag = estimate_lag(robot, list(train), max_lag=MAX_LAG, min_speed=MIN_SPEED, terms=())
        samples = lag.samples
        train = [lag.align(lg) for lg in train]
        fit = jtfdi.identify(robot, list(train), min_speed=MIN_SPEED)
    else:
        samples = np.zeros(robot.n, dtype=int)
        fit = jtfdi.identify(robot, list(train), min_speed=MIN_SPEED, terms=())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        peaks = np.nanmax(np.vstack([unmodelled(robot, fit, lg) for lg in train]), axis=0)
    noise = NOISE_MARGIN * np.nan_to_num(peaks, nan=0.0)
    alpha = ALPHA_MARGIN * max(float(np.max(np.linalg.norm(np.asarray(lg.qd), axis=1))) for lg in train)
    setup = Setup(fit, samples, noise, alpha, np.zeros(robot.n))
    dt = float(train[0].dt)
    # The largest unmodelled torque is a peak the observer filters: tune the bound so that the
    # detector's largest |q_tilde| / threshold on the identification logs is 1 / TUNED_MARGIN. The
    # settled threshold is linear in c_n + c_d (c_d from the gains and alpha), so scale that sum.
    for _ in range(TUNE_ROUNDS):
        ratio = train_ratio(robot, train, setup)
        c_d = np.asarray(
            jtfdi.design(robot, dt, noise_bound=setup.noise, alpha=alpha).constants.sample_torque_bound,
            dtype=float,
        )
        tuned = np.maximum(TUNED_MARGIN * ratio * (setup.noise + c_d) - c_d, 0.0)
        setup = dataclasses.replace(setup, noise=tuned)
    return dataclasses.replace(setup, train_ratio=train_ratio(robot, train, setup)), list(train)


def train_ratio(robot: jtfdi.Robot, train: Sequence[jtfdi.Log], setup: Setup) -> np.ndarray:
    """(n,) largest |q_tilde| / threshold of the detector on the identification logs (tested samples)."""
    ratios = []
    for lg in train:
        d = run(robot, lg, setup)
        tested = np.isfinite(d.threshold)
        ratios.append(np.where(tested, d.ratio, 0.0).max(axis=0))
    return np.max(ratios, axis=0)


def inject(log: jtfdi.Log, joint: int, amplitude: float, t0: float) -> jtfdi.Log:
    """`amplitude` [N m] added to the logged `tau_m` of `joint` from `t0` on (an actuator fault)."""
    assert log.tau_m is not None
    tau_m = log.tau_m.copy()
    tau_m[log.t >= t0, joint] += amplitude
    return dataclasses.replace(log, tau_m=tau_m)


@dataclass(frozen=True)
class Case:
    """One injected step and what the detector made of it."""

    joint: int
    amplitude: float
    onset: float
    works: bool
    delay: float
    isolated: int | None


def cases(robot: jtfdi.Robot, test: jtfdi.Log, setup: Setup) -> list[Case]:
    """Every joint with a `tau_J`, both signs, every onset."""
    rated = np.asarray(robot.limits.effort, dtype=float)
    out = []
    for j in np.flatnonzero(~missing(test)).tolist():
        for sign in (1.0, -1.0):
            for dt0 in ONSETS:
                t0 = float(test.t[0]) + dt0
                a = sign * SHARE * float(rated[j])
                d = run(robot, inject(test, j, a, t0), setup)
                early = [e for e in d.events if e.t < t0]
                late = [e for e in d.events if t0 <= e.t <= t0 + WINDOW]
                first = late[0] if late else None
                ok = not early and first is not None and first.joint == j
                out.append(
                    Case(
                        j,
                        a,
                        t0,
                        ok,
                        first.t - t0 if ok and first else math.nan,
                        None if first is None else first.joint,
                    )
                )
    return out


def study(folder: Path) -> str:
    """The markdown page."""
    start = time.perf_counter()
    robot = jtfdi.load("gen3")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        logs = {name: jtfdi.load_log(folder / f"{name}.csv.gz", format="kinova") for name in FILES}
    opti = logs[FILES[0]]
    cuts = np.linspace(0, len(opti), PARTS + 1).round().astype(int)
    parts = [rows(opti, int(a), int(b)) for a, b in itertools.pairwise(cuts)]
    lines = [
        "# Kinova Gen3: sensitivity on held-out real data",
        "",
        "Generated by `python studies/gen3_sensitivity.py --data DIR` (do not edit by hand). "
        f"Scored: each of {PARTS} consecutive parts of `{FILES[0]}`, with the lag, friction, noise bound "
        f"and velocity bound learned on `{FILES[1]}` and the other parts only. Steps of {SHARE:.0%} of the "
        f"rated torque (URDF effort) added to the logged motor torque, onsets {ONSETS} s into the part, "
        f"both signs; a case works when the first event within {WINDOW} s is on the stepped joint and no "
        "event comes before the onset. Noise bound per joint: tuned on the identification data only, so "
        f"that the detector's largest residual / threshold there is 1/{TUNED_MARGIN:g}; "
        "`friction_velocity='measured'`; gains designed (`jtfdi.design`, default delay target).",
        "",
    ]
    summary: dict[str, list[Case]] = {}
    false_alarms: dict[str, int] = {}
    details: list[str] = []
    for variant in ("before", "terms", "after"):
        all_cases: list[Case] = []
        fa = 0
        for k, test in enumerate(parts):
            train = [logs[FILES[1]], *(p for m, p in enumerate(parts) if m != k)]
            setup, _ = learn(robot, train, variant)
            test_ = jtfdi.detection.align_torque(test, setup.lag) if setup.lag.any() else test
            clean = run(robot, test_, setup)
            fa += len(clean.events)
            all_cases += cases(robot, test_, setup)
            if variant != "before":
                kept = {
                    name: [r["term"] for r in recs if r.get("kept")]
                    for name, recs in setup.fit.selection.items()
                }
                details.append(
                    f"- part {k} ({variant}): lag [ms] {(setup.lag * float(test.dt) * 1e3).round(1).tolist()}"
                    "; "
                    f"terms kept {kept}; noise bound [N m] {np.round(setup.noise, 2).tolist()}; "
                    f"train ratio {np.round(setup.train_ratio, 2).tolist()}; "
                    f"flags: {list(setup.fit.flags) or 'none'}; false alarms on the untouched part: "
                    f"{len(clean.events)}"
                )
            else:
                details.append(
                    f"- part {k} (before): noise bound [N m] {np.round(setup.noise, 2).tolist()}; "
                    f"false alarms: {len(clean.events)}"
                )
        summary[variant] = all_cases
        false_alarms[variant] = fa
    lines += [
        "| pipeline | joints with every step isolated | cases isolated | false alarms (untouched parts) "
        "| median delay [ms] |",
        "|---|---|---|---|---|",
    ]
    per_joint: dict[str, dict[int, tuple[int, int]]] = {}
    for variant, cs in summary.items():
        joints = sorted({c.joint for c in cs})
        table = {
            j: (sum(c.works for c in cs if c.joint == j), sum(1 for c in cs if c.joint == j)) for j in joints
        }
        per_joint[variant] = table
        full = sum(1 for j in joints if table[j][0] == table[j][1])
        delays = [c.delay for c in cs if c.works]
        med = f"{1e3 * float(np.median(delays)):.0f}" if delays else "–"
        lines.append(
            f"| {variant} | {full} of {len(joints)} | {sum(c.works for c in cs)} / {len(cs)} "
            f"| {false_alarms[variant]} | {med} |"
        )
    lines += ["", "Per joint (cases isolated / cases, amplitude = 10 % of rated):", ""]
    lines += ["| joint | rated [N m] | before | terms | after |", "|---|---|---|---|---|"]
    rated = np.asarray(robot.limits.effort, dtype=float)
    for j in sorted(per_joint["after"]):
        b, m, a = (per_joint[v].get(j, (0, 0)) for v in ("before", "terms", "after"))
        lines.append(
            f"| {robot.joint_names[j]} | {rated[j]:.0f} | {b[0]}/{b[1]} | {m[0]}/{m[1]} | {a[0]}/{a[1]} |"
        )
    lines += ["", "What each fold learned:", "", *details, ""]
    lines += [
        "The lag compensation pairs `tau_m[t]` with `tau_J[t + d_i]`: on line, a monitor waits for the later "
        "reading, so every alarm comes `max(d) dt` later than the delays above (`TorqueLag.cost`).",
        "",
        f"({time.perf_counter() - start:.0f} s.)",
    ]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the study and write its page."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", help="folder of the Gen3 recordings (default: $JTFDI_DATA)")
    parser.add_argument("--out", default=str(Path(__file__).with_name("GEN3_SENSITIVITY.md")))
    args = parser.parse_args(argv)
    text = study(data_folder(args.data))
    Path(args.out).write_text(text)
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
