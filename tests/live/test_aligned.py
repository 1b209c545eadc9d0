"""`AlignedSource`: the torque sensors' lag compensated on line, against `align_torque` on the log."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import jtfdi
from jtfdi.detection import TorqueLag
from jtfdi.detection.friction import align_torque
from jtfdi.live import AlignedSource, LogSource, Monitor

LAG = np.array([0, 3, 1, 5, 0, 2, 4])


@pytest.fixture(scope="module")
def panda_log():
    r = jtfdi.load("panda")
    log = jtfdi.simulate(r, 1.0, 1e-3, noise=jtfdi.Noise(torque_bound=0.02), seed=7)
    # Flags ride with their sample (row k keeps its own, as `align_torque` cuts `extra`).
    stale = np.zeros((len(log), r.n), dtype=bool)
    stale[100, 2] = True
    return r, dataclasses.replace(log, extra={**log.extra, "stale_sample": stale})


def test_the_stream_is_align_torque_of_the_log_sample_for_sample(panda_log) -> None:
    _, log = panda_log
    aligned = list(AlignedSource(LogSource(log), LAG, dt=1e-3).samples())
    ref = list(LogSource(align_torque(log, LAG)).samples())
    assert len(aligned) == len(ref) == len(log) - LAG.max()
    for a, b in zip(aligned, ref, strict=True):
        assert a.t == b.t and a.repeated == b.repeated
        for field in ("q", "tau_J", "tau_m"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
        assert (a.stale_sample is None) == (b.stale_sample is None)
    assert aligned[100].stale_sample is not None and aligned[100].stale_sample[2]


def test_the_monitor_on_it_gives_the_batch_diagnosis_of_the_aligned_log(panda_log) -> None:
    r, _ = panda_log
    faulty = jtfdi.simulate(
        r, 1.0, 1e-3, noise=jtfdi.Noise(torque_bound=0.02), faults=[jtfdi.StepFault(2, 3.0, 0.5)], seed=7
    )
    lag = TorqueLag(r.joint_names, LAG, 1e-3, np.arange(6), np.zeros((6, r.n)))
    source = AlignedSource(LogSource(faulty), lag)
    assert source.delay == pytest.approx(5e-3)
    monitor = Monitor(r, dt=1e-3, noise_bound=0.05, record=0, link=False)
    report = monitor.run(source)
    batch = jtfdi.diagnose(r, lag.align(faulty), noise_bound=0.05, link=False)
    assert [(e.joint, e.t) for e in report.events] == [(e.joint, e.t) for e in batch.events]
    assert report.events and report.events[0].joint == 2


def test_no_sample_is_paired_across_a_gap(panda_log) -> None:
    _, log = panda_log
    keep = np.ones(len(log), dtype=bool)
    keep[500:520] = False  # 20 ms lost
    cut = jtfdi.Log(
        t=log.t[keep],
        q=log.q[keep],
        tau_m=log.tau_m[keep],
        tau_J=log.tau_J[keep],
        robot=log.robot,
        joint_names=log.joint_names,
        dt=log.dt,
    )
    out = list(AlignedSource(LogSource(cut), LAG, dt=1e-3).samples())
    times = np.array([s.t for s in out])
    D = int(LAG.max())
    # The D samples before the gap and the D last ones have no partner: dropped.
    assert len(out) == len(cut) - 2 * D
    assert times[times < log.t[500]].size == 500 - D
    before = {round(s.t, 9): s for s in out}
    for k in (0, 200, 494):
        s = before[round(float(log.t[k]), 9)]
        expected = [log.tau_J[k + d, i] for i, d in enumerate(LAG)]
        np.testing.assert_array_equal(s.tau_J, expected)


def test_bad_lags_are_named(panda_log) -> None:
    _, log = panda_log
    src = LogSource(log)
    with pytest.raises(jtfdi.InputError, match=r"`lag` must be 7 integer lags"):
        AlignedSource(src, [1, 2], dt=1e-3)
    with pytest.raises(jtfdi.InputError, match=r"`lag` must be 7 integer lags"):
        AlignedSource(src, np.full(7, 0.5), dt=1e-3)
    with pytest.raises(jtfdi.InputError, match=r"must be >= 0"):
        AlignedSource(src, -np.ones(7, dtype=int), dt=1e-3)
    with pytest.raises(jtfdi.InputError, match=r"`dt`"):
        AlignedSource(src, LAG)
    other = TorqueLag(tuple(f"j{i}" for i in range(7)), LAG, 1e-3, np.arange(6), np.zeros((6, 7)))
    with pytest.raises(jtfdi.InputError, match="the lag's joints"):
        AlignedSource(src, other)
