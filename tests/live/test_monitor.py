"""The live monitor against the batch path: a replayed log gives what `diagnose` gives, sample for sample."""

from __future__ import annotations

import math
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import jtfdi
from jtfdi.detection.link import LinkCalibration
from jtfdi.live import FlightRecorder, Level, LogSource, Monitor, Sample, split_calibration

DATA = Path(__file__).resolve().parent.parent / "data" / "franka"
#: Per-joint link thresholds [N m] of tests/detection/test_link.py (calibrate_link on the 12 recordings).
FRANKA_THRESHOLD = np.array([0.46, 0.51, 0.42, 0.40, 0.76, 0.039, 0.049])


def franka(name: str) -> jtfdi.Log:
    return jtfdi.load_log(DATA / f"{name}.csv.gz", format="franka")


def same_contacts(live: tuple, batch: tuple) -> None:
    assert len(live) == len(batch) > 0
    for a, b in zip(live, batch, strict=True):
        assert (a.start, a.end, a.closed, a.peak_time) == (b.start, b.end, b.closed, b.peak_time)
        assert a.significant == b.significant and a.joint == b.joint and a.joint_name == b.joint_name
        np.testing.assert_allclose(a.peak, b.peak, rtol=1e-9, atol=1e-12)
        assert a.strength == pytest.approx(b.strength, rel=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["c3_head", "f2_head"])
@pytest.mark.parametrize("calibrated", [False, True])
def test_replayed_franka_touches_give_the_batch_contacts(robot, name: str, calibrated: bool) -> None:
    """The Franka touches replayed live: the contact episodes of `diagnose` (guaranteed or calibrated)."""
    r = robot("panda")
    log = franka(name)
    # A live source cannot look ahead (start "auto" needs the first seconds): the batch reference
    # starts from zero. The reader's repeats are no flag of the link side (`reader_flags`), so
    # every sample is tested, live as in batch (tests/live/test_flags.py: with the flags honoured).
    cal = LinkCalibration(FRANKA_THRESHOLD, FRANKA_THRESHOLD, 1.2, 1, initial="zero") if calibrated else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        batch = jtfdi.diagnose(r, log, link=cal if calibrated else True, honour_flags=False)
    raised: list = []
    monitor = Monitor(r, dt=log.dt, calibration=cal, on_alarm=raised.append, noise_bound=0.0)
    report = monitor.run(LogSource(log))
    assert report.samples == len(log.t) and monitor.detector is not None
    same_contacts(report.contacts, batch.contacts)
    # One alarm per episode, raised at its first sample, named a contact (no tau_m: rotor side idle).
    assert [a.t for a in raised] == [c.start for c in batch.contacts]
    assert all(a.kind == "contact" and a.side == "link" for a in raised)
    assert report.events == () and monitor.status()[0].level == Level.WARN  # rotor: no tau_m
    # The recorder's logs hold the alarms and diagnose to the same contacts (within their span).
    assert len(report.recordings) == len(raised)
    for rec, alarm in zip(report.recordings, raised, strict=True):
        assert rec.t[0] <= alarm.t <= rec.t[-1]
        np.testing.assert_array_equal(rec.q, log.q[np.isin(log.t, rec.t)])


def test_the_link_step_matches_the_batch_residual(robot) -> None:
    """The monitor's link side is `LinkObserver.residual` sample for sample (same r, bias, ready)."""
    r = robot("panda")
    log = franka("c3_head")
    cal = LinkCalibration(FRANKA_THRESHOLD, FRANKA_THRESHOLD, 1.2, 1)  # start "auto": zero live
    monitor = Monitor(r, dt=log.dt, calibration=cal, rotor=False)
    steps = [monitor.step(s).link for s in LogSource(log).samples()]
    ref = LinkCalibration(FRANKA_THRESHOLD, FRANKA_THRESHOLD, 1.2, 1, initial="zero")
    res = jtfdi.diagnose(r, log, link=ref, honour_flags=False).link
    assert res is not None
    np.testing.assert_allclose([s.r for s in steps], res.r, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose([s.bias for s in steps], res.bias, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal([s.ready for s in steps], res.ready)


def test_the_live_difference_velocity_is_the_batch_one_bit_for_bit(robot) -> None:
    """Without `qd` the monitor differences `q` between fresh samples: `masks.difference_velocity`,
    the same bits, on a log with repeated samples (the whole row, and `q` alone)."""
    r = robot("panda")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        log = jtfdi.simulate(r, 0.3, 1e-3, seed=7)
    q, tau = log.q.copy(), log.tau_J.copy()
    for k in (40, 41, 42, 120):  # the logger wrote the previous state again
        q[k], tau[k] = q[k - 1], tau[k - 1]
    q[200] = q[199]  # q alone repeated: tau_J moved on, a fresh sample
    monitor = Monitor(r, dt=log.dt, rotor=False)
    rows = zip(log.t, q, tau, strict=True)
    live = np.array([monitor._velocity(Sample(t=float(t), q=a, tau_J=b)) for t, a, b in rows])
    np.testing.assert_array_equal(live, jtfdi.detection.masks.difference_velocity(log.t, q, tau))


def test_rotor_side_fault_on_a_simulated_log_is_an_actuator_alarm(robot) -> None:
    """A simulated actuator fault replayed: the rotor side raises `actuator`, the link side stays quiet."""
    r = robot("panda")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        log = jtfdi.simulate(r, 1.0, 1e-3, faults=[jtfdi.StepFault(3, 4.0, 0.5)], seed=3)
        batch = jtfdi.diagnose(r, log, link=True)
    monitor = Monitor(r, dt=1e-3, noise_bound=0.0)
    report = monitor.run(LogSource(log))
    assert [(e.joint, e.t) for e in report.events] == [(e.joint, e.t) for e in batch.events]
    assert report.alarms and report.alarms[0].kind == "actuator" and report.alarms[0].joint == 3
    assert report.alarms[0].t >= 0.5 and not report.contacts and not batch.contacts


def test_replay_paces_at_real_time_with_a_fake_clock() -> None:
    """`speed=2`: sample k is due at t_k / 2 on the clock; the source sleeps exactly the remainder."""
    now = [0.0]
    waits: list[float] = []

    def sleep(s: float) -> None:
        waits.append(s)
        now[0] += s

    log = jtfdi.Log(
        t=np.arange(5) * 0.01,
        q=np.zeros((5, 1)),
        tau_m=None,
        tau_J=np.zeros((5, 1)),
        robot="x",
        joint_names=("j",),
        dt=0.01,
    )
    src = LogSource(log, speed=2.0, sleep=sleep, clock=lambda: now[0])
    got = [s.t for s in src.samples()]
    assert got == list(log.t) and waits == pytest.approx([0.005] * 4)
    src = LogSource(log, speed=None, sleep=sleep, clock=lambda: now[0])
    src.stop()
    assert list(src.samples()) == []


def test_flight_recorder_keeps_the_last_seconds() -> None:
    rec = FlightRecorder("x", ("a", "b"), 0.01, duration=0.1)
    for k in range(50):
        rec.push(Sample(t=k * 0.01, q=np.full(2, k), tau_J=np.full(2, -k), tau_m=np.zeros(2)))
    log = rec.log()
    assert len(log.t) == rec.capacity < 50
    np.testing.assert_allclose(log.t, np.arange(50 - rec.capacity, 50) * 0.01)
    np.testing.assert_allclose(log.q[:, 0], np.arange(50 - rec.capacity, 50))
    assert log.tau_m is not None and log.qd is None
    assert len(rec.log(since=0.45).t) == 5
    with pytest.raises(jtfdi.InputError, match="holds 0 sample"):
        rec.log(since=10.0)


def test_status_goes_stale_when_samples_stop(robot) -> None:
    now = [0.0]
    r = robot("panda")
    log = franka("f2_head")
    monitor = Monitor(r, dt=log.dt, rotor=False, stale_after=0.05, clock=lambda: now[0])
    assert monitor.status()[0].level == Level.STALE
    for s in LogSource(log).samples():
        monitor.step(s)
        if s.t - log.t[0] > 0.5:
            break
    assert monitor.status()[0].level == Level.OK
    now[0] += 0.2
    st = monitor.status()[0]
    assert st.level == Level.STALE and "0.2 s" in st.message and math.isclose(st.age, 0.2)


def test_bad_inputs(robot) -> None:
    r = robot("panda")
    with pytest.raises(jtfdi.InputError, match="`dt`"):
        Monitor(r)
    with pytest.raises(jtfdi.InputError, match="nothing to monitor"):
        Monitor(r, dt=1e-3, rotor=False, link=False)
    with pytest.raises(jtfdi.InputError, match="`on_alarm` must be callable"):
        Monitor(r, dt=1e-3, on_alarm=3, noise_bound=0.0)  # type: ignore[arg-type]
    with pytest.raises(jtfdi.InputError, match="`calibration` must be"):
        split_calibration("cal.json")
    thr = LinkCalibration(FRANKA_THRESHOLD, FRANKA_THRESHOLD, 1.2, 1)
    with pytest.raises(jtfdi.InputError, match="at most one"):
        split_calibration((thr, thr))
    assert split_calibration(thr) == (None, thr)
    monitor = Monitor(r, dt=1e-3, rotor=False)
    s = Sample(t=0.0, q=np.zeros(7), tau_J=np.zeros(7), qd=np.zeros(7))
    monitor.step(s)
    with pytest.raises(jtfdi.InputError, match="must increase"):
        monitor.step(s)
    with pytest.raises(jtfdi.InputError, match="source joints"):
        Monitor(r, dt=1e-3, rotor=False).run(LogSource(jtfdi.simulate(robot("ur5"), 0.01, 1e-3)))


@pytest.mark.slow
def test_cli_monitor_prints_the_alarms_and_writes_the_recordings(tmp_path: Path, capsys) -> None:
    """`jtfdi monitor` on a Franka touch log: an ALARM line per contact, a recorder file per alarm."""
    from jtfdi.cli import main

    args = [str(DATA / "f2_head.csv.gz"), "--robot", "panda", "--format", "franka", "--speed", "0"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        assert main(["monitor", *args, "--stop-on", "none", "--out", str(tmp_path)]) == 0
        batch = jtfdi.diagnose(jtfdi.load("panda"), franka("f2_head"))
    out = capsys.readouterr().out
    alarms = [line for line in out.splitlines() if line.startswith("ALARM")]
    assert len(alarms) == len(batch.contacts) == 2 and all("contact" in a for a in alarms)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        f"panda-contact-{c.start:.3f}s.npz" for c in batch.contacts
    )
    # --stop-on contact: the replay ends at the first alarm.
    assert main(["monitor", *args, "--stop-on", "contact"]) == 0
    out = capsys.readouterr().out
    assert out.count("ALARM") == 1
    assert main(["monitor", "franka://127.0.0.1"]) == 2  # no --robot: a one-line error
    assert "needs --robot" in capsys.readouterr().err


def test_cli_monitor_of_a_franka_without_franky_names_the_extra(monkeypatch, capsys) -> None:
    """Without franky installed (`sys.modules` entry None: the import fails) a one-line error."""
    from jtfdi.cli import main

    monkeypatch.setitem(sys.modules, "franky", None)
    assert main(["monitor", "franka://127.0.0.1", "--robot", "panda", "--target", ",".join(["0"] * 7)]) == 2
    assert 'pip install "jtfdi[franka]"' in capsys.readouterr().err


def test_cli_monitor_runs_the_sides_the_log_has_with_the_logs_alpha(capsys) -> None:
    """A link-only log: no rotor side, so no warning about its noise bound; a log faster
    than the default alpha: the replay takes the log's alpha, as `jtfdi diagnose` does."""
    from jtfdi.cli import main

    args = [str(DATA / "c3_head.csv.gz"), "--robot", "panda", "--format", "franka", "--speed", "0"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert main(["monitor", *args, "--stop-on", "none"]) == 0
    assert not [w for w in caught if "noise bound" in str(w.message)]
    assert "0 rotor events" in capsys.readouterr().out
    kinova = Path(__file__).parents[1] / "data" / "kinova" / "opti_traj_testing1.csv.gz"
    common = [str(kinova), "--robot", "gen3", "--format", "kinova", "--noise-bound", "5"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        assert main(["diagnose", *common]) == 0
        diagnosed = [line for line in capsys.readouterr().out.splitlines() if line.startswith("alpha")]
        assert main(["monitor", *common, "--speed", "0", "--stop-on", "none"]) == 0
        monitored = [line for line in capsys.readouterr().out.splitlines() if line.startswith("alpha")]
    assert diagnosed == monitored and len(diagnosed) == 1
