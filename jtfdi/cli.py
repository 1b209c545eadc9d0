"""The `jtfdi` command line: one subcommand per task, one-line errors (exit 2).

The commands: info, design, simulate, diagnose, calibrate, monitor, view, convert, robot, reproduce.

Every command that reads a log takes `--format`, `--mapping` and `--topic`; every command
that builds a robot takes `--robot` (a URDF, a shipped robot or one named by `jtfdi robot
add`) and, for a URDF, `--tip`, `--base`, `--srdf`, `--rotor-inertia`, `--gear-ratio` and
`--lock`. The workspace bounds a command computes are kept in the user's cache
(`jtfdi.io.user_config`), so the next command on the same robot skips them.
"""

from __future__ import annotations

import argparse
import sys
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from ._checks import describe_bound
from .exceptions import InputError, JtfdiError, LogError
from .model.registry import known_robots, load
from .model.robot import Robot, from_urdf


class _UsageError(SystemExit):
    """A command line argparse refuses, already printed: exit status 2 (`main` returns it)."""


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (the README's promise), not usage plus error."""

    def error(self, message: str) -> NoReturn:
        """Print `jtfdi: error: MESSAGE (see ... --help)` on stderr and exit with 2."""
        print(f"jtfdi: error: {message} (see `{self.prog} --help`)", file=sys.stderr)
        raise _UsageError(2)


def _output_file(path: str, what: str, inputs: Sequence[str] = (), suffixes: Sequence[str] = ()) -> Path:
    """`path` as a file jtfdi can write, none of `inputs`, checked before the work that fills it."""
    from .io.files import check_output_path

    return check_output_path(path, [i for i in inputs if i is not None], what=what, suffixes=suffixes)


def _output_folder(path: str) -> Path:
    """`path` as a folder to write into (made if missing), checked before the work that fills it."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file, not a folder; give a folder name")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(f"cannot make the folder --out {out}: {err.strerror or err}") from err
    probe = out / ".jtfdi-write-test"
    try:
        probe.touch()
        probe.unlink()
    except OSError as err:
        raise InputError(f"cannot write into the folder --out {out}: {err.strerror or err}") from err
    return out


def _float_or_list(text: str) -> float | list[float]:
    parts = [p for p in text.replace(",", " ").split() if p]
    try:
        values = [float(p) for p in parts]
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected a number or a comma-separated list: {text!r}") from err
    return values[0] if len(values) == 1 else values


def _lock_item(text: str) -> tuple[str, float]:
    joint, sep, value = text.partition("=")
    try:
        if not sep or not joint.strip():
            raise ValueError
        return joint.strip(), float(value)
    except ValueError as err:
        raise argparse.ArgumentTypeError(
            f"expected JOINT=VALUE [rad], e.g. finger_joint=0.0: {text!r}"
        ) from err


def add_robot_options(parser: argparse.ArgumentParser, *, positional: bool = False) -> None:
    """Options that choose a robot, shared by every subcommand."""
    if positional:
        parser.add_argument(
            "robot", metavar="URDF|NAME", help="a URDF file, a known robot or one named by `jtfdi robot add`"
        )
    else:
        parser.add_argument(
            "--robot", default="wrist3", help="URDF file, known robot name or one named by `jtfdi robot add`"
        )
    add_urdf_options(parser)


def add_urdf_options(parser: argparse.ArgumentParser) -> None:
    """Options that build a robot from a URDF file (`URDF_OPTIONS`), shared by `--robot` and `robot add`."""
    parser.add_argument("--tip", help="tip link of the chain (URDF only)")
    parser.add_argument("--base", help="base link of the chain (URDF only)")
    parser.add_argument("--srdf", help="SRDF with <rotor_params> (URDF only)")
    parser.add_argument("--rotor-inertia", type=_float_or_list, help="rotor inertia Jr [kg m^2]")
    parser.add_argument("--gear-ratio", type=_float_or_list, help="gear ratio N [-]")
    parser.add_argument(
        "--lock",
        type=_lock_item,
        action="append",
        default=None,
        metavar="JOINT=VALUE",
        help="lock a joint of the URDF at VALUE [rad] (repeatable; URDF only): it leaves the chain",
    )


#: Options that apply to a robot built from a URDF file, by their `argparse` destination.
URDF_OPTIONS = ("tip", "base", "srdf", "rotor_inertia", "gear_ratio", "lock")


def _built(args: argparse.Namespace, robot: Robot) -> Robot:
    """`robot`, with its workspace bounds read from the user's cache (saved again by `main`)."""
    from .io.user_config import load_cached_bounds

    load_cached_bounds(robot)
    built = getattr(args, "built_robots", None)
    if built is None:
        built = []
        args.built_robots = built
    built.append(robot)
    return robot


def robot_from_args(args: argparse.Namespace) -> Robot:
    """The robot chosen by `add_robot_options` options: a URDF, a shipped robot or a named one.

    Its workspace bounds come from the user's cache when they were computed before
    (`jtfdi.io.user_config`).
    """
    from .io.user_config import load_user, user_robots

    ref = args.robot
    given = [a for a in URDF_OPTIONS if getattr(args, a, None) is not None]
    named = ref in known_robots() or ref in user_robots()
    if named and not Path(ref).is_file():
        if given:
            flags = ", ".join("--" + a.replace("_", "-") for a in given)
            raise JtfdiError(f"{flags} apply to a URDF file, not to the named robot '{ref}'")
        return _built(args, load(ref) if ref in known_robots() else load_user(ref))
    if not ref.endswith(".urdf") and not Path(ref).exists():
        return load(ref)  # raises with the list of known robots
    return _built(
        args,
        from_urdf(
            ref,
            tip=args.tip,
            base=args.base,
            srdf=args.srdf,
            rotor_inertia=args.rotor_inertia,
            gear_ratio=args.gear_ratio,
            lock=dict(args.lock) if getattr(args, "lock", None) else None,
        ),
    )


FAULT_KINDS = ("step", "ramp", "sine", "intermittent", "sensor")


def parse_fault(text: str) -> Any:
    """A fault from `JOINT:AMPLITUDE@TIME[:KIND]` (JOINT: name or 0-based index).

    KIND is `step` (default), `ramp` (AMPLITUDE is the rate [N m/s]), `sine`
    (1 Hz), `intermittent` (1 s period, half on) or `sensor` (a step bias of
    the torque sensor instead of the actuator).
    """
    from .simulation.faults import IntermittentFault, RampFault, SineFault, StepFault

    head, sep, tail = text.partition("@")
    joint_text, sep2, amp_text = head.rpartition(":")
    if not sep or not sep2 or not joint_text:
        raise JtfdiError(f"--fault {text!r}: expected JOINT:AMPLITUDE@TIME[:KIND], e.g. 3:2.0@1.0")
    time_text, _, kind = tail.partition(":")
    kind = kind or "step"
    if kind not in FAULT_KINDS:
        raise JtfdiError(f"--fault {text!r}: unknown kind {kind!r}; kinds are {', '.join(FAULT_KINDS)}")
    try:
        amplitude, t0 = float(amp_text), float(time_text)
    except ValueError as err:
        raise JtfdiError(f"--fault {text!r}: AMPLITUDE and TIME must be numbers") from err
    joint: int | str = int(joint_text) if joint_text.lstrip("-").isdigit() else joint_text
    if kind == "ramp":
        return RampFault(joint, amplitude, t0)
    if kind == "sine":
        return SineFault(joint, amplitude, 1.0, t0)
    if kind == "intermittent":
        return IntermittentFault(joint, amplitude, t0, 1.0, 0.5)
    if kind == "sensor":
        return StepFault(joint, amplitude, t0, kind="sensor")
    return StepFault(joint, amplitude, t0)


def add_detector_options(parser: argparse.ArgumentParser) -> None:
    """Observer and threshold options, shared by `diagnose` and `view`."""
    parser.add_argument(
        "--k", type=float, default=None, help="observer gain k [1/s] (default: designed, see `jtfdi design`)"
    )
    parser.add_argument("--L", type=float, default=None, help="observer gain L [1/s] (default: k)")
    parser.add_argument(
        "--alpha",
        type=float,
        default=None,
        help="velocity bound [rad/s] (default 0.1, or 1.1 x the log's largest speed if that is more)",
    )
    parser.add_argument(
        "--thresholds",
        choices=("cascade", "paper"),
        default="cascade",
        help="guaranteed thresholds: per joint (cascade, default) or the paper's eq. (40)",
    )
    parser.add_argument(
        "--torque-timing",
        choices=("after", "before"),
        default=None,
        help="tau_J of a sample read after (jtfdi's simulations) or before (a read-then-command "
        "loop) that sample's command; default: the log's, else after",
    )
    parser.add_argument(
        "--q-resolution",
        type=float,
        default=None,
        help="encoder resolution [rad] (default: the log's, else 0)",
    )
    parser.add_argument(
        "--noise-bound",
        type=_float_or_list,
        default=None,
        help="c_n [N m], one value or one per joint (comma-separated; default: the log's declared bound)",
    )
    parser.add_argument(
        "--sample-period",
        type=float,
        default=None,
        help="nominal sample period [s] (default: the log's median step)",
    )
    parser.add_argument(
        "--max-gap",
        type=float,
        default=None,
        help="longer steps are gaps: the observer restarts after them [s] (default 3 sample periods)",
    )
    parser.add_argument(
        "--max-delay",
        type=float,
        default=None,
        help="delay target of the designed gains [s]: k >= 1.68 / max-delay (not with --k)",
    )
    parser.add_argument(
        "--calibration", default=None, help="thresholds learned by `jtfdi calibrate` (a JSON file)"
    )


def add_run_options(parser: argparse.ArgumentParser) -> None:
    """Simulation options, shared by `simulate` and `view`."""
    parser.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="JOINT:AMPLITUDE@TIME[:KIND]",
        help=f"add a fault (repeatable); JOINT: a name or a 0-based index; KIND: {', '.join(FAULT_KINDS)}",
    )
    parser.add_argument(
        "--noise", type=float, default=0.0, help="bound c_n of the torque-sensor noise norm [N m] (default 0)"
    )
    parser.add_argument("--duration", type=float, default=5.0, help="run length [s] (default 5)")
    parser.add_argument("--dt", type=float, default=1e-3, help="sample period [s] (default 1e-3)")
    parser.add_argument("--seed", type=int, default=0, help="seed of noise and reference (default 0)")


def _simulate_from_args(robot: Robot, args: argparse.Namespace) -> Any:
    from .simulation.noise import Noise
    from .simulation.simulate import simulate

    faults = [parse_fault(f) for f in args.fault]
    with Progress(f"simulating {args.duration:g} s of {robot.name}", True) as bar:
        return simulate(
            robot,
            args.duration,
            args.dt,
            faults=faults,
            noise=Noise(torque_bound=args.noise),
            seed=args.seed,
            progress=bar,
        )


def _diagnose_from_args(robot: Robot, log: Any, args: argparse.Namespace) -> Any:
    from .detection.diagnose import diagnose

    options: dict[str, Any] = {"thresholds": args.thresholds}
    for name in (
        "alpha",
        "k",
        "L",
        "noise_bound",
        "q_resolution",
        "torque_timing",
        "sample_period",
        "max_gap",
        "max_delay",
    ):
        value = getattr(args, name)
        if value is not None:
            options[name] = value
    if getattr(args, "calibration", None):
        from .detection.calibration import Calibration

        if args.alpha is not None:
            raise JtfdiError("--alpha and --calibration: the calibration brings its own alpha")
        options["calibration"] = Calibration.load(args.calibration)
    elif args.alpha is None and (alpha := _log_alpha(log)) is not None:
        options["alpha"] = alpha
    link = True if getattr(args, "link", False) else None
    return diagnose(robot, log, link=link, **options)


def _log_alpha(log: Any) -> float | None:
    """The velocity bound a log needs when the default would not hold on it, printed; else None.

    `ALPHA_MARGIN` x the log's largest speed (`samples.peak_speed`), the rule
    `jtfdi.calibrate` applies, so that `diagnose` and a replayed `monitor` on a log
    faster than the default alpha test the same thresholds.
    """
    if getattr(log, "q", None) is None:
        return None
    from .detection.calibration import ALPHA_MARGIN, DEFAULT_ALPHA
    from .detection.masks import peak_speed

    speed, source = peak_speed(log)
    if ALPHA_MARGIN * speed <= DEFAULT_ALPHA:
        return None
    print(f"alpha = {ALPHA_MARGIN * speed:.3g} rad/s ({ALPHA_MARGIN:g} x the log's largest {source} speed)")
    return ALPHA_MARGIN * speed


def _print_events(d: Any, log: Any) -> None:
    if "rotor" not in d.sides:
        why = "the log has no motor torque (tau_m)"
        if log.tau_m is not None:
            why = "the first joint's torque channel is missing (every row of its observer needs it)"
        print(f"rotor side not run: {why}")
    else:
        _print_rotor(d)
    if d.link is not None:
        _print_link(d)


def _print_link(d: Any) -> None:
    """The link side's settings, its contacts and the classified incidents."""
    s = d.link_setup
    gains = ", ".join(f"{k:.4g}" for k in sorted(set(s.K)))
    if s.thresholds == "guaranteed":
        why = f"guaranteed thresholds (model error {s.model_error:g}, tau_J noise {s.tau_J_noise:g} N m)"
    else:
        why = f"{s.thresholds} thresholds"
    print(f"link side: K = {gains} 1/s, velocity {s.velocity}, {s.sampling} sampling, {why}")
    if not np.any(d.link.ready):
        span = float(d.t[-1] - d.t[0]) if len(d.t) else 0.0
        print(f"link side tested no sample: the log ({span:.3g} s) ends within its start-up (5/K)")
    elif not d.contacts:
        print("no contact detected")
    for c in d.contacts:
        where = f"joint {c.joint} ({c.joint_name})" if c.joint is not None else "no joint at its peak"
        state = "" if c.closed else ", still open at the end of the log"
        print(
            f"contact from t = {c.start:.4f} s to {c.end:.4f} s{state}: peak {c.strength:.3g} x threshold "
            f"at {c.peak_time:.4f} s, last significant {where}"
        )
    for inc in d.incidents:
        joint = "" if inc.joint is None else f" on joint {inc.joint} ({inc.joint_name})"
        print(f"incident: {inc.kind}{joint}, {inc.start:.4f}-{inc.end:.4f} s: {inc.evidence}")


def _print_rotor(d: Any) -> None:
    from .views.labels import joint_label, joint_labels

    c = d.constants
    gains = f"k = {c.k:.4g} 1/s, L = {', '.join(f'{x:.4g}' for x in np.unique(c.L))} 1/s"
    why = f"designed ({d.design.limit} limit; `jtfdi design` explains)" if d.design else "given"
    if d.calibration is not None:
        cal = d.calibration
        why = f"of the calibration, {cal.false_alarms_per_hour:g} false alarms/h"
        print(f"calibrated thresholds beside the {c.kind} ones, gains {gains} ({why})")
    else:
        bound = describe_bound(c.noise_bound, "N m")
        print(f"{c.kind} thresholds, gains {gains} ({why}); noise bound {bound}")
    if d.monitored is not None:
        off = [name for name, on in zip(d.joint_names, d.monitored, strict=True) if not on]
        print(f"not monitored (a torque channel is missing): {', '.join(off)}")
    for r in d.restarts:
        print(f"observer restarted at t = {r.t:.4f} s: {r.reason} ({r.detail})")
    if not d.events:
        print("no fault detected")
    for e in d.events:
        state = "settled" if e.settled else "not settled"
        revised = f", revises {joint_labels(e.supersedes, d.joint_names)}" if e.supersedes else ""
        certified = "" if d.calibration is None or e.certified else ", below the guaranteed threshold"
        print(
            f"fault on {joint_label(e.joint, e.joint_name)} at t = {e.t:.4f} s, "
            f"f ~ {e.amplitude:.4g} N m ({state}, bound +-{e.amplitude_bound:.3g}){revised}{certified}"
        )
    for ep in d.episodes:
        if ep.revised:
            first = joint_label(ep.first_joint, d.joint_names[ep.first_joint])
            print(
                f"isolated to {joint_label(ep.joint, ep.joint_name)}: {first} crossed first, "
                "but a fault never moves the residuals of the joints before it"
            )


class Progress:
    """A progress bar on stderr (a terminal only) for work that may take more than a second.

    Call the object with the fraction done; without calls it shows the label and "done".
    """

    def __init__(self, label: str, show: bool, width: int = 30) -> None:
        self.label, self.width = label, width
        self.show = show and sys.stderr.isatty()
        self.start = time.perf_counter()

    def __call__(self, fraction: float) -> None:
        """Draw the bar at `fraction` (0..1) done, once the work has lasted a second."""
        if not self.show or time.perf_counter() - self.start < 1.0:
            return
        filled = round(self.width * min(max(fraction, 0.0), 1.0))
        bar = "#" * filled + "-" * (self.width - filled)
        print(f"\r{self.label} [{bar}] {100 * fraction:3.0f}%", end="", file=sys.stderr, flush=True)

    def __enter__(self) -> Progress:
        if self.show:
            print(f"{self.label} ...", end="", file=sys.stderr, flush=True)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.show:
            print(
                f"\r{self.label}: done in {time.perf_counter() - self.start:.1f} s" + " " * self.width,
                file=sys.stderr,
                flush=True,
            )


def _fault_summary(robot: Robot, texts: Sequence[str]) -> str:
    """The faults of `--fault` options, each joint named as `joint k (name)`."""
    from .simulation.faults import resolve_joint
    from .views.labels import joint_label

    out = []
    for text in texts:
        fault = parse_fault(text)
        i = resolve_joint(robot, fault.joint)
        params = ", ".join(f"{k}={v:g}" for k, v in fault.parameters().items())
        out.append(f"{fault.kind} {type(fault).__name__} on {joint_label(i, robot.joint_names[i])}: {params}")
    return "; ".join(out) or "none"


def _cmd_simulate(args: argparse.Namespace) -> int:
    out = _output_file(args.out, "log file")  # before simulating: a bad path fails at once
    if out.suffix.lower() not in (".npz", ".csv"):
        raise LogError(f"log file must end in .npz or .csv, got {out.name!r}")
    robot = robot_from_args(args)
    log = _simulate_from_args(robot, args)
    path = log.save(args.out)
    print(f"wrote {path} ({len(log.t)} samples of {robot.name}, faults: {_fault_summary(robot, args.fault)})")
    return 0


#: The log format of a file by its suffix when `--format` is not given (a folder is a ROS 2 bag).
FORMAT_BY_SUFFIX = {".npz": "jtfdi", ".csv": "jtfdi", ".mcap": "rosbag", ".db3": "rosbag", ".bag": "rosbag"}


def add_log_options(parser: argparse.ArgumentParser) -> None:
    """Options that choose how a log is read, shared by `diagnose`, `view` and `convert`."""
    from .io.log import log_formats

    parser.add_argument(
        "--format",
        metavar="NAME",
        help=f"log format, one of {', '.join(log_formats())} (default by suffix: .npz and .csv "
        f"jtfdi, .mcap, .db3, .bag or a bag folder rosbag)",
    )
    parser.add_argument(
        "--mapping",
        metavar="FILE|NAME",
        help="mapping of a bag's topics to signals: a TOML file or a shipped name (franka_ros2, ros2_kortex)",
    )
    parser.add_argument(
        "--topic",
        action="append",
        default=[],
        metavar="SIGNAL=TOPIC[:FIELD]",
        help="read SIGNAL (q, tau_J, tau_m, qd, extra.NAME) from a topic's field (repeatable; "
        "overrides the mapping), e.g. tau_m=/motor_torques:data",
    )


def log_format(path: str | Path, given: str | None) -> str:
    """The format of a log: `given`, else by the file's suffix (`FORMAT_BY_SUFFIX`), a folder is a bag."""
    if given:
        return given
    path = Path(path)
    if path.is_dir():
        return "rosbag"
    fmt = FORMAT_BY_SUFFIX.get(path.suffix.lower())
    if fmt is None:
        from .io.log import log_formats

        raise JtfdiError(
            f"cannot tell the format of {path} from its suffix: pass --format NAME "
            f"({', '.join(log_formats())})"
        )
    return fmt


def parse_topics(texts: Sequence[str]) -> dict[str, str]:
    """`{signal: 'TOPIC[:FIELD]'}` from `--topic SIGNAL=TOPIC[:FIELD]` options."""
    out = {}
    for text in texts:
        signal, sep, source = text.partition("=")
        if not sep or not signal or not source:
            raise JtfdiError(f"--topic {text!r}: expected SIGNAL=TOPIC[:FIELD], e.g. tau_m=/motor:effort")
        out[signal.strip()] = source.strip()
    return out


def read_log(args: argparse.Namespace, robot: Robot | None) -> Any:
    """The log of `args.log` in `--format`, with `--mapping` and `--topic` for its reader.

    A ROS bag's reader gets the robot (`--robot`) to match the joints by name.
    """
    from .io.log import load_log

    fmt = log_format(args.log, args.format)
    options: dict[str, Any] = {}
    if args.mapping:
        options["mapping"] = args.mapping
    if args.topic:
        options["topics"] = parse_topics(args.topic)
    if options and fmt != "rosbag":
        raise JtfdiError(f"--mapping and --topic apply to ROS bags only, not to the {fmt} log {args.log}")
    if fmt == "jtfdi":
        return load_log(args.log)
    if robot is None or fmt != "rosbag":
        # A robot's own format (franka, kinova) knows its joints; only a bag matches them by name.
        return load_log(args.log, format=fmt, **options)
    return load_log(args.log, format=fmt, robot=robot, **options)


def _import_notes(log: Any) -> list[str]:
    """The notes of a log's import report (a bag's), empty for jtfdi's own logs."""
    report = log.metadata.get("import")
    return [str(n) for n in report.get("notes", ())] if isinstance(report, dict) else []


def _saved_run(args: argparse.Namespace) -> tuple[Any, Robot]:
    """The log of `args.log` (in `--format`) and its robot (`--robot` or the log's).

    A log without motor torque (`tau_m`) is read too: `diagnose` then runs the link side
    alone and says so.

    Raises:
        JtfdiError: no robot known.
    """
    robot = robot_from_args(args) if args.robot else None
    log = read_log(args, robot)
    if robot is None:
        args.robot = log.robot
        if not args.robot:
            raise JtfdiError(f"{args.log} names no robot: pass --robot NAME or --robot URDF")
        robot = robot_from_args(args)
    for note in _import_notes(log):  # what the import dropped, cut or sorted
        print(f"jtfdi: note: {note}", file=sys.stderr)
    return log, robot


def _saved_runs(args: argparse.Namespace, paths: Sequence[str]) -> tuple[list[Any], Robot]:
    """The logs of `paths` (each in `--format`, with `--mapping`, `--topic`) and their robot.

    Raises:
        JtfdiError: no robot known.
    """
    robot = robot_from_args(args) if args.robot else None
    logs = []
    for path in paths:
        args.log = path
        logs.append(read_log(args, robot))
        for note in _import_notes(logs[-1]):
            print(f"jtfdi: note: {Path(path).name}: {note}", file=sys.stderr)
    if robot is None:
        args.robot = logs[0].robot
        if not args.robot:
            raise JtfdiError(f"{paths[0]} names no robot: pass --robot NAME or --robot URDF")
        robot = robot_from_args(args)
    return logs, robot


def _cmd_convert(args: argparse.Namespace) -> int:
    out = Path(args.to)
    if out.suffix.lower() not in (".npz", ".csv"):
        raise JtfdiError(f"--to must end in .npz or .csv, got {out.name!r}")
    _output_file(args.to, "log file", [args.log])
    robot = robot_from_args(args) if args.robot else None
    log = read_log(args, robot)
    if robot is not None:  # --robot is a claim about the log: a log of another robot is refused
        from .io.log import check_joints

        check_joints(robot, log.joint_names, f"{args.log}")
    path = log.save(out)
    signals = ", ".join(["q", "tau_J", *(s for s in ("tau_m", "qd") if getattr(log, s) is not None)])
    print(
        f"wrote {path} ({len(log)} samples of {log.n} joints, dt {log.dt:.6g} s, {signals}"
        + (f", extra {', '.join(log.extra)}" if log.extra else "")
        + ")"
    )
    for note in _import_notes(log):
        print(f"note: {note}")
    return 0


def _cmd_diagnose(args: argparse.Namespace) -> int:
    from .views.plots import close

    out = _output_folder(args.out) if args.out else None
    if out is not None:
        _output_file(str(out / "diagnosis.png"), "diagnosis figure", [args.log])
    log, robot = _saved_run(args)
    d = _diagnose_from_args(robot, log, args)
    _print_events(d, log)
    if out is not None:
        close(d.plot(out / "diagnosis.png"))
        print(f"wrote {out / 'diagnosis.png'}")
    return 0


def _cmd_view(args: argparse.Namespace) -> int:
    from .views.viz import Viewer, replay_of, save_html

    if args.html:
        _output_file(args.html, "HTML page", [args.log], suffixes=(".html", ".htm"))
    if args.log is not None:
        if args.fault:
            raise JtfdiError("--fault applies when view simulates; a saved log already has its faults")
        log, robot = _saved_run(args)
    else:
        if args.format or args.mapping or args.topic:
            raise JtfdiError(
                "--format, --mapping and --topic apply to a saved log; view simulates without one"
            )
        args.robot = args.robot or "wrist3"
        robot = robot_from_args(args)
        log = _simulate_from_args(robot, args)
    if not args.html and not args.open:
        raise JtfdiError("view needs --html FILE (static page) or --open (live MeshCat server)")
    d = _diagnose_from_args(robot, log, args)
    _print_events(d, log)
    replay = replay_of(log, d, title=f"{robot.name}: {', '.join(log.fault_labels) or 'no fault'}")
    if args.html:
        path = save_html(robot, replay, args.html, speed=args.speed)
        print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB, plays offline; #t=1.5 opens at 1.5 s)")
    if args.open:
        with Viewer(robot, host=args.host) as viewer:
            viewer.play(replay, speed=args.speed)
            print(f"MeshCat at {viewer.url} (Ctrl-C to stop)", flush=True)
            try:
                if args.hold is None:
                    while True:
                        time.sleep(3600)
                else:
                    time.sleep(args.hold)
            except KeyboardInterrupt:
                pass
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from .evaluation.reproduce import reproduce, summary_table

    _output_folder(args.out)
    with Progress("reproducing the paper's example", True):
        rows = reproduce(args.out)
    print(summary_table(rows))
    print(f"wrote {args.out}/fig2.png, fig3.png, fig4.png, fig_fault_free.png, summary.md, summary.json")
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from .views.report import info_text

    robot = robot_from_args(args)
    if not args.no_bounds:
        # Seconds on a 7-joint arm, tens on a 50-joint chain: a bar once it lasts a second.
        with Progress(f"workspace bounds of {robot.name}", True) as bar:
            robot.bounds(progress=bar)
    print(info_text(robot, bounds=not args.no_bounds))
    if args.rate is not None:
        print()
        print(_design_from_args(robot, args).table(robot.joint_names))
    return 0


def _design_from_args(robot: Robot, args: argparse.Namespace) -> Any:
    from .detection.rotor.design import design

    if args.rate is None or not args.rate > 0:
        raise JtfdiError(f"--rate must be a positive sample rate [Hz], got {args.rate!r}")
    return design(
        robot,
        1.0 / args.rate,
        noise_bound=args.noise_bound,
        q_resolution=args.q_resolution,
        alpha=args.alpha,
        thresholds=args.thresholds,
        **({} if args.max_delay is None else {"max_delay": args.max_delay}),
    )


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from .detection.calibration import calibrate

    _output_file(args.out, "calibration file", args.logs, suffixes=(".json",))
    logs, robot = _saved_runs(args, args.logs)
    options: dict[str, Any] = {"false_alarms_per_hour": args.false_alarms_per_hour}
    if args.link_scale:
        options["link_scale"] = True
    for name in ("k", "L", "noise_bound", "torque_timing"):
        value = getattr(args, name)
        if value is not None:
            options[name] = value
    with Progress(f"calibrating {robot.name} on {len(logs)} log(s)", True):
        cal = calibrate(robot, logs, **options)
    path = cal.save(args.out)
    parts = " and ".join(p for p in ("rotor" if cal.rotor else "", "link" if cal.link else "") if p)
    print(f"wrote {path}: {parts} part{'s' if ' and ' in parts else ''}, alpha = {cal.alpha:.3g} rad/s")
    print(cal.statement())
    for note in cal.notes:
        print(f"note: {note}")
    if cal.rotor is not None:
        print(f"rotor side: k = {cal.rotor.k:.4g} 1/s, levels in units of sigma:")
        for i, name in enumerate(robot.joint_names):
            print(f"  {i:>2} {name:<22} level {cal.rotor.level[i]:.3g} sigma")
    if cal.link is not None:
        thr = ", ".join(f"{x:.3g}" for x in cal.link.threshold)
        at = " at rest (they follow the motion)" if cal.link.scale is not None else ""
        print(f"link side: K = {cal.link.K:g} 1/s, velocity {cal.link.velocity}, thresholds [{thr}] N m{at}")
    return 0


def _cmd_robot(args: argparse.Namespace) -> int:
    from .io.user_config import add_robot, home, remove_robot, user_robots

    if args.action == "add":
        if not args.urdf:
            raise JtfdiError("robot add needs NAME and a URDF file: jtfdi robot add NAME arm.urdf ...")
        robot = add_robot(
            args.name,
            args.urdf,
            tip=args.tip,
            base=args.base,
            srdf=args.srdf,
            rotor_inertia=args.rotor_inertia,
            gear_ratio=args.gear_ratio,
            lock=dict(args.lock) if args.lock else None,
            note=args.note or "",
            replace=args.replace,
        )
        print(
            f"named robot '{args.name}' ({robot.n} joints: {', '.join(robot.joint_names)}) in "
            f"{home() / 'robots' / (args.name + '.toml')}; use --robot {args.name}"
        )
        return 0
    if args.action == "remove":
        if not args.name:
            raise JtfdiError("robot remove needs the NAME of a robot named with `jtfdi robot add`")
        print(f"removed {remove_robot(args.name)}")
        return 0
    named = user_robots()
    print(f"robots named in {home() / 'robots'}: {', '.join(named) or 'none'}")
    for name, path in named.items():
        print(f"  {name:<20} {path}")
    print(f"shipped robots: {', '.join(sorted(known_robots()))}")
    return 0


def _cmd_monitor(args: argparse.Namespace) -> int:
    from .live import FrankaSource, LogSource, Monitor

    out = _output_folder(args.out) if args.out else None
    if args.source.startswith("franka://"):
        if not args.robot:
            raise JtfdiError("monitoring a Franka needs --robot (its URDF or name, e.g. panda)")
        try:
            import franky
        except ImportError as err:
            raise JtfdiError('monitoring a Franka needs franky: pip install "jtfdi[franka]"') from err
        robot = robot_from_args(args)
        if not args.target or len(args.target) != robot.n:
            raise JtfdiError(f"a Franka motion needs --target with {robot.n} joint angles [rad]")
        motion = franky.JointWaypointMotion([franky.JointWaypoint(list(args.target))])
        source: Any = FrankaSource(
            robot, args.source.removeprefix("franka://"), motion, relative_dynamics_factor=args.dynamics
        )
        dt = 1e-3
        sides = {"rotor": True, "link": True}
    else:
        args.log = args.source
        log, robot = _saved_run(args)
        if len(log.t) < 2:
            raise JtfdiError(f"log `t` must be (T,) with T >= 2 to replay, got {len(log.t)} sample(s)")
        source = LogSource(log, speed=None if args.speed == 0 else args.speed)
        dt = float(np.median(np.diff(log.t)))
        # A side runs on what the log has: no rotor side (and no warning about its noise
        # bound) on a log without tau_m, no link side without tau_J.
        sides = {"rotor": log.tau_m is not None, "link": log.tau_J is not None}
    detector_options: dict[str, Any] = {}
    calibration = None
    if args.calibration:
        from .detection.calibration import Calibration

        calibration = Calibration.load(args.calibration)
        sides = {
            "rotor": sides["rotor"] and calibration.rotor is not None,
            "link": sides["link"] and calibration.link is not None,
        }
    elif not args.source.startswith("franka://") and (alpha := _log_alpha(log)) is not None:
        detector_options["alpha"] = alpha  # as `jtfdi diagnose` takes it on the same log
    if not any(sides.values()):
        raise JtfdiError(
            "nothing to monitor: the log needs tau_m (rotor side) or tau_J (link side)"
            + (", and the calibration a part for it" if calibration is not None else "")
        )

    def react(alarm: Any) -> None:
        print(f"ALARM {alarm}", flush=True)
        if alarm.kind in args.stop_on:
            source.stop()

    monitor = Monitor(
        robot,
        dt=dt,  # checked against a calibration's period
        calibration=calibration,
        noise_bound=args.noise_bound,
        on_alarm=react,
        detector_options=detector_options,
        rotor=sides["rotor"],
        link=sides["link"],
        record=args.record,
        save_dir=out,
        missing=getattr(source, "missing_channels", None) or None,
    )
    gone = {k: v for k, v in monitor.missing.items() if v}
    if gone:
        print(
            "missing torque channels, not tested (the rotor side needs the first joint's): "
            + "; ".join(f"{k}: {', '.join(v)}" for k, v in gone.items())
        )
    if monitor.detector is None and (monitor.link is None or len(monitor.missing["tau_J"]) == robot.n):
        raise JtfdiError(
            "nothing to monitor: the rotor side cannot run without the first joint's torque channel, "
            "and the link side is off (no torque sensor reads, or the calibration has no link part)"
        )
    report = monitor.run(source)
    costs = report.costs * 1e6
    print(
        f"{report.samples} samples, {len(report.alarms)} alarms, {len(report.contacts)} contacts, "
        f"{len(report.events)} rotor events; per sample {np.median(costs):.0f} us median, "
        f"{np.percentile(costs, 99):.0f} us p99; {len(report.gaps)} gaps in the source"
    )
    for path in report.saved:
        print(f"wrote {path}")
    return 0


def _cmd_design(args: argparse.Namespace) -> int:
    robot = robot_from_args(args)
    print(_design_from_args(robot, args).table(robot.joint_names))
    return 0


def _add_design_options(p: argparse.ArgumentParser, *, required: bool) -> None:
    p.add_argument("--rate", type=float, required=required, default=None, help="sample rate [Hz]")
    p.add_argument(
        "--noise-bound", type=_float_or_list, default=0.0, help="c_n [N m], one or per joint (default 0)"
    )
    p.add_argument("--q-resolution", type=float, default=0.0, help="encoder resolution [rad] (default 0)")
    p.add_argument("--alpha", type=float, default=0.1, help="velocity bound [rad/s] (default 0.1)")
    p.add_argument(
        "--thresholds", choices=("cascade", "paper"), default="cascade", help="guaranteed thresholds"
    )
    p.add_argument("--max-delay", type=float, default=None, help="delay target [s]: k >= 1.68 / max-delay")


def _add_info_command(sub: Any) -> None:
    """The `jtfdi info` subcommand."""
    p = sub.add_parser(
        "info",
        help="print a robot's chain, axes, rotor data, T(q) pattern and bounds",
        description="Print a robot's chain, joint axes at q = 0, rotor data, the pattern "
        "of T(q) and the workspace bounds of ERRATA section 4.",
        epilog="example: jtfdi info wrist3\n         jtfdi info my_arm.urdf --tip tool0 "
        "--rotor-inertia 5e-5 --gear-ratio 100",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_robot_options(p, positional=True)
    p.add_argument("--no-bounds", action="store_true", help="skip the workspace bounds")
    _add_design_options(p, required=False)
    p.set_defaults(func=_cmd_info)


def _add_design_command(sub: Any) -> None:
    """The `jtfdi design` subcommand."""
    p = sub.add_parser(
        "design",
        help="design the observer gains for a robot and a sample rate, and print the thresholds",
        description="Design the observer gains k, L for a robot, a sample rate and a noise bound "
        "(the rule of jtfdi.design), and print per joint the settled threshold and the minimum "
        "detectable step fault.",
        epilog="example: jtfdi design panda --rate 1000 --noise-bound 0.05",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_robot_options(p, positional=True)
    _add_design_options(p, required=True)
    p.set_defaults(func=_cmd_design)


def _add_simulate_command(sub: Any) -> None:
    """The `jtfdi simulate` subcommand."""
    p = sub.add_parser(
        "simulate",
        help="simulate a robot with exact rotor dynamics, faults and noise; save the log",
        description="Simulate a robot under motion control with faults and noise, and save the log "
        "(NPZ or CSV, by the suffix of --out).",
        epilog="example: jtfdi simulate --robot panda --fault 3:2.0@1.0 --noise 0.05 --duration 3 "
        "--out panda.npz",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_robot_options(p)
    add_run_options(p)
    p.add_argument("--out", default="run.npz", help="log file, .npz or .csv (default run.npz)")
    p.set_defaults(func=_cmd_simulate)


def _add_diagnose_command(sub: Any) -> None:
    """The `jtfdi diagnose` subcommand."""
    p = sub.add_parser(
        "diagnose",
        help="run the detector over a saved log and print the events, contacts and their kinds",
        description="Run the observer, thresholds and signatures over a saved log (NPZ or CSV), "
        "a ROS bag (--mapping, --topic) or a robot's own log (--format); with --link, or on a log "
        "without motor torque, the link-side residual too, and classify what was found: actuator "
        "fault, contact or torque-sensor fault.",
        epilog="example: jtfdi diagnose panda.npz --noise-bound 0.05 --out diagnosis/\n"
        "         jtfdi diagnose run.mcap --robot panda --mapping franka.toml --topic tau_m=/cmd:data\n"
        "         jtfdi diagnose c3.csv.gz --robot panda --format franka --link",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("log", help="log file (.npz, .csv), ROS bag (.mcap, .db3, .bag or folder), or --format's")
    add_robot_options(p)
    p.set_defaults(robot=None)
    add_log_options(p)
    add_detector_options(p)
    p.add_argument(
        "--link",
        action="store_true",
        help="run the link-side residual beside the rotor side and classify (always on without tau_m)",
    )
    p.add_argument("--out", help="folder for the diagnosis figure")
    p.set_defaults(func=_cmd_diagnose)


def _add_monitor_command(sub: Any) -> None:
    """The `jtfdi monitor` subcommand."""
    p = sub.add_parser(
        "monitor",
        help="monitor a running robot (a Franka, or a log or bag replayed) and print alarms as they happen",
        description="Run both sides sample by sample on a live source, print each alarm when it is raised "
        "(contact, actuator or torque-sensor fault), and write the flight recorder's log of each to --out. "
        "The source is a log or bag replayed at --speed times real time, or franka://HOST (a Franka "
        "through franky, `pip install jtfdi[franka]`, running a joint motion to --target).",
        epilog="example: jtfdi monitor c3.csv.gz --robot panda --format franka --out alarms/\n"
        "         jtfdi monitor franka://ROBOT_IP --robot panda --target 0,-0.5,0,-2,0,1.6,0.8",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("source", help="a log (.npz, .csv), a ROS bag, or franka://HOST")
    add_robot_options(p)
    p.set_defaults(robot=None)
    add_log_options(p)
    p.add_argument(
        "--speed", type=float, default=1.0, help="replay speed, 0: as fast as possible (default 1)"
    )
    p.add_argument("--calibration", help="a rotor-side calibration file (jtfdi calibrate)")
    p.add_argument(
        "--noise-bound", type=_float_or_list, default=None, help="c_n [N m] (default: 0 with a warning)"
    )
    p.add_argument("--record", type=float, default=5.0, help="seconds the flight recorder keeps (default 5)")
    p.add_argument("--out", help="folder for the flight recorder's logs (.npz)")
    p.add_argument(
        "--stop-on",
        type=lambda text: tuple(text.split(",")),
        default=("contact", "actuator", "torque_sensor"),
        help="alarm kinds that stop the source (comma-separated; default all)",
    )
    p.add_argument("--target", type=_float_or_list, help="franka://: the motion's joint target [rad]")
    p.add_argument("--dynamics", type=float, default=0.1, help="franka://: relative dynamics factor (0.1)")
    p.set_defaults(func=_cmd_monitor)


def _add_calibrate_command(sub: Any) -> None:
    """The `jtfdi calibrate` subcommand."""
    p = sub.add_parser(
        "calibrate",
        help="learn thresholds from fault-free logs for a false-alarm rate; save them as JSON",
        description="Learn per-joint thresholds from fault-free logs of the robot (NPZ or CSV) "
        "for a requested rate of false alarms, and save them for `diagnose --calibration`.",
        epilog="example: jtfdi calibrate free1.npz free2.npz --robot panda --out cal.json\n"
        "         jtfdi calibrate opti_traj_testing1.csv.gz RunTrajectory1.csv.gz --format kinova "
        "--robot gen3 --out cal.json",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("logs", nargs="+", help="fault-free logs (.npz, .csv, a ROS bag, or --format's)")
    add_robot_options(p)
    add_log_options(p)
    p.set_defaults(robot=None)
    p.add_argument("--out", required=True, help="calibration file to write (.json)")
    p.add_argument(
        "--false-alarms-per-hour", type=float, default=1.0, help="requested rate [1/h] (default 1)"
    )
    p.add_argument("--k", type=float, default=None, help="observer gain k [1/s] (default: designed)")
    p.add_argument("--L", type=float, default=None, help="observer gain L [1/s] (default: k)")
    p.add_argument(
        "--noise-bound", type=_float_or_list, default=None, help="c_n [N m], one or per joint (default: logs)"
    )
    p.add_argument("--torque-timing", choices=("after", "before"), default=None, help="see diagnose")
    p.add_argument(
        "--link-scale",
        action="store_true",
        help="link thresholds that follow the motion (for long logs, e.g. an iiwa; docs/calibration.md)",
    )
    p.set_defaults(func=_cmd_calibrate)


def _add_view_command(sub: Any) -> None:
    """The `jtfdi view` subcommand."""
    p = sub.add_parser(
        "view",
        help="show a run in MeshCat: the arm replays, the faulty link turns red",
        description="Simulate and diagnose a robot with faults (or replay a saved log and its "
        "diagnosis) and show it in MeshCat: a self-contained HTML file (--html) or a live server (--open).",
        epilog="example: jtfdi view --robot panda --fault 3:2.0@1.0 --duration 2 --html out.html\n"
        "         jtfdi view run.npz --open",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("log", nargs="?", help="saved log or ROS bag to replay (default: simulate)")
    add_robot_options(p)
    p.set_defaults(robot=None)
    add_log_options(p)
    add_run_options(p)
    add_detector_options(p)
    p.add_argument("--html", help="write a self-contained HTML page with the animation")
    p.add_argument("--open", action="store_true", help="start a MeshCat server and print its URL")
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="interface the --open server listens on (default 127.0.0.1: this machine only)",
    )
    p.add_argument("--speed", type=float, default=1.0, help="replay speed, x real time (default 1)")
    p.add_argument("--hold", type=float, default=None, help=argparse.SUPPRESS)
    p.set_defaults(func=_cmd_view)


def _add_convert_command(sub: Any) -> None:
    """The `jtfdi convert` subcommand."""
    p = sub.add_parser(
        "convert",
        help="read a log of any format (a ROS bag, ...) and save it as jtfdi's NPZ or CSV",
        description="Read a log of any supported format (jtfdi.io.log_formats(): a ROS 2 or ROS 1 bag "
        "with --mapping and --topic, ...) and save it as jtfdi's log (NPZ or CSV, by the suffix of --to). "
        "Notes on what the import dropped, cut or sorted are printed.",
        epilog="example: jtfdi convert run.mcap --to run.npz\n"
        "         jtfdi convert run.mcap --to run.csv --robot panda --mapping franka_ros2",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("log", help="the log: a ROS bag (.mcap, .db3, .bag or folder), .npz, .csv, or --format's")
    p.add_argument("--to", required=True, metavar="OUT.npz|OUT.csv", help="jtfdi log file to write")
    add_log_options(p)
    add_robot_options(p)
    p.set_defaults(robot=None, func=_cmd_convert)


def _add_robot_command(sub: Any) -> None:
    """The `jtfdi robot` subcommand."""
    p = sub.add_parser(
        "robot",
        help="name a robot given by a URDF and rotor options once, then use --robot NAME",
        description="Name a robot given by a URDF and its options (tip, rotor data, locked joints) "
        "so that every command can take --robot NAME; list or remove the named robots. They are "
        "stored as small TOML files in $JTFDI_HOME/robots (default: the platform's config folder, "
        "e.g. ~/.config/jtfdi).",
        epilog="example: jtfdi robot add myarm arm.urdf --tip tool0 --rotor-inertia 5e-5 --gear-ratio 100\n"
        "         jtfdi diagnose run.npz --robot myarm\n"
        "         jtfdi robot list",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("action", choices=("add", "list", "remove"), help="what to do")
    p.add_argument("name", nargs="?", help="the robot's name (add, remove)")
    p.add_argument("urdf", nargs="?", help="URDF file (add)")
    add_urdf_options(p)
    p.add_argument("--note", help="where the rotor data come from (stored with the robot)")
    p.add_argument("--replace", action="store_true", help="overwrite a robot of that name")
    p.set_defaults(func=_cmd_robot)


def _add_reproduce_command(sub: Any) -> None:
    """The `jtfdi reproduce` subcommand."""
    p = sub.add_parser(
        "reproduce",
        help="the paper's example: wrist, three step faults and a fault-free run",
        description="Reproduce the paper's section 5 on robots/wrist3.urdf: figures fig2-4.png, "
        "summary.md and summary.json in --out.",
        epilog="example: jtfdi reproduce --out jtfdi-out",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", default="jtfdi-out", help="output folder (default jtfdi-out)")
    p.set_defaults(func=_cmd_reproduce)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of `jtfdi`."""
    parser = _Parser(
        prog="jtfdi",
        description="Fault detection and isolation for manipulators with joint torque sensors.",
    )
    parser.add_argument("--verbose", action="store_true", help="show tracebacks of errors")
    sub = parser.add_subparsers(dest="command", required=True)

    for add in (
        _add_info_command,
        _add_design_command,
        _add_simulate_command,
        _add_diagnose_command,
        _add_monitor_command,
        _add_calibrate_command,
        _add_view_command,
        _add_convert_command,
        _add_robot_command,
        _add_reproduce_command,
    ):
        add(sub)
    return parser


def _save_bounds(args: argparse.Namespace) -> None:
    """Keep the workspace bounds the command computed, for the next command on the same robot."""
    from .io.user_config import save_cached_bounds

    for robot in getattr(args, "built_robots", ()):
        save_cached_bounds(robot)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the `jtfdi` command line.

    Args:
        argv: arguments without the program name (default: `sys.argv[1:]`).

    Returns:
        Exit code: 0 on success, 2 on a user error (one line on stderr).
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except _UsageError:
        return 2
    try:
        try:
            return int(args.func(args))
        finally:
            _save_bounds(args)
    except JtfdiError as err:
        if args.verbose:
            traceback.print_exc()
        message = str(err).splitlines()[0] if str(err) else type(err).__name__
        print(f"jtfdi: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
