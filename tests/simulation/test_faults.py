"""Fault profiles against closed forms, joint resolution, onset sample and bad parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest

import jtfdi
from jtfdi.simulation.faults import fault_signals, resolve_joint


def test_resolve_joint_by_index_and_name(wrist: jtfdi.Robot) -> None:
    assert resolve_joint(wrist, 2) == 2
    assert resolve_joint(wrist, np.int64(1)) == 1
    assert resolve_joint(wrist, "joint2") == 1


@pytest.mark.parametrize(
    ("joint", "match"),
    [
        ("j9", r"joint 'j9' not in chain; joints are joint1, joint2, joint3"),
        (3, r"joint index 3 out of range 0..2; joints are joint1, joint2, joint3"),
        (-1, r"joint index -1 out of range"),
        (1.0, r"`joint` must be a 0-based index or a joint name, got 1.0"),
        (True, r"`joint` must be a 0-based index or a joint name, got True"),
    ],
)
def test_resolve_joint_rejects(wrist: jtfdi.Robot, joint: object, match: str) -> None:
    with pytest.raises(jtfdi.InputError, match=match):
        resolve_joint(wrist, joint)


def test_profiles_closed_form(wrist: jtfdi.Robot) -> None:
    t = np.arange(0, 4000) * 1e-3
    step = jtfdi.StepFault("joint2", 0.01, 1.0, t1=3.0).signal(wrist, t)
    expected = np.where((t >= 1.0) & (t < 3.0), 0.01, 0.0)
    np.testing.assert_array_equal(step[:, 1], expected)
    np.testing.assert_array_equal(step[:, [0, 2]], 0.0)

    ramp = jtfdi.RampFault(0, -0.02, 0.5, limit=0.03).signal(wrist, t)[:, 0]
    np.testing.assert_allclose(ramp, np.where(t >= 0.5, -np.minimum(0.02 * (t - 0.5), 0.03), 0.0), atol=1e-15)
    assert ramp.min() == -0.03

    inter = jtfdi.IntermittentFault(2, 0.5, 1.0, period=0.4, duty=0.25).signal(wrist, t)[:, 2]
    k = np.arange(t.size)
    # On for the first 100 samples of each 400-sample period from sample 1000.
    np.testing.assert_array_equal(inter, np.where((k >= 1000) & ((k - 1000) % 400 < 100), 0.5, 0.0))

    sine = jtfdi.SineFault(1, 0.2, 2.0, 1.5, phase=0.3).signal(wrist, t)[:, 1]
    np.testing.assert_allclose(
        sine, np.where(t >= 1.5, 0.2 * np.sin(4 * math.pi * (t - 1.5) + 0.3), 0.0), rtol=0, atol=1e-15
    )

    custom = jtfdi.simulation.CustomFault(lambda s: [s, 0.0, -s], kind="sensor").signal(wrist, t[:5])
    np.testing.assert_array_equal(custom, np.stack([t[:5], 0 * t[:5], -t[:5]], axis=1))


@pytest.mark.parametrize("dt", [1e-3, 1e-2, 0.1, 2e-3, 1 / 300])
def test_onset_lands_on_sample_k(wrist: jtfdi.Robot, dt: float) -> None:
    """t0 = k dt as the user writes it (a decimal literal) starts on sample k, for every k."""
    K = 1200
    t = np.arange(K) * dt
    for k in range(1, K, 7):
        t0 = float(f"{k * dt:.15g}")
        f, _ = fault_signals(wrist, [jtfdi.StepFault(0, 1.0, t0)], t)
        assert int(np.flatnonzero(f[:, 0])[0]) == k, (k, t0)


def test_several_faults_sum_and_split_by_kind(wrist: jtfdi.Robot) -> None:
    t = np.arange(300) * 1e-2
    faults = [
        jtfdi.StepFault("joint1", 0.1, 0.5),
        jtfdi.StepFault("joint1", 0.2, 1.0),
        jtfdi.RampFault("joint3", 1.0, 2.0, kind="sensor"),
    ]
    f, fs = fault_signals(wrist, faults, t)
    np.testing.assert_allclose(f[:, 0], 0.1 * (t >= 0.5) + 0.2 * (t >= 1.0))
    np.testing.assert_array_equal(f[:, 1:], 0.0)
    np.testing.assert_allclose(fs[:, 2], np.maximum(t - 2.0, 0.0), atol=1e-12)
    np.testing.assert_array_equal(fs[:, :2], 0.0)


def test_fault_in_simulation_starts_on_its_sample(robot) -> None:
    """Actuator step at t0 = 0.25 s: f, tau_J change at sample 250, the motion from sample 251."""
    panda = robot("panda")
    clean = jtfdi.simulate(panda, 0.4)
    fault = jtfdi.StepFault("panda_joint4", 0.5, 0.25)
    faulty = jtfdi.simulate(panda, 0.4, faults=[fault])
    assert faulty.f is not None and faulty.q_true is not None and clean.q_true is not None
    assert int(np.flatnonzero(faulty.f[:, 3])[0]) == 250
    np.testing.assert_array_equal(faulty.f[250:, 3], 0.5)
    np.testing.assert_array_equal(faulty.q_true[:251], clean.q_true[:251])
    assert np.abs(faulty.q_true[251] - clean.q_true[251]).max() > 0
    np.testing.assert_array_equal(faulty.tau_J[:250], clean.tau_J[:250])
    assert np.abs(faulty.tau_J[250] - clean.tau_J[250]).max() > 1e-3
    assert faulty.fault_labels == (
        "actuator StepFault on joint 3 (panda_joint4): amplitude=0.5, t0=0.25, t1=inf",
    )
    assert faulty.metadata["faults"][0]["joint_name"] == "panda_joint4"


def test_sensor_fault_adds_to_measurement_only(robot) -> None:
    panda = robot("panda")
    clean = jtfdi.simulate(panda, 0.3)
    faulty = jtfdi.simulate(panda, 0.3, faults=[jtfdi.RampFault(1, 2.0, 0.1, kind="sensor")])
    assert faulty.q_true is not None and clean.q_true is not None and faulty.f_sensor is not None
    np.testing.assert_array_equal(faulty.q_true, clean.q_true)
    np.testing.assert_array_equal(faulty.tau_m, clean.tau_m)
    t = faulty.t
    np.testing.assert_allclose(
        faulty.tau_J[:, 1] - clean.tau_J[:, 1], np.maximum(2.0 * (t - 0.1), 0.0), atol=1e-12
    )
    np.testing.assert_allclose(faulty.f_sensor[:, 1], np.maximum(2.0 * (t - 0.1), 0.0), atol=1e-15)


BAD = [
    (lambda: jtfdi.StepFault(0, math.nan, 1.0), r"`amplitude` must be finite"),
    (lambda: jtfdi.StepFault(0, 1.0, math.inf), r"`t0` must be finite"),
    (lambda: jtfdi.StepFault(0, 1.0, 2.0, t1=1.0), r"`t1` must be greater than `t0` = 2.0"),
    (
        lambda: jtfdi.StepFault(0, 1.0, 2.0, kind="motor"),
        r"`kind` must be one of actuator, sensor; got 'motor'",
    ),
    (lambda: jtfdi.StepFault(0, "big", 2.0), r"`amplitude` must be a number, got 'big'"),
    (lambda: jtfdi.StepFault(None, 1.0), r"`joint` must be a 0-based index or a joint name, got None"),
    (lambda: jtfdi.RampFault(0, 1.0, limit=0.0), r"`limit` must be positive"),
    (lambda: jtfdi.IntermittentFault(0, 1.0, period=0.0), r"`period` must be positive"),
    (lambda: jtfdi.IntermittentFault(0, 1.0, duty=1.5), r"`duty` must be in \(0, 1\]"),
    (lambda: jtfdi.SineFault(0, 1.0, -2.0), r"`frequency` must be positive"),
    (lambda: jtfdi.simulation.CustomFault(3.0), r"`function` must be callable"),  # type: ignore[arg-type]
]


@pytest.mark.parametrize(("make", "match"), BAD)
def test_bad_fault_parameters(make, match: str) -> None:
    with pytest.raises(jtfdi.InputError, match=match):
        make()


def test_unknown_joint_and_bad_custom_output_in_simulate(wrist: jtfdi.Robot) -> None:
    with pytest.raises(
        jtfdi.InputError, match=r"joint 'elbow' not in chain; joints are joint1, joint2, joint3"
    ):
        jtfdi.simulate(wrist, 0.01, faults=[jtfdi.StepFault("elbow", 1.0)])
    with pytest.raises(jtfdi.InputError, match=r"returned shape \(2,\) at t = 0.0, expected \(3,\)"):
        jtfdi.simulate(wrist, 0.01, faults=[jtfdi.simulation.CustomFault(lambda t: [0.0, 1.0])])
    with pytest.raises(jtfdi.InputError, match=r"returned a non-finite value at t = 0.005"):
        jtfdi.simulate(
            wrist,
            0.01,
            faults=[
                jtfdi.simulation.CustomFault(
                    lambda t: [0.0, 0.0, 1 / (t - 0.005) if t != 0.005 else math.nan]
                )
            ],
        )
    with pytest.raises(jtfdi.InputError, match=r"`faults\[1\]` is str; expected one of StepFault"):
        jtfdi.simulate(wrist, 0.01, faults=[jtfdi.StepFault(0, 1.0), "step"])  # type: ignore[list-item]


def test_faults_are_frozen_values() -> None:
    a = jtfdi.StepFault(1, 0.01, 2.0)
    assert a == jtfdi.StepFault(1, 0.01, 2.0) and hash(a) == hash(jtfdi.StepFault(1, 0.01, 2.0))
    with pytest.raises(AttributeError):
        a.amplitude = 1.0  # type: ignore[misc]
