"""Real data, Kinova Gen3: rotor-side friction (and J) identified on one recording, scored on the other.

    python benchmarks/real_data_kinova.py [--folder /work/shared/data/kinova-gen3]

prints a markdown section (`section()` returns it). The recordings are those of
github.com/wissem01chiha/dynamic-identification (MIT; see the folder's LICENSE),
read with `jtfdi.load_log(path, format="kinova")`. Only two of them have a joint
torque sensor channel (`TorqueSm`): `opti_traj_testing1` (all joints) and
`RunTrajectory1` (joints 2-7); the others have no measured `tau_J` and cannot be
used. So the protocol is a two-way rotation: identify on one, score on the other,
never on a file used for the fit.

For the fault-detection work that follows, `rotations()` returns the fitted models
with their scoring logs, and `inject_step` / `injection_cases` add a step to the
logged motor torque of one joint (semi-synthetic actuator faults).

This is not a `bench_*.py` module: it reads data outside the repository and is not
run by `run.py`.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import jtfdi
from jtfdi.detection.friction import Identification, ResidualStats

DEFAULT_FOLDER = Path("/work/shared/data/kinova-gen3")
#: The recordings with a measured joint torque (TorqueSm), the only ones usable here.
SENSOR_FILES = ("opti_traj_testing1", "RunTrajectory1")
#: Samples slower than this are left out of fits and scores [rad/s] (static friction).
MIN_SPEED = 0.05


@dataclass(frozen=True)
class Rotation:
    """One fold: fit on `train`, score on `test`.

    Attributes:
        train: name of the recording the models were fitted on.
        test: name of the scoring recording.
        fixed: friction fitted with the robot's J (`jtfdi.load("gen3")`).
        fitted: friction and J fitted together.
        test_log: the scoring log (stale rows flagged in `extra["stale"]`).
        score_fixed: statistics of `test_log` under `fixed`.
        score_fitted: statistics of `test_log` under `fitted`.
        score_seen: under `fixed`, only the directions of motion seen in `train`.
        score_stale: under `fixed`, with the stale rows kept.
    """

    train: str
    test: str
    fixed: Identification
    fitted: Identification
    test_log: jtfdi.Log
    score_fixed: ResidualStats
    score_fitted: ResidualStats
    score_seen: ResidualStats
    score_stale: ResidualStats


def load_recordings(
    folder: str | Path = DEFAULT_FOLDER, names: Sequence[str] = SENSOR_FILES
) -> dict[str, jtfdi.Log]:
    """The recordings `names` of `folder` (`NAME.csv.gz`) as Kinova logs (missing-channel warnings off)."""
    folder = Path(folder)
    out = {}
    for name in names:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", jtfdi.ModelWarning)
            out[name] = jtfdi.load_log(folder / f"{name}.csv.gz", format="kinova")
    return out


def seen_directions_mask(fit: Identification, log: jtfdi.Log) -> np.ndarray:
    """(T, n) True where the sample's direction of motion was not identified in `fit` (to leave out)."""
    assert log.qd is not None
    mask = np.zeros((len(log), log.n), dtype=bool)
    mask |= (log.qd > 0) & ~fit.fitted[:, 0]
    mask |= (log.qd < 0) & ~fit.fitted[:, 1]
    return mask


def without_stale_mask(log: jtfdi.Log) -> jtfdi.Log:
    """The log without its `extra["stale"]` column (so that scoring keeps the stale rows)."""
    return dataclasses.replace(log, extra={k: v for k, v in log.extra.items() if k != "stale"})


def rotations(folder: str | Path = DEFAULT_FOLDER, robot: jtfdi.Robot | None = None) -> list[Rotation]:
    """Both folds of the two sensor recordings, fitted with and without J."""
    robot = jtfdi.load("gen3") if robot is None else robot
    logs = load_recordings(folder)
    out = []
    for train, test in ((SENSOR_FILES[0], SENSOR_FILES[1]), (SENSOR_FILES[1], SENSOR_FILES[0])):
        fixed = jtfdi.identify(robot, logs[train], min_speed=MIN_SPEED)
        fitted = jtfdi.identify(robot, logs[train], min_speed=MIN_SPEED, inertia=True)
        log = logs[test]
        out.append(
            Rotation(
                train=train,
                test=test,
                fixed=fixed,
                fitted=fitted,
                test_log=log,
                score_fixed=fixed.score(robot, log),
                score_fitted=fitted.score(robot, log),
                score_seen=fixed.score(robot, log, exclude=seen_directions_mask(fixed, log)),
                score_stale=fixed.score(robot, without_stale_mask(log)),
            )
        )
    return out


# ----------------------------------------------------------------------------- fault injection
def inject_step(log: jtfdi.Log, joint: int | str, amplitude: float, t0: float) -> jtfdi.Log:
    """A copy of `log` with `amplitude` added to the logged `tau_m` of one joint from `t0` on.

    The drive did not give that torque, so in the rotor equation
    `J d/dt(T qd) = tau_m - tau_J - f_fric + f` this is an actuator fault
    `f = -amplitude` from the first sample with `t >= t0` (relative tolerance 1e-12,
    as in `jtfdi.simulate`). `log.f` holds it; the label and the settings are in
    `fault_labels` and `metadata["injected_fault"]`.

    Args:
        log: a recorded log with `tau_m`.
        joint: joint index or name.
        amplitude: step added to the logged `tau_m` [N m].
        t0: onset [s], on the log's time axis.

    Returns:
        The semi-synthetic log.
    """
    if log.tau_m is None:
        raise jtfdi.InputError("`log` has no `tau_m` to inject a fault into")
    if isinstance(joint, str):
        if joint not in log.joint_names:
            raise jtfdi.InputError(f"joint {joint!r} not in the log; joints are {', '.join(log.joint_names)}")
        j = log.joint_names.index(joint)
    else:
        j = int(joint)
        if not 0 <= j < log.n:
            raise jtfdi.InputError(f"`joint` must be in 0..{log.n - 1}, got {joint!r}")
    if not (math.isfinite(amplitude) and math.isfinite(t0)):
        raise jtfdi.InputError(f"`amplitude` and `t0` must be finite, got {amplitude!r}, {t0!r}")
    on = log.t >= t0 - 1e-12 * max(abs(t0), 1.0)
    if not on.any():
        raise jtfdi.InputError(f"`t0` = {t0!r} s is after the log's end ({log.t[-1]!r} s)")
    tau_m = log.tau_m.copy()
    tau_m[on, j] += amplitude
    f = np.zeros_like(tau_m) if log.f is None else log.f.copy()
    f[on, j] -= amplitude
    name = log.joint_names[j]
    label = (
        f"injected step on logged tau_m of {name} (joint {j}): {amplitude:+g} N m from t0={t0:g} s "
        f"(f = {-amplitude:g})"
    )
    meta = dict(log.metadata)
    meta["injected_fault"] = {"joint": j, "joint_name": name, "amplitude": float(amplitude), "t0": float(t0)}
    return dataclasses.replace(log, tau_m=tau_m, f=f, fault_labels=(*log.fault_labels, label), metadata=meta)


def injection_cases(
    log: jtfdi.Log,
    amplitudes: Sequence[float],
    t0: float,
    joints: Sequence[int] | None = None,
) -> Iterator[tuple[str, jtfdi.Log]]:
    """`(label, log)` for each joint (default: those with a `tau_J`) and each amplitude (signs as given)."""
    missing = set(log.metadata.get("missing_channels", {}).get("tau_J", []))
    chosen = (
        [j for j in range(log.n) if log.joint_names[j] not in missing] if joints is None else list(joints)
    )
    for j in chosen:
        for a in amplitudes:
            yield f"{log.joint_names[j]} {a:+g} N m at {t0:g} s", inject_step(log, j, a, t0)


# ----------------------------------------------------------------------------- report
def _fmt(x: float, digits: int = 2) -> str:
    return "–" if not math.isfinite(x) else f"{x:.{digits}f}"


def _fold_table(r: Rotation) -> list[str]:
    rows = [
        f"**Fit on `{r.train}`, score on `{r.test}`** (RMS / 99.9th percentile of |.|, N m):",
        "",
        "| joint | samples | before | after (robot J) | after (J fitted) | after, directions seen in fit "
        "| after, stale rows kept |",
        "|---|---|---|---|---|---|---|",
    ]
    for i, name in enumerate(r.score_fixed.joint_names):
        a, b, s, g = r.score_fixed, r.score_fitted, r.score_seen, r.score_stale
        if not r.fixed.joints_fitted[i]:
            before = f"{_fmt(a.rms_before[i])} / {_fmt(a.p999_before[i])}"
            rows.append(
                f"| {name} | {a.samples[i]} | {before} | not fitted (no tau_J in `{r.train}`) | | | |"
            )
            continue
        if a.samples[i] == 0:
            rows.append(f"| {name} | 0 | no tau_J in `{r.test}` | | | | |")
            continue
        rows.append(
            f"| {name} | {a.samples[i]} | {_fmt(a.rms_before[i])} / {_fmt(a.p999_before[i])} "
            f"| {_fmt(a.rms_after[i])} / {_fmt(a.p999_after[i])} "
            f"| {_fmt(b.rms_after[i])} / {_fmt(b.p999_after[i])} "
            f"| {_fmt(s.rms_after[i])} / {_fmt(s.p999_after[i])} ({s.samples[i]}) "
            f"| {_fmt(g.rms_after[i])} / {_fmt(g.p999_after[i])} |"
        )
    notes = sorted(set(r.fixed.notes))
    if notes:
        rows += ["", "Fit notes: " + "; ".join(notes) + "."]
    return rows


def _parameter_table(fit: Identification) -> list[str]:
    rows = [
        "| joint | L+ [N m] | L- [N m] | Fv [N m s/rad] | J [kg m^2] | N_eff "
        "| fit RMS before / after [N m] |",
        "|---|---|---|---|---|---|---|",
    ]
    for i, name in enumerate(fit.joint_names):
        cells = []
        for k in (0, 1, 2, 4):
            if fit.fitted[i, k]:
                cells.append(f"{fit.estimate[i, k]:.3g} ± {fit.std[i, k]:.2g}")
            else:
                cells.append("not identified")
        rows.append(
            f"| {name} | {' | '.join(cells)} | {fit.effective_samples[i]:.0f} "
            f"| {_fmt(fit.fit.rms_before[i])} / {_fmt(fit.fit.rms_after[i])} |"
        )
    return rows


def section(folder: str | Path = DEFAULT_FOLDER) -> str:
    """The markdown section: both folds, then the parameters fitted on both recordings."""
    robot = jtfdi.load("gen3")
    folds = rotations(folder, robot)
    logs = load_recordings(folder)
    both = jtfdi.identify(robot, list(logs.values()), min_speed=MIN_SPEED, inertia=True)
    settings = folds[0].fixed.settings
    lines = [
        "## Real data: Kinova Gen3, friction on the rotor side",
        "",
        f"Recordings in `{folder}` with a joint torque sensor (`TorqueSm`): `{SENSOR_FILES[0]}` "
        f"(all joints) and `{SENSOR_FILES[1]}` (joints 2-7). The other eight have no measured tau_J "
        "(all-zero `TorqueSm`) and are not used. Two folds: fit on one, score on the other.",
        "",
        "Model: `tau_m - tau_J = J d/dt(T qd) + L+ s+(v) + L- s-(v) + Fv v`, `s± = (1 ± tanh(v/0.01))/2` "
        f"(no Stribeck term: not identified on these data). Derivatives: {settings['derivative']}; "
        f"velocity: the measured `qd`. Samples used: `|qd_i| >= {MIN_SPEED}` rad/s, not in the stale mask "
        "(2 rows before to 15 after a stale or skipped sample), not within 15 rows of an end. "
        "'Robot J' is `jtfdi.load('gen3')`'s J, itself identified from both recordings (below), so that "
        "column is not strictly out of sample for J (J d/dt(T qd) is at most about 0.6 N m here); "
        "'J fitted' fits J on the training file only. A direction of motion absent from the training "
        "file gets its level by symmetry (`L- = -L+`); the column 'directions seen' scores only the "
        "samples whose direction was identified (their count in brackets).",
        "",
    ]
    for r in folds:
        lines += [*_fold_table(r), ""]
    lines += [
        "**Parameters fitted on both recordings together** (J fitted; ± are standard errors from "
        "`sigma^2 (X^T X)^-1` times the residual's integrated autocorrelation time, N_eff = N / tau):",
        "",
        *_parameter_table(both),
        "",
    ]
    if both.notes:
        lines += ["Notes: " + "; ".join(both.notes) + ".", ""]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--folder", default=str(DEFAULT_FOLDER), help="folder of the Kinova Gen3 recordings")
    args = parser.parse_args(argv)
    print(section(args.folder))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
