"""Input jumps inside a sample: the first-order hold errs by up to |du| dt / 2, and the thresholds say so."""

from __future__ import annotations

import numpy as np
import pytest

import jtfdi
from jtfdi.detection.rotor.thresholds import JumpBound


def test_streaming_and_batch_forms_agree_and_noise_alone_adds_nothing(robot) -> None:
    r = robot("panda")
    c = jtfdi.Detector(r, k=50.0, noise_bound=0.05, dt=1e-3).constants
    rng = np.random.default_rng(0)
    T = 400
    smooth = np.sin(np.linspace(0, 3, T))[:, None] * np.ones(r.n)
    noisy = smooth + rng.uniform(-0.05, 0.05, (T, r.n)) / r.J  # within the noise bound
    jb = JumpBound(c)
    S, Q = jb.batch(noisy - smooth, 1e-3)
    assert np.all(S == 0.0) and np.all(Q == 0.0)
    # With the smooth part, only its own change per sample can exceed the envelope.
    S, Q = jb.batch(noisy, 1e-3)
    step = float(np.max(np.abs(np.diff(smooth, axis=0))))
    assert float(S[:, 0].max()) <= 0.5e-3 * step / (1 - np.exp(-50.0 * 1e-3)) + 1e-15
    U = noisy - smooth
    U[200:, 2] += 5.0  # a jump of 5 rad/s^2 on row 2 at sample 200
    S, Q = jb.batch(U, 1e-3)
    assert np.all(S[:200] == 0.0) and np.all(S[200:, :2] == 0.0)
    jump = abs(U[200, 2] - U[199, 2])
    assert S[200, 2] == pytest.approx(0.5e-3 * (jump - 0.1 / r.J[2]), rel=1e-12)
    # Later rows take the leak of row 2 through |T_il|; the bound decays at the row's rate.
    assert np.all(S[200, 3:] >= S[200, 2] * c.A[3:, 2] - 1e-15)
    assert S[230, 2] == pytest.approx(S[200, 2] * np.exp(-50.0 * 0.03), rel=1e-9)
    stream = JumpBound(c)
    got = [stream.step(u, 1e-3 if i else 0.0) for i, u in enumerate(U)]
    np.testing.assert_allclose(np.array([g[0].copy() for g in got]), S, rtol=1e-12, atol=1e-18)
    stream.reset()
    got = [tuple(x.copy() for x in stream.step(u, 1e-3 if i else 0.0)) for i, u in enumerate(U)]
    np.testing.assert_allclose(np.array([g[1] for g in got]), Q, rtol=1e-12, atol=1e-20)


def test_measured_velocity_isolates_a_step_whose_reaction_jumps_a_lower_joint(robot) -> None:
    """The wrist, measured velocity, a step on joint 2 at a sample instant: joint 0's tau_J jumps
    by 0.4 times the fault, and without the bound |s_0| crossed its threshold for 3 samples and
    the episode was isolated to joint 0."""
    r = robot("wrist3")
    log = jtfdi.simulate(
        r, 2.0, 1e-3, faults=[jtfdi.StepFault(2, 1e-2, 1.0)], noise=jtfdi.Noise(torque_bound=1e-4), seed=3
    )
    u = (log.tau_m - log.tau_J) / r.J
    i = int(np.searchsorted(log.t, 1.0))
    assert abs(u[i, 0] - u[i - 1, 0]) > 40 * np.median(np.abs(np.diff(u[:, 0]))), "the jump is there"
    d = jtfdi.diagnose(r, log, velocity="measured", qd=log.v_true)
    assert d.isolated_joint == 2 and [e.joint for e in d.events] == [2], d.events
    det = jtfdi.Detector(r, noise_bound=1e-4, dt=1e-3, velocity="measured", kernel="python")
    steps = [
        det.update(float(t), q, tm, tj, qd)
        for t, q, tm, tj, qd in zip(log.t, log.q, log.tau_m, log.tau_J, log.v_true, strict=True)
    ]
    np.testing.assert_allclose(np.array([s.threshold for s in steps]), d.threshold, rtol=1e-9)
