"""The compiled per-sample step against the reference path, sample for sample (1e-12)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import jtfdi
from jtfdi.detection.rotor import _kernel

pytestmark = pytest.mark.skipif(not _kernel.AVAILABLE, reason="numba is not installed")


def states_log(r: jtfdi.Robot, state: str) -> jtfdi.Log:
    cn = 0.1 * float(np.max(r.J))
    md = jtfdi.Detector(r, k=10.0, noise_bound=cn, dt=1e-3).constants.min_detectable
    if state == "fault-free":
        faults = []
    elif state == "one latched":
        faults = [jtfdi.StepFault(r.n // 2, 3 * md[r.n // 2], 0.3)]
    else:  # every joint latched: faults from the last joint down, so each opens its event
        faults = [jtfdi.StepFault(j, 3 * md[j], 0.3 + 0.1 * (r.n - 1 - j)) for j in range(r.n)]
    return jtfdi.simulate(
        r, 0.3 + 0.1 * r.n + 0.5, 1e-3, faults=faults, noise=jtfdi.Noise(torque_bound=cn), seed=7
    )


def compare(r: jtfdi.Robot, log: jtfdi.Log, rows: np.ndarray | None = None, **options) -> tuple:
    rows = np.arange(len(log.t)) if rows is None else rows
    cn = 0.1 * float(np.max(r.J))
    fast = jtfdi.Detector(r, k=10.0, noise_bound=cn, kernel="numba", **options)
    ref = jtfdi.Detector(r, k=10.0, noise_bound=cn, kernel="python", **options)
    assert (fast.kernel, ref.kernel) == ("numba", "python")
    a = [fast.update(float(log.t[j]), log.q[j], log.tau_m[j], log.tau_J[j]) for j in rows]
    b = [ref.update(float(log.t[j]), log.q[j], log.tau_m[j], log.tau_J[j]) for j in rows]
    for f in ("q_tilde", "v", "threshold"):
        x, y = np.array([getattr(s, f) for s in a]), np.array([getattr(s, f) for s in b])
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12 * max(1.0, float(np.abs(y).max())), err_msg=f)
    for f in ("h", "r", "restarted"):
        assert [np.asarray(getattr(s, f)).tolist() for s in a] == [
            np.asarray(getattr(s, f)).tolist() for s in b
        ], f
    assert [e.t for s in a for e in s.events] == [e.t for s in b for e in s.events]
    ea, eb = fast.events, ref.events
    assert [(e.joint, e.t, e.settled, e.samples, e.supersedes) for e in ea] == [
        (e.joint, e.t, e.settled, e.samples, e.supersedes) for e in eb
    ]
    for x, y in zip(ea, eb, strict=True):
        np.testing.assert_allclose([x.amplitude, x.amplitude_std], [y.amplitude, y.amplitude_std], rtol=1e-9)
    assert fast.episodes == ref.episodes and fast.restarts == ref.restarts
    return fast, ref


@pytest.mark.parametrize("state", ["fault-free", "one latched", "every joint latched"])
@pytest.mark.parametrize("name", ["wrist3", "panda"])
def test_compiled_step_equals_the_reference(robot, name: str, state: str) -> None:
    r = robot(name)
    log = states_log(r, state)
    fast, _ = compare(r, log, dt=1e-3)
    if state == "every joint latched":
        assert sorted(e.joint for e in fast.events) == list(range(r.n))


def test_compiled_step_on_irregular_sampling_gaps_and_overflow(robot) -> None:
    r = robot("ur5")
    log = states_log(r, "one latched")
    rng = np.random.default_rng(3)
    keep = np.sort(np.r_[0, rng.choice(np.arange(1, len(log.t)), len(log.t) // 2, replace=False)])
    compare(r, log, keep, max_gap=0.1)  # irregular steps, no gap
    gap = np.r_[np.arange(0, 300), np.arange(420, len(log.t))]
    fast, _ = compare(r, log, gap, dt=1e-3)
    assert [x.reason for x in fast.restarts] == ["gap"]
    at = np.arange(len(log.t))[:, None] == 250  # tau_m - tau_J overflows there
    spiked = jtfdi.Log(
        t=log.t,
        q=log.q,
        tau_m=np.where(at, -1.7e308, log.tau_m),
        tau_J=np.where(at, 1.7e308, log.tau_J),
        robot=log.robot,
        joint_names=log.joint_names,
        dt=log.dt,
    )
    fast, _ = compare(r, spiked, dt=1e-3)
    assert [x.reason for x in fast.restarts] == ["absurd"]
    with np.errstate(over="ignore", invalid="ignore"):  # the overflow guard behind the check
        fast, _ = compare(r, spiked, dt=1e-3, absurd_torque=np.inf)
    assert [x.reason for x in fast.restarts] == ["non-finite"]


def test_auto_picks_the_compiled_step_where_it_applies(robot) -> None:
    r = robot("wrist3")
    assert jtfdi.Detector(r, k=10.0, noise_bound=0.0).kernel == "numba"
    assert jtfdi.Detector(r, k=10.0, noise_bound=0.0, thresholds="paper").kernel == "python"
    assert jtfdi.Detector(r, k=10.0, noise_bound=0.0, velocity="measured").kernel == "python"
    with pytest.raises(jtfdi.InputError, match=r"kernel='numba' needs"):
        jtfdi.Detector(r, k=10.0, noise_bound=0.0, thresholds="paper", kernel="numba")
    with pytest.raises(jtfdi.InputError, match=r"`kernel` must be one of auto, numba, python"):
        jtfdi.Detector(r, k=10.0, noise_bound=0.0, kernel="fortran")


@pytest.mark.parametrize("spike", [False, True])
def test_compiled_step_with_a_calibration_equals_the_reference(robot, spike: bool) -> None:
    """Also with an absurd tau_J sample (1e8 N m) while the fault's event is open: both
    kernels restart there without feeding the amplitude window, and diagnose agrees."""
    r = robot("ur5")
    noise = jtfdi.Noise(torque_bound=0.05)
    train = [jtfdi.simulate(r, 20.0, 1e-3, noise=noise, seed=s) for s in range(2)]
    cal = jtfdi.calibrate(r, train, false_alarms_per_hour=3600.0)
    log = jtfdi.simulate(r, 2.0, 1e-3, noise=noise, faults=[jtfdi.StepFault(2, 0.05, 1.0)], seed=9)
    if spike:
        tau_J = log.tau_J.copy()
        tau_J[1500, 4] = 1e8
        log = dataclasses.replace(log, tau_J=tau_J)
    fast = jtfdi.Detector(r, calibration=cal, kernel="numba")
    ref = jtfdi.Detector(r, calibration=cal, kernel="python")
    a = [fast.update(float(log.t[j]), log.q[j], log.tau_m[j], log.tau_J[j]) for j in range(len(log.t))]
    b = [ref.update(float(log.t[j]), log.q[j], log.tau_m[j], log.tau_J[j]) for j in range(len(log.t))]
    for f in ("q_tilde", "threshold", "guaranteed"):
        np.testing.assert_allclose(
            np.array([getattr(s, f) for s in a]), np.array([getattr(s, f) for s in b]), rtol=1e-9, atol=1e-15
        )
    assert [s.h.tolist() for s in a] == [s.h.tolist() for s in b]
    assert [s.h_guaranteed.tolist() for s in a] == [s.h_guaranteed.tolist() for s in b]
    assert [(e.joint, e.t, e.certified) for e in fast.events] == [
        (e.joint, e.t, e.certified) for e in ref.events
    ]
    np.testing.assert_allclose(
        [e.amplitude for e in fast.events], [e.amplitude for e in ref.events], rtol=1e-9, atol=1e-12
    )
    if spike:
        assert [x.reason for x in fast.restarts] == [x.reason for x in ref.restarts] == ["absurd"]
    d = jtfdi.diagnose(r, log, calibration=cal)
    np.testing.assert_allclose(np.array([s.threshold for s in a]), d.threshold, rtol=1e-9, atol=1e-15)
    assert [(e.joint, e.t) for e in d.events] == [(e.joint, e.t) for e in fast.events]


@pytest.mark.parametrize("measured", [False, True])
@pytest.mark.parametrize("kernel", ["numba", "python"])
def test_the_in_place_restart_of_a_gap_equals_a_full_reset(robot, kernel: str, measured: bool) -> None:
    """After a gap, `update` restarts in place (`Detector._restart`); a detector reset by hand
    (`reset(t, q)`, then the same sample) must give the same residuals, thresholds and events,
    sample for sample, with every joint latched when the gap comes. With the measured
    velocity given to `update`, the restart is `reset(t, q, qd, measured=True)`, and away
    from the gap `qd` changes nothing."""
    r = robot("panda")
    log = states_log(r, "every joint latched")
    keep = np.ones(len(log.t), bool)
    cut = int(np.searchsorted(log.t, log.t[-1] - 0.3))
    keep[cut - 20 : cut] = False  # 20 ms without samples: longer than max_gap
    rows = np.flatnonzero(keep)
    cn = 0.1 * float(np.max(r.J))
    gap = jtfdi.Detector(r, k=10.0, noise_bound=cn, kernel=kernel, dt=1e-3)
    hand = jtfdi.Detector(r, k=10.0, noise_bound=cn, kernel=kernel, dt=1e-3)
    a, b = [], []
    qd = log.v_true if measured else None
    for j in rows:
        t = float(log.t[j])
        if j == cut:
            if qd is None:
                hand.reset(t, log.q[j])
            else:
                hand.reset(t, log.q[j], qd[j], measured=True)
        a.append(gap.update(t, log.q[j], log.tau_m[j], log.tau_J[j], None if qd is None else qd[j]))
        b.append(hand.update(t, log.q[j], log.tau_m[j], log.tau_J[j]))
    assert [rs.reason for rs in gap.restarts] == ["gap"] and hand.restarts == []
    assert a[int(np.searchsorted(rows, cut))].restarted
    for f in ("q_tilde", "v", "threshold", "h", "r"):
        np.testing.assert_array_equal([getattr(s, f) for s in a], [getattr(s, f) for s in b], err_msg=f)
    np.testing.assert_array_equal(gap._ws, hand._ws)
    assert [(e.joint, e.t, e.amplitude) for e in gap.events] == [
        (e.joint, e.t, e.amplitude) for e in hand.events
    ]
    for key, value in gap.state.items():
        np.testing.assert_array_equal(value, hand.state[key], err_msg=key)
