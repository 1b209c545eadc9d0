"""Touch detection on a real Franka Panda: the link-side residual against libfranka's own tau_ext.

    python benchmarks/real_data_franka.py [--data /work/shared/data/franka-touch] [--quick]

Data: 12 recordings (200 Hz rows, about 15 s each, 183 labelled touches) of a
Panda holding a pose while a person touches it (README.md of the data folder;
MIT licence). There is no motor torque, so only the link side can run.

Protocol (leave one file out): for each file, calibrate on the 11 others
(`calibrate_residuals`, margin 1.2 over the largest value on samples more
than 0.2 s from any label, slow bias frozen on the first-pass thresholds) and
score the file itself, which its own calibration never saw. Scoring, with a
tolerance of 0.1 s before a label's onset and 0.3 s after its end (labels
lead the torque by 10-35 ms and tails outlast them): a touch is found if an
alarm sample falls inside its window; the onset delay is the first such
sample minus the label onset; a false alarm is an episode (hysteresis, 0.1 s
hold) of alarm samples outside every window. The same rule, bias and
calibration run on libfranka's `tau_ext` (sign flipped: libfranka reports
`tau_J - g`, the opposite of the external torque).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

import jtfdi
from jtfdi.detection.link import (
    LinkObserver,
    LinkResidual,
    SlowBias,
    calibrate_residuals,
    episodes,
    residual_from_signal,
)

DEFAULT_DATA = Path("/work/shared/data/franka-touch")
K = 50.0
MARGIN = 1.2
CALIBRATION_GUARD = 0.2  # s around each label left out of the calibration
TOLERANCE = (0.1, 0.3)  # s before the onset, after the end
HOLD = 0.1  # s, episode hysteresis
MAHALANOBIS_JOINTS = (0, 1, 2, 3)


def touches(log: jtfdi.Log) -> list[tuple[float, float]]:
    """(onset, end) times [s] of the labelled touches."""
    label = np.asarray(log.extra["label"]) > 0.5
    edges = np.diff(np.concatenate([[0], label.astype(int), [0]]))
    on, off = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [(float(log.t[a]), float(log.t[b])) for a, b in zip(on, off, strict=True)]


@dataclass(frozen=True)
class Score:
    """Scores of one detector on one file."""

    found: int
    touches: int
    delays: tuple[float, ...]
    false_alarms: int
    false_alarm_time: float
    margins: tuple[float, ...]
    joints: tuple[int | None, ...]
    untouched_time: float


def guarded(log: jtfdi.Log) -> list[tuple[float, float]]:
    """The intervals left out of a calibration: each touch widened by CALIBRATION_GUARD [s]."""
    return [(a - CALIBRATION_GUARD, b + CALIBRATION_GUARD) for a, b in touches(log)]


def score(res: LinkResidual, log: jtfdi.Log, statistic: str) -> Score:
    t = res.t
    stat = res.statistic(statistic)  # type: ignore[arg-type]
    alarm = (stat > 1) & res.ready
    contacts = res.contacts(statistic=statistic, hold=HOLD)  # type: ignore[arg-type]
    inside = np.zeros(t.size, bool)
    delays, margins, joints = [], [], []
    found = 0
    for on, off in touches(log):
        window = (t >= on - TOLERANCE[0]) & (t <= off + TOLERANCE[1])
        inside |= window
        margins.append(float(stat[(t >= on) & (t <= off)].max()))
        hits = np.flatnonzero(alarm & window)
        if hits.size:
            found += 1
            first = t[hits[0]]
            delays.append(float(first - on))
            joints.append(next((c.joint for c in contacts if c.start <= first <= c.end), None))
    outside = alarm & ~inside
    dt = np.diff(t, append=t[-1])
    return Score(
        found=found,
        touches=len(touches(log)),
        delays=tuple(delays),
        false_alarms=len(episodes(t, outside, HOLD)),
        false_alarm_time=float(dt[outside].sum()),
        margins=tuple(margins),
        joints=tuple(joints),
        untouched_time=float(dt[~inside & res.ready].sum()),
    )


def leave_one_out(
    names: Sequence[str], residuals: dict[str, LinkResidual], logs: dict[str, jtfdi.Log], bias: SlowBias
) -> dict[str, dict[str, Score]]:
    """`{statistic: {file: Score}}`, each file scored with the calibration of the others."""
    out: dict[str, dict[str, Score]] = {"joint": {}, "mahalanobis": {}}
    for test in names:
        train = [n for n in names if n != test]
        assert test not in train and len(train) == len(names) - 1  # never score a calibration file
        exclude = [guarded(logs[n]) for n in train]
        cal = calibrate_residuals(
            [residuals[n] for n in train],
            exclude,
            margin=MARGIN,
            bias=bias,
            mahalanobis_joints=MAHALANOBIS_JOINTS,
        )
        res = residuals[test].with_thresholds(cal, bias)
        for statistic in out:
            out[statistic][test] = score(res, logs[test], statistic)
    return out


def summary(scores: dict[str, Score]) -> dict[str, float]:
    S = list(scores.values())
    delays = np.array([d for s in S for d in s.delays]) * 1e3
    return {
        "found": sum(s.found for s in S),
        "touches": sum(s.touches for s in S),
        "fa": sum(s.false_alarms for s in S),
        "fa_time": sum(s.false_alarm_time for s in S),
        "delay_med": float(np.median(delays)) if delays.size else float("nan"),
        "delay_p90": float(np.percentile(delays, 90)) if delays.size else float("nan"),
        "margin_min": min(m for s in S for m in s.margins),
        "untouched": sum(s.untouched_time for s in S),
    }


def per_file(main: dict[str, dict[str, dict[str, Score]]], names: Sequence[str]) -> list[str]:
    """Per file (each scored with the calibration of the other files): touches found, false alarms, delay."""
    lines = [
        "| file (calibrated on the others) | touches | link: found | link: false alarms | "
        "link: median delay [ms] | tau_ext: found | tau_ext: false alarms | tau_ext: median delay [ms] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for n in names:
        cells = []
        for detector in ("link", "tau_ext"):
            sc = main[detector]["joint"][n]
            delay = f"{1e3 * float(np.median(sc.delays)):.0f}" if sc.delays else "-"
            cells += [f"{sc.found}", f"{sc.false_alarms}", delay]
        touched = main["link"]["joint"][n].touches
        lines.append(f"| {n} | {touched} | " + " | ".join(cells) + " |")
    return lines


def row(name: str, s: dict[str, float]) -> str:
    return (
        f"| {name} | {s['found']}/{s['touches']} | {s['fa']} | {s['fa_time']:.2f} | "
        f"{s['delay_med']:.0f} | {s['delay_p90']:.0f} | {s['margin_min']:.2f} |"
    )


HEADER = (
    "| detector | touches found | false alarms (episodes) | false-alarm time [s] | "
    "onset delay median [ms] | p90 [ms] | worst peak / threshold |\n|---|---|---|---|---|---|---|"
)


def section(data: Path | str = DEFAULT_DATA, *, quick: bool = False) -> str:
    """The markdown section: method, the main table, localisation, pooled thresholds, variants.

    Args:
        data: folder of the franka-touch recordings (`*.csv.gz`).
        quick: only the main comparison (no variants).
    """
    start = time.perf_counter()
    data = Path(data)
    files = sorted(data.glob("*.csv.gz"))
    if not files:
        raise FileNotFoundError(f"no *.csv.gz recordings in {data}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        robot = jtfdi.load("panda")
    names = [f.name[: -len(".csv.gz")] for f in files]
    logs = {n: jtfdi.load_log(f, format="franka") for n, f in zip(names, files, strict=True)}
    bias = SlowBias()

    def observe(velocity: str) -> dict[str, LinkResidual]:
        obs = LinkObserver(robot, K, velocity=velocity, initial="rest", bias=bias)  # type: ignore[arg-type]
        return {n: obs.residual(logs[n]) for n in names}

    link = observe("difference")
    # libfranka's tau_ext is tau_J - g (opposite sign to the external torque the residual estimates).
    ext = {
        n: residual_from_signal(logs[n].t, -logs[n].extra["tau_ext"], robot.joint_names, bias=bias)
        for n in names
    }
    main = {"link": leave_one_out(names, link, logs, bias), "tau_ext": leave_one_out(names, ext, logs, bias)}
    S = {(d, st): summary(main[d][st]) for d in main for st in ("joint", "mahalanobis")}
    rows = "\n".join(
        [
            row("link-side residual, per-joint thresholds", S["link", "joint"]),
            row("link-side residual, Mahalanobis j0-j3", S["link", "mahalanobis"]),
            row("libfranka tau_ext, per-joint thresholds", S["tau_ext", "joint"]),
            row("libfranka tau_ext, Mahalanobis j0-j3", S["tau_ext", "mahalanobis"]),
        ]
    )
    n_rows = sum(log.metadata["import"]["rows_read"] for log in logs.values())
    n_dup = sum(log.metadata["import"]["duplicate_rows_removed"] for log in logs.values())
    n_stale = sum(log.metadata["import"]["stale_rows"] for log in logs.values())
    out = [
        "## Touch detection on a real Franka Panda (link-side residual vs libfranka tau_ext)",
        "",
        f"Data: `{data}`, {len(files)} recordings, {S['link', 'joint']['touches']} labelled touches, "
        f"{n_rows} rows ({n_dup} duplicate rows removed by the reader, {n_stale} stale rows kept). "
        f"Untouched time scored (outside the tolerance windows): {S['link', 'joint']['untouched']:.1f} s.",
        "",
        f"Link side: `LinkObserver(panda, K={K:g}, velocity='difference', initial='rest', bias=SlowBias())` "
        f"(velocity from q differences of fresh samples; bias: T_b = {bias.time_constant:g} s, hold "
        f"{bias.hold:g} s, steady re-anchoring after {bias.steady_time:g} s). Leave one file out: "
        f"thresholds {MARGIN:g} x the largest value on the other {len(names) - 1} files, labels "
        f"+-{CALIBRATION_GUARD:g} s excluded. Tolerance {TOLERANCE[0]:g} s before the label onset, "
        f"{TOLERANCE[1]:g} s after its end; "
        f"false alarms are episodes ({HOLD:g} s hold) outside every window. "
        "Delay: first alarm minus label onset.",
        "",
        HEADER,
        rows,
        "",
    ]
    fa_link = S["link", "joint"]["fa"] + S["link", "mahalanobis"]["fa"]
    goal = (
        S["link", "joint"]["found"] == S["link", "joint"]["touches"]
        and fa_link == 0
        and S["link", "joint"]["delay_med"] <= S["tau_ext", "joint"]["delay_med"]
    )
    out += [
        f"Goal (every touch, no false alarm, onset no later than tau_ext's): "
        f"{'met' if goal else 'NOT met'} by the per-joint link-side detector.",
        "",
        "Per file, per-joint thresholds (each file scored with the calibration learned on the other "
        f"{len(names) - 1}, so no file is scored by a calibration that saw it):",
        "",
        *per_file(main, names),
        "",
    ]
    # What `jtfdi diagnose FILE --robot panda --format franka` reports: nothing learned, so no rotation.
    plain = {}
    for n in names:
        d = jtfdi.diagnose(robot, logs[n])
        assert d.sides == ("link",) and d.link is not None
        plain[n] = score(d.link, logs[n], "joint")
    setup = jtfdi.diagnose(robot, logs[names[0]]).link_setup
    assert setup is not None
    out += [
        "Without any calibration, as `jtfdi diagnose FILE --robot panda --format franka` runs it "
        f"(`jtfdi.diagnose`: link side alone, velocity {setup.velocity} (Franka's dq), "
        f"{setup.sampling} sampling, no bias model, guaranteed thresholds with {setup.model_error:g} model "
        "error; same scoring):",
        "",
        HEADER,
        row("jtfdi.diagnose, guaranteed link thresholds", summary(plain)),
        "",
    ]
    # Localisation: the last significant joint of the episode that found each touch.
    loc = []
    for n in names:
        counts = Counter(main["link"]["joint"][n].joints)
        ordered = sorted(counts.items(), key=lambda x: (x[0] is None, x[0] or 0))
        text = ", ".join(f"j{j}: {c}" for j, c in ordered)
        loc.append(f"| {n} | {text} |")
    out += [
        "Localisation (per-joint detector): last significant joint at each episode's peak, 0-based "
        "(j1 = panda_joint2 moves the upper arm, j3 the forearm, j5 the wrist); counts of touches.",
        "",
        "| file | last significant joint: touches |",
        "|---|---|",
        *loc,
        "",
    ]
    pooled = calibrate_residuals(
        [link[n] for n in names],
        [guarded(logs[n]) for n in names],
        margin=MARGIN,
        bias=bias,
        mahalanobis_joints=MAHALANOBIS_JOINTS,
    )
    releases = sum(link[n].with_thresholds(pooled, bias).releases for n in names)
    out += [
        f"Pooled calibration on all {len(names)} files (what tests/detection/test_link.py pins): thresholds "
        f"`{np.round(pooled.threshold, 3).tolist()}` N m, freeze thresholds "
        f"`{np.round(pooled.freeze_threshold, 3).tolist()}` N m, Mahalanobis threshold "
        f"{pooled.mahalanobis_threshold:.2f}. Steady re-anchorings of the bias with them: {releases}.",
        "",
    ]
    if not quick:
        variants = {
            "link, velocity = Franka's dq": (observe("measured"), bias),
            "link, no steady re-anchoring (pure freeze)": (link, replace(bias, steady_time=None)),
            "link, bias fixed after 0.2 s": (link, replace(bias, time_constant=1e9, steady_time=None)),
        }
        lines = []
        for label, (residuals, b) in variants.items():
            v = leave_one_out(names, residuals, logs, b)
            lines.append(row(f"{label}, per-joint", summary(v["joint"])))
            lines.append(row(f"{label}, Mahalanobis", summary(v["mahalanobis"])))
        out += ["Variants (same protocol):", "", HEADER, *lines, ""]
    out += [f"({time.perf_counter() - start:.0f} s, `python benchmarks/real_data_franka.py`.)", ""]
    return "\n".join(out)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="folder of the *.csv.gz recordings")
    parser.add_argument("--quick", action="store_true", help="main comparison only")
    args = parser.parse_args(argv)
    print(section(args.data, quick=args.quick))
    return 0


if __name__ == "__main__":
    sys.exit(main())
