"""Bring your own URDF: rotor data from arguments or an SRDF, then the detector on your arm.

With no argument, a random 5-joint arm is generated as the "user's" URDF.
Rotor inertias and gear ratios may be scalars, lists or {joint: value}
mappings, or come from an SRDF's <rotor_params> (mass = rotor inertia) or the
URDF's <transmission> reductions; `robot.rotor` records where each came from.

Run:  python examples/bring_your_own_urdf.py [my_arm.urdf --tip TOOL] [--quick]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import jtfdi
from jtfdi.views import info_text


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("urdf", nargs="?", help="your URDF (default: a generated 5-joint arm)")
    parser.add_argument("--tip", help="tip link of the chain")
    parser.add_argument("--rotor-inertia", type=float, default=4e-5, help="Jr of every rotor [kg m^2]")
    parser.add_argument("--gear-ratio", type=float, default=100.0, help="N of every joint")
    parser.add_argument("--quick", action="store_true", help="shorter run")
    args = parser.parse_args(argv)

    if args.urdf is None:
        folder = Path(tempfile.mkdtemp(prefix="jtfdi-byo-"))
        path = folder / "my_arm.urdf"
        jtfdi.model.random_chain_urdf(5, seed=3, path=path)
        # An SRDF with <rotor_params> for two joints; the arguments give the rest.
        srdf = folder / "my_arm.srdf"
        srdf.write_text(
            '<robot name="my_arm"><rotor_params>'
            '<joint name="joint1" mass="8e-5" gear_ratio="120"/>'
            '<joint name="joint2" mass="8e-5" gear_ratio="-120"/>'
            "</rotor_params></robot>"
        )
        robot = jtfdi.from_urdf(
            path,
            srdf=srdf,
            rotor_inertia={f"joint{i}": args.rotor_inertia for i in (3, 4, 5)},
            gear_ratio={f"joint{i}": args.gear_ratio for i in (3, 4, 5)},
        )
    else:
        robot = jtfdi.from_urdf(
            args.urdf, tip=args.tip, rotor_inertia=args.rotor_inertia, gear_ratio=args.gear_ratio
        )
    print(info_text(robot))

    noise = 0.05 * float(robot.J.max())
    constants = jtfdi.Detector(robot, noise_bound=noise, dt=1e-3).constants
    f = 3.0 * float(constants.min_detectable[robot.n - 1])
    log = jtfdi.simulate(
        robot,
        2.0 if args.quick else 4.0,
        1e-3,
        faults=[jtfdi.StepFault(robot.n - 1, f, 1.0)],
        noise=jtfdi.Noise(torque_bound=noise),
    )
    d = jtfdi.diagnose(robot, log, noise_bound=noise)
    events = [(e.joint_name, round(e.t, 3)) for e in d.events]
    print(f"step fault of {f:.4g} N m on the last joint at t = 1 s: events {events}")


if __name__ == "__main__":
    main()
