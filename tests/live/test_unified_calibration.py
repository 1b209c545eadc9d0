"""The monitor takes `jtfdi.calibrate`'s `Calibration` (both parts) and a log's missing channels."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

import jtfdi
from jtfdi.live import Level, LogSource, Monitor, split_calibration

NOISE = jtfdi.Noise(torque_bound=0.02)


@pytest.fixture(scope="module")
def panda_setup():
    """A Panda, a calibration learned from two fault-free logs, and one of them with a pulse."""
    r = jtfdi.load("panda")
    train = [jtfdi.simulate(r, 3.0, 1e-3, noise=NOISE, seed=s) for s in (11, 12)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)  # engineering thresholds on 6 s of data
        cal = jtfdi.calibrate(r, train)
    # One of them with a pulse of external torque on joint 3, held against by the motor on the same
    # motion (tau_J and tau_m both change: a contact). The monitor's equivalence with the batch is
    # tested here, not the calibration's reach to other motion.
    on = (train[0].t >= 1.5) & (train[0].t < 1.8)
    tau_J, tau_m = np.array(train[0].tau_J), np.array(train[0].tau_m)
    tau_J[on, 3] += 0.5
    tau_m[on, 3] += 0.5
    return r, cal, dataclasses.replace(train[0], tau_J=tau_J, tau_m=tau_m)


def _live(r: jtfdi.Robot, log: jtfdi.Log, **options: object) -> tuple[Monitor, list]:
    monitor = Monitor(r, record=0, **options)
    source = LogSource(log)
    declared = source.missing_channels
    if declared and "missing" not in options:
        monitor = Monitor(r, record=0, missing=declared, **options)
    steps = [monitor.step(s) for s in source.samples()]
    monitor.finish()
    return monitor, steps


def test_a_calibration_gives_the_monitor_both_its_parts(panda_setup) -> None:
    r, cal, _ = panda_setup
    assert cal.rotor is not None and cal.link is not None
    assert split_calibration(cal) == (cal, cal.link)
    link_only = dataclasses.replace(cal, rotor=None)
    assert split_calibration(link_only) == (None, cal.link)
    # dt from the calibration; no rotor side by default (learned without tau_m), as `jtfdi monitor`.
    with warnings.catch_warnings():
        warnings.simplefilter("error", jtfdi.ModelWarning)
        monitor = Monitor(r, calibration=link_only, record=0)
    assert monitor.dt == cal.dt and monitor.link_calibration is cal.link and monitor.rotor_calibration is None
    assert monitor.detector is None
    # Asked for, it runs with guaranteed thresholds (warned: no noise bound), as `diagnose` would.
    with pytest.warns(jtfdi.ModelWarning, match="no noise bound declared"):
        assert Monitor(r, calibration=link_only, record=0, rotor=True).detector is not None


def test_the_live_link_side_runs_with_the_calibration_s_thresholds(panda_setup) -> None:
    """Before, a `Calibration` gave the monitor its rotor part only: the live link side ran with the
    guaranteed bound (on a real Gen3, a false contact 0.1 s into a fault-free recording)."""
    r, cal, held = panda_setup
    monitor, steps = _live(r, held, calibration=cal)
    live_thr = np.array([s.link.threshold for s in steps])
    np.testing.assert_array_equal(live_thr, np.broadcast_to(cal.link.threshold, live_thr.shape))
    batch = jtfdi.diagnose(r, held, calibration=cal, link=True)
    assert batch.link_setup.thresholds == "calibrated"
    assert len(monitor.contacts) == len(batch.contacts) == 1
    assert abs(monitor.contacts[0].start - batch.contacts[0].start) <= 5e-3
    assert not monitor.events and not batch.events


def test_a_log_without_the_first_joint_s_sensor_is_monitored_on_the_link_side(panda_setup) -> None:
    r, cal, held = panda_setup
    tau_J = np.array(held.tau_J)
    tau_J[:, 0] = 0.0
    silent = dataclasses.replace(held, tau_J=tau_J)
    assert LogSource(silent).missing_channels == {"tau_J": ["panda_joint1"]}
    monitor, steps = _live(r, silent, calibration=cal)
    assert monitor.detector is None and all(s.rotor is None for s in steps)
    rotor_status = [s for s in monitor.status() if s.side == "rotor"]
    assert rotor_status and rotor_status[0].level == Level.WARN and "cannot run" in rotor_status[0].message
    assert len(monitor.contacts) == 1 and 0 not in monitor.contacts[0].significant
    assert all(0 not in a.joints for a in monitor.alarms)
    # As the batch does on the same log (`diagnose` runs its link side alone).
    with pytest.warns(jtfdi.ModelWarning, match="rotor side cannot run"):
        batch = jtfdi.diagnose(r, silent, calibration=cal)
    assert len(batch.contacts) == 1 and abs(batch.contacts[0].start - monitor.contacts[0].start) <= 5e-3
    # `Monitor.run` takes the source's declaration by itself.
    ran = Monitor(r, calibration=cal, record=0)
    report = ran.run(LogSource(silent))
    assert ran.detector is None and len(report.contacts) == 1


def test_a_later_missing_channel_leaves_the_leading_joints_on_the_rotor_side(panda_setup) -> None:
    r, cal, _ = panda_setup
    monitor = Monitor(r, calibration=cal, record=0, missing={"tau_m": ["panda_joint5"]})
    assert monitor.detector is not None and monitor.detector.monitored.tolist() == [True] * 4 + [False] * 3
    assert monitor.missing == {"tau_J": (), "tau_m": ("panda_joint5",)}


def test_bad_missing_declarations_are_named(panda_setup) -> None:
    r, cal, _ = panda_setup
    with pytest.raises(jtfdi.InputError, match=r"names 'elbow', which robot 'panda' does not have"):
        Monitor(r, calibration=cal, missing={"tau_J": ["elbow"]})
    with pytest.raises(jtfdi.InputError, match=r'must map "tau_J" and/or "tau_m"'):
        Monitor(r, calibration=cal, missing={"q": ["panda_joint1"]})
    with pytest.raises(jtfdi.InputError, match=r"must be a list of joint names"):
        Monitor(r, calibration=cal, missing={"tau_J": "panda_joint1"})


def test_cli_on_a_kinova_log_without_joint_1_s_sensor(tmp_path, capsys) -> None:
    """`jtfdi diagnose` / `jtfdi monitor` on the Gen3 excerpt whose joint_1 reads no tau_J."""
    from pathlib import Path

    from jtfdi.cli import main

    kinova = Path(__file__).parents[1] / "data" / "kinova"
    run = [str(kinova / "RunTrajectory1.csv.gz"), "--robot", "gen3", "--format", "kinova"]
    cal = tmp_path / "cal.json"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        logs = [str(kinova / "opti_traj_testing1.csv.gz"), str(kinova / "RunTrajectory1.csv.gz")]
        assert main(["calibrate", *logs, "--robot", "gen3", "--format", "kinova", "--out", str(cal)]) == 0
        capsys.readouterr()
        assert main(["diagnose", *run, "--calibration", str(cal)]) == 0
        out = capsys.readouterr().out
        assert "rotor side not run: the first joint's torque channel is missing" in out
        assert main(["monitor", *run, "--noise-bound", "5", "--speed", "0", "--stop-on", "none"]) == 0
        out = capsys.readouterr().out
        assert "missing torque channels, not tested (the rotor side needs the first joint's): " in out
        assert "tau_J: joint_1" in out
        assert not [line for line in out.splitlines() if line.startswith("ALARM") and "joints 0 " in line]
        # The excerpts are too short for a link part: with the calibration nothing is left to run.
        assert jtfdi.Calibration.load(cal).link is None
        assert main(["monitor", *run, "--calibration", str(cal), "--speed", "0"]) == 2
        assert "nothing to monitor" in capsys.readouterr().err


def test_a_sample_stamped_far_ahead_restarts_both_sides_instead_of_ending_the_run() -> None:
    """One sample 10 s ahead of the stream (a wrong stamp): as `Detector` does, both sides restart
    at the next one; before, the monitor refused every later sample."""
    r = jtfdi.load("panda")
    log = jtfdi.simulate(r, 1.0, 1e-3, noise=NOISE, seed=21)
    samples = list(LogSource(log).samples())
    samples[400] = dataclasses.replace(samples[400], t=samples[400].t + 10.0)
    monitor = Monitor(r, dt=1e-3, noise_bound=0.05, record=0)
    steps = [monitor.step(s) for s in samples]
    assert len(steps) == len(samples)
    assert (float(samples[400].t), float(samples[401].t)) in monitor.gaps
    assert any(x.reason == "time" for x in monitor.detector.restarts)
    assert not steps[401].link.ready and steps[-1].link.ready  # the link side's start-up again
    assert not monitor.alarms
    # A time that goes back otherwise is still refused.
    with pytest.raises(jtfdi.InputError, match="sample `t` must increase"):
        monitor.step(samples[10])


@pytest.mark.parametrize("bad", ["q", "tau_J", "tau_m", "shape"])
def test_a_refused_sample_leaves_the_monitor_as_it_was(bad: str) -> None:
    """Both sides or neither: the corrected resend at the same time gives what a clean stream gives."""
    r = jtfdi.load("panda")
    log = jtfdi.simulate(r, 0.3, 1e-3, noise=NOISE, seed=22)
    samples = list(LogSource(log).samples())
    clean = Monitor(r, dt=1e-3, noise_bound=0.05, record=0)
    ref = [clean.step(s) for s in samples]
    monitor = Monitor(r, dt=1e-3, noise_bound=0.05, record=0)
    changes = {
        "q": {"q": np.full(7, np.nan)},
        "tau_J": {"tau_J": np.full(7, np.nan)},
        "tau_m": {"tau_m": np.full(7, np.nan)},
        "shape": {"tau_J": np.zeros(3)},
    }[bad]
    out = []
    for k, s in enumerate(samples):
        if k == 100:
            with pytest.raises(jtfdi.InputError):
                monitor.step(dataclasses.replace(s, **changes))
        out.append(monitor.step(s))
    np.testing.assert_array_equal([o.link.r for o in out], [o.link.r for o in ref])
    np.testing.assert_array_equal([o.rotor.q_tilde for o in out], [o.rotor.q_tilde for o in ref])
    assert monitor.samples == clean.samples and monitor.gaps == clean.gaps == []


def test_a_calibration_at_another_period_is_refused_as_diagnose_refuses_it(
    panda_setup, tmp_path, capsys
) -> None:
    r, cal, held = panda_setup
    with pytest.raises(jtfdi.CalibrationError, match=r"sample period of 0\.001 s, the data have 0\.002 s"):
        Monitor(r, dt=2e-3, calibration=cal)
    from jtfdi.cli import main

    path = tmp_path / "cal.json"
    cal.save(path)
    keep = np.arange(0, len(held), 2)
    slow = jtfdi.Log(
        t=held.t[keep],
        q=held.q[keep],
        tau_m=held.tau_m[keep],
        tau_J=held.tau_J[keep],
        robot=held.robot,
        joint_names=held.joint_names,
        dt=2e-3,
    )
    slow.save(tmp_path / "slow.npz")
    args = [str(tmp_path / "slow.npz"), "--robot", "panda", "--speed", "0", "--calibration", str(path)]
    assert main(["monitor", *args]) == 2
    assert "calibrate at this rate" in capsys.readouterr().err
    one = jtfdi.Log(
        t=held.t[:1],
        q=held.q[:1],
        tau_m=held.tau_m[:1],
        tau_J=held.tau_J[:1],
        robot=held.robot,
        joint_names=held.joint_names,
        dt=1e-3,
    )
    one.save(tmp_path / "one.npz")
    assert main(["monitor", str(tmp_path / "one.npz"), "--robot", "panda", "--speed", "0"]) == 2
    assert "T >= 2 to replay, got 1 sample" in capsys.readouterr().err


def test_a_source_with_the_joints_reordered_is_told_so() -> None:
    r = jtfdi.load("panda")
    log = jtfdi.simulate(r, 0.05, 1e-3, seed=1)
    rev = dataclasses.replace(log, joint_names=tuple(reversed(log.joint_names)))
    with pytest.raises(jtfdi.InputError, match=r"same joints as robot 'panda' in another order"):
        Monitor(r, dt=1e-3, noise_bound=0.05).run(LogSource(rev))
    with pytest.raises(jtfdi.InputError, match=r"in another order"):
        jtfdi.simulation.with_payload(r, rev, jtfdi.simulation.Payload(1.0))
