"""The `jtfdi` command line: `info`, and the subcommands later issues add."""

from __future__ import annotations

import argparse
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path

from .exceptions import JtfdiError
from .registry import known_robots, load
from .robot import Robot, from_urdf


def _float_or_list(text: str) -> float | list[float]:
    parts = [p for p in text.replace(",", " ").split() if p]
    try:
        values = [float(p) for p in parts]
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected a number or a comma-separated list: {text!r}") from err
    return values[0] if len(values) == 1 else values


def add_robot_options(parser: argparse.ArgumentParser, *, positional: bool = False) -> None:
    """Options that choose a robot, shared by every subcommand."""
    if positional:
        parser.add_argument("robot", metavar="URDF|NAME", help="a URDF file or a known robot name")
    else:
        parser.add_argument("--robot", default="wrist3", help="URDF file or known robot name")
    parser.add_argument("--tip", help="tip link of the chain (URDF only)")
    parser.add_argument("--base", help="base link of the chain (URDF only)")
    parser.add_argument("--srdf", help="SRDF with <rotor_params> (URDF only)")
    parser.add_argument("--rotor-inertia", type=_float_or_list, help="rotor inertia Jr [kg m^2]")
    parser.add_argument("--gear-ratio", type=_float_or_list, help="gear ratio N [-]")


def robot_from_args(args: argparse.Namespace) -> Robot:
    """The robot chosen by `add_robot_options` options."""
    ref = args.robot
    if ref in known_robots() and not Path(ref).is_file():
        if any(
            getattr(args, a, None) is not None for a in ("tip", "base", "srdf", "rotor_inertia", "gear_ratio")
        ):
            raise JtfdiError(
                f"--tip, --base, --srdf, --rotor-inertia and --gear-ratio apply to a URDF file, "
                f"not to the known robot '{ref}'"
            )
        return load(ref)
    if not ref.endswith(".urdf") and not Path(ref).exists():
        return load(ref)  # raises with the list of known robots
    return from_urdf(
        ref,
        tip=args.tip,
        base=args.base,
        srdf=args.srdf,
        rotor_inertia=args.rotor_inertia,
        gear_ratio=args.gear_ratio,
    )


def _cmd_info(args: argparse.Namespace) -> int:
    from .report import info_text

    robot = robot_from_args(args)
    print(info_text(robot, bounds=not args.no_bounds))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of `jtfdi`."""
    parser = argparse.ArgumentParser(
        prog="jtfdi",
        description="Fault detection and isolation for manipulators with joint torque sensors.",
    )
    parser.add_argument("--verbose", action="store_true", help="show tracebacks of errors")
    sub = parser.add_subparsers(dest="command", required=True)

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
    p.set_defaults(func=_cmd_info)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the `jtfdi` command line.

    Args:
        argv: arguments without the program name (default: `sys.argv[1:]`).

    Returns:
        Exit code: 0 on success, 2 on a user error (one line on stderr).
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except JtfdiError as err:
        if args.verbose:
            traceback.print_exc()
        message = str(err).splitlines()[0] if str(err) else type(err).__name__
        print(f"jtfdi: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
