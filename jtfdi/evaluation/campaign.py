"""Detection campaign: jtfdi against the baselines over robots, faults, noise and link-model errors.

Every run simulates the exact plant (true links and rotors, `jtfdi.simulate`)
and hands the same log to four detectors:

- `jtfdi`: `jtfdi.diagnose` (observer (10), guaranteed thresholds (40),
  signatures (27)); it uses the rotor model only, never the link dynamics,
  so its result does not depend on the link-model error;
- `jtfdi_calibrated`: `jtfdi.diagnose(..., calibration=cal)`, the same
  rotor-side observer with gains k = L = `calibrated_k` (default: per robot,
  noise level and encoder, `calibrated_gain` for a delay target of
  `calibrated_max_delay` = 20 ms: k = 84 1/s at 1 kHz) and thresholds learned by
  `jtfdi.calibrate(robot, logs, false_alarms_per_hour=...)` on
  `calibrated_runs` fault-free runs of `calibrated_run_duration` seconds per
  robot and noise level, simulated for it alone (seeds from
  `robot|noise|jtfdi-calibration|c`, `calibration_seeds`: other seeds, start
  postures and reference motions than every scored run and than the
  baselines' calibration runs). Its minimum detectable step on joint i is
  the settled residual of a step, `f_i / (J_i k L_i)` (ERRATA 5), at the
  median calibrated threshold over those calibration runs (after the
  start-up); no link model either;
- `momentum`: `baselines.MomentumObserver` with the link model scaled by
  `1 + model_error` (`baselines.scaled_model`), exact rotors, velocity from
  the log's `v_true` (an ideal tachometer: its best case);
- `direct`: `baselines.DirectResidual` (eq. (5) with filtered encoder
  derivatives); no link model, so independent of the model error too.

The baselines' thresholds are calibrated, per robot, noise level and model
error, on `calibration_runs` fault-free runs of their own (other seeds and
start postures than every test run): `margin` times the largest |r_i| seen.
jtfdi's thresholds come from its bounds (`noise_bound` = sensor + motor
noise bounds), without calibration.

Grid: robots x faulty joint x fault kind (`step`, `ramp`) x amplitude x
noise level x replicate, plus `fault_free_runs` fault-free runs per robot and
noise level. Amplitudes have two bases: `amplitudes` are multiples of jtfdi's
guaranteed minimum detectable step (`min_detectable`) on that joint at that
noise level, `calibrated_amplitudes` multiples of the calibrated method's own
(far smaller) one; every method scores every run of both. Each run is
evaluated for every model error. Every run starts at rest at a random
posture (middle 80 % of each joint's range) and follows a random sum of
sines with `||qd|| <= alpha`. Its seed is derived from its parameters
(sha256 of the run id and the campaign seed), so any run can be redone
alone and the order of execution does not matter.

Execution: any `concurrent.futures.Executor` (default: a local
`ProcessPoolExecutor` with 2 workers). For a Dask cluster::

    from dask.distributed import Client
    client = Client("tcp://scheduler:8786")
    run_campaign(preset("full"), "campaign.csv", executor=client.get_executor())

(Dask is not a dependency of jtfdi.) Progress goes to stderr. Rows are
appended to the CSV run by run, each run's rows in one write, flushed and
fsynced; a second call with the same CSV skips the runs already in it
(resume after interruption), and a CSV written by another configuration is
refused. One writer at a time: `run_campaign` holds `CSV.lock`
(`jtfdi.io.exclusive_lock`), and a second writer of the same CSV gets a
`LockError` naming the process that holds it. On resume a run is complete
when all its rows (one per model error and method) are in the file;
duplicated rows of a complete run are dropped (the first kept), the rows of
partial runs and a cut last line are removed, by rewriting the file
atomically; complete runs are never removed.

CSV columns (one row per run x model error x method), `COLUMNS`:

- `config`: fingerprint of the configuration (12 hex digits); `campaign`: its name.
- `run_id`: `robot|noise|kind|joint|amplitude multiple|replicate`, the multiple followed by
  `@cal` on runs of the calibrated basis; `seed`: the simulation seed.
- `robot`, `n` (joints), `noise`, `torque_bound`, `motor_bound` [N m],
  `encoder_counts` (empty: exact encoders).
- `kind`: `step`, `ramp` or `none` (fault-free); `faulty_joint` (0-based,
  empty if none); `amplitude_x` (multiple of jtfdi's minimum detectable
  amplitude, 0 if none); `amplitude` [N m] (the ramp's final value);
  `t_fault` [s] (empty if none); `duration` [s].
- `model_error`: relative error of the detector's link masses and inertias
  (the plant keeps the true ones); `method`: `jtfdi`, `jtfdi_calibrated`,
  `momentum`, `direct`.
- `jtfdi_k`: jtfdi's observer gain k for this robot and noise level [1/s]
  (`CampaignConfig.k`, raised along `K_LADDER` where the noise needs it; on
  `jtfdi_calibrated` rows the calibration's k, `calibrated_k`).
- `monitored_s`: fault-free time monitored [s] (the onset, or the whole run).
- `false_alarms`: number of joints whose residual crossed its threshold in
  that fault-free time.
- `alarm_t`: first alarm at or after the onset [s] (empty if none);
  `alarm_joint`: the joint it isolates (jtfdi: its signature; baselines:
  the largest |r_i| / threshold_i).
- `detected`: an alarm at or after the onset, with no false alarm before
  it (an alarm that is already on says nothing about the fault);
  `delay_s`: `alarm_t - t_fault` when detected; `isolated_joint`: the
  alarm's joint when detected; `isolation_correct`: detected and isolated
  the faulty joint.
- `min_detectable` [N m]: the method's nominal minimum detectable step on
  the faulty joint (jtfdi: `min_detectable`; jtfdi_calibrated: its own, above;
  baselines: the threshold, which a
  settled residual `r_i = f_i` must exceed); on fault-free runs, the
  smallest over the joints.
- `peak_ratio`: largest |residual| / threshold of the faulty joint after
  the onset (of any joint over the whole run if fault-free).
- `classified_kind`: what `diagnose` called what it found after the onset,
  the kinds of its incidents joined by `+` (`actuator`, `contact`,
  `torque_sensor`; `none`: nothing); empty in the detection campaign, which
  runs the rotor side only. CSVs written before this column are read with it
  empty.
- `amplitude_basis`: whose minimum detectable step `amplitude_x` multiplies,
  `jtfdi` or `jtfdi_calibrated` (empty on fault-free runs and in the
  classification campaign). CSVs written before this column are read with it
  empty.

Classification campaign (`run_classification`, `ClassificationConfig`):
contact vs actuator fault vs torque-sensor fault, both sides of `diagnose`
(rotor side and link side) on each run, one row per run, the same columns. Per
robot and noise level, per joint and cause, `replicates` runs at `amplitude_x`
times each side's minimum detectable: an actuator step of `x min_detectable_j`
(the rotor side's, as `diagnose` designs it), a push on the link joint j moves
with its largest `|tau_ext|` (any joint) at `x` times the link side's
threshold (the largest guaranteed link threshold, 5 % model error, of the same
run without the push over the push's interval: it depends on the posture and
the speed), a step bias of the measured `tau_J_j` of `x max(min_detectable_j,
link threshold)` (the link threshold from the onset to the end; the bias must
fire both sides); signs, push directions and points drawn from the run's seed.
Plus `fault_free_runs` runs without any, for false alarms. Columns: `kind` is
the cause (`actuator`, `contact`, `sensor`, `none`), `amplitude` its size [N
m] (for a contact, the target peak torque), `min_detectable` the side's
minimum it is a multiple of, `method` `jtfdi`, `model_error` 0 (the link-side
observer has the exact links; its thresholds assume 5 %), `false_alarms` the
incidents that start before the onset (or anywhere on a fault-free run),
`alarm_t` / `alarm_joint` the first incident at or after it, `peak_ratio` the
side's peak |residual| / threshold after the onset (rotor, link, or the
smaller of the two for a sensor fault), `classified_kind` as above. A run is
classified correctly when `classified_kind` is the cause's kind
(`EXPECTED_KIND`) and there is no false alarm.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import multiprocessing
import os
import re
import sys
import time
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from ..detection.calibration import CalibrationError, RotorCalibration, calibrate
from ..detection.diagnose import diagnose
from ..detection.events import settling_time
from ..detection.rotor.design import calibrated_gain
from ..detection.rotor.detector import Detector
from ..exceptions import GainError, InputError, ModelWarning
from ..io.files import atomic_write_text, exclusive_lock
from ..model.bounds import Bounds
from ..model.registry import load
from ..model.robot import Robot
from ..model.synthetic import random_chain
from ..simulation.contacts import ContactForces, ExternalForce, link_joint
from ..simulation.faults import RampFault, StepFault
from ..simulation.noise import Noise
from ..simulation.plant import Plant
from ..simulation.simulate import simulate
from .baselines import DirectResidual, MomentumObserver, scaled_model

METHODS = ("jtfdi", "jtfdi_calibrated", "momentum", "direct")
#: Whose minimum detectable step an amplitude multiplies (`RunSpec.basis`).
BASES = ("jtfdi", "jtfdi_calibrated")
KINDS = ("step", "ramp")

COLUMNS = (
    "config",
    "campaign",
    "run_id",
    "seed",
    "robot",
    "n",
    "noise",
    "torque_bound",
    "motor_bound",
    "encoder_counts",
    "kind",
    "faulty_joint",
    "amplitude_x",
    "amplitude",
    "t_fault",
    "duration",
    "model_error",
    "method",
    "jtfdi_k",
    "monitored_s",
    "false_alarms",
    "alarm_t",
    "alarm_joint",
    "detected",
    "delay_s",
    "isolated_joint",
    "isolation_correct",
    "min_detectable",
    "peak_ratio",
    "classified_kind",
    "amplitude_basis",
)
#: The columns of CSVs written before `classified_kind` (read with it empty).
COLUMNS_V1 = COLUMNS[:-2]
#: The columns of CSVs written before `amplitude_basis` (read with it empty).
COLUMNS_V2 = COLUMNS[:-1]


@dataclass(frozen=True)
class NoiseLevel:
    """One noise setting of the campaign.

    Attributes:
        name: label in the CSV.
        torque_bound: bound of the joint-torque sensor noise norm [N m].
        motor_bound: bound of the motor-torque noise norm [N m].
        encoder_counts: encoder counts per joint revolution (None: exact encoders).
    """

    name: str
    torque_bound: float
    motor_bound: float
    encoder_counts: int | None = None

    def noise(self) -> Noise:
        """The simulation's `Noise`."""
        return Noise(
            torque_bound=self.torque_bound, motor_bound=self.motor_bound, encoder_counts=self.encoder_counts
        )

    @property
    def detector_bound(self) -> float:
        """The `noise_bound` c_n given to jtfdi: sensor plus motor noise bounds [N m]."""
        return self.torque_bound + self.motor_bound


@dataclass(frozen=True)
class CampaignConfig:
    """A campaign's grid and the detectors' settings.

    Attributes:
        name: label in the CSV.
        robots: robot names (`jtfdi.load`).
        joints: faulty joints per robot, 0-based (None: all joints), same length as `robots`.
        amplitudes: fault amplitudes as multiples of jtfdi's minimum detectable step amplitude.
        noise_levels: noise settings.
        model_errors: relative errors of the detectors' link masses and inertias.
        kinds: fault kinds, among `step`, `ramp`.
        replicates: runs per faulty combination (other seeds and postures).
        fault_free_runs: fault-free runs per robot and noise level.
        calibration_runs: fault-free runs per robot and noise level that calibrate the baselines.
        duration: length of each run [s].
        dt: sample period [s].
        t_fault: fault onset [s].
        ramp_time: time a ramp fault takes to reach its amplitude [s].
        alpha: velocity bound of the motion and of jtfdi's thresholds [rad/s].
        k: jtfdi's observer gain [1/s].
        L: jtfdi's observer gain L_i [1/s].
        momentum_gain: K of the momentum observer [1/s].
        direct_bandwidth: w of the direct residual's filter [rad/s].
        margin: calibrated baseline thresholds over the largest fault-free residual [-].
        calibrated_amplitudes: fault amplitudes as multiples of the calibrated method's own
            minimum detectable step (runs besides those of `amplitudes`).
        calibrated_k: gain k = L of the calibrated method [1/s]; None (default): chosen per
            robot, noise level and encoder by `jtfdi.detection.rotor.design.calibrated_gain` for
            the delay target `calibrated_max_delay`.
        calibrated_max_delay: that delay target [s].
        false_alarms_per_hour: the rate its calibration is asked for [1/h].
        calibrated_runs: fault-free runs per robot and noise level its calibration learns from.
        calibrated_run_duration: length of each of those runs [s] (`jtfdi.calibrate` needs
            at least 30 blocks and 1 % of the return period: about 250 s in all for 1 per hour
            on 7 joints).
        seed: base seed of the campaign.
    """

    name: str
    robots: tuple[str, ...]
    joints: tuple[tuple[int, ...] | None, ...]
    amplitudes: tuple[float, ...]
    noise_levels: tuple[NoiseLevel, ...]
    model_errors: tuple[float, ...] = (0.0, 0.1, -0.1, 0.3, -0.3)
    kinds: tuple[str, ...] = KINDS
    replicates: int = 1
    fault_free_runs: int = 5
    calibration_runs: int = 3
    duration: float = 4.0
    dt: float = 1e-3
    t_fault: float = 1.5
    ramp_time: float = 1.0
    alpha: float = 0.1
    k: float = 10.0
    L: float = 10.0
    momentum_gain: float = 20.0
    direct_bandwidth: float = 20.0
    margin: float = 1.5
    calibrated_amplitudes: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)
    calibrated_k: float | None = None
    calibrated_max_delay: float = 0.02
    false_alarms_per_hour: float = 1.0
    calibrated_runs: int = 4
    calibrated_run_duration: float = 70.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.robots:
            raise InputError("`robots` must name at least one robot")
        if len(self.joints) != len(self.robots):
            raise InputError(
                f"`joints` must have one entry per robot ({len(self.robots)}), got {len(self.joints)}"
            )
        bad = [k for k in self.kinds if k not in KINDS]
        if bad:
            raise InputError(f"`kinds` must be among {', '.join(KINDS)}; got {bad}")
        if not self.noise_levels:
            raise InputError("`noise_levels` must hold at least one NoiseLevel")
        names = [nl.name for nl in self.noise_levels]
        if len(set(names)) != len(names):
            raise InputError(f"noise level names must be unique, got {names}")
        if not self.model_errors or any(not (math.isfinite(e) and e > -1) for e in self.model_errors):
            raise InputError(f"`model_errors` must be finite numbers > -1, got {self.model_errors}")
        if any(not (math.isfinite(a) and a > 0) for a in self.amplitudes):
            raise InputError(f"`amplitudes` must be positive multiples, got {self.amplitudes}")
        if any(not (math.isfinite(a) and a > 0) for a in self.calibrated_amplitudes):
            raise InputError(
                f"`calibrated_amplitudes` must be positive multiples, got {self.calibrated_amplitudes}"
            )
        for name in (
            "calibrated_k",
            "calibrated_max_delay",
            "false_alarms_per_hour",
            "calibrated_run_duration",
        ):
            value = getattr(self, name)
            if name == "calibrated_k" and value is None:
                continue
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise InputError(f"`{name}` must be a positive number, got {value!r}")
        for name in ("replicates", "calibration_runs", "calibrated_runs"):
            if int(getattr(self, name)) < 1:
                raise InputError(f"`{name}` must be >= 1, got {getattr(self, name)!r}")
        if self.fault_free_runs < 0:
            raise InputError(f"`fault_free_runs` must be >= 0, got {self.fault_free_runs!r}")
        if not 0 < self.t_fault < self.duration:
            raise InputError(f"`t_fault` must be inside (0, duration = {self.duration}), got {self.t_fault}")

    @property
    def fingerprint(self) -> str:
        """12 hex digits identifying the configuration (a CSV holds one configuration only)."""
        text = json.dumps(asdict(self), sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:12]


LOW = NoiseLevel("low", torque_bound=1e-4, motor_bound=1e-4)
HIGH = NoiseLevel("high", torque_bound=1e-3, motor_bound=1e-3)
ENCODER = NoiseLevel("low+enc20", torque_bound=1e-4, motor_bound=1e-4, encoder_counts=2**20)
HIGH_ENCODER = NoiseLevel("high+enc20", torque_bound=1e-3, motor_bound=1e-3, encoder_counts=2**20)


def preset(name: str) -> CampaignConfig:
    """A named campaign: `tiny` (fast tests), `small` (tests, ~30 s), `medium` (benchmarks), `full`.

    `tiny` and `small` calibrate on 20-24 s of fault-free motion per robot and noise
    level, so they ask `jtfdi.calibrate` for 20 false alarms per hour (what that much
    data supports); `medium` and `full` for 1 per hour, on 4 x 70 s and 8 x 70 s.

    Raises:
        InputError: unknown name.
    """
    if name == "tiny":
        return CampaignConfig(
            name="tiny",
            robots=("wrist3",),
            joints=((0, 2),),
            amplitudes=(2.0,),
            noise_levels=(LOW,),
            model_errors=(0.0, 0.1),
            kinds=("step",),
            fault_free_runs=1,
            calibration_runs=1,
            duration=2.5,
            t_fault=1.0,
            calibrated_amplitudes=(2.0,),
            false_alarms_per_hour=20.0,
            calibrated_runs=2,
            calibrated_run_duration=10.0,
        )
    if name == "small":
        return CampaignConfig(
            name="small",
            robots=("wrist3", "ur5"),
            joints=((0, 1, 2), (0, 4)),
            amplitudes=(1.0, 2.0),
            noise_levels=(LOW,),
            model_errors=(0.0, 0.1),
            kinds=("step", "ramp"),
            fault_free_runs=2,
            calibration_runs=2,
            duration=3.0,
            t_fault=1.0,
            calibrated_amplitudes=(1.0, 2.0),
            false_alarms_per_hour=20.0,
            calibrated_runs=2,
            calibrated_run_duration=12.0,
        )
    if name == "medium":
        return CampaignConfig(
            name="medium",
            robots=("wrist3", "ur5", "panda"),
            joints=(None, None, None),
            amplitudes=(0.5, 1.0, 2.0, 4.0),
            noise_levels=(LOW, HIGH, ENCODER),
            model_errors=(0.0, 0.1, -0.1, 0.3, -0.3),
            kinds=("step", "ramp"),
            fault_free_runs=8,
            calibration_runs=3,
        )
    if name == "full":
        return CampaignConfig(
            name="full",
            robots=("wrist3", "ur5", "panda"),
            joints=(None, None, None),
            amplitudes=(0.25, 0.5, 1.0, 1.5, 2.0, 4.0, 8.0),
            noise_levels=(LOW, HIGH, ENCODER),
            model_errors=(0.0, 0.1, -0.1, 0.3, -0.3),
            kinds=("step", "ramp"),
            replicates=3,
            fault_free_runs=40,
            calibration_runs=5,
            duration=6.0,
            t_fault=2.0,
            calibrated_amplitudes=(0.25, 0.5, 1.0, 1.5, 2.0, 4.0, 8.0),
            calibrated_runs=8,
        )
    raise InputError(f"unknown campaign preset {name!r}; presets are tiny, small, medium, full")


@dataclass(frozen=True)
class RunSpec:
    """One simulated run of the campaign (evaluated for every model error and method).

    Attributes:
        robot: robot name.
        noise: noise level name.
        kind: `step`, `ramp` or `none`.
        joint: faulty joint (0-based), -1 if none.
        amplitude_x: amplitude as a multiple of `basis`'s minimum detectable amplitude (0 if none).
        replicate: replicate index.
        basis: whose minimum detectable step `amplitude_x` multiplies (`BASES`): `jtfdi`
            (the guaranteed one) or `jtfdi_calibrated` (the calibrated method's own).
    """

    robot: str
    noise: str
    kind: str
    joint: int
    amplitude_x: float
    replicate: int
    basis: str = "jtfdi"

    @property
    def run_id(self) -> str:
        """Stable identifier, the key of resumption (`@cal` marks the calibrated basis)."""
        mark = "@cal" if self.basis == "jtfdi_calibrated" else ""
        return (
            f"{self.robot}|{self.noise}|{self.kind}|{self.joint}|{self.amplitude_x:g}{mark}|{self.replicate}"
        )


def derived_seed(base: int, key: str) -> int:
    """Seed of a run from the campaign seed and its id: the same run gets the same seed everywhere."""
    digest = hashlib.sha256(f"{int(base)}|{key}".encode()).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFFFFFF


def run_specs(config: CampaignConfig, sizes: dict[str, int]) -> list[RunSpec]:
    """All runs of a campaign, faulty first then fault-free, in a fixed order.

    Args:
        config: the campaign.
        sizes: number of joints per robot name.
    """
    out = []
    for robot, joints in zip(config.robots, config.joints, strict=True):
        chosen = range(sizes[robot]) if joints is None else joints
        for nl in config.noise_levels:
            for kind in config.kinds:
                for j in chosen:
                    if not 0 <= j < sizes[robot]:
                        raise InputError(f"joint {j} not in robot '{robot}' (0..{sizes[robot] - 1})")
                    for basis, amps in zip(
                        BASES, (config.amplitudes, config.calibrated_amplitudes), strict=True
                    ):
                        for a in amps:
                            for rep in range(config.replicates):
                                out.append(RunSpec(robot, nl.name, kind, int(j), float(a), rep, basis))
            for rep in range(config.fault_free_runs):
                out.append(RunSpec(robot, nl.name, "none", -1, 0.0, rep))
    return out


# ----------------------------------------------------------------- workers
_ROBOTS: dict[str, Robot] = {}


def _robot(name: str) -> Robot:
    """The robot, loaded once per process (curated rotor data; their warnings are known).

    `random_chain_n<N>_seed<S>` (the name `jtfdi.model.random_chain(N, seed=S)` gives its robot)
    is that random chain.
    """
    if name not in _ROBOTS:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ModelWarning)
            chain = re.fullmatch(r"random_chain_n(\d+)_seed(\d+)", name)
            _ROBOTS[name] = random_chain(int(chain[1]), seed=int(chain[2])) if chain else load(name)
    return _ROBOTS[name]


def _start_posture(robot: Robot, seed: int) -> np.ndarray:
    lo, hi = robot.sample_range()
    u = np.random.default_rng([seed, 1]).uniform(0.1, 0.9, robot.n)
    return lo + (hi - lo) * u


def _simulate(
    config: CampaignConfig,
    robot: Robot,
    nl: NoiseLevel,
    seed: int,
    faults: Sequence[Any],
    duration: float | None = None,
) -> Any:
    return simulate(
        robot,
        config.duration if duration is None else duration,
        config.dt,
        faults=faults,
        noise=nl.noise(),
        q0=_start_posture(robot, seed),
        seed=seed,
        alpha=config.alpha,
    )


def _noise_level(config: CampaignConfig | ClassificationConfig, name: str) -> NoiseLevel:
    return next(nl for nl in config.noise_levels if nl.name == name)


def _me_key(model_error: float) -> str:
    return f"{model_error:+.6g}"


#: Multiples of `CampaignConfig.k` tried, in order, when the gain is too low for a noise level.
K_LADDER = (1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0)


def prepare_robot(
    config: CampaignConfig, robot_name: str
) -> tuple[Bounds, dict[str, float], dict[str, list[float]]]:
    """Workspace bounds, jtfdi's gain `k` and minimum detectable amplitudes per noise level of a robot.

    The gain is `config.k`, or the first of its multiples `K_LADDER` for
    which the thresholds exist (ERRATA section 4) when the noise is too
    large for `config.k` (e.g. the wrist, J = 1e-3 kg m^2, at 2e-3 N m).

    Raises:
        GainError: no gain of the ladder works.
    """
    robot = _robot(robot_name)
    bounds = robot.bounds()
    gains: dict[str, float] = {}
    md: dict[str, list[float]] = {}
    for nl in config.noise_levels:
        error: GainError | None = None
        for factor in K_LADDER:
            try:
                det = Detector(
                    robot,
                    k=config.k * factor,
                    L=config.L,
                    alpha=config.alpha,
                    noise_bound=nl.detector_bound,
                    dt=config.dt,
                    bounds=bounds,
                    thresholds="paper",
                )
            except GainError as err:
                error = err
                continue
            gains[nl.name] = config.k * factor
            md[nl.name] = det.constants.min_detectable.tolist()
            break
        else:
            assert error is not None
            raise error
    return bounds, gains, md


def calibrate_baselines(config: CampaignConfig, robot_name: str, noise: str) -> dict[str, list[float]]:
    """Thresholds of the baselines for one robot and noise level, from fault-free calibration runs.

    Returns:
        `{"direct": (n,), "momentum@<model error>": (n,)}` thresholds [N m].
    """
    robot = _robot(robot_name)
    nl = _noise_level(config, noise)
    logs = [
        _simulate(config, robot, nl, derived_seed(config.seed, f"{robot_name}|{noise}|calibration|{c}"), ())
        for c in range(config.calibration_runs)
    ]
    out = {}
    direct = DirectResidual(robot, config.direct_bandwidth)
    out["direct"] = np.max([direct.calibrate(log, config.margin) for log in logs], axis=0).tolist()
    for me in config.model_errors:
        mom = MomentumObserver(robot, config.momentum_gain, model=scaled_model(robot.model, me))
        out[f"momentum@{_me_key(me)}"] = np.max(
            [mom.calibrate(log, config.margin) for log in logs], axis=0
        ).tolist()
    return out


def calibration_seeds(config: CampaignConfig, robot_name: str, noise: str) -> list[int]:
    """Seeds of the fault-free runs the calibrated method learns from, for one robot and noise level.

    Derived from `robot|noise|jtfdi-calibration|c`, a key no scored run id (`RunSpec.run_id`)
    and no baseline calibration run can have.
    """
    return [
        derived_seed(config.seed, f"{robot_name}|{noise}|jtfdi-calibration|{c}")
        for c in range(config.calibrated_runs)
    ]


@dataclass(frozen=True)
class CalibratedSetup:
    """The calibrated method of one robot and noise level, learned before any scored run.

    Attributes:
        calibration: the rotor part of what `jtfdi.calibrate` learned.
        min_detectable: (n,) its minimum detectable step per joint [N m]: the settled residual
            of a step, `f_i / (J_i k L_i)` (ERRATA 5), at the median calibrated threshold of
            its calibration runs after the start-up.
        seeds: the seeds of its calibration runs (`calibration_seeds`).
        seconds: wall time of simulating and calibrating [s].
    """

    calibration: RotorCalibration
    min_detectable: tuple[float, ...]
    seeds: tuple[int, ...]
    seconds: float


def calibrate_jtfdi(config: CampaignConfig, robot_name: str, noise: str) -> CalibratedSetup:
    """Calibrate jtfdi for one robot and noise level on fault-free runs of its own.

    `calibrated_runs` runs of `calibrated_run_duration` seconds (seeds `calibration_seeds`),
    `jtfdi.calibrate` at `false_alarms_per_hour` with k = L = `calibrated_k` (or
    `calibrated_gain`'s for `calibrated_max_delay`, the level's noise and encoder), the noise bound
    of the level, no friction model (the simulated plant has none).

    Raises:
        CalibrationError: the runs hold too little data for the requested rate (the message
            says how much more).
    """
    start = time.perf_counter()
    robot = _robot(robot_name)
    nl = _noise_level(config, noise)
    seeds = calibration_seeds(config, robot_name, noise)
    logs = [_simulate(config, robot, nl, s, (), duration=config.calibrated_run_duration) for s in seeds]
    k = config.calibrated_k
    if k is None:
        k = calibrated_gain(
            robot,
            config.dt,
            noise_bound=nl.detector_bound,
            q_resolution=0.0 if nl.encoder_counts is None else 2.0 * math.pi / nl.encoder_counts,
            max_delay=config.calibrated_max_delay,
        ).k
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ModelWarning)  # too little data: refused below
        learned = calibrate(
            robot,
            logs,
            false_alarms_per_hour=config.false_alarms_per_hour,
            friction=False,
            link=False,  # the campaign scores the rotor side only
            k=k,
            L=k,
            alpha=config.alpha,
            noise_bound=nl.detector_bound,
            sample_period=config.dt,
        )
    cal = learned.rotor
    assert cal is not None  # simulated logs have tau_m
    if not cal.states_rate:  # the campaign reports a rate: engineering thresholds would not do
        raise CalibrationError(
            f"too little fault-free data for {config.false_alarms_per_hour:g} false alarms per hour "
            f"({cal.seen:.0f} s): record {cal.needed_seconds:.0f} s more, or ask for more false alarms "
            "per hour"
        )
    medians = []
    for log in logs:
        d = diagnose(robot, log, calibration=cal)
        settled = np.asarray(log.t) >= float(log.t[0]) + settling_time(cal.k, float(np.max(cal.L)))
        medians.append(np.median(d.threshold[settled], axis=0))
    md = np.median(np.array(medians), axis=0) * robot.J * cal.k * cal.L
    return CalibratedSetup(cal, tuple(float(x) for x in md), tuple(seeds), time.perf_counter() - start)


@dataclass(frozen=True)
class _Outcome:
    """What one method saw on one run (before it becomes a CSV row)."""

    false_alarms: int
    alarm_t: float | None
    alarm_joint: int | None
    min_detectable: float
    peak_ratio: float


def _outcome(
    t: np.ndarray,
    h: np.ndarray,
    alarm: tuple[float, int] | None,
    ratio: np.ndarray,
    t_fault: float | None,
    joint: int,
    nominal: np.ndarray,
) -> _Outcome:
    before = t < t_fault if t_fault is not None else np.ones(t.size, dtype=bool)
    false_alarms = int(np.sum(np.any(h[before], axis=0)))
    if t_fault is None:
        peak = float(np.max(ratio)) if ratio.size else 0.0
        md = float(np.min(nominal))
    else:
        peak = float(np.max(ratio[~before, joint]))
        md = float(nominal[joint])
    return _Outcome(
        false_alarms=false_alarms,
        alarm_t=None if alarm is None else alarm[0],
        alarm_joint=None if alarm is None else alarm[1],
        min_detectable=md,
        peak_ratio=peak,
    )


def evaluate_run(
    config: CampaignConfig,
    spec: RunSpec,
    bounds: Bounds,
    k: float,
    min_detectable: Sequence[float],
    thresholds: dict[str, list[float]],
    calibrated: CalibratedSetup,
) -> list[dict[str, Any]]:
    """Simulate one run and evaluate every method and model error on it: the run's CSV rows.

    Args:
        config: the campaign.
        spec: the run.
        bounds: the robot's workspace bounds.
        k: jtfdi's (guaranteed) gain for this robot and noise level [1/s].
        min_detectable: (n,) jtfdi's guaranteed minimum detectable steps [N m].
        thresholds: the baselines' calibrated thresholds (`calibrate_baselines`).
        calibrated: the calibrated method of this robot and noise level (`calibrate_jtfdi`).
    """
    robot = _robot(spec.robot)
    nl = _noise_level(config, spec.noise)
    seed = derived_seed(config.seed, spec.run_id)
    faulty = spec.kind != "none"
    if spec.basis not in BASES:
        raise InputError(f"`basis` must be among {', '.join(BASES)}, got {spec.basis!r}")
    basis_md = min_detectable if spec.basis == "jtfdi" else calibrated.min_detectable
    amplitude = spec.amplitude_x * float(basis_md[spec.joint]) if faulty else 0.0
    t_fault = config.t_fault if faulty else None
    if spec.kind == "step":
        faults: tuple[Any, ...] = (StepFault(spec.joint, amplitude, config.t_fault),)
    elif spec.kind == "ramp":
        faults = (RampFault(spec.joint, amplitude / config.ramp_time, config.t_fault, limit=amplitude),)
    else:
        faults = ()
    log = _simulate(config, robot, nl, seed, faults)
    t = np.asarray(log.t)
    t0 = -math.inf if t_fault is None else t_fault
    outcomes: dict[tuple[str, str], _Outcome] = {}

    d = diagnose(
        robot,
        log,
        k=k,
        L=config.L,
        alpha=config.alpha,
        noise_bound=nl.detector_bound,
        bounds=bounds,
        thresholds="paper",
        sample_period=config.dt,
    )
    after = np.flatnonzero(np.any(d.r, axis=1) & (t >= t0))
    alarm = None if not after.size else (float(t[after[0]]), int(np.argmax(d.r[after[0]])))
    jt = _outcome(t, d.h, alarm, d.ratio, t_fault, spec.joint, d.constants.min_detectable)
    dc = diagnose(robot, log, calibration=calibrated.calibration, bounds=bounds)
    after = np.flatnonzero(np.any(dc.r, axis=1) & (t >= t0))
    alarm = None if not after.size else (float(t[after[0]]), int(np.argmax(dc.r[after[0]])))
    jc = _outcome(t, dc.h, alarm, dc.ratio, t_fault, spec.joint, np.asarray(calibrated.min_detectable))
    direct = DirectResidual(robot, config.direct_bandwidth, threshold=np.array(thresholds["direct"])).run(log)
    a = direct.alarm_after(t0)
    dr = _outcome(
        t,
        direct.h,
        None if a is None else (a.t, a.joint),
        direct.ratio,
        t_fault,
        spec.joint,
        direct.threshold,
    )
    for me in config.model_errors:
        key = _me_key(me)
        outcomes[("jtfdi", key)] = jt
        outcomes[("jtfdi_calibrated", key)] = jc
        outcomes[("direct", key)] = dr
        mom = MomentumObserver(
            robot,
            config.momentum_gain,
            model=scaled_model(robot.model, me),
            threshold=np.array(thresholds[f"momentum@{key}"]),
        ).run(log)
        a = mom.alarm_after(t0)
        outcomes[("momentum", key)] = _outcome(
            t, mom.h, None if a is None else (a.t, a.joint), mom.ratio, t_fault, spec.joint, mom.threshold
        )

    return _run_rows(
        config, spec, robot.n, nl, seed, amplitude, t_fault, float(t[-1] - t[0]), k, calibrated, outcomes
    )


def _run_rows(
    config: CampaignConfig,
    spec: RunSpec,
    n: int,
    nl: NoiseLevel,
    seed: int,
    amplitude: float,
    t_fault: float | None,
    span: float,
    k: float,
    calibrated: CalibratedSetup,
    outcomes: Mapping[tuple[str, str], _Outcome],
) -> list[dict[str, Any]]:
    """The CSV rows of one run (`evaluate_run`): one per method and model error, from their outcomes.

    `span` is the log's length [s] (the time monitored by a fault-free run).
    """
    faulty = spec.kind != "none"
    rows = []
    for me in config.model_errors:
        for method in METHODS:
            o = outcomes[(method, _me_key(me))]
            detected = faulty and o.alarm_t is not None and o.false_alarms == 0
            rows.append(
                {
                    "config": config.fingerprint,
                    "campaign": config.name,
                    "run_id": spec.run_id,
                    "seed": seed,
                    "robot": spec.robot,
                    "n": n,
                    "noise": nl.name,
                    "torque_bound": nl.torque_bound,
                    "motor_bound": nl.motor_bound,
                    "encoder_counts": nl.encoder_counts,
                    "kind": spec.kind,
                    "faulty_joint": spec.joint if faulty else None,
                    "amplitude_x": spec.amplitude_x,
                    "amplitude": amplitude,
                    "t_fault": t_fault,
                    "duration": config.duration,
                    "model_error": me,
                    "method": method,
                    "jtfdi_k": calibrated.calibration.k if method == "jtfdi_calibrated" else k,
                    "monitored_s": (config.t_fault if faulty else span),
                    "false_alarms": o.false_alarms,
                    "alarm_t": o.alarm_t,
                    "alarm_joint": o.alarm_joint,
                    "detected": bool(detected),
                    "delay_s": (o.alarm_t - config.t_fault) if detected and o.alarm_t is not None else None,
                    "isolated_joint": o.alarm_joint if detected else None,
                    "isolation_correct": bool(detected and o.alarm_joint == spec.joint),
                    "min_detectable": o.min_detectable,
                    "peak_ratio": o.peak_ratio,
                    "classified_kind": None,
                    "amplitude_basis": spec.basis if faulty else None,
                }
            )
    return rows


# ------------------------------------------------------------------- CSV
def _format(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("" if math.isnan(value) else repr(value))
    return str(value)


def _rows_text(rows: Iterable[dict[str, Any]], header: bool) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    if header:
        writer.writerow(COLUMNS)
    for row in rows:
        writer.writerow([_format(row[c]) for c in COLUMNS])
    return buf.getvalue()


def read_csv(path: str | Path) -> list[dict[str, str]]:
    """The rows of a campaign CSV as dicts of strings (complete lines only).

    A CSV written before the `classified_kind` or `amplitude_basis` column
    (`COLUMNS_V1`, `COLUMNS_V2`) is read with the missing columns empty.

    Raises:
        InputError: the file's header is none of `COLUMNS`, `COLUMNS_V1`, `COLUMNS_V2`.
    """
    return _read_rows(path)[0]


def _read_rows(path: str | Path) -> tuple[list[dict[str, str]], bool]:
    """`(rows, current)`: the complete rows, and whether the header is the current `COLUMNS`."""
    text = Path(path).read_text(encoding="utf-8")
    if not text:
        return [], True
    if not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]  # an interrupted write leaves a partial last line
    reader = csv.reader(io.StringIO(text))
    header = next(reader, None)
    if header is None:
        return [], True
    if tuple(header) not in (COLUMNS, COLUMNS_V1, COLUMNS_V2):
        raise InputError(f"{path} is not a campaign CSV: its header is {header}, expected {list(COLUMNS)}")
    columns = tuple(header)
    rows = [
        {c: "" for c in COLUMNS} | dict(zip(columns, line, strict=True))
        for line in reader
        if len(line) == len(columns)
    ]
    return rows, columns == COLUMNS


def _row_keys(config: CampaignConfig) -> set[tuple[str, str]]:
    """The `(model_error, method)` of every row a complete run of `config` has, as the CSV writes them."""
    return {(_format(me), method) for me in config.model_errors for method in METHODS}


def _completed(path: Path, fingerprint: str, expected: set[tuple[str, str]]) -> set[str]:
    """Run ids complete in the CSV; the file is rewritten (atomically) if it holds anything else.

    A run is complete when every (model error, method) row of it is there.
    Duplicated rows (two writers, or a run appended twice) keep their first
    copy; rows of partial runs and a cut last line are removed. Complete runs'
    rows are never removed.
    A CSV of the previous columns is rewritten with the current ones (so appended rows fit).
    """
    if not path.exists() or path.stat().st_size == 0:
        return set()
    rows, current = _read_rows(path)
    other = {r["config"] for r in rows} - {fingerprint}
    if other:
        raise InputError(
            f"{path} holds runs of another campaign configuration ({', '.join(sorted(other))}, this one is "
            f"{fingerprint}); write to another file"
        )
    seen: dict[str, set[tuple[str, str]]] = {}
    first = []  # (row, whether it is the first of its key)
    for r in rows:
        key = (r["model_error"], r["method"])
        keys = seen.setdefault(r["run_id"], set())
        first.append(key in expected and key not in keys)
        keys.add(key)
    done = {run for run, keys in seen.items() if expected <= keys}
    kept = [r for r, new in zip(rows, first, strict=True) if new and r["run_id"] in done]
    if len(kept) != len(rows) or not current or not path.read_text(encoding="utf-8").endswith("\n"):
        atomic_write_text(path, _rows_text(kept, header=True), what="campaign CSV")
    return done


def _default_pool() -> Executor:
    """The executor when none is given: a local `ProcessPoolExecutor` with 2 spawned workers."""
    return ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn"))


def _append_runs(
    path: Path,
    futures: dict[Future, RunSpec],
    report: Callable[[str], None],
    failures: list[tuple[str, str]],
) -> tuple[int, int]:
    """Append each run's rows to the CSV as it completes; (runs completed, rows written).

    One write per run, flushed and fsynced before the next: a crash leaves whole runs
    and at most one cut run (removed on resume), never a half-flushed buffer. A run that
    raised is added to `failures` and reported; the others go on.
    """
    start = time.perf_counter()
    total = len(futures)
    step = max(1, total // 20)
    completed = rows_written = 0
    with path.open("a", encoding="utf-8") as fh:
        for fut in as_completed(futures):
            spec = futures[fut]
            try:
                rows = fut.result()
            except Exception as err:  # a failed run is reported, the others go on
                failures.append((spec.run_id, f"{type(err).__name__}: {err}"))
                report(f"run {spec.run_id} failed: {type(err).__name__}: {err}")
                continue
            fh.write(_rows_text(rows, header=False))
            fh.flush()
            os.fsync(fh.fileno())
            completed += 1
            rows_written += len(rows)
            if completed % step == 0 or completed == total:
                el = time.perf_counter() - start
                left = el / completed * (total - completed)
                report(f"{completed}/{total} runs, {el:.1f} s, ~{left:.0f} s left")
    return completed, rows_written


# ---------------------------------------------------------------- runner
@dataclass(frozen=True)
class CampaignResult:
    """What `run_campaign` did.

    Attributes:
        path: the CSV.
        runs: runs in the campaign.
        skipped: runs already in the CSV (not redone).
        completed: runs done by this call.
        rows: rows appended by this call.
        elapsed_s: wall time of this call [s].
        failures: `(run_id, error message)` of runs that raised.
    """

    path: Path
    runs: int
    skipped: int
    completed: int
    rows: int
    elapsed_s: float
    failures: tuple[tuple[str, str], ...] = field(default=())


def _stderr_progress(message: str) -> None:
    print(f"[campaign] {message}", file=sys.stderr, flush=True)


def run_campaign(
    config: CampaignConfig,
    path: str | Path,
    executor: Executor | None = None,
    *,
    progress: bool | Callable[[str], None] = True,
) -> CampaignResult:
    """Run (or resume) a campaign and append its rows to a CSV.

    Args:
        config: the campaign (`preset("small")`, ...).
        path: the CSV (created with its header if missing; runs already in it are skipped).
        executor: where runs execute (default: a local `ProcessPoolExecutor` with 2 workers,
            shut down at the end; a given executor is left running).
        progress: print progress to stderr (True), stay silent (False), or call `progress(message)`.

    Returns:
        Counts of runs done and skipped.

    Raises:
        InputError: a CSV of another configuration or not a campaign CSV.
        LockError: another writer (process or thread) is running a campaign on the same CSV.
    """
    if not isinstance(config, CampaignConfig):
        raise InputError(f"`config` must be a CampaignConfig, got {type(config).__name__}")
    if executor is not None and not isinstance(executor, Executor):
        raise InputError(f"`executor` must be a concurrent.futures.Executor, got {type(executor).__name__}")
    report: Callable[[str], None] = (
        progress if callable(progress) else (_stderr_progress if progress else (lambda _m: None))
    )
    start = time.perf_counter()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with exclusive_lock(path, what="campaign CSV"):
        return _run_locked(config, path, executor, report, start)


def _run_locked(
    config: CampaignConfig,
    path: Path,
    executor: Executor | None,
    report: Callable[[str], None],
    start: float,
) -> CampaignResult:
    """`run_campaign` while it holds the CSV's lock."""
    done = _completed(path, config.fingerprint, _row_keys(config))
    sizes = {name: _robot(name).n for name in config.robots}
    specs = run_specs(config, sizes)
    todo = [s for s in specs if s.run_id not in done]
    skipped = len(specs) - len(todo)
    if not todo:
        report(f"{config.name}: all {len(specs)} runs already in {path}")
        return CampaignResult(path, len(specs), skipped, 0, 0, time.perf_counter() - start)
    if not path.exists() or path.stat().st_size == 0:
        atomic_write_text(path, _rows_text((), header=True), what="campaign CSV")

    own = executor is None
    pool = _default_pool() if executor is None else executor
    failures: list[tuple[str, str]] = []
    completed = rows_written = 0
    try:
        robots = sorted({s.robot for s in todo})
        groups = sorted({(s.robot, s.noise) for s in todo})
        report(
            f"{config.name}: {len(todo)} runs to do ({skipped} already in {path}); "
            f"preparing {len(robots)} robots, calibrating {len(groups)} groups"
        )
        prep = {r: pool.submit(prepare_robot, config, r) for r in robots}
        cal = {g: pool.submit(calibrate_baselines, config, *g) for g in groups}
        own_cal = {g: pool.submit(calibrate_jtfdi, config, *g) for g in groups}
        prepared = {r: f.result() for r, f in prep.items()}
        thresholds = {g: f.result() for g, f in cal.items()}
        calibrated = {g: f.result() for g, f in own_cal.items()}
        report(f"prepared and calibrated in {time.perf_counter() - start:.1f} s")
        for g, c in calibrated.items():
            lo, hi = c.calibration.rate_interval
            report(
                f"jtfdi calibrated {g[0]}/{g[1]}: {c.calibration.seen:.0f} s, {c.calibration.blocks} blocks, "
                f"{c.calibration.false_alarms_per_hour:g}/h asked, 90 % interval {lo:.2g}-{hi:.2g}/h, "
                f"min detectable {min(c.min_detectable):.3g}-{max(c.min_detectable):.3g} N m"
            )
        futures: dict[Future, RunSpec] = {}
        for s in todo:
            bounds, gains, md = prepared[s.robot]
            g = (s.robot, s.noise)
            job = (config, s, bounds, gains[s.noise], md[s.noise], thresholds[g], calibrated[g])
            futures[pool.submit(evaluate_run, *job)] = s
        completed, rows_written = _append_runs(path, futures, report, failures)
    finally:
        if own:
            pool.shutdown(wait=True, cancel_futures=True)
    return CampaignResult(
        path, len(specs), skipped, completed, rows_written, time.perf_counter() - start, tuple(failures)
    )


# ------------------------------------------------------------ classification campaign
#: Causes the classification campaign injects (`ClassificationConfig.causes`).
CAUSES = ("actuator", "contact", "sensor")
#: The incident kind `diagnose` should report for each cause (`none`: a fault-free run).
EXPECTED_KIND = {"actuator": "actuator", "contact": "contact", "sensor": "torque_sensor", "none": "none"}


@dataclass(frozen=True)
class ClassificationConfig:
    """A classification campaign: contact vs actuator fault vs torque-sensor fault (module docstring).

    Attributes:
        name: label in the CSV.
        robots: robot names (`jtfdi.load`, or `random_chain_n<N>_seed<S>` for `jtfdi.model.random_chain`).
        joints: joints of the causes per robot, 0-based (None: all), same length as `robots`.
        noise_levels: noise settings.
        causes: among `actuator`, `contact`, `sensor`.
        amplitude_x: multiple of each side's minimum detectable.
        replicates: runs per robot, noise level, joint and cause.
        fault_free_runs: runs without any cause per robot and noise level.
        duration: length of each run [s].
        dt: sample period [s].
        t_onset: onset of the cause [s].
        touch: duration of a push [s].
        alpha: velocity bound of the motion [rad/s].
        seed: base seed of the campaign.
    """

    name: str
    robots: tuple[str, ...]
    joints: tuple[tuple[int, ...] | None, ...]
    noise_levels: tuple[NoiseLevel, ...]
    causes: tuple[str, ...] = CAUSES
    amplitude_x: float = 2.0
    replicates: int = 1
    fault_free_runs: int = 5
    duration: float = 3.0
    dt: float = 1e-3
    t_onset: float = 1.0
    touch: float = 0.5
    alpha: float = 0.1
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.robots or len(self.joints) != len(self.robots):
            raise InputError(
                f"`robots` must name at least one robot and `joints` have one entry per robot, got "
                f"{len(self.robots)} robots and {len(self.joints)} entries"
            )
        bad = [c for c in self.causes if c not in CAUSES]
        if bad or not self.causes:
            raise InputError(f"`causes` must be among {', '.join(CAUSES)}; got {list(self.causes)}")
        if not self.noise_levels:
            raise InputError("`noise_levels` must hold at least one NoiseLevel")
        if not (math.isfinite(self.amplitude_x) and self.amplitude_x > 0):
            raise InputError(f"`amplitude_x` must be a positive multiple, got {self.amplitude_x!r}")
        if int(self.replicates) < 1:
            raise InputError(f"`replicates` must be >= 1, got {self.replicates!r}")
        if self.fault_free_runs < 0:
            raise InputError(f"`fault_free_runs` must be >= 0, got {self.fault_free_runs!r}")
        if not 0 < self.t_onset < self.t_onset + self.touch < self.duration:
            raise InputError(
                f"the push [t_onset, t_onset + touch] = [{self.t_onset}, {self.t_onset + self.touch}] "
                f"must lie inside (0, duration = {self.duration})"
            )

    @property
    def fingerprint(self) -> str:
        """12 hex digits identifying the configuration (a CSV holds one configuration only)."""
        text = json.dumps({"classification": asdict(self)}, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:12]


#: The random chain of the classification campaign (6 joints, `jtfdi.model.random_chain(6, seed=3)`).
RANDOM_CHAIN = "random_chain_n6_seed3"


def classification_preset(name: str) -> ClassificationConfig:
    """A named classification campaign: `small` (tests) or `benchmark` (`studies/classification.py`).

    Raises:
        InputError: unknown name.
    """
    if name == "small":
        return ClassificationConfig(
            name="classification-small",
            robots=("panda", RANDOM_CHAIN),
            joints=((1,), (2,)),
            noise_levels=(HIGH,),
            fault_free_runs=1,
        )
    if name == "benchmark":
        return ClassificationConfig(
            name="classification",
            robots=("panda", "ur5", RANDOM_CHAIN),
            joints=(None, None, None),
            noise_levels=(HIGH, HIGH_ENCODER),
            replicates=1,
            fault_free_runs=6,
        )
    raise InputError(f"unknown classification preset {name!r}; presets are small, benchmark")


def classification_specs(config: ClassificationConfig, sizes: dict[str, int]) -> list[RunSpec]:
    """All runs of a classification campaign, with causes first then fault-free, in a fixed order."""
    out = []
    for robot, joints in zip(config.robots, config.joints, strict=True):
        chosen = range(sizes[robot]) if joints is None else joints
        for nl in config.noise_levels:
            for cause in config.causes:
                for j in chosen:
                    if not 0 <= j < sizes[robot]:
                        raise InputError(f"joint {j} not in robot '{robot}' (0..{sizes[robot] - 1})")
                    for rep in range(config.replicates):
                        out.append(RunSpec(robot, nl.name, cause, int(j), config.amplitude_x, rep))
            for rep in range(config.fault_free_runs):
                out.append(RunSpec(robot, nl.name, "none", -1, 0.0, rep))
    return out


def _classification_run(
    config: ClassificationConfig, robot: Robot, nl: NoiseLevel, seed: int, **kwargs: Any
) -> Any:
    return simulate(
        robot,
        config.duration,
        config.dt,
        noise=nl.noise(),
        q0=_start_posture(robot, seed),
        seed=seed,
        alpha=config.alpha,
        **kwargs,
    )


def prepare_classification(config: ClassificationConfig, robot_name: str) -> dict[str, list[float]]:
    """Per noise level, the rotor side's minimum detectable steps (n,) [N m].

    Those of the detector `diagnose` designs for the log (`Detector` with the
    declared noise bound, encoder resolution and sample period).
    """
    robot = _robot(robot_name)
    out = {}
    for nl in config.noise_levels:
        det = Detector(
            robot,
            noise_bound=nl.detector_bound,
            dt=config.dt,
            alpha=config.alpha,
            torque_timing="after",
            q_resolution=0.0 if nl.encoder_counts is None else 2.0 * math.pi / nl.encoder_counts,
        )
        out[nl.name] = det.constants.min_detectable.tolist()
    return out


def _link_threshold(robot: Robot, plain: Any, t0: float, t1: float) -> float:
    """The largest guaranteed link threshold of `diagnose` on a run, over `[t0, t1]` [N m]."""
    d = diagnose(robot, plain, link=True)
    assert d.link is not None and d.link.bound is not None
    inside = (d.link.t >= t0) & (d.link.t <= t1) & d.link.ready
    return float(d.link.bound[inside].max())


def _push(
    config: ClassificationConfig,
    robot: Robot,
    nl: NoiseLevel,
    seed: int,
    plain: Any,
    joint: int,
    target: float,
) -> Any:
    """A push on the link `joint` moves, its largest `|tau_ext|` `target` [N m] along `plain`'s motion."""
    frames = [f for f in robot.model.frames if f.type == pin.FrameType.BODY and f.parentJoint > 0]
    link = next(f.name for f in frames if link_joint(robot, f.name) == joint)
    rng = np.random.default_rng([seed, 3])
    t0, t1 = config.t_onset, config.t_onset + config.touch
    model = Plant(robot).model
    for _ in range(50):  # a direction whose torque is not ~0 (a force through every axis)
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        point = tuple(rng.uniform(-0.05, 0.05, 3))
        unit = ExternalForce(link, (*direction, 0.0, 0.0, 0.0), t0, t1, point=point)
        tau = ContactForces(robot, model, [unit], plain.t).joint_torques(plain.q_true)
        peak = float(np.abs(tau).max())
        if peak > 1e-3:
            break
    scale = target / peak
    push = ExternalForce(link, (*(scale * direction), 0.0, 0.0, 0.0), t0, t1, point=point)
    return _classification_run(config, robot, nl, seed, contacts=[push])


def evaluate_classification(
    config: ClassificationConfig, spec: RunSpec, min_detectable: Sequence[float]
) -> list[dict[str, Any]]:
    """Simulate one run of the classification campaign, diagnose both sides: its CSV row."""
    robot = _robot(spec.robot)
    nl = _noise_level(config, spec.noise)
    seed = derived_seed(config.seed, f"classification|{spec.run_id}")
    j = spec.joint
    sign = 1.0 if np.random.default_rng([seed, 2]).random() < 0.5 else -1.0
    onset: float | None = config.t_onset
    if spec.kind == "actuator":
        floor = float(min_detectable[j])
        amplitude = spec.amplitude_x * floor
        log = _classification_run(
            config, robot, nl, seed, faults=[StepFault(j, sign * amplitude, config.t_onset)]
        )
    elif spec.kind == "sensor":
        plain = _classification_run(config, robot, nl, seed)
        floor = max(float(min_detectable[j]), _link_threshold(robot, plain, config.t_onset, config.duration))
        amplitude = spec.amplitude_x * floor
        fault = StepFault(j, sign * amplitude, config.t_onset, kind="sensor")
        log = _classification_run(config, robot, nl, seed, faults=[fault])
    elif spec.kind == "contact":
        plain = _classification_run(config, robot, nl, seed)
        floor = _link_threshold(robot, plain, config.t_onset, config.t_onset + config.touch)
        amplitude = spec.amplitude_x * floor
        log = _push(config, robot, nl, seed, plain, j, amplitude)
    else:
        floor, amplitude, onset = float(min(min_detectable)), 0.0, None
        log = _classification_run(config, robot, nl, seed)
    d = diagnose(robot, log, link=True)
    t = np.asarray(log.t)
    start = -math.inf if onset is None else onset
    early = [i for i in d.incidents if i.start < start]
    found = [i for i in d.incidents if i.start >= start]
    kinds = "+".join(sorted({i.kind for i in found})) or "none"
    first = min(found, key=lambda i: i.start) if found else None
    after = t >= start
    rotor = d.ratio[after]
    link = d.link_ratio[after]
    if spec.kind == "actuator":
        peak = float(rotor[:, j].max())
    elif spec.kind == "contact":
        peak = float(link.max())
    elif spec.kind == "sensor":
        peak = float(min(rotor[:, j].max(), link[:, j].max()))
    else:
        peak = float(max(rotor.max(), link.max()))
    detected = onset is not None and first is not None and not early
    return [
        {
            "config": config.fingerprint,
            "campaign": config.name,
            "run_id": spec.run_id,
            "seed": seed,
            "robot": spec.robot,
            "n": robot.n,
            "noise": nl.name,
            "torque_bound": nl.torque_bound,
            "motor_bound": nl.motor_bound,
            "encoder_counts": nl.encoder_counts,
            "kind": spec.kind,
            "faulty_joint": j if onset is not None else None,
            "amplitude_x": spec.amplitude_x,
            "amplitude": sign * amplitude if spec.kind in ("actuator", "sensor") else amplitude,
            "t_fault": onset,
            "duration": config.duration,
            "model_error": 0.0,
            "method": "jtfdi",
            "jtfdi_k": float(d.constants.k),
            "monitored_s": onset if onset is not None else float(t[-1] - t[0]),
            "false_alarms": len(early) if onset is not None else len(d.incidents),
            "alarm_t": None if first is None else first.start,
            "alarm_joint": None if first is None else first.joint,
            "detected": bool(detected),
            "delay_s": (first.start - config.t_onset) if detected and first is not None else None,
            "isolated_joint": first.joint if detected and first is not None else None,
            "isolation_correct": bool(detected and first is not None and first.joint == j),
            "min_detectable": floor,
            "peak_ratio": peak,
            "classified_kind": kinds,
            "amplitude_basis": None,
        }
    ]


def run_classification(
    config: ClassificationConfig,
    path: str | Path,
    executor: Executor | None = None,
    *,
    progress: bool | Callable[[str], None] = True,
) -> CampaignResult:
    """Run (or resume) a classification campaign and append its rows to a CSV (as `run_campaign`).

    Args:
        config: the campaign (`classification_preset("benchmark")`, ...).
        path: the CSV (created with its header if missing; runs already in it are skipped).
        executor: where runs execute (default: a local `ProcessPoolExecutor` with 2 workers).
        progress: print progress to stderr (True), stay silent (False), or call `progress(message)`.

    Returns:
        Counts of runs done and skipped.

    Raises:
        InputError: a CSV of another configuration or not a campaign CSV.
    """
    if not isinstance(config, ClassificationConfig):
        raise InputError(f"`config` must be a ClassificationConfig, got {type(config).__name__}")
    if executor is not None and not isinstance(executor, Executor):
        raise InputError(f"`executor` must be a concurrent.futures.Executor, got {type(executor).__name__}")
    report: Callable[[str], None] = (
        progress if callable(progress) else (_stderr_progress if progress else (lambda _m: None))
    )
    start = time.perf_counter()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with exclusive_lock(path, what="classification CSV"):
        return _classify_locked(config, path, executor, report, start)


def _classify_locked(
    config: ClassificationConfig,
    path: Path,
    executor: Executor | None,
    report: Callable[[str], None],
    start: float,
) -> CampaignResult:
    """`run_classification` while it holds the CSV's lock (the same rules as `_run_locked`)."""
    done = _completed(path, config.fingerprint, {(_format(0.0), "jtfdi")})
    sizes = {name: _robot(name).n for name in config.robots}
    specs = classification_specs(config, sizes)
    todo = [s for s in specs if s.run_id not in done]
    skipped = len(specs) - len(todo)
    if not todo:
        report(f"{config.name}: all {len(specs)} runs already in {path}")
        return CampaignResult(path, len(specs), skipped, 0, 0, time.perf_counter() - start)
    if not path.exists() or path.stat().st_size == 0:
        atomic_write_text(path, _rows_text((), header=True), what="classification CSV")
    own = executor is None
    pool = _default_pool() if executor is None else executor
    failures: list[tuple[str, str]] = []
    completed = rows_written = 0
    try:
        robots = sorted({s.robot for s in todo})
        report(f"{config.name}: {len(todo)} runs to do ({skipped} already in {path}); preparing {robots}")
        prepared = {
            r: f.result()
            for r, f in {r: pool.submit(prepare_classification, config, r) for r in robots}.items()
        }
        report(f"prepared in {time.perf_counter() - start:.1f} s")
        futures: dict[Future, RunSpec] = {}
        for s in todo:
            futures[pool.submit(evaluate_classification, config, s, prepared[s.robot][s.noise])] = s
        completed, rows_written = _append_runs(path, futures, report, failures)
    finally:
        if own:
            pool.shutdown(wait=True, cancel_futures=True)
    return CampaignResult(
        path, len(specs), skipped, completed, rows_written, time.perf_counter() - start, tuple(failures)
    )
