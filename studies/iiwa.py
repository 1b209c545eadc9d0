"""KUKA LBR iiwa 14, link side only, on the shared recordings: identify, calibrate, monitor.

The user's path, with the public API only:

1. `jtfdi.load_log(path, format="iiwa")` for every recording (static snapshot files are
   refused by the reader and listed);
2. `jtfdi.detection.identify_link` on the clean calibration runs: the links' base
   inertial parameters and the torque sensors' offsets;
3. `jtfdi.calibrate(robot, logs, link_parameters=..., link_scale=True)` on the same runs, one
   call for the 1 kHz and the 200 Hz runs: the link part's thresholds follow the motion
   (`link_scale=False`, the default, constant thresholds, is shown beside it);
4. `jtfdi.diagnose(robot, log, calibration=cal)` on held-out clean runs (false alarms), on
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
import re
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import jtfdi
from jtfdi.detection import LinkCalibration, LinkParameters, identify_link
from jtfdi.simulation import Payload, with_payload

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
#: Emulated payloads on the held-out runs [kg], a point mass 5 cm beyond the flange
#: (`jtfdi.simulation.with_payload`); the README's loaded runs suggest 1-2 kg.
PAYLOADS = (0.5, 1.0, 2.0)
PAYLOAD_COM = (0.0, 0.0, 0.05)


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


def rest_threshold(cal: LinkCalibration, rate: int) -> np.ndarray:
    """(n,) the link thresholds at rest at `rate` [N m] (`level sigma` with no motion)."""
    if cal.scale is None or cal.level is None:
        return np.asarray(cal.threshold)
    quant = (1e-3 * rate) ** 2  # (DT_REF / dt)^2 of `link_parameters.motion_features`, DT_REF = 1 ms
    return cal.level * np.sqrt(cal.scale[:, 0] + cal.scale[:, 1] * quant)


def step_rows_of(robot: jtfdi.Robot, log: jtfdi.Log, name: str, cal: jtfdi.Calibration) -> list[tuple]:
    """One row per pulse: (run, joint, step, delay or None, joints of the first alarm in the pulse)."""
    stepped, pulses = with_steps(log)
    d = jtfdi.diagnose(robot, stepped, calibration=cal)
    assert d.link is not None
    alarm = (np.abs(d.link.corrected) > d.link.threshold) & d.link.ready[:, None]  # per joint
    t = d.link.t
    rows = []
    for j, onset, end in pulses:
        window = (t >= onset) & (t < end)
        hit = np.flatnonzero(window & alarm[:, j])
        delay = float(t[hit[0]] - onset) if hit.size else None
        first_any = np.flatnonzero(window & alarm.any(axis=1))
        first = tuple(int(i) for i in np.flatnonzero(alarm[first_any[0]])) if first_any.size else ()
        rows.append((name, j, STEP[j], delay, first))
    return rows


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

    # One calibration for both rates: the link part's scale states the period (1/dt^2 term).
    train = [logs[n] for n in calibration]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)  # engineering thresholds: said on the page
        cal = jtfdi.calibrate(robot, train, link_parameters=params, link_gain=K, link_scale=True)
        flat = jtfdi.calibrate(robot, train, link_parameters=params, link_gain=K, link_scale=False)
    assert cal.link is not None and flat.link is not None  # the logs have tau_J
    print("levels", np.round(cal.link.level, 2), "flat", np.round(flat.link.threshold, 3), flush=True)

    clean_rows = []
    for n in held:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", jtfdi.ModelWarning)
            d = jtfdi.diagnose(robot, logs[n], calibration=cal)
        # The joints diagnose warned about: the log moves them faster than the calibration's data.
        faster = set()
        for w in caught:
            text = str(w.message)
            if "faster than the link calibration" in text:
                faster |= set(re.findall(r"(\w+) [0-9.]+ rad/s \(learned up to", text))
        d_flat = jtfdi.diagnose(robot, logs[n], calibration=flat)
        assert d.link is not None
        peak = np.max(
            np.where(d.link.ready[:, None], np.broadcast_to(d.link.threshold, d.link.r.shape), 0), axis=0
        )
        clean_rows.append(
            (n, logs[n].t[-1] - logs[n].t[0], d.link_episodes, d_flat.link_episodes, peak, faster)
        )
        print(n, len(d.link_episodes), len(d_flat.link_episodes), flush=True)
    loaded_rows = []
    for n in loaded:
        loaded_rows.append((n, jtfdi.diagnose(robot, logs[n], calibration=cal).link_episodes))
    payload_rows = []
    for n in held:
        log = logs[n]
        for mass in PAYLOADS:
            heavy = with_payload(robot, log, Payload(mass, PAYLOAD_COM))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", jtfdi.ModelWarning)  # the clean table names the warnings
                found = jtfdi.diagnose(robot, heavy, calibration=cal).link_episodes
            added = np.abs(heavy.tau_J - log.tau_J).max(axis=0)
            payload_rows.append((n, mass, found, float(log.t[-1] - log.t[0]), added))
        print(n, "payloads", [len(r[2]) for r in payload_rows[-len(PAYLOADS) :]], flush=True)
    step_rows = []
    flat_rows = []
    for n in (n for n in STEPPED if n in logs):
        step_rows += step_rows_of(robot, logs[n], n, cal)
        flat_rows += step_rows_of(robot, logs[n], n, flat)
    elapsed = time.time() - started
    write_page(
        Path(args.out),
        folder,
        logs,
        refused,
        calibration,
        params,
        (cal, flat),
        clean_rows,
        (loaded_rows, payload_rows),
        (step_rows, flat_rows),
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
    cals: tuple[jtfdi.Calibration, jtfdi.Calibration],
    clean_rows: list,
    loaded: tuple[list, list],
    steps: tuple[list, list],
    elapsed: float,
    tau_lag: float,
) -> None:
    names = [f"J{i + 1}" for i in range(7)]
    loaded_rows, payload_rows = loaded
    robot_joint_names = next(iter(logs.values())).joint_names
    cal, flat = cals
    link, link_flat = cal.link, flat.link
    assert link is not None and link_flat is not None
    step_rows, flat_rows = steps
    seen = sum(logs[n].t[-1] - logs[n].t[0] for n in calibration)
    rates = sorted({rate_of(logs[n]) for n in calibration})
    lines = [
        "# KUKA LBR iiwa 14: the link side on real recordings",
        "",
        f"Generated by `python studies/iiwa.py --data DATA{f' --tau-lag {tau_lag:g}' if tau_lag else ''}` "
        f"(public API only; {elapsed:.0f} s on this machine). Data: `{folder.name}/` (Harvard Agile "
        "Robotics Lab, BSD 3-Clause), read with `jtfdi.load_log(path, format='iiwa'"
        f"{f', tau_lag={tau_lag:g}' if tau_lag else ''})`; robot `jtfdi.load('iiwa14')`. No motor torque is "
        "logged: only the link side runs. The user's path: `params = identify_link(robot, logs)`, "
        f"`cal = jtfdi.calibrate(robot, logs, link_parameters=params, link_gain={K:g}, link_scale=True)` "
        "(one call for both rates), then `jtfdi.diagnose(robot, log, calibration=cal)`. Its link "
        "thresholds follow the motion (the documented option `link_scale=True`): "
        "`level_i * sigma_i(t)`, with `sigma_i^2` a "
        "non-negative fit of the residual's variance to the joints' filtered `v_j^2` and `a_j^2` "
        "and to `1/dt^2` (`link_parameters.motion_features`). Beside it, the constant thresholds "
        "(`link_scale=False`, the default: 1.2 x the largest `|r_i|` seen), the rule of before.",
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
        "## Thresholds (calibration runs, one `jtfdi.calibrate` for both rates)",
        "",
        f"Learned from {link.seen:.0f} s ({link.seen / 3600:.3f} h) at "
        + " and ".join(f"{r} Hz" for r in rates)
        + ": no false-alarm rate is stated (a margin over the largest value seen). Calibration "
        f"notes: {'; '.join(cal.notes)}.",
        "",
        "| joint | level [sigma] | at rest, "
        + " | at rest, ".join(f"{r} Hz [N m]" for r in rates)
        + " | largest on the held-out runs [N m] | constant [N m] | step tested [N m] |",
        "|---|---:|" + "---:|" * len(rates) + "---:|---:|---:|",
    ]
    largest = np.max([row[4] for row in clean_rows], axis=0)
    for i in range(7):
        rest = " | ".join(f"{rest_threshold(link, r)[i]:.3f}" for r in rates)
        lines.append(
            f"| {names[i]} | {link.level[i]:.1f} | {rest} | {largest[i]:.2f} | "  # type: ignore[index]
            f"{link_flat.threshold[i]:.3f} | {STEP[i]:g} |"
        )
    lines += [
        "",
        "## Held-out clean runs (should raise nothing)",
        "",
        "| run | duration [s] | episodes | joints | episodes, constant thresholds | joints | "
        "diagnose warned: faster than learned on |",
        "|---|---:|---:|---|---:|---|---|",
    ]
    short = {name: names[i] for i, name in enumerate(robot_joint_names)}
    warned_false = 0
    for n, dur, found, found_flat, _, faster in clean_rows:
        joints = sorted({j for c in found for j in c.significant})
        joints_flat = sorted({j for c in found_flat for j in c.significant})
        if faster:
            warned_false += len(found)
        lines.append(
            f"| {n} | {dur:.0f} | {len(found)} | {', '.join(names[j] for j in joints) or '-'} | "
            f"{len(found_flat)} | {', '.join(names[j] for j in joints_flat) or '-'} | "
            f"{', '.join(sorted(short.get(j, j) for j in faster)) or '-'} |"
        )
    false = sum(len(r[2]) for r in clean_rows)
    false_flat = sum(len(r[3]) for r in clean_rows)
    total = sum(r[1] for r in clean_rows)
    lines += [
        "",
        f"{false} episode(s) in {total:.0f} s of held-out clean data ({false_flat} with constant "
        f"thresholds); {warned_false} of them in runs that `diagnose` warned move joints faster "
        "than the calibration's data (its thresholds are extrapolated there: calibrate on such motion).",
        "",
        "## Runs with a payload the URDF lacks (should be flagged)",
        "",
    ]
    if loaded_rows:
        lines += ["| run | episodes | joints at the peaks |", "|---|---:|---|"]
    for n, found in loaded_rows:
        joints = sorted({j for c in found for j in c.significant})
        lines.append(f"| {n} | {len(found)} | {', '.join(names[j] for j in joints) or '-'} |")
    absent = [n for n in LOADED if n not in logs]
    if absent:
        lines += [
            f"Not in the data folder, so not tested: {', '.join(absent)} (the README lists them as the "
            "runs with an extra distal load; the shared copy does not ship them).",
            "",
        ]
    lines += [
        "### Emulated payloads on the held-out clean runs",
        "",
        "`jtfdi.simulation.with_payload(robot, log, Payload(m, (0, 0, 0.05)))`: a point mass `m` 5 cm "
        "beyond the flange, its rigid-body torque (`rnea` with and without it, along the logged motion; "
        "derivatives of `q` by Savitzky-Golay) added to `tau_J`; flagged = at least one link episode. "
        "The clean run's own episodes (table above) count too.",
        "",
        "| run | payload [kg] | largest torque added [N m] (joint) | episodes | joints | share of the run "
        "inside episodes | first onset [s] |",
        "|---|---:|---|---:|---|---:|---:|",
    ]
    for n, mass, found, dur, added in payload_rows:
        joints = sorted({j for c in found for j in c.significant})
        inside = sum(c.end - c.start for c in found) / dur if found else 0.0
        first = f"{found[0].start - logs[n].t[0]:.2f}" if found else "-"
        j = int(np.argmax(added))
        lines.append(
            f"| {n} | {mass:g} | {added[j]:.2f} ({names[j]}) | {len(found)} | "
            f"{', '.join(names[k] for k in joints) or '-'} | {100 * inside:.0f} % | {first} |"
        )
    lines.append("")
    quiet = {row[0] for row in clean_rows if not row[2]}  # runs without an episode of their own
    for mass in PAYLOADS:
        rows = [r for r in payload_rows if r[1] == mass and r[0] in quiet]
        flagged = [r[0] for r in rows if r[2]]
        missed = [r[0] for r in rows if not r[2]]
        lines.append(
            f"- {mass:g} kg: flagged on {len(flagged)} of the {len(rows)} held-out runs that raise nothing "
            f"without it; not flagged: {', '.join(missed) or 'none'}."
        )
    lines += [
        "",
        "A payload's torque that varies slowly with the pose is partly taken up by the link side's slow "
        "bias (`SlowBias`), which exists to follow the sensors' drift: a load small enough to look like "
        "drift is not flagged. Identify the link parameters again (`identify_link`) after mounting a tool.",
    ]
    lines += [
        "",
        "## Steps of external torque added to `tau_J` (held-out runs)",
        "",
        f"One pulse per joint in turn; found = an alarm on that joint within {WITHIN:g} s of the onset.",
        "",
        "| run | joint | step [N m] | delay [s] | found | first alarm on | delay, constant thresholds [s] |",
        "|---|---|---:|---:|---|---|---:|",
    ]
    for (n, j, amplitude, delay, first), row_flat in zip(step_rows, flat_rows, strict=True):
        ok = delay is not None and delay <= WITHIN
        shown = "-" if delay is None else f"{delay:.3f}"
        shown_flat = "-" if row_flat[3] is None else f"{row_flat[3]:.3f}"
        lines.append(
            f"| {n} | {names[j]} | {amplitude:g} | {shown} | {'yes' if ok else 'no'} | "
            f"{', '.join(names[i] for i in first) or '-'} | {shown_flat} |"
        )
    found = sum(1 for *_, d, _ in step_rows if d is not None and d <= WITHIN)
    found_flat = sum(1 for *_, d, _ in flat_rows if d is not None and d <= WITHIN)
    lines += [
        "",
        f"{found} of {len(step_rows)} steps found within {WITHIN:g} s on their joint "
        f"({found_flat} with constant thresholds).",
        "",
    ]
    out.write_text("\n".join(lines))


if __name__ == "__main__":
    main()
