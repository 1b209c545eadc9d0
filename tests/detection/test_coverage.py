"""A missing torque channel: detected, reported, and the leading joints still monitored."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import jtfdi
from jtfdi.detection.rotor import _kernel
from jtfdi.io.log import missing_channels

NOISE = jtfdi.Noise(torque_bound=0.02)


def _with(log: jtfdi.Log, **changes: object) -> jtfdi.Log:
    fields = {f.name: getattr(log, f.name) for f in dataclasses.fields(log)}
    return jtfdi.Log(**{**fields, **changes})


def _silence(log: jtfdi.Log, joint: int) -> jtfdi.Log:
    """The log with joint `joint`'s torque sensor reading zero everywhere."""
    tau_J = np.array(log.tau_J)
    tau_J[:, joint] = 0.0
    return _with(log, tau_J=tau_J)


@pytest.fixture(scope="module")
def panda_run():
    r = jtfdi.load("panda")
    faulty = jtfdi.simulate(r, 2.0, 1e-3, noise=NOISE, faults=[jtfdi.StepFault(1, 3.0, 1.0)], seed=3)
    return r, faulty


def test_missing_channels_from_metadata_and_from_the_data(panda_run) -> None:
    r, log = panda_run
    assert not missing_channels(r, log).any()
    silent = _silence(log, 4)
    assert np.flatnonzero(missing_channels(r, silent)).tolist() == [4]
    named = _with(log, metadata={**log.metadata, "missing_channels": {"tau_J": [r.joint_names[2]]}})
    assert np.flatnonzero(missing_channels(r, named)).tolist() == [2]
    # A joint at rest with no load reads zero on both channels: nothing is missing there.
    idle = _with(
        log,
        tau_J=np.where(np.arange(r.n) == 0, 0.0, log.tau_J),
        tau_m=np.where(np.arange(r.n) == 0, 0.0, log.tau_m),
    )
    assert not missing_channels(r, idle)[0]
    bad = _with(log, metadata={"missing_channels": {"tau_J": ["elbow"]}})
    with pytest.raises(jtfdi.LogError, match=r"names joint 'elbow', which robot 'panda' does not have"):
        missing_channels(r, bad)
    with pytest.raises(jtfdi.LogError, match=r"must be a list of joint names"):
        missing_channels(r, _with(log, metadata={"missing_channels": {"tau_J": "panda_joint1"}}))


def test_leading_joints_keep_their_residuals_and_isolate(panda_run) -> None:
    """Joint 3's sensor is silent: rows 0-2 are those of the intact log (lower-triangular T),
    the fault on joint 1 is still isolated, and joints 3-6 raise nothing."""
    r, log = panda_run
    full = jtfdi.diagnose(r, log)
    with pytest.warns(jtfdi.ModelWarning, match=r"missing torque channels on panda_joint4: joints 0-2"):
        part = jtfdi.diagnose(r, _silence(log, 3))
    assert part.monitored.tolist() == [True] * 3 + [False] * 4
    np.testing.assert_allclose(part.q_tilde[:, :3], full.q_tilde[:, :3], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(part.threshold[:, :3], full.threshold[:, :3])
    assert np.all(np.isinf(part.threshold[:, 3:])) and not part.h[:, 3:].any()
    # Without the mask the silent channel is a 'fault' of joint 3 from the start.
    unmasked = jtfdi.diagnose(r, _silence(log, 3), monitored=r.n)
    assert any(e.joint == 3 for e in unmasked.events)
    assert part.isolated_joint == 1 and part.events[0].t >= 1.0
    assert full.isolated_joint == 1


def test_the_first_joint_missing_leaves_the_rotor_side_nothing_to_monitor(panda_run) -> None:
    """Every rotor-side row needs joint 0's channels: `link=False` refuses, the default runs the
    link side alone, on the joints whose sensor reads (a Kinova log without joint 1's tau_J)."""
    r, log = panda_run
    with pytest.raises(jtfdi.LogError, match=r"no joint can be monitored: .*panda_joint1"):
        jtfdi.diagnose(r, _silence(log, 0), link=False)
    blind = r"rotor side cannot run: .*panda_joint1.* link side runs alone"
    with pytest.warns(jtfdi.ModelWarning, match=blind):
        d = jtfdi.diagnose(r, _silence(log, 0))
    assert d.sides == ("link",) and d.monitored.tolist() == [False] + [True] * 6
    assert np.all(np.isinf(d.link.threshold[:, 0]))
    # Joints 1-6 keep the link residual of the intact log (its rows need only their own tau_J).
    full = jtfdi.diagnose(r, log, link=True)
    np.testing.assert_allclose(d.link.r[:, 1:], full.link.r[:, 1:], rtol=0, atol=1e-12)


def test_a_push_is_found_on_a_log_without_the_first_joint_s_sensor() -> None:
    r = jtfdi.load("panda")
    push = jtfdi.ExternalForce("panda_link5", [0.0, 0.0, -40.0, 0.0, 0.0, 0.0], t0=1.0, t1=1.3)
    log = _silence(jtfdi.simulate(r, 2.0, 1e-3, noise=NOISE, contacts=[push], seed=4), 0)
    with pytest.warns(jtfdi.ModelWarning, match=r"rotor side cannot run"):
        d = jtfdi.diagnose(r, log)
    assert d.contacts and 1.0 <= d.contacts[0].start < 1.05
    assert 0 not in d.contacts[0].significant
    quiet = _silence(jtfdi.simulate(r, 2.0, 1e-3, noise=NOISE, seed=4), 0)
    with pytest.warns(jtfdi.ModelWarning, match=r"rotor side cannot run"):
        assert not jtfdi.diagnose(r, quiet).contacts


def test_missing_sensor_channels_alone(panda_run) -> None:
    """`signals=("tau_J",)`: the torque sensors alone (a missing tau_m leaves the link side whole)."""
    r, log = panda_run
    named = _with(log, metadata={**log.metadata, "missing_channels": {"tau_m": [r.joint_names[2]]}})
    assert np.flatnonzero(missing_channels(r, named)).tolist() == [2]
    assert not missing_channels(r, named, signals=("tau_J",)).any()
    assert np.flatnonzero(missing_channels(r, _silence(log, 4), signals=("tau_J",))).tolist() == [4]


@pytest.mark.parametrize("kernel", ["python", "numba"])
def test_streaming_with_monitored_joints_equals_the_batch(panda_run, kernel: str) -> None:
    if kernel == "numba" and not _kernel.AVAILABLE:
        pytest.skip("numba not installed")
    r, log = panda_run
    log = _silence(log, 5)
    with pytest.warns(jtfdi.ModelWarning):
        d = jtfdi.diagnose(r, log)
    det = jtfdi.Detector(r, noise_bound=0.02, dt=1e-3, monitored=5, kernel=kernel)
    steps = [
        det.update(float(t), q, tm, tj)
        for t, q, tm, tj in zip(log.t, log.q, log.tau_m, log.tau_J, strict=True)
    ]
    np.testing.assert_allclose(np.array([s.q_tilde for s in steps]), d.q_tilde, atol=1e-12)
    np.testing.assert_allclose(np.array([s.threshold for s in steps]), d.threshold, rtol=1e-9)
    assert not np.array([s.h for s in steps])[:, 5:].any()


def test_monitored_bad_values_are_clear_errors(robot) -> None:
    r = robot("panda")
    with pytest.raises(jtfdi.InputError, match=r"`monitored` must be at most the 7 joints, got 8"):
        jtfdi.Detector(r, k=10.0, noise_bound=0.0, monitored=8)
    with pytest.raises(jtfdi.InputError, match=r"`monitored` must be an int >= 1"):
        jtfdi.Detector(r, k=10.0, noise_bound=0.0, monitored=0)
    with pytest.raises(jtfdi.InputError, match=r"needs the cascade thresholds"):
        jtfdi.Detector(r, k=10.0, noise_bound=0.0, monitored=3, thresholds="paper")
