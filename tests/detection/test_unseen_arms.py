"""The detector on arms the rest of the suite does not use: random chains, PR2 and G1 arms."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import jtfdi

#: The settings the first test was written for: the paper's thresholds (eq. 40) with k = L = 10.
PAPER = {"k": 10.0, "L": 10.0, "thresholds": "paper"}


def _arm(name: str) -> jtfdi.Robot:
    erd = jtfdi.model.example_robot_data_dir()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        if name.startswith("chain"):
            n = int(name[5:])
            return jtfdi.model.random_chain(n, seed=n, rotor_inertia=3e-5)
        if name == "pr2_right":
            return jtfdi.from_urdf(
                erd / "pr2_description/urdf/pr2.urdf",
                tip="r_gripper_palm_link",
                lock={"torso_lift_joint": 0.1},
                rotor_inertia=3e-5,
                gear_ratio=100,
            )
        return jtfdi.from_urdf(
            erd / "g1_description/urdf/g1_29dof_rev_1_0.urdf",
            tip="left_wrist_yaw_link",
            rotor_inertia=3e-5,
            gear_ratio=50,
        )


@pytest.mark.parametrize(
    "name",
    [
        "chain3",
        "chain5",
        pytest.param("chain8", marks=pytest.mark.slow),
        pytest.param("pr2_right", marks=pytest.mark.slow),
        pytest.param("g1_left", marks=pytest.mark.slow),
    ],
)
def test_unseen_arm_isolates_and_raises_no_false_alarm(name: str) -> None:
    r = _arm(name)
    cn = 0.1 * float(np.max(r.J))
    c = jtfdi.Detector(r, **PAPER, noise_bound=cn, dt=1e-3).constants
    t0 = round(max(1.0, 4.0 / c.gamma), 1)
    v0 = np.full(r.n, 0.01 / np.sqrt(r.n))
    free = jtfdi.simulate(r, t0 + 1.2, 1e-3, noise=jtfdi.Noise(torque_bound=cn), v0=v0, seed=1)
    assert not jtfdi.diagnose(r, free, **PAPER, noise_bound=cn).events
    for joint in (0, r.n // 2, r.n - 1):
        amp = 2.0 * float(c.min_detectable[joint])
        log = jtfdi.simulate(
            r,
            t0 + 1.2,
            1e-3,
            faults=[jtfdi.StepFault(joint, amp, t0)],
            noise=jtfdi.Noise(torque_bound=cn),
            v0=v0,
            seed=2 + joint,
        )
        events = jtfdi.diagnose(r, log, **PAPER, noise_bound=cn).events
        assert events and events[0].joint == joint, (name, joint, events)


def _baxter() -> jtfdi.Robot:
    """Baxter's right arm with gear ratios 100 on four joints and 10 on three (issue 19)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        return jtfdi.from_urdf(
            jtfdi.model.example_robot_data_dir() / "baxter_description/urdf/baxter.urdf",
            base="right_arm_mount",
            tip="right_hand_link",
            rotor_inertia=5e-5,
            gear_ratio=[100] * 4 + [10] * 3,
        )


def _default_arm(name: str) -> jtfdi.Robot:
    if name == "baxter":
        return _baxter()
    if name.startswith("chain"):
        return _arm(name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        return jtfdi.load(name)


@pytest.mark.parametrize(
    "name",
    [
        "baxter",
        "chain4",
        "ur5",
        pytest.param("xarm7", marks=pytest.mark.slow),
        pytest.param("z1", marks=pytest.mark.slow),
    ],
)
def test_default_gains_answer_within_50_ms_at_twice_the_printed_minimum(name: str) -> None:
    """Issue 19: with the designed gains (no `k`), a small declared noise made the noise rule slow
    (Baxter: k = 1.1 1/s, a step of 2x the printed min_detectable found after 3.65 s). The default
    delay target (50 ms) bounds it: every such step is isolated on its joint within 50 ms of the
    onset, simulated, and the fault-free run raises nothing."""
    r = _default_arm(name)
    cn = 1e-3
    det = jtfdi.Detector(r, noise_bound=cn, dt=1e-3)
    assert det.design is not None and det.design.delay <= 0.05 + 1e-12
    free_design = jtfdi.design(r, 1e-3, noise_bound=cn, max_delay=None)
    if free_design.k < det.design.k:
        assert det.design.limit == "delay" and "the delay target raised k" in det.design.traded
    md = det.design.constants.min_detectable
    t0 = 1.0
    free = jtfdi.simulate(r, t0 + 0.5, 1e-3, noise=jtfdi.Noise(torque_bound=cn), seed=1)
    assert not jtfdi.diagnose(r, free, noise_bound=cn).events
    for joint in sorted({0, r.n // 2, r.n - 1}):
        log = jtfdi.simulate(
            r,
            t0 + 0.2,
            1e-3,
            faults=[jtfdi.StepFault(joint, 2.0 * float(md[joint]), t0)],
            noise=jtfdi.Noise(torque_bound=cn),
            seed=2 + joint,
        )
        events = jtfdi.diagnose(r, log, noise_bound=cn).events
        assert events and events[0].joint == joint, (name, joint, events)
        assert 0.0 <= events[0].t - t0 <= 0.05, (name, joint, events[0].t - t0)
