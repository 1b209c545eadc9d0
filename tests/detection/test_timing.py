"""Time stamps a detector meets live: a wrong or inferred period, a far-future stamp, jitter, two threads."""

from __future__ import annotations

import threading
import warnings

import numpy as np
import pytest

import jtfdi
from jtfdi.detection.rotor.detector import GAP_RUN
from jtfdi.exceptions import ConcurrentUseError, InputError, ModelWarning


@pytest.fixture
def slow_log(wrist: jtfdi.Robot) -> jtfdi.Log:
    """4 ms samples with a step fault on joint 1 at 1.5 s."""
    return jtfdi.simulate(
        wrist, 3.0, 4e-3, faults=[jtfdi.StepFault(1, 2e-3, 1.5)], noise=jtfdi.Noise(torque_bound=1e-4), seed=5
    )


def feed(det: jtfdi.Detector, t: np.ndarray, log: jtfdi.Log) -> list:
    return [det.update(float(t[j]), log.q[j], log.tau_m[j], log.tau_J[j]) for j in range(len(t))]


def test_a_wrong_sample_period_is_refused_not_silently_all_gaps(wrist: jtfdi.Robot, slow_log) -> None:
    det = jtfdi.Detector(wrist, k=10.0, noise_bound=1e-4, dt=1e-3)  # the data is 4 ms
    with pytest.raises(
        InputError, match=r"every step is a gap.*is `dt` right\? The data's step is about 0\.004"
    ):
        feed(det, slow_log.t, slow_log)
    assert len(det.restarts) == GAP_RUN - 1  # refused before a GAP_RUN-th restart
    assert all(r.reason == "gap" for r in det.restarts)


def test_a_period_inferred_from_a_short_first_step_is_corrected(wrist: jtfdi.Robot, slow_log) -> None:
    t = slow_log.t.copy()
    t[1] = t[0] + 5e-4  # a short first step: 0.5 ms, then 4 ms steps
    det = jtfdi.Detector(wrist, k=10.0, noise_bound=1e-4)
    with pytest.warns(ModelWarning, match=r"inferred from the first step \(0\.0005 s\) is too short"):
        feed(det, t, slow_log)
    assert det.dt == pytest.approx(4e-3)
    assert len(det.restarts) == GAP_RUN - 1  # then no more: 745 samples were not 745 restarts
    assert [e.joint for e in det.events] == [1] and det.events[0].t > 1.5


def test_one_far_future_stamp_does_not_kill_the_stream(wrist: jtfdi.Robot, slow_log) -> None:
    t = slow_log.t.copy()
    t[100] = 1e9
    det = jtfdi.Detector(wrist, k=10.0, noise_bound=1e-4, dt=4e-3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        steps = feed(det, t, slow_log)  # no sample refused
    assert [r.reason for r in det.restarts] == ["gap", "time"]
    assert "1e+09" in det.restarts[1].detail or "ahead of the stream" in det.restarts[1].detail
    assert steps[101].restarted and not any(s.restarted for s in steps[102:])
    assert [e.joint for e in det.events] == [1] and det.events[0].t > 1.5
    # A stamp that goes back before the gap is still refused, and leaves the detector as it was.
    det2 = jtfdi.Detector(wrist, k=10.0, noise_bound=1e-4, dt=4e-3)
    feed(det2, t[:101], slow_log)
    with pytest.raises(InputError, match="must increase"):
        det2.update(float(t[50]), slow_log.q[101], slow_log.tau_m[101], slow_log.tau_J[101])


def test_jittered_stamps_give_the_reference_results(wrist: jtfdi.Robot, slow_log) -> None:
    """10 % jitter: the compiled step (closed-form FOH) equals the reference (expm) sample for sample."""
    rng = np.random.default_rng(7)
    steps = 4e-3 * (1 + 0.1 * rng.uniform(-1, 1, len(slow_log.t) - 1))
    t = np.r_[0.0, np.cumsum(steps)]
    fast = jtfdi.Detector(wrist, k=10.0, noise_bound=1e-4, dt=4e-3, kernel="numba")
    ref = jtfdi.Detector(wrist, k=10.0, noise_bound=1e-4, dt=4e-3, kernel="python")
    a, b = feed(fast, t, slow_log), feed(ref, t, slow_log)
    for sa, sb in zip(a, b, strict=True):
        np.testing.assert_allclose(sa.q_tilde, sb.q_tilde, rtol=1e-9, atol=1e-13)
        np.testing.assert_array_equal(sa.r, sb.r)
    assert not fast.restarts and [e.joint for e in fast.events] == [e.joint for e in ref.events] == [1]


def test_two_threads_at_once_raise_instead_of_mixing_states(wrist: jtfdi.Robot, slow_log) -> None:
    det = jtfdi.Detector(wrist, k=10.0, noise_bound=1e-4, dt=4e-3, kernel="python")
    inside, go_on = threading.Event(), threading.Event()
    real = det.kinematics

    class Slow:
        """The detector's kinematics, holding the first thread inside `update`."""

        def __getattr__(self, name: str):
            return getattr(real, name)

        def acceleration_input(self, *args):
            inside.set()
            go_on.wait(10)
            return real.acceleration_input(*args)

    det.kinematics = Slow()  # type: ignore[assignment]
    log = slow_log
    first = threading.Thread(target=lambda: det.update(0.0, log.q[0], log.tau_m[0], log.tau_J[0]))
    first.start()
    assert inside.wait(10)
    try:
        with pytest.raises(ConcurrentUseError, match="two threads at once"):
            det.update(0.004, log.q[1], log.tau_m[1], log.tau_J[1])
    finally:
        go_on.set()
        first.join()
    det.kinematics = real
    step = det.update(0.004, log.q[1], log.tau_m[1], log.tau_J[1])  # free again, the state intact
    assert not step.restarted and not det.restarts


@pytest.mark.parametrize("kernel", ["numba", "python"])
def test_restarts_keep_their_order_and_details(wrist: jtfdi.Robot, slow_log, kernel: str) -> None:
    """A gap's `Restart` is written when `restarts` is read: its place among the others and its
    detail are those it had when it was appended at the sample."""
    keep = np.ones(len(slow_log.t), bool)
    keep[100:110] = False  # a gap of 44 ms before sample 110
    keep[300:310] = False
    rows = np.flatnonzero(keep)
    tau_m = slow_log.tau_m.copy()
    tau_m[200, 0] = 1e9  # absurd
    det = jtfdi.Detector(wrist, k=10.0, noise_bound=1e-4, dt=4e-3, kernel=kernel)
    steps = [det.update(float(slow_log.t[j]), slow_log.q[j], tau_m[j], slow_log.tau_J[j]) for j in rows[:150]]
    first = det.restarts  # read between the gaps: the first gap is written now
    assert [r.reason for r in first] == ["gap"]
    steps += [
        det.update(float(slow_log.t[j]), slow_log.q[j], tau_m[j], slow_log.tau_J[j]) for j in rows[150:]
    ]
    assert det.restarts is first
    assert [r.reason for r in det.restarts] == ["gap", "absurd", "gap"]
    assert [r.t for r in det.restarts] == [slow_log.t[110], slow_log.t[200], slow_log.t[310]]
    gap = det.restarts[0]
    assert (
        gap.detail
        == f"{slow_log.t[110] - slow_log.t[99]:.6g} s without samples after t = {float(slow_log.t[99])!r}"
    )
    assert sum(s.restarted for s in steps) == 3
