"""A detector never goes silently blind: gaps, absurd samples, bad inputs, threads."""

from __future__ import annotations

import dataclasses
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import jtfdi


def run(det: jtfdi.Detector, log: jtfdi.Log, rows: np.ndarray | None = None, **changes) -> list:
    rows = np.arange(len(log.t)) if rows is None else rows
    out = []
    for j in rows:
        tau_J = changes.get("tau_J", {}).get(int(j), log.tau_J[j])
        out.append(det.update(float(log.t[j]), log.q[j], log.tau_m[j], tau_J))
    return out


@pytest.fixture
def fault_log(wrist: jtfdi.Robot) -> jtfdi.Log:
    return jtfdi.simulate(
        wrist, 4.0, 1e-3, faults=[jtfdi.StepFault(1, 2e-3, 2.5)], noise=jtfdi.Noise(torque_bound=1e-4), seed=3
    )


def test_streaming_gap_restarts_and_stays_as_sensitive(wrist: jtfdi.Robot, fault_log: jtfdi.Log) -> None:
    """Samples at 0, 1, 2 ms then a 0.5 s gap: no GainError, the observer restarts, the fault is found."""
    rows = np.r_[np.arange(0, 1000), np.arange(1500, len(fault_log.t))]
    det = jtfdi.Detector(wrist, k=10.0, noise_bound=1e-4)  # no sample_period: the first step sets it
    steps = run(det, fault_log, rows)
    (gap,) = det.restarts
    assert gap.reason == "gap" and gap.t == pytest.approx(1.5) and "0.501 s without samples" in gap.detail
    assert steps[1000].restarted and not any(s.restarted for s in steps[:1000])
    assert [e.joint for e in det.events] == [1] and det.events[0].t > 2.5
    # As sensitive after the gap as before: the same event time as without the gap, to the delay.
    full = jtfdi.Detector(wrist, k=10.0, noise_bound=1e-4)
    run(full, fault_log)
    assert det.events[0].t == pytest.approx(full.events[0].t, abs=0.02)
    np.testing.assert_allclose(steps[-1].threshold, full.constants.settled, rtol=1e-6)


def test_batch_gap_reported_and_same_events(wrist: jtfdi.Robot, fault_log: jtfdi.Log) -> None:
    keep = np.r_[np.arange(0, 1000), np.arange(1500, len(fault_log.t))]
    fields = {
        f.name: getattr(fault_log, f.name)
        for f in dataclasses.fields(fault_log)
        if f.name not in ("metadata", "extra")
    }
    gapped = jtfdi.Log(
        **{
            k: (v[keep] if isinstance(v, np.ndarray) and v.shape[:1] == fault_log.t.shape else v)
            for k, v in fields.items()
        },
        metadata=fault_log.metadata,
    )
    d = jtfdi.diagnose(wrist, gapped, k=10.0)
    assert [g.t for g in d.gaps] == [pytest.approx(1.5)]
    assert d.iterations > 0, "both segments through the batch solve"
    assert d.isolated_joint == 1 and d.events[0].t > 2.5
    s = d.restarts[0]
    streamed = jtfdi.Detector(wrist, k=10.0, dt=1e-3, noise_bound=1e-4)
    steps = run(streamed, gapped)
    assert streamed.restarts == [s]
    np.testing.assert_allclose(np.array([x.q_tilde for x in steps]), d.q_tilde, atol=1e-12)
    np.testing.assert_allclose(np.array([x.threshold for x in steps]), d.threshold, rtol=1e-12)


@pytest.mark.parametrize("spike", [1e8, 3.4e38, 1e300])
@pytest.mark.parametrize("kernel", ["numba", "python"])
def test_one_absurd_sample_while_moving_does_not_blind_the_detector(
    wrist: jtfdi.Robot, fault_log, spike, kernel
) -> None:
    """A single tau_J spike (1e8 N m, 3.4e38 or 1e300; the wrist's effort limit is 5 N m)
    restarts the observer there and says so; the fault on joint 1 a second later is still
    isolated, and the state stays finite. Before `absurd_torque`, 1e300 left the residuals
    of joints 0 and 2 near 1e242 for seconds, masking joint 1's fault (no event at all)."""
    det = jtfdi.Detector(wrist, k=10.0, noise_bound=1e-4, dt=1e-3, kernel=kernel)
    assert det.absurd_torque.tolist() == [5e3] * 3  # 1000 x the URDF's effort limit
    steps = run(det, fault_log, tau_J={1000: np.array([0.0, 0.0, spike])})
    assert np.all(np.isfinite([s.q_tilde for s in steps]))
    (r,) = det.restarts
    assert r.reason == "absurd" and r.t == pytest.approx(1.0) and steps[1000].restarted
    assert "tau_J on joint 2 (joint3)" in r.detail and f"{spike:.3g}" in r.detail
    assert [e.joint for e in det.events] == [1]
    d = jtfdi.diagnose(wrist, spiked(fault_log, 1000, 2, spike), k=10.0, noise_bound=1e-4)
    assert d.restarts == (r,) and [e.joint for e in d.events] == [1]
    np.testing.assert_allclose(d.q_tilde, [s.q_tilde for s in steps], atol=1e-12)


def spiked(log: jtfdi.Log, row: int, joint: int, value: float) -> jtfdi.Log:
    tau_J = log.tau_J.copy()
    tau_J[row, joint] = value
    return dataclasses.replace(log, tau_J=tau_J)


@pytest.mark.filterwarnings(
    "ignore:overflow encountered:RuntimeWarning", "ignore:invalid value:RuntimeWarning"
)
def test_overflowing_sample_restarts_the_observer_and_says_so(wrist: jtfdi.Robot, fault_log) -> None:
    # With the absurd-torque check off, the overflow guard behind it restarts the observer.
    det = jtfdi.Detector(wrist, k=10.0, noise_bound=1e-4, dt=1e-3, absurd_torque=np.inf)
    steps = run(det, fault_log, tau_J={1000: np.array([0.0, 1e306, 0.0])})
    (r,) = det.restarts
    assert r.reason == "non-finite" and r.t == pytest.approx(1.0) and "1e+306" in r.detail
    assert steps[1000].restarted
    assert np.all(np.isfinite([s.q_tilde for s in steps]))
    assert [e.joint for e in det.events] == [1]


@pytest.mark.parametrize("bad", [0.0, -1.0, np.nan, "x", [1.0, 2.0]])
def test_absurd_torque_must_be_positive_per_joint(wrist: jtfdi.Robot, bad) -> None:
    with pytest.raises(jtfdi.InputError, match="`absurd_torque` must be"):
        jtfdi.Detector(wrist, k=10.0, noise_bound=1e-4, absurd_torque=bad)


@pytest.mark.parametrize(
    ("t", "q", "match"),
    [
        ("abc", np.zeros(3), r"`t` must be a number, got 'abc'"),
        (None, np.zeros(3), r"`t` must be a number, got None"),
        (0.0, "abc", r"`q` must be an array of 3 numbers"),
        (0.0, np.array([1 + 2j, 0, 0]), r"`q` must be real"),
        (0.0, [1.0, None, 2.0], r"`q` must be|`q` must be finite"),
        (np.inf, np.zeros(3), r"`t` must be finite"),
    ],
)
def test_bad_samples_are_refused_with_input_errors(wrist: jtfdi.Robot, t, q, match) -> None:
    det = jtfdi.Detector(wrist, k=10.0, noise_bound=0.0, dt=1e-3)
    with pytest.raises(jtfdi.InputError, match=match):
        det.update(t, q, np.zeros(3), np.zeros(3))
    # Refused samples leave the detector as it was: the next good sample carries on.
    z = np.zeros(3)
    det.update(0.0, z, z, z)
    with pytest.raises(jtfdi.InputError):
        det.update(0.001, z, np.array([np.nan, 0, 0]), z)
    assert det.update(0.001, z, z, z).t == 0.001


def test_threads_sharing_one_robot_equal_serial_bit_for_bit(robot) -> None:
    r = robot("panda")
    logs = [
        jtfdi.simulate(
            r, 0.5, 1e-3, faults=[jtfdi.StepFault(j, 0.5, 0.2)], noise=jtfdi.Noise(torque_bound=0.05), seed=j
        )
        for j in (1, 3, 5)
    ]

    def one(log: jtfdi.Log) -> np.ndarray:
        return jtfdi.diagnose(r, log, batch=False).q_tilde

    serial = [one(log) for log in logs]
    with ThreadPoolExecutor(3) as pool:
        threaded = list(pool.map(one, logs))
    for a, b in zip(serial, threaded, strict=True):
        assert a.tobytes() == b.tobytes()


@pytest.mark.parametrize("cut", [0.8, 1.6])
def test_a_gap_while_the_arm_moves_fast_restarts_from_the_measured_velocity(
    wrist: jtfdi.Robot, cut: float
) -> None:
    """A 50 ms gap while the wrist moves at 0.3-0.5 rad/s, five times alpha (0.1 rad/s).

    Restarted at v = 0 the observer's initial error exceeds what its thresholds assume
    (|qd| <= alpha), and a fault-free log raises events right after the gap. Given the
    measured velocity, `update` restarts at v = qd (an error within alpha): no event; and
    `diagnose` does the same from the log's `qd`, with the same restart.
    """
    log = jtfdi.simulate(wrist, 2.5, 1e-3, noise=jtfdi.Noise(torque_bound=1e-4), seed=3, alpha=1.0)
    k = round(cut * 1000)
    rows = np.r_[np.arange(0, k), np.arange(k + 50, len(log.t))]
    assert np.abs(log.v_true[k + 50]).max() > 3 * 0.1
    blind = jtfdi.Detector(wrist, k=10.0, noise_bound=1e-4, dt=1e-3)
    told = jtfdi.Detector(wrist, k=10.0, noise_bound=1e-4, dt=1e-3)
    for j in rows:
        t = float(log.t[j])
        blind.update(t, log.q[j], log.tau_m[j], log.tau_J[j])
        told.update(t, log.q[j], log.tau_m[j], log.tau_J[j], log.v_true[j])
    assert [r.reason for r in blind.restarts] == [r.reason for r in told.restarts] == ["gap"]
    assert blind.events and min(e.t for e in blind.events) == pytest.approx(log.t[k + 50], abs=0.01)
    assert not told.events
    fields = {f: getattr(log, f)[rows] for f in ("t", "q", "tau_m", "tau_J")}
    gapped = jtfdi.Log(robot=log.robot, joint_names=log.joint_names, dt=log.dt, qd=log.v_true[rows], **fields)
    with pytest.warns(jtfdi.ModelWarning, match="faster than the default alpha"):
        d = jtfdi.diagnose(wrist, gapped, k=10.0, noise_bound=1e-4)
    assert [r.t for r in d.gaps] == [r.t for r in told.restarts] and not d.events
