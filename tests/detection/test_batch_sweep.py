"""The compiled sweep of the batch rotor side (`rotor._sweep`) against the numpy fixed point it replaced.

The numpy path (`rotor.batch._blocks`: vectorised forward kinematics, FOH filters by
lfilter, the `Td v` term iterated to a fixed point per block) is kept as the reference;
the sweep is the same recursion one sample at a time, so the two agree to rounding.
Both are also held to the streaming `Detector` in tests/detection/test_diagnose.py.
"""

from __future__ import annotations

import dataclasses
from unittest import mock

import numpy as np
import pytest

import jtfdi
from jtfdi.detection.rotor import _sweep, batch

pytestmark = pytest.mark.skipif(not _sweep.AVAILABLE, reason="numba is not installed")


def _friction(r: jtfdi.Robot, load: bool) -> jtfdi.FrictionModel:
    n = r.n
    extra = {"load": np.full(n, 0.01), "scale": np.full(n, 0.002)} if load else {}
    return jtfdi.FrictionModel(
        offset=np.linspace(0.05, 0.1, n),
        coulomb_pos=np.full(n, 0.4),
        coulomb_neg=np.full(n, 0.3),
        viscous=np.full(n, 0.8),
        stribeck=np.full(n, 0.05),
        stribeck_velocity=0.1,
        smoothing_velocity=0.2,
        joint_names=r.joint_names,
        **extra,
    )


def _both(r: jtfdi.Robot, log: jtfdi.Log, **options: object) -> tuple[jtfdi.Diagnosis, jtfdi.Diagnosis]:
    """`diagnose` with the numpy fixed point (reference) and with the compiled sweep."""
    original = batch._batch
    out = []
    for compiled in (False, True):
        with mock.patch("jtfdi.detection.diagnose._batch", lambda *a, c=compiled: original(*a, compiled=c)):
            out.append(jtfdi.diagnose(r, log, **options))
    return out[0], out[1]


def _agree(ref: jtfdi.Diagnosis, new: jtfdi.Diagnosis) -> None:
    assert ref.iterations >= 1, "the numpy fixed point did not run"
    assert new.iterations == 1, "the compiled sweep did not run"
    scale = max(1.0, float(np.max(np.abs(ref.q_tilde))))
    np.testing.assert_allclose(new.q_tilde, ref.q_tilde, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(new.v, ref.v, rtol=0, atol=1e-12 * max(1.0, float(np.max(np.abs(ref.v)))))
    np.testing.assert_allclose(new.threshold, ref.threshold, rtol=1e-12)
    np.testing.assert_array_equal(new.h, ref.h)
    np.testing.assert_array_equal(new.r, ref.r)
    assert [(e.joint, e.t, e.samples) for e in new.events] == [(e.joint, e.t, e.samples) for e in ref.events]


@pytest.mark.parametrize(
    ("name", "options", "t0"),
    [
        ("panda", {}, 0.0),
        ("panda", {}, 1000.0),  # steps jitter by an ulp of t
        ("ur5", {"k": 10.0, "L": [8.0, 9.0, 10.0, 11.0, 12.0, 10.0], "thresholds": "paper"}, 0.0),
        ("wrist3", {"velocity": "measured"}, 0.0),
    ],
)
def test_sweep_equals_the_numpy_fixed_point(robot, name: str, options: dict, t0: float) -> None:
    """A log longer than a block of the numpy path, with a fault (events on both paths)."""
    r = robot(name)
    cn = 0.1 * float(np.max(r.J))
    log = jtfdi.simulate(
        r,
        (batch.BLOCK + 900) * 1e-3,
        1e-3,
        faults=[jtfdi.StepFault(1, 30 * cn, 3.0)],
        noise=jtfdi.Noise(torque_bound=cn),
        seed=14,
    )
    log = dataclasses.replace(log, t=log.t + t0)
    qd = log.v_true if options.get("velocity") else None
    ref, new = _both(r, log, qd=qd, noise_bound=cn, **options)
    _agree(ref, new)
    assert ref.events, "the test means little without an event"


@pytest.mark.parametrize("load", [False, True])
def test_sweep_with_friction_at_the_estimated_velocity(robot, load: bool) -> None:
    r = robot("panda")
    f = _friction(r, load)
    log = jtfdi.simulate(
        r,
        2.0,
        1e-3,
        noise=jtfdi.Noise(torque_bound=0.02),
        friction=_friction(r, False),  # the plant takes no load term; the observer's model does
        faults=[jtfdi.StepFault(3, 2.0, 1.0)],
        seed=5,
        v0=np.full(r.n, 0.02),
    )
    ref, new = _both(r, log, friction=f, friction_velocity="estimated", noise_bound=0.02)
    _agree(ref, new)


def test_sweep_of_a_random_chain_with_continuous_joints() -> None:
    r = jtfdi.model.random_chain(8, seed=3, continuous_fraction=0.5)
    log = jtfdi.simulate(r, 1.5, 1e-3, seed=2, v0=np.full(r.n, 0.05))
    ref, new = _both(r, log, noise_bound=0.01)
    _agree(ref, new)


def test_sweep_state_not_finite_streams_the_stretch(robot) -> None:
    """A non-finite state makes `_batch` return None (diagnose then streams): as the numpy path."""
    r = robot("wrist3")
    log = jtfdi.simulate(r, 0.2, 1e-3, seed=1)
    det = jtfdi.Detector(r, noise_bound=0.01, dt=1e-3)
    det.reset(log.t[0], log.q[0])
    U = (log.tau_m - log.tau_J) / r.J
    U[50] = np.inf
    with np.errstate(invalid="ignore"):
        for compiled in (False, True):
            assert batch._batch(det, log.t, log.q, U, 60, log.tau_J, compiled=compiled) is None
