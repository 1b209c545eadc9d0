"""Any arm out of the box: no gains given, the log's noise declared; every joint isolated, no false alarm."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import jtfdi

KNOWN = ["wrist3", "panda", "ur3", "ur5", "ur10", "kinova", "xarm7", "z1", "so100", "talos_left_arm", "gen3"]
OTHERS = ["double_pendulum", "baxter", "baxter_mixed", "chain3_N1", "chain5_N1", "chain8_N1"]


def make(name: str) -> jtfdi.Robot:
    erd = jtfdi.model.example_robot_data_dir()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        if name in KNOWN:
            return jtfdi.load(name)
        if name == "double_pendulum":
            urdf = erd / "double_pendulum_description/urdf/double_pendulum.urdf"
            return jtfdi.from_urdf(urdf, rotor_inertia=1e-3, gear_ratio=1)
        if name.startswith("baxter"):
            ratio = [100] * 4 + [10] * 3 if name.endswith("mixed") else 100
            return jtfdi.from_urdf(
                erd / "baxter_description/urdf/baxter.urdf",
                base="right_arm_mount",
                tip="right_hand_link",
                rotor_inertia=5e-5,
                gear_ratio=ratio,
            )
        n = int(name[5])
        return jtfdi.model.random_chain(n, seed=n, rotor_inertia=np.linspace(5e-4, 2e-3, n), gear_ratio=1)


@pytest.mark.slow
@pytest.mark.parametrize("name", KNOWN + OTHERS)
def test_defaults_isolate_twice_min_detectable_on_every_joint(name: str) -> None:
    r = make(name)
    cn = 0.1 * float(np.max(r.J))
    noise = jtfdi.Noise(torque_bound=cn)
    v0 = np.full(r.n, 0.01 / np.sqrt(r.n))
    free = jtfdi.simulate(r, 2.0, 1e-3, noise=noise, v0=v0, seed=1)
    d_free = jtfdi.diagnose(r, free)
    assert d_free.design is not None, "the gains were designed"
    assert not d_free.events, f"false alarm on {name}: {d_free.events}"
    md = d_free.constants.min_detectable
    for joint in range(r.n):
        amp = 2.0 * float(md[joint]) * (-1) ** joint
        log = jtfdi.simulate(
            r, 2.0, 1e-3, faults=[jtfdi.StepFault(joint, amp, 1.0)], noise=noise, v0=v0, seed=2 + joint
        )
        d = jtfdi.diagnose(r, log)
        assert d.isolated_joint == joint, (
            f"{name}: fault on {joint} isolated to {d.isolated_joint}: {d.events}"
        )
        assert all(e.t >= 1.0 for e in d.events)
