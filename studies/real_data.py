"""Real data on the public path: `jtfdi.calibrate` then `jtfdi.diagnose`, on a Franka Panda and a Kinova Gen3.

    python studies/real_data.py [--data DIR] [--only franka|kinova] [--quick] [--out studies/REAL_DATA.md]

`DIR` (or the environment variable `JTFDI_DATA`) holds the folders `franka-touch/` and
`kinova-gen3/` (their READMEs give the sources and licences). Everything below is what a
user gets with the library's defaults: no observer settings, thresholds or helpers of
this script's own reach the detectors.

- Franka Panda touches (no motor torque: the link side alone). Leave one file out:
  `jtfdi.calibrate(panda, the other files, exclude=their label columns)`, then
  `jtfdi.diagnose(panda, the file, calibration=...)`. A touch is found when an alarm sample
  of the link side (`Diagnosis.link_ratio` > 1) falls in its window (0.1 s before the
  label's onset to 0.3 s after its end: labels lead the torque by 10-35 ms and tails
  outlast them); its delay is the first such sample minus the label's onset; a false alarm
  is a run of alarm samples outside every window (runs within 0.1 s are one). libfranka's
  own estimate `tau_ext` (sign flipped) is scored with the same rule, bias and kind of
  threshold (`jtfdi.detection.residual_from_signal`, `jtfdi.detection.calibrate_residuals`
  on the same training files, labels +-0.2 s out).
- Kinova Gen3 (rotor and link side; only two recordings have a joint torque sensor, and
  one lacks joint 1's). First the two files as they are (`jtfdi calibrate
  opti_traj_testing1.csv.gz RunTrajectory1.csv.gz --format kinova --robot gen3`), then
  held-out data: no other recording has a torque sensor, so `opti_traj_testing1` is cut in
  three parts (`jtfdi.io.log_rows`); each is scored with a calibration learned on
  `RunTrajectory1` and the two other parts, untouched and with a step of 10 % of the rated
  torque (the URDF effort) added to the logged `tau_m` of each joint in turn
  (`jtfdi.io.add_tau_m_step`, both signs, 0.5 s into the part).
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

import jtfdi
import jtfdi.detection
import jtfdi.io

HERE = Path(__file__).resolve().parent
#: Window of a touch around its label [s]: before the onset, after the end.
TOLERANCE = (0.1, 0.3)
#: Alarm samples less than this apart are one false alarm [s] (the contacts' hold).
HOLD = 0.1
#: libfranka's tau_ext is calibrated as `jtfdi.calibrate` does the link part: labels widened by this [s].
EXT_GUARD = 0.2
#: The Kinova held-out parts, the step's onset in each part [s] and its size (share of the rated torque).
PARTS = 3
ONSET = 0.5
SHARE = 0.1


def data_root(given: Path | None) -> Path:
    """The data folder: `--data`, else `JTFDI_DATA`; neither is an error that says so."""
    root = given if given is not None else os.environ.get("JTFDI_DATA")
    if not root:
        raise SystemExit(
            "no data: pass --data DIR or set JTFDI_DATA (a folder with franka-touch/, kinova-gen3/)"
        )
    return Path(root)


def touches(log: jtfdi.Log) -> list[tuple[float, float]]:
    """(onset, end) times [s] of the labelled touches (the recording's `label` column)."""
    label = np.asarray(log.extra["label"]) > 0.5
    edges = np.diff(np.concatenate([[0], label.astype(int), [0]]))
    on, off = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [(float(log.t[a]), float(log.t[b])) for a, b in zip(on, off, strict=True)]


def score(alarm: np.ndarray, t: np.ndarray, log: jtfdi.Log) -> tuple[int, int, list[float], int]:
    """(touches found, touches, onset delays [s], false alarms) of (T,) alarm samples against the labels.

    A touch is found when an alarm sample falls inside its window; its delay is the first such
    sample minus the label's onset; a false alarm is a run of alarm samples outside every window,
    runs less than `HOLD` apart counted as one.
    """
    inside = np.zeros(t.size, dtype=bool)
    found, delays = 0, []
    for onset, end in touches(log):
        window = (t >= onset - TOLERANCE[0]) & (t <= end + TOLERANCE[1])
        inside |= window
        hits = np.flatnonzero(alarm & window)
        if hits.size:
            found += 1
            delays.append(float(t[hits[0]] - onset))
    outside = t[alarm & ~inside]
    false = 0 if outside.size == 0 else 1 + int(np.sum(np.diff(outside) >= HOLD))
    return found, len(touches(log)), delays, false


def franka(folder: Path, quick: bool) -> list[str]:
    """The Franka section (markdown lines): leave one file out, the link side against tau_ext."""
    files = sorted(folder.glob("*.csv.gz"))[: 4 if quick else None]
    if not files:
        return ["## Franka Panda touches", "", f"Skipped: no recordings in `{folder}`.", ""]
    start = time.perf_counter()
    robot = jtfdi.load("panda")
    names = [f.name[: -len(".csv.gz")] for f in files]
    logs = {n: jtfdi.load_log(f, format="franka") for n, f in zip(names, files, strict=True)}
    bias = jtfdi.detection.SlowBias()
    rows, link_all, ext_all = [], [0, 0, [], 0], [0, 0, [], 0]
    statement = ""
    for test in names:
        train = [n for n in names if n != test]
        cal = jtfdi.calibrate(
            robot, [logs[n] for n in train], exclude=[logs[n].extra["label"] for n in train]
        )
        statement = cal.statement()
        d = jtfdi.diagnose(robot, logs[test], calibration=cal)
        assert d.link is not None
        link = score((d.link_ratio.max(axis=1) > 1) & d.link.ready, d.link.t, logs[test])

        def ext(log: jtfdi.Log) -> jtfdi.detection.LinkResidual:
            return jtfdi.detection.residual_from_signal(
                log.t, -log.extra["tau_ext"], robot.joint_names, bias=bias
            )

        guard = EXT_GUARD
        ext_cal = jtfdi.detection.calibrate_residuals(
            [ext(logs[n]) for n in train],
            [[(a - guard, b + guard) for a, b in touches(logs[n])] for n in train],
            bias=bias,
        )
        theirs = ext(logs[test]).with_thresholds(ext_cal, bias)
        other = score(theirs.alarm(), theirs.t, logs[test])
        for total, part in ((link_all, link), (ext_all, other)):
            total[0] += part[0]
            total[1] += part[1]
            total[2] += part[2]
            total[3] += part[3]
        cells = [link[1], link[0], link[3], _ms(link[2]), other[0], other[3], _ms(other[2])]
        rows.append(f"| {test} | " + " | ".join(str(c) for c in cells) + " |")
    setup = d.link_setup
    assert setup is not None and cal.link is not None
    goal = link_all[0] == link_all[1] and link_all[3] == 0 and np.median(link_all[2]) <= np.median(ext_all[2])
    return [
        "## Touch detection on a real Franka Panda (link side, `jtfdi.calibrate` defaults)",
        "",
        f"Data: `franka-touch/`, {len(files)} recordings, {link_all[1]} labelled touches. "
        "Leave one file out: "
        f"each file is diagnosed with the calibration of the other {len(files) - 1} (labels excluded with "
        "`exclude=`), never with one that saw it.",
        "",
        f"What the calibration chose (library defaults): link observer K = {setup.K[0]:g} 1/s, velocity "
        f"{setup.velocity} (of q between fresh samples), start from rest when the log starts at rest, slow "
        f"bias (`SlowBias()`), thresholds {cal.link.margin:g} x the largest residual "
        f"seen outside the labels +-{EXT_GUARD:g} s.",
        "",
        "| detector | touches found | false alarms | onset delay median [ms] | p90 [ms] |",
        "|---|---|---|---|---|",
        _summary("jtfdi.calibrate + jtfdi.diagnose (link side)", link_all),
        _summary("libfranka tau_ext, same bias and threshold rule", ext_all),
        "",
        "Goal (every touch, no false alarm, median onset no later than tau_ext's): "
        f"{'met' if goal else 'NOT met'}.",
        "",
        "False-alarm statement of each calibration (the last one shown; all alike):",
        "",
        *[f"- {line}" for line in statement.splitlines()],
        "",
        "| file (calibrated on the others) | touches | found | false alarms | median delay [ms] | "
        "tau_ext: found | tau_ext: false alarms | tau_ext: median delay [ms] |",
        "|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"({time.perf_counter() - start:.0f} s.)",
        "",
    ]


def _ms(delays: Sequence[float]) -> str:
    return f"{1e3 * float(np.median(delays)):.0f}" if len(delays) else "-"


def _summary(name: str, total: list) -> str:
    d = np.asarray(total[2]) * 1e3
    p90 = f"{np.percentile(d, 90):.0f}" if d.size else "-"
    return f"| {name} | {total[0]}/{total[1]} | {total[3]} | {_ms(total[2])} | {p90} |"


def kinova(folder: Path, quick: bool) -> list[str]:
    """The Gen3 section (markdown lines): both files as they are, then held-out parts with steps."""
    files = [folder / "opti_traj_testing1.csv.gz", folder / "RunTrajectory1.csv.gz"]
    if not all(f.is_file() for f in files):
        return [
            "## Kinova Gen3",
            "",
            f"Skipped: no `opti_traj_testing1` and `RunTrajectory1` in `{folder}`.",
            "",
        ]
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)  # the URDF's inertias; the missing channel
        robot = jtfdi.load("gen3")
        opti, run = (jtfdi.load_log(f, format="kinova") for f in files)
        whole = jtfdi.calibrate(robot, files, format="kinova")
        plain = jtfdi.diagnose(robot, opti)
        own = jtfdi.diagnose(robot, opti, calibration=whole)
    first = min((e.t for e in plain.events), default=None)
    out = [
        "## Kinova Gen3 (rotor side, friction, `jtfdi.calibrate` defaults)",
        "",
        "Both sensor recordings as they are (`jtfdi calibrate opti_traj_testing1.csv.gz "
        "RunTrajectory1.csv.gz "
        "--format kinova --robot gen3 --out cal.json` runs the same call):",
        "",
        *[f"- {line}" for line in whole.statement().splitlines()],
        *[f"- note: {n}" for n in whole.notes],
        "",
        "`jtfdi.diagnose(gen3, opti_traj_testing1)` without a calibration (alpha "
        f"{plain.constants.alpha:.3g} rad/s, the default, and a warning that the log moves faster; "
        f"the two logs reach {whole.peak_speed:.3g} rad/s; no noise bound declared): "
        f"{len(plain.events)} events, the first at {'-' if first is None else f'{first - opti.t[0]:.3f} s'} "
        "after the start (guaranteed thresholds with zero noise on an arm with several N m of friction). "
        f"With the calibration: {len(own.events)} events (the data it learned from).",
        "",
    ]
    cuts = np.linspace(0, len(opti.t), PARTS + 1).round().astype(int)
    parts = [jtfdi.io.log_rows(opti, int(a), int(b)) for a, b in itertools.pairwise(cuts)]
    joints = range(1) if quick else range(robot.n)
    rows = []
    statements = []
    untouched = 0
    for k, test in enumerate(parts):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", jtfdi.ModelWarning)
            cal = jtfdi.calibrate(robot, [run, *(p for j, p in enumerate(parts) if j != k)])
            d = jtfdi.diagnose(robot, test, calibration=cal)
        statements.append(cal.statement().splitlines()[0])
        untouched += len(d.events)
        t0 = float(test.t[0]) + min(ONSET, 0.5 * float(test.t[-1] - test.t[0]))  # (short excerpts)
        cells = []
        for j in joints:
            amp = SHARE * float(robot.limits.effort[j])
            for sign in (1.0, -1.0):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", jtfdi.ModelWarning)
                    f = jtfdi.diagnose(
                        robot, jtfdi.io.add_tau_m_step(test, j, sign * amp, t0), calibration=cal
                    )
                hit = [e for e in f.events if e.t >= t0]
                ok = bool(f.episodes) and f.isolated_joint == j and bool(hit) and hit[0].joint == j
                delay = f"{1e3 * (hit[0].t - t0):.0f} ms" if hit else "-"
                cells.append(f"{'yes' if ok else 'NO (' + str(f.isolated_joint) + ')'} {delay}")
        rows.append(
            f"| {k + 1} ({test.t[0]:.2f}-{test.t[-1]:.2f} s) | {len(d.events)} | " + " | ".join(cells) + " |"
        )
    heads = [
        f"j{j + 1} {'+' if s > 0 else '-'}{SHARE * robot.limits.effort[j]:.2g} N m"
        for j in joints
        for s in (1, -1)
    ]
    out += [
        "Held-out parts of `opti_traj_testing1` (each calibrated on `RunTrajectory1` and the other "
        f"{PARTS - 1} parts): events on the untouched part, then a step of {SHARE:.0%} of the rated "
        "torque on one joint's "
        f"logged tau_m {ONSET:g} s into the part: isolated to that joint?, delay of its first event.",
        "",
        "| held-out part | events untouched | " + " | ".join(heads) + " |",
        "|" + "---|" * (2 + len(heads)),
        *rows,
        "",
        f"Untouched held-out parts: {untouched} events in all.",
        "",
        "False-alarm statement of each held-out calibration:",
        "",
        *[f"- part {k + 1}: {s}" for k, s in enumerate(statements)],
        "",
        "Cannot state: a false-alarm rate (some 500 s more fault-free data per rate of 1/h would); anything "
        "on recordings without a torque sensor (the other Gen3 files); motions faster than the logs "
        "(alpha is widened, with a warning, on such a log).",
        "",
        f"({time.perf_counter() - start:.0f} s.)",
        "",
    ]
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Run the sections and print or write the page."""
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--data", type=Path, default=None, help="folder with franka-touch/ and kinova-gen3/")
    parser.add_argument("--only", choices=("franka", "kinova"), default=None)
    parser.add_argument("--quick", action="store_true", help="4 Franka files, joint 1 only on the Gen3")
    parser.add_argument("--out", type=Path, default=None, help="write the page here (default: print it)")
    args = parser.parse_args(argv)
    root = data_root(args.data)
    start = time.perf_counter()
    body: list[str] = []
    if args.only in (None, "franka"):
        body += franka(root / "franka-touch", args.quick)
    if args.only in (None, "kinova"):
        body += kinova(root / "kinova-gen3", args.quick)
    page = [
        "# Real data",
        "",
        f"Generated by `python studies/real_data.py --data DIR{' --quick' if args.quick else ''}` "
        f"(do not edit by hand; {time.perf_counter() - start:.0f} s), with jtfdi {jtfdi.__version__}: "
        "only the public "
        "`jtfdi.calibrate` / `jtfdi.diagnose` path and its defaults. Where a threshold is learned, the data "
        "scored are not the data it learned from.",
        "",
        *body,
    ]
    text = "\n".join(page)
    if args.out is None:
        print(text)
    else:
        args.out.write_text(text, encoding="utf-8")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
