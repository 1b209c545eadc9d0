"""A Panda with a step fault on joint 4: simulate with exact rotor dynamics, detect, isolate, estimate.

The fault's amplitude is twice the smallest step the thresholds guarantee to
detect; the detector names the joint and estimates the amplitude from the
settled residual (f ~ J k L q_tilde, ERRATA section 5).

Run:  python examples/panda_joint4_fault.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jtfdi


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="jtfdi-out", help="output folder")
    parser.add_argument("--quick", action="store_true", help="shorter run")
    args = parser.parse_args(argv)

    panda = jtfdi.load("panda")
    noise = 0.05  # torque-sensor noise bound c_n [N m]
    detector = jtfdi.Detector(panda, k=10, L=10, alpha=0.1, noise_bound=noise, dt=1e-3)
    c = detector.constants
    joint = 3  # 0-based: panda_joint4
    amplitude = 2.0 * float(c.min_detectable[joint])
    print(
        f"settled threshold {c.settled[joint]:.3g} rad, smallest detectable step "
        f"{c.min_detectable[joint]:.3g} N m"
    )

    duration = 2.5 if args.quick else 4.0
    log = jtfdi.simulate(
        panda,
        duration,
        1e-3,
        faults=[jtfdi.StepFault("panda_joint4", amplitude, 1.0)],
        noise=jtfdi.Noise(torque_bound=noise),
        seed=1,
    )
    d = jtfdi.diagnose(panda, log, k=10, L=10, alpha=0.1, noise_bound=noise)
    for e in d.events:
        print(
            f"fault on joint {e.joint} ({e.joint_name}) at t = {e.t:.3f} s: f ~ {e.amplitude:.3f} N m "
            f"(true {amplitude:.3f}, error bound {e.amplitude_bound:.3f})"
        )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    d.plot(out / "panda_joint4.png", fault_time=1.0)
    log.save(out / "panda_joint4.npz")
    print(f"wrote {out / 'panda_joint4.png'} and {out / 'panda_joint4.npz'}")


if __name__ == "__main__":
    main()
