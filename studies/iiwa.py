"""KUKA LBR iiwa 14, link side only, on the shared recordings: identify, calibrate, monitor.

The user's path, with the public API only:

1. `jtfdi.load_log(path, format="iiwa")` for every recording (static snapshot files are
   refused by the reader and listed);
2. `jtfdi.detection.identify_link` on the clean calibration runs: the links' base
   inertial parameters and the torque sensors' offsets;
3. thresholds of the link-side observer (`LinkObserver(..., parameters=...)`) from the
   same runs (`jtfdi.calibrate`, its link part, with and without the identified links);
4. `jtfdi.diagnose(robot, log, link=observer)` on held-out clean runs (false alarms), on
   the runs that carry a payload the URDF lacks (`friction_model__joint4__*`,
   `friction_model__joint6__vel_p4`: flagged?), and on held-out runs with steps of
   external torque added to `tau_J` (2 N m on joints 1-4, 1 N m on the wrist joints 5-7):
   the delay to the first alarm on the stepped joint.

Writes `studies/IIWA.md`. Data: `--data FOLDER` (the `kuka-iiwa` folder or its parent) or
the environment variable `JTFDI_DATA`.

    python studies/iiwa.py --data ../shared/data
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import jtfdi
from jtfdi.detection import (
    LinkCalibration,
    LinkObserver,
    LinkParameters,
    SlowBias,
    identify_link,
)

#: Runs that carry an extra distal payload (README of the data set), not in the URDF.
LOADED = (
    "friction_model__joint4__vel_p1",
    "friction_model__joint4__vel_p6",
    "friction_model__joint4__vel_1p1",
    "friction_model__joint6__vel_p4",
)
#: Clean runs kept out of identification and calibration, one or two of each experiment type.
HELD_OUT = (
    "dynamic_test__J5toJ7_chirp",
    "friction_model__joint6_7_dynamic_motion",
    "friction_model__joint1__vel_1",
    "friction_model__joint2__vel_p8",
    "friction_model__joint3__vel_p45",
    "friction_model__joint5__vel_p5",
    "friction_model__joint6__vel_p5",
    "friction_model__joint7__vel_p5",
    "friction_model__joint5_new_pose_friction_test__vel_p6",
)
#: Runs the steps are added to (held out).
STEPPED = ("friction_model__joint6_7_dynamic_motion", "friction_model__joint5__vel_p5")
#: Link-side observer gain [1/s] (time constant 40 ms: a step is at 92 % after 0.1 s).
K = 25.0
#: Step of external torque per joint [N m].
STEP = (2.0, 2.0, 2.0, 2.0, 1.0, 1.0, 1.0)
#: Time allowed from a step's onset to the first alarm on its joint [s].
WITHIN = 0.1


def rate_of(log: jtfdi.Log) -> int:
    """The log's sample rate [Hz], rounded."""
    return round(1.0 / float(np.median(np.diff(log.t))))


def data_folder(given: str | None) -> Path:
    """The kuka-iiwa folder from `--data` or `JTFDI_DATA` (it or its parent)."""
    root = given or os.environ.get("JTFDI_DATA")
    if not root:
        sys.exit("iiwa.py: pass --data FOLDER or set JTFDI_DATA (the folder with kuka-iiwa/)")
    path = Path(root)
    return path / "kuka-iiwa" if (path / "kuka-iiwa").is_dir() else path


def observer(
    robot: jtfdi.Robot, parameters: LinkParameters | None, threshold: LinkCalibration | None = None
) -> LinkObserver:
    """The study's link-side observer: gain K, differenced velocity, slow bias."""
    return LinkObserver(
        robot, K, velocity="difference", bias=SlowBias(), parameters=parameters, threshold=threshold
    )


def episodes(robot: jtfdi.Robot, log: jtfdi.Log, obs: LinkObserver) -> list[jtfdi.detection.Contact]:
    """The link-side episodes `diagnose` finds on a log."""
    d = jtfdi.diagnose(robot, log, link=obs)
    return list(d.link_episodes)


def with_steps(log: jtfdi.Log) -> tuple[jtfdi.Log, list[tuple[int, float, float]]]:
    """The log with one pulse of external torque per joint, in turn: (joint, onset, end)."""
    t = log.t
    span = (t[-1] - t[0]) / (len(STEP) + 1)
    pulses = []
    tau = np.array(log.tau_J)
    for j, amplitude in enumerate(STEP):
        onset = t[0] + span * (j + 0.5)
        end = onset + 0.5 * span
        on = (t >= onset) & (t < end)
        tau[on, j] += amplitude  # tau_J = link torque - tau_ext: a contact pushing back
        pulses.append((j, float(t[np.argmax(on)]), end))
    return dataclasses.replace(log, tau_J=tau), pulses


def main() -> None:
    """Run the study and write the page."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", help="the kuka-iiwa folder or its parent (default: $JTFDI_DATA)")
    parser.add_argument("--out", default=str(Path(__file__).with_name("IIWA.md")), help="page to write")
    parser.add_argument(
        "--tau-lag", type=float, default=0.0, help="the reader's tau_lag [s] (default 0: as logged)"
    )
    args = parser.parse_args()
    folder = data_folder(args.data)
    robot = jtfdi.load("iiwa14")
    started = time.time()
    logs: dict[str, jtfdi.Log] = {}
    refused: dict[str, str] = {}
    for path in sorted(folder.glob("*.csv.gz")):
        name = path.name.removesuffix(".csv.gz")
        try:
            logs[name] = jtfdi.load_log(path, format="iiwa", tau_lag=args.tau_lag)
        except jtfdi.LogError as err:
            refused[name] = str(err).split(": ", 1)[-1]
    calibration = [n for n in logs if n not in HELD_OUT and n not in LOADED]
    held = [n for n in HELD_OUT if n in logs]
    loaded = [n for n in LOADED if n in logs]
    print(f"{len(logs)} logs read, {len(refused)} refused; {len(calibration)} for calibration", flush=True)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        params = identify_link(robot, [logs[n] for n in calibration])
    print(params.method, flush=True)

    # One calibration per sample rate (a robot runs at one rate; jtfdi.calibrate refuses a mix).
    groups: dict[int, list[jtfdi.Log]] = {}
    for n in calibration:
        groups.setdefault(rate_of(logs[n]), []).append(logs[n])
    cals: dict[int, tuple[LinkCalibration, LinkCalibration]] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)  # engineering thresholds: said on the page
        for rate, group in sorted(groups.items()):
            learned = jtfdi.calibrate(robot, group, link_parameters=params, link_gain=K).link
            nominal = jtfdi.calibrate(robot, group, link_gain=K).link
            assert learned is not None and nominal is not None  # the logs have tau_J
            cals[rate] = (learned, nominal)
            print(
                rate,
                "Hz thresholds",
                np.round(learned.threshold, 3),
                "nominal",
                np.round(nominal.threshold, 3),
                flush=True,
            )

    def monitor(log: jtfdi.Log) -> LinkObserver:
        return observer(robot, params, cals[rate_of(log)][0])

    clean_rows = []
    for n in held:
        found = episodes(robot, logs[n], monitor(logs[n]))
        clean_rows.append((n, logs[n].t[-1] - logs[n].t[0], found))
    loaded_rows = []
    for n in loaded:
        found = episodes(robot, logs[n], monitor(logs[n]))
        loaded_rows.append((n, found))
    step_rows = []
    for n in (n for n in STEPPED if n in logs):
        stepped, pulses = with_steps(logs[n])
        d = jtfdi.diagnose(robot, stepped, link=monitor(stepped))
        assert d.link is not None
        alarm = (np.abs(d.link.corrected) > d.link.threshold) & d.link.ready[:, None]  # per joint
        t = d.link.t
        for j, onset, end in pulses:
            window = (t >= onset) & (t < end)
            hit = np.flatnonzero(window & alarm[:, j])
            delay = float(t[hit[0]] - onset) if hit.size else None
            first_any = np.flatnonzero(window & alarm.any(axis=1))
            first_joints = (
                tuple(int(i) for i in np.flatnonzero(alarm[first_any[0]])) if first_any.size else ()
            )
            step_rows.append((n, j, STEP[j], delay, first_joints))
    elapsed = time.time() - started
    write_page(
        Path(args.out),
        folder,
        logs,
        refused,
        calibration,
        params,
        cals,
        clean_rows,
        loaded_rows,
        step_rows,
        elapsed,
        args.tau_lag,
    )
    print(f"wrote {args.out} ({elapsed:.0f} s)")


def write_page(
    out: Path,
    folder: Path,
    logs: dict,
    refused: dict,
    calibration: list,
    params: LinkParameters,
    cals: dict[int, tuple[LinkCalibration, LinkCalibration]],
    clean_rows: list,
    loaded_rows: list,
    step_rows: list,
    elapsed: float,
    tau_lag: float,
) -> None:
    names = [f"J{i + 1}" for i in range(7)]
    seen = sum(logs[n].t[-1] - logs[n].t[0] for n in calibration)
    lines = [
        "# KUKA LBR iiwa 14: the link side on real recordings",
        "",
        f"Generated by `python studies/iiwa.py --data DATA --tau-lag {tau_lag:g}` (public API only; "
        f"{elapsed:.0f} s on this machine). Data: `{folder.name}/` (Harvard Agile Robotics Lab, "
        f"BSD 3-Clause), read with `jtfdi.load_log(path, format='iiwa', tau_lag={tau_lag:g})`; robot "
        "`jtfdi.load('iiwa14')`. "
        "No motor torque is logged: only the link-side observer runs. Observer: `LinkObserver(robot, "
        "K=25, velocity='difference', bias=SlowBias(), parameters=identified)`; thresholds from "
        "`jtfdi.calibrate`'s link part (margin 1.2 over the largest value seen: "
        "no false-alarm rate is stated).",
        "",
        f"Refused by the reader (static snapshots): {', '.join(refused) or 'none'}.",
        "",
        f"## Identification ({len(calibration)} clean runs, {seen:.0f} s)",
        "",
        f"`identify_link`: {params.method}. Physically consistent: {params.consistent}"
        + (f" ({len(params.problems)} links are not; the torques are fitted)" if params.problems else "")
        + ".",
        "",
        "| joint | offset [N m] | held-out RMS, URDF [N m] | held-out RMS, identified [N m] |",
        "|---|---:|---:|---:|",
    ]
    for i in range(7):
        lines.append(
            f"| {names[i]} | {params.offsets[i]:+.3f} | {params.fit.rms_nominal[i]:.3f} | "
            f"{params.fit.rms_identified[i]:.3f} |"
        )
    lines += [
        "",
        "## Thresholds (calibration runs, `jtfdi.calibrate`, one calibration per sample rate)",
        "",
    ]
    for rate, (cal, cal_nominal) in sorted(cals.items()):
        learned_s = cal.seen
        lines += [
            f"{rate} Hz, learned from {learned_s:.0f} s ({learned_s / 3600:.3f} h): "
            "too little for a false-alarm rate. A threshold above the step size means that joint "
            "cannot see the step.",
            "",
            "| joint | identified model [N m] | URDF model [N m] | step tested [N m] |",
            "|---|---:|---:|---:|",
        ]
        for i in range(7):
            lines.append(
                f"| {names[i]} | {cal.threshold[i]:.3f} | {cal_nominal.threshold[i]:.3f} | {STEP[i]:g} |"
            )
        lines.append("")
    lines += [
        "## Held-out clean runs (should raise nothing)",
        "",
        "| run | duration [s] | episodes | joints |",
        "|---|---:|---:|---|",
    ]
    for n, dur, found in clean_rows:
        joints = sorted({j for c in found for j in c.significant})
        lines.append(f"| {n} | {dur:.0f} | {len(found)} | {', '.join(names[j] for j in joints) or '-'} |")
    false = sum(len(f) for _, _, f in clean_rows)
    total = sum(d for _, d, _ in clean_rows)
    lines += [
        "",
        f"{false} episode(s) in {total:.0f} s of held-out clean data.",
        "",
        "## Runs with a payload the URDF lacks (should be flagged)",
        "",
        "| run | episodes | joints at the peaks |",
        "|---|---:|---|",
    ]
    for n, found in loaded_rows:
        joints = sorted({j for c in found for j in c.significant})
        lines.append(f"| {n} | {len(found)} | {', '.join(names[j] for j in joints) or '-'} |")
    absent = [n for n in LOADED if n not in logs]
    if absent:
        lines += ["", f"Not in the data folder (kept back by the data set): {', '.join(absent)}."]
    lines += [
        "",
        "## Steps of external torque added to `tau_J` (held-out runs)",
        "",
        f"One pulse per joint in turn; found = an alarm on that joint within {WITHIN:g} s of the onset.",
        "",
        "| run | joint | step [N m] | delay [s] | found | first alarm on |",
        "|---|---|---:|---:|---|---|",
    ]
    for n, j, amplitude, delay, first in step_rows:
        ok = delay is not None and delay <= WITHIN
        shown = "-" if delay is None else f"{delay:.3f}"
        lines.append(
            f"| {n} | {names[j]} | {amplitude:g} | {shown} | {'yes' if ok else 'no'} | "
            f"{', '.join(names[i] for i in first) or '-'} |"
        )
    found = sum(1 for *_, d, _ in step_rows if d is not None and d <= WITHIN)
    lines += ["", f"{found} of {len(step_rows)} steps found within {WITHIN:g} s on their joint.", ""]
    out.write_text("\n".join(lines))


if __name__ == "__main__":
    main()
