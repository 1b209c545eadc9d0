"""The readers' per-sample flags live as in batch: a replayed log gives `diagnose`'s events and contacts.

`diagnose` leaves untested the samples a reader flagged (`masks.reader_flags`: the rotor
side with `STALE_HOLD` after each flag and the whole-row repeats, the link side at the
flagged sample only). The monitor gets the flags per sample (`Sample.stale_sample`,
`Sample.repeated`, filled by `LogSource`) and must honour them by the same rule: the
references here are the batch path on the whole log, and `reader_flags` itself.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pytest

import jtfdi
from jtfdi.detection.calibration import ALPHA_MARGIN
from jtfdi.detection.link import LinkCalibration
from jtfdi.detection.masks import FlagHold, peak_speed, reader_flags, sample_flags
from jtfdi.live import FlightRecorder, LogSource, Monitor, Sample

DATA = Path(__file__).resolve().parent.parent / "data"
#: Per-joint link thresholds [N m] of tests/live/test_monitor.py (the Franka touches).
FRANKA_THRESHOLD = np.array([0.46, 0.51, 0.42, 0.40, 0.76, 0.039, 0.049])


def kinova() -> jtfdi.Log:
    return jtfdi.load_log(DATA / "kinova" / "opti_traj_testing1.csv.gz", format="kinova")


def franka(name: str) -> jtfdi.Log:
    return jtfdi.load_log(DATA / "franka" / f"{name}.csv.gz", format="franka")


def events(es: object) -> list[tuple[int, float]]:
    return [(e.joint, e.t) for e in es]  # type: ignore[attr-defined]


def contacts(cs: object) -> list[tuple]:
    return [(c.start, c.end, c.closed, c.peak_time, c.significant, c.joint) for c in cs]  # type: ignore[attr-defined]


def streamed(hold: FlagHold, log: jtfdi.Log) -> np.ndarray:
    """`hold` over the log's samples as `LogSource` delivers them: the (T, n) joints not tested."""
    out = np.zeros(log.q.shape, dtype=bool)
    for k, s in enumerate(LogSource(log).samples()):
        got = hold.update(s.t, s.stale_sample, s.repeated)
        if got is not None:
            out[k] = got
    return out


@pytest.mark.parametrize("which", ["kinova", "c3_head"])
def test_the_stream_rule_is_reader_flags(which: str) -> None:
    """`FlagHold` over a replayed real log is `reader_flags` on the whole log, on both sides' settings."""
    log = kinova() if which == "kinova" else franka(which)
    n = log.q.shape[1]
    stale, repeated = sample_flags(log, n)
    assert (stale is not None) == (which == "kinova") and (repeated is not None) == (which != "kinova")
    rotor = streamed(FlagHold(n), log)
    np.testing.assert_array_equal(rotor, reader_flags(log, n))
    link = streamed(FlagHold(n, hold=0.0, repeated=False), log)
    np.testing.assert_array_equal(link, reader_flags(log, n, hold=0.0, repeated=False))
    assert rotor.any()  # the excerpts carry flags: the comparison says something
    assert rotor.sum() > link.sum()  # the hold (and the repeats) widen the rotor side's


def test_the_stream_rule_on_synthetic_flags() -> None:
    """Irregular times, a hold that ends between samples and at a sample, a row flag, a float flag."""
    t = np.array([0.0, 0.004, 0.01, 0.014, 0.02, 0.0205, 0.03, 0.05, 0.0601, 0.07])
    n = 3
    stale = np.zeros((t.size, n))
    stale[1, 0] = stale[4, 2] = stale[7, 1] = 1.0
    rep = np.zeros(t.size)
    rep[6] = 1.0
    log = jtfdi.Log(
        t=t,
        q=np.zeros((t.size, n)),
        tau_m=None,
        tau_J=np.zeros((t.size, n)),
        robot="toy",
        joint_names=("a", "b", "c"),
        dt=0.01,
        extra={"stale_sample": stale, "repeated": rep},
    )
    for hold, repeated in ((0.01, True), (0.0, False), (0.0155, True), (0.0, True)):
        got = streamed(FlagHold(n, hold=hold, repeated=repeated), log)
        np.testing.assert_array_equal(got, reader_flags(log, n, hold=hold, repeated=repeated))


def _kinova_setup(r: jtfdi.Robot, log: jtfdi.Log) -> dict:
    """The options `jtfdi diagnose` takes on this log (`--noise-bound 5`, alpha from the log)."""
    return {"noise_bound": 5.0, "alpha": ALPHA_MARGIN * peak_speed(log)[0]}


@pytest.mark.slow
def test_replayed_kinova_log_gives_the_batch_rotor_events(robot) -> None:
    """The Kinova Gen3 excerpt (15 stale samples) replayed: `diagnose`'s rotor events, flags or not."""
    r = robot("gen3")
    log = kinova()
    opts = _kinova_setup(r, log)
    dt = float(np.median(np.diff(log.t)))
    got = {}
    for honour in (True, False):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", jtfdi.ModelWarning)
            batch = jtfdi.diagnose(r, log, link=True, honour_flags=honour, **opts)
        monitor = Monitor(
            r,
            dt=dt,
            noise_bound=opts["noise_bound"],
            detector_options={"alpha": opts["alpha"]},
            honour_flags=honour,
        )
        report = monitor.run(LogSource(log))
        assert events(report.events) == events(batch.events) and batch.events
        # The amplitudes as the detector holds them at the end (an alarm's event is its opening's).
        assert monitor.detector is not None
        for a, b in zip(monitor.detector.events, batch.events, strict=True):
            assert a.amplitude == pytest.approx(b.amplitude, rel=1e-6, abs=1e-9)
        assert contacts(report.contacts) == contacts(batch.contacts)
        got[honour] = events(batch.events)
    # The flags matter on this log: honouring them changes the events (so the test has teeth).
    assert got[True] != got[False]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["c3_head", "f2_head"])
def test_replayed_franka_touches_with_the_readers_flags_give_the_batch_contacts(robot, name: str) -> None:
    """The Franka touches (half their rows repeated) with the flags honoured, as `diagnose` by default.

    The link side leaves the repeats out (`reader_flags(repeated=False)`): the contacts are
    those of `honour_flags=False`, live and in batch.
    """
    r = robot("panda")
    log = franka(name)
    assert np.count_nonzero(log.extra["repeated"]) > 100
    cal = LinkCalibration(FRANKA_THRESHOLD, FRANKA_THRESHOLD, 1.2, 1, initial="zero")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        batch = jtfdi.diagnose(r, log, link=cal)
        plain = jtfdi.diagnose(r, log, link=cal, honour_flags=False)
    report = Monitor(r, dt=log.dt, calibration=cal, noise_bound=0.0).run(LogSource(log))
    assert contacts(report.contacts) == contacts(batch.contacts) == contacts(plain.contacts)
    assert len(batch.contacts) == 2


@pytest.mark.slow
def test_stale_flags_inside_a_touch_change_the_contacts_alike(robot) -> None:
    """Stale flags injected on the touched joint inside the real Franka touches: the link side skips
    those samples at once (no hold), live as in batch, and the contacts change the same way."""
    r = robot("panda")
    log = franka("c3_head")
    cal = LinkCalibration(FRANKA_THRESHOLD, FRANKA_THRESHOLD, 1.2, 1, initial="zero")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        before = jtfdi.diagnose(r, log, link=cal)
    c = before.contacts[0]
    joint = c.joint
    assert joint is not None
    # Flag the touched joint on every sample of the first episode: its peak moves to another
    # joint or the episode shrinks, a change the monitor must reproduce exactly.
    inside = (log.t >= c.start) & (log.t <= c.end)
    stale = np.zeros(log.q.shape)
    stale[inside, joint] = 1.0
    flagged = dataclasses.replace(log, extra={**log.extra, "stale_sample": stale})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        batch = jtfdi.diagnose(r, flagged, link=cal)
    assert contacts(batch.contacts) != contacts(before.contacts)
    report = Monitor(r, dt=log.dt, calibration=cal, noise_bound=0.0).run(LogSource(flagged))
    assert contacts(report.contacts) == contacts(batch.contacts)
    for a, b in zip(report.contacts, batch.contacts, strict=True):
        np.testing.assert_allclose(a.peak, b.peak, rtol=1e-9, atol=1e-12)
        assert a.strength == pytest.approx(b.strength, rel=1e-9)


def _stale_log(r: jtfdi.Robot, joint: int, rows: list[int]) -> jtfdi.Log:
    """A fault-free simulated log whose `q` of `joint` repeats the previous sample at `rows` (flagged)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        log = jtfdi.simulate(r, 0.6, 1e-3, seed=4)
    q = log.q.copy()
    q[rows, joint] = q[[k - 1 for k in rows], joint]  # the reader's stale position
    flag = np.zeros_like(q)
    flag[rows, joint] = 1.0
    return dataclasses.replace(log, q=q, extra={"stale_sample": flag})


@pytest.mark.parametrize("kernel", ["numba", "python"])
def test_injected_stale_samples_raise_no_event_live_nor_in_batch(robot, kernel: str) -> None:
    """A stale position on one joint raises a false event in both paths; flagged, in neither."""
    if kernel == "numba" and not jtfdi.detection.rotor._kernel.AVAILABLE:
        pytest.skip("numba is not installed")
    r = robot("panda")
    joint, rows = 3, [300, 420]
    log = _stale_log(r, joint, rows)
    seen = {}
    for honour in (False, True):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", jtfdi.ModelWarning)
            batch = jtfdi.diagnose(r, log, link=True, honour_flags=honour)
        options = {"kernel": kernel}
        monitor = Monitor(r, dt=1e-3, noise_bound=0.0, honour_flags=honour, detector_options=options)
        assert monitor.detector is not None and monitor.detector.kernel == kernel
        report = monitor.run(LogSource(log))
        assert events(report.events) == events(batch.events)
        assert contacts(report.contacts) == contacts(batch.contacts)
        seen[honour] = events(report.events)
    assert seen[False] == [(joint, log.t[k]) for k in rows]  # the false events, on the stale joint
    assert seen[True] == []  # suppressed in both paths


def test_detector_exclude_is_an_infinite_threshold_for_one_sample(robot) -> None:
    """`Detector.update(exclude=)`: both kernels give inf thresholds on the excluded joints at that
    sample only, the same residual as without (the observer runs through), no flag, no event."""
    r = robot("panda")
    joint, rows = 3, [300, 420]
    log = _stale_log(r, joint, rows)
    mask = np.zeros(r.n, dtype=bool)
    mask[joint] = True
    kernels = ["python"] + (["numba"] if jtfdi.detection.rotor._kernel.AVAILABLE else [])
    for kernel in kernels:
        plain = jtfdi.Detector(r, dt=1e-3, noise_bound=0.0, kernel=kernel)
        masked = jtfdi.Detector(r, dt=1e-3, noise_bound=0.0, kernel=kernel)
        for k in range(len(log.t)):
            args = (float(log.t[k]), log.q[k], log.tau_m[k], log.tau_J[k])
            a = plain.update(*args)
            b = masked.update(*args, exclude=mask if k in rows else None)
            np.testing.assert_array_equal(a.q_tilde, b.q_tilde)
            if k in rows:
                assert np.isinf(b.threshold[joint]) and np.isinf(b.guaranteed[joint])
                assert not b.h[joint] and a.h[joint] and not b.events and a.events
                np.testing.assert_array_equal(np.delete(a.threshold, joint), np.delete(b.threshold, joint))
            else:
                np.testing.assert_array_equal(a.threshold, b.threshold)
        assert [e.t for e in plain.events] == [log.t[k] for k in rows] and masked.events == []
    det = jtfdi.Detector(r, dt=1e-3, noise_bound=0.0)
    with pytest.raises(jtfdi.InputError, match="`exclude`"):
        det.update(0.0, log.q[0], log.tau_m[0], log.tau_J[0], exclude=np.ones(2, dtype=bool))
    with pytest.raises(jtfdi.InputError, match="`exclude`"):
        det.update(0.0, log.q[0], log.tau_m[0], log.tau_J[0], exclude=np.full(r.n, 0.5))
    step = det.update(0.0, log.q[0], log.tau_m[0], log.tau_J[0], exclude=True)  # one bool: every joint
    assert np.all(np.isinf(step.threshold))


def test_the_recorder_keeps_the_flags_and_a_monitor_refuses_bad_ones(robot) -> None:
    """The flight recorder's log carries the flags as the readers name them; a wrong shape is refused."""
    rec = FlightRecorder("toy", ("a", "b"), 1e-3, duration=1.0)
    z = np.zeros(2)
    rec.push(Sample(t=0.0, q=z, tau_J=z))
    rec.push(Sample(t=1e-3, q=z, tau_J=z, stale_sample=np.array([False, True])))
    rec.push(Sample(t=2e-3, q=z, tau_J=z, repeated=True))
    log = rec.log()
    np.testing.assert_array_equal(log.extra["stale_sample"], [[0, 0], [0, 1], [0, 0]])
    np.testing.assert_array_equal(log.extra["repeated"], [0, 0, 1])
    r = robot("panda")
    monitor = Monitor(r, dt=1e-3, noise_bound=0.0, rotor=False)
    q = np.zeros(r.n)
    with pytest.raises(jtfdi.InputError, match="stale_sample"):
        monitor.step(Sample(t=0.0, q=q, tau_J=q, stale_sample=np.zeros(3, dtype=bool)))
