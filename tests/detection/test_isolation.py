"""Isolation is never wrong: the lowest joint that fires in an episode wins (eqs. 23-27)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import jtfdi


def double_pendulum() -> jtfdi.Robot:
    erd = jtfdi.model.example_robot_data_dir()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        return jtfdi.from_urdf(
            erd / "double_pendulum_description/urdf/double_pendulum.urdf", rotor_inertia=1e-3, gear_ratio=1
        )


def test_double_pendulum_fault_on_joint_0_is_not_isolated_to_joint_1() -> None:
    """Direct drive, parallel axes: s_1 ~ -s_0, so joint 1's residual crosses first (paper bound,
    k = L = 10, a step at its minimum detectable amplitude); the episode ends on joint 0."""
    r = double_pendulum()
    opts = {"k": 10.0, "L": 10.0, "thresholds": "paper"}
    md = jtfdi.Detector(r, **opts, noise_bound=1e-4, dt=1e-3).constants.min_detectable
    log = jtfdi.simulate(
        r, 4.0, 1e-3, faults=[jtfdi.StepFault(0, md[0], 2.0)], noise=jtfdi.Noise(torque_bound=1e-4), seed=3
    )
    d = jtfdi.diagnose(r, log, **opts)
    assert [e.joint for e in d.events] == [1, 0], "the scenario this test is about"
    assert d.isolated_joint == 0
    (ep,) = d.episodes
    assert ep.revised and (ep.first_joint, ep.joint) == (1, 0) and ep.joints == (1, 0)
    assert d.events[1].supersedes == (1,)
    det = jtfdi.Detector(r, **opts, noise_bound=1e-4, dt=1e-3)
    new = []
    for j in range(len(log.t)):
        new += det.update(log.t[j], log.q[j], log.tau_m[j], log.tau_J[j]).events
    assert [(e.joint, e.t, e.supersedes) for e in new] == [(e.joint, e.t, e.supersedes) for e in d.events]
    assert det.isolated_joint == 0 and det.episodes == list(d.episodes)


def test_separate_faults_make_separate_episodes(robot) -> None:
    """A fault that ends, a quiet time longer than the settling time, then another fault on a
    higher joint: two episodes, neither revised."""
    r = robot("wrist3")
    faults = [jtfdi.StepFault(0, 0.01, 1.0, t1=1.5), jtfdi.StepFault(2, 0.01, 4.0)]
    log = jtfdi.simulate(r, 5.5, 1e-3, faults=faults, noise=jtfdi.Noise(torque_bound=1e-4), seed=5)
    d = jtfdi.diagnose(r, log, k=10.0)
    assert [ep.joint for ep in d.episodes] == [0, 2]
    assert not any(ep.revised for ep in d.episodes)
    assert d.isolated_joint == 0


@pytest.mark.slow
@pytest.mark.parametrize("mult", [1.0, 2.0, 4.0])
def test_no_wrong_isolation_on_the_double_pendulum_and_a_direct_drive_chain(mult: float) -> None:
    """Every joint, steps at 1x, 2x and 4x min_detectable, paper and per-joint bounds: never wrong."""
    chain = jtfdi.model.random_chain(4, seed=4, rotor_inertia=np.linspace(5e-4, 2e-3, 4), gear_ratio=1)
    for r in (double_pendulum(), chain):
        cn = 0.1 * float(np.max(r.J))
        for opts in ({"k": 10.0, "L": 10.0, "thresholds": "paper"}, {}):
            try:
                det = jtfdi.Detector(r, **opts, noise_bound=cn, dt=1e-3)
            except jtfdi.GainError:
                continue  # the paper's bound needs more gain on this chain
            for j in range(r.n):
                amp = mult * float(det.constants.min_detectable[j])
                log = jtfdi.simulate(
                    r,
                    3.5,
                    1e-3,
                    faults=[jtfdi.StepFault(j, amp, 2.0)],
                    noise=jtfdi.Noise(torque_bound=cn),
                    seed=j,
                )
                d = jtfdi.diagnose(r, log, **opts)
                assert d.isolated_joint in (None, j), (r.name, opts, j, d.events)
                if mult > 1.0:
                    assert d.isolated_joint == j, (r.name, opts, j, d.events)


def test_a_joint_that_faults_again_gets_a_new_event(robot) -> None:
    """Two separate steps on the same joint: two episodes, two events, batch = streaming = compiled."""
    r = robot("wrist3")
    faults = [jtfdi.StepFault(1, 0.01, 0.5, t1=1.0), jtfdi.StepFault(1, 0.02, 3.0)]
    log = jtfdi.simulate(r, 4.5, 1e-3, faults=faults, noise=jtfdi.Noise(torque_bound=1e-4), seed=6)
    d = jtfdi.diagnose(r, log, k=10.0)
    assert [(e.joint, round(e.t, 1)) for e in d.events] == [(1, 0.5), (1, 3.0)]
    assert [ep.joint for ep in d.episodes] == [1, 1]
    assert d.events[1].amplitude == pytest.approx(0.02, rel=0.02) and d.events[1].settled
    for kernel in ("python", "numba"):
        det = jtfdi.Detector(r, k=10.0, noise_bound=1e-4, dt=1e-3, kernel=kernel)
        for j in range(len(log.t)):
            det.update(log.t[j], log.q[j], log.tau_m[j], log.tau_J[j])
        assert [(e.joint, e.t, e.samples) for e in det.events] == [
            (e.joint, e.t, e.samples) for e in d.events
        ]
        np.testing.assert_allclose(
            [e.amplitude for e in det.events], [e.amplitude for e in d.events], rtol=1e-9
        )
        assert det.episodes == list(d.episodes)
