"""A UR5 in MeshCat: a fault on the elbow, the elbow's link turns red when its signature fires.

Writes a self-contained HTML page (plays offline in any browser; append
`#t=2.5` to the URL to open it paused at 2.5 s). With `--open` it also starts
a live MeshCat server and prints its URL.

Run:  python examples/ur5_meshcat.py [--quick] [--out DIR] [--open]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jtfdi
from jtfdi.views import replay_of


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="jtfdi-out", help="output folder")
    parser.add_argument("--quick", action="store_true", help="shorter run")
    parser.add_argument("--open", action="store_true", help="also start a live MeshCat server")
    args = parser.parse_args(argv)

    ur5 = jtfdi.load("ur5")
    noise = 0.05
    c = jtfdi.Detector(ur5, noise_bound=noise, dt=1e-3).constants
    amplitude = 3.0 * float(c.min_detectable[2])
    log = jtfdi.simulate(
        ur5,
        2.5 if args.quick else 4.0,
        1e-3,
        faults=[jtfdi.StepFault("elbow_joint", amplitude, 1.0)],
        noise=jtfdi.Noise(torque_bound=noise),
        seed=2,
    )
    d = jtfdi.diagnose(ur5, log, noise_bound=noise)
    for e in d.events:
        print(f"fault on {e.joint_name} at t = {e.t:.3f} s, f ~ {e.amplitude:.3f} N m (true {amplitude:.3f})")
    replay = replay_of(log, d, title=f"UR5, step fault of {amplitude:.2f} N m on the elbow at t = 1 s")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    page = jtfdi.views.save_html(ur5, replay, out / "ur5.html")
    print(f"wrote {page}")
    if args.open:
        with jtfdi.views.Viewer(ur5) as viewer:
            viewer.play(replay)
            print(f"MeshCat at {viewer.url}; Ctrl-C to stop")
            try:
                while True:
                    time.sleep(3600)
            except KeyboardInterrupt:
                pass


if __name__ == "__main__":
    main()
