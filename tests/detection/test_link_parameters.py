"""identify_link: a robot whose link masses differ from its URDF, simulated with sensor offsets.

The truth is an independent URDF (the same chain, masses scaled by 1.3) simulated by
jtfdi.simulate; the identified model is checked against Pinocchio's RNEA on the true
model at states of another run, and the offsets against the ones injected.
"""

from __future__ import annotations

import dataclasses
import math
import re
import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import jtfdi
from jtfdi.detection import LinkObserver, LinkParameters, identify_link
from jtfdi.detection.link.parameters import consistency_problems
from jtfdi.exceptions import LinkIdentificationError
from jtfdi.model.dynamics import rotor_model
from jtfdi.model.synthetic import random_chain_urdf
from jtfdi.simulation.faults import StepFault

OFFSETS = np.array([0.3, -0.2, 0.1, 0.05])


@pytest.fixture(scope="module")
def arms(tmp_path_factory: pytest.TempPathFactory) -> tuple[jtfdi.Robot, jtfdi.Robot, list[jtfdi.Log]]:
    folder = tmp_path_factory.mktemp("arms")
    text = random_chain_urdf(4, seed=3)
    heavier = re.sub(r'mass value="([^"]+)"', lambda m: f'mass value="{float(m.group(1)) * 1.3!r}"', text)
    assert heavier != text
    (folder / "nominal.urdf").write_text(text)
    (folder / "true.urdf").write_text(heavier)
    nominal = jtfdi.from_urdf(folder / "nominal.urdf", rotor_inertia=5e-5)
    true = jtfdi.from_urdf(folder / "true.urdf", rotor_inertia=5e-5)
    faults = [StepFault(i, float(OFFSETS[i]), 0.0, kind="sensor") for i in range(4)]
    logs = [jtfdi.simulate(true, 5.0, 1e-3, faults=faults, seed=s, alpha=1.0) for s in range(2)]
    return nominal, true, logs


def identified(arms: tuple, **options: object) -> LinkParameters:
    nominal, _, logs = arms
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        return identify_link(nominal, logs, **options)


def test_offsets_and_torques_recovered(arms: tuple) -> None:
    nominal, true, _ = arms
    p = identified(arms)
    np.testing.assert_allclose(p.offsets, OFFSETS, atol=5e-3)
    assert np.all(p.fit.rms_identified < 1e-3)
    assert np.all(p.fit.rms_identified < p.fit.rms_nominal / 20)
    assert p.fit.rank < p.fit.unknowns == 44 and p.fit.held_out > 0
    # Pinocchio's RNEA of the true model at the states of another run (accelerations by
    # differencing the simulated true velocity), against the identified observer model.
    other = jtfdi.simulate(true, 2.0, 1e-3, seed=7, alpha=1.0)
    assert other.v_true is not None and other.q_true is not None
    acc = np.gradient(other.v_true, 1e-3, axis=0)
    m_true, m_id, m_nom = rotor_model(true, "exact"), p.observer_model(nominal), rotor_model(nominal, "exact")
    d_true, d_id, d_nom = m_true.createData(), m_id.createData(), m_nom.createData()
    err, err_nom = [], []
    for k in range(50, len(other) - 50, 25):
        q, v, a = other.q_true[k], other.v_true[k], acc[k]
        tau = pin.rnea(m_true, d_true, q, v, a)
        err.append(pin.rnea(m_id, d_id, q, v, a) - tau)
        err_nom.append(pin.rnea(m_nom, d_nom, q, v, a) - tau)
    assert np.abs(err).max() < 5e-3
    assert np.abs(err_nom).max() > 20 * np.abs(err).max()


def test_apply_gives_the_links(arms: tuple) -> None:
    nominal, _, _ = arms
    p = identified(arms)
    model = p.apply(nominal.model)
    got = np.array([model.inertias[i].toDynamicParameters() for i in range(1, 5)])
    np.testing.assert_allclose(got, p.parameters, rtol=1e-9, atol=1e-12)
    assert nominal.model.inertias[1].mass == pytest.approx(p.nominal[0, 0])  # the robot is untouched


def test_link_observer_uses_parameters(arms: tuple) -> None:
    nominal, _, logs = arms
    p = identified(arms)
    log = logs[1]
    plain = LinkObserver(nominal, velocity="true", sampling="held").residual(log)
    tuned = LinkObserver(nominal, velocity="true", sampling="held", parameters=p).residual(log)
    settled = log.t > 0.5
    # Fault free: the tuned residual is ~0; the nominal one carries the offsets and the mass error.
    assert np.abs(tuned.r[settled]).max() < 0.03
    assert np.abs(plain.r[settled]).max() > 10 * np.abs(tuned.r[settled]).max()
    step = LinkObserver(nominal, velocity="true", sampling="held", parameters=p)
    assert log.v_true is not None
    for k in range(3):
        last = step.update(float(log.t[k]), log.q[k], log.v_true[k], log.tau_J[k])
    np.testing.assert_allclose(last.r, tuned.r[2], atol=1e-12)
    with pytest.raises(jtfdi.InputError, match="not both"):
        LinkObserver(nominal, parameters=p, model=nominal.model)
    with pytest.raises(jtfdi.InputError, match="LinkParameters"):
        LinkObserver(nominal, parameters="p")  # type: ignore[arg-type]


def test_physical_consistency(arms: tuple) -> None:
    nominal, _, logs = arms
    with pytest.warns(jtfdi.ModelWarning, match="not physical"):
        loose = identify_link(nominal, logs)
    assert not loose.consistent and loose.problems
    assert loose.problems == tuple(consistency_problems(loose.parameters, nominal.joint_names))
    with pytest.raises(LinkIdentificationError, match="not physical"):
        identify_link(nominal, logs, physical="refuse")
    shrunk = identified(arms, physical="shrink")
    assert shrunk.consistent and shrunk.shrinkage > 0 and not consistency_problems(shrunk.parameters, "abcd")


def test_consistency_rules() -> None:
    good = pin.Inertia(2.0, np.array([0.1, 0.0, 0.05]), np.diag([0.02, 0.03, 0.04])).toDynamicParameters()
    assert consistency_problems(good[None], ["j"]) == []
    negative = good.copy()
    negative[0] = -1.0
    assert "mass" in consistency_problems(negative[None], ["j"])[0]
    # Principal moments 0.01, 0.01, 0.05 about the centre of mass: positive, not a body.
    thin = pin.Inertia(1.0, np.zeros(3), np.eye(3) * 0.01).toDynamicParameters()
    thin[9] = 0.05
    assert "triangle" in consistency_problems(thin[None], ["j"])[0]
    flat = pin.Inertia(1.0, np.zeros(3), np.eye(3) * 0.01).toDynamicParameters()
    flat[4] = -0.01
    assert "positive definite" in consistency_problems(flat[None], ["j"])[0]


def test_round_trip(arms: tuple) -> None:
    p = identified(arms)
    q = LinkParameters.from_dict(p.to_dict())
    for name in ("parameters", "nominal", "offsets"):
        np.testing.assert_array_equal(getattr(q, name), getattr(p, name))
    np.testing.assert_array_equal(q.fit.rms_identified, p.fit.rms_identified)
    assert (q.problems, q.method, q.fit.rank) == (p.problems, p.method, p.fit.rank)
    bad = p.to_dict()
    bad["offsets"] = [0.0]
    with pytest.raises(jtfdi.InputError, match="offsets"):
        LinkParameters.from_dict(bad)
    with pytest.raises(jtfdi.InputError, match="to_dict"):
        LinkParameters.from_dict({})


def test_bad_input(arms: tuple, tmp_path: Path) -> None:
    nominal, _, logs = arms
    with pytest.raises(jtfdi.InputError, match="empty"):
        identify_link(nominal, [])
    with pytest.raises(jtfdi.InputError, match="physical"):
        identify_link(nominal, logs, physical="maybe")  # type: ignore[arg-type]
    with pytest.raises(jtfdi.InputError, match="holdout"):
        identify_link(nominal, logs, holdout=1.5)
    with pytest.raises(jtfdi.InputError, match="one entry per log"):
        identify_link(nominal, logs, exclude=[None])
    with pytest.raises(jtfdi.LogError):
        identify_link(jtfdi.load("wrist3"), logs)
    with pytest.raises(LinkIdentificationError, match="too little data"):
        identify_link(nominal, logs, exclude=[[(0.0, 4.95)], [(0.0, 4.95)]])


def test_calibrate_learns_and_runs_the_link_part_on_identified_links(arms: tuple, tmp_path: Path) -> None:
    """`jtfdi.calibrate(..., link_parameters=)`: thresholds learned on the identified links are lower
    than on the URDF's (the heavier links and the offsets are no longer unexplained), the file keeps
    them, and diagnose runs the link side with them (a far smaller residual on a new run of the true arm)."""
    nominal, true, logs = arms
    p = identified(arms)
    link_only = [
        jtfdi.Log(
            robot=log.robot,
            joint_names=log.joint_names,
            dt=log.dt,
            t=log.t,
            q=log.q,
            tau_J=log.tau_J,
            tau_m=None,
        )
        for log in logs
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        plain = jtfdi.calibrate(nominal, link_only)
        cal = jtfdi.calibrate(nominal, link_only, link_parameters=p)
    assert plain.link is not None and cal.link is not None and plain.rotor is None
    assert cal.link.parameters is p and cal.link_parameters is not None
    assert np.all(cal.link.threshold < plain.link.threshold / 5)
    back = jtfdi.Calibration.load(cal.save(tmp_path / "cal.json"))
    assert back.link is not None and back.link.parameters is not None
    np.testing.assert_array_equal(back.link.parameters.offsets, p.offsets)
    np.testing.assert_array_equal(back.link.threshold, cal.link.threshold)
    clean = jtfdi.simulate(
        true,
        3.0,
        1e-3,
        seed=11,
        alpha=1.0,
        faults=[StepFault(i, float(OFFSETS[i]), 0.0, kind="sensor") for i in range(4)],
    )
    clean = jtfdi.Log(
        robot=clean.robot,
        joint_names=clean.joint_names,
        dt=clean.dt,
        t=clean.t,
        q=clean.q,
        tau_J=clean.tau_J,
        tau_m=None,
    )
    d = jtfdi.diagnose(nominal, clean, calibration=back)
    d_plain = jtfdi.diagnose(nominal, clean, calibration=plain)
    assert d.link is not None and d_plain.link is not None
    # On another run of the true arm the identified links leave a residual far below the URDF's.
    assert np.max(np.abs(d.link.corrected)) < np.max(np.abs(d_plain.link.corrected)) / 5
    with pytest.raises(jtfdi.detection.CalibrationError, match="link_parameters"):
        jtfdi.calibrate(nominal, link_only, link_parameters={"offsets": [0, 0, 0, 0]})


def test_motion_features_are_the_residuals_filter_written_out() -> None:
    """`motion_features` (lfilter over runs of equal steps) against the recursion sample by sample,
    across a gap and a change of rate, and `MotionScale` (the streaming path) against both."""
    from jtfdi.detection.link.parameters import (
        DT_REF,
        SLOW_MEMORY,
        MotionScale,
        motion_features,
        motion_sigma,
    )

    rng = np.random.default_rng(5)
    steps = np.r_[np.full(400, 1e-3), 0.05, np.full(300, 1e-3), np.full(200, 2e-3)]
    t = np.concatenate([[0.0], np.cumsum(steps)])
    v = rng.normal(size=(t.size, 2))
    K = 25.0
    f = motion_features(t, v, K)
    fast = np.zeros(4)
    slow = np.zeros(4)
    assert np.allclose(f[0], [1.0, 1.0, *fast, *slow])
    for k in range(1, t.size):
        h = t[k] - t[k - 1]
        x = np.r_[v[k] ** 2, ((v[k] - v[k - 1]) / h) ** 2]
        a, b = math.exp(-K * h), math.exp(-h / SLOW_MEMORY)
        fast = a * fast + (1 - a) * x
        slow = b * slow + (1 - b) * x
        np.testing.assert_allclose(f[k], [1.0, (DT_REF / h) ** 2, *fast, *slow], rtol=1e-9, atol=1e-12)
    scale = rng.uniform(size=(2, f.shape[1]))
    stream = MotionScale(scale, K)
    live = np.array([stream.step(float(t[k]), v[k]) for k in range(t.size)])
    np.testing.assert_allclose(live, motion_sigma(scale, f), rtol=1e-9)


def test_link_thresholds_follow_the_motion_across_rates(arms: tuple) -> None:
    """The URDF's links miss 30 % of the mass: the link residual's error grows with the motion
    (M qdd, C qd), so the learned thresholds do too (`link_scale=True`): higher where the
    held-out run's error is large than where it is small, no false alarm on it, the same thresholds
    live (`LinkObserver.update`) as in batch; and one calibration learns from 1 ms and 2 ms logs."""
    nominal, true, logs = arms

    def link_only(log: jtfdi.Log, every: int = 1) -> jtfdi.Log:
        return jtfdi.Log(
            robot=log.robot,
            joint_names=log.joint_names,
            dt=log.dt * every,
            t=log.t[::every],
            q=log.q[::every],
            tau_J=log.tau_J[::every],
            tau_m=None,
        )

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        cal = jtfdi.calibrate(nominal, [link_only(logs[0]), link_only(logs[1], 2)], link_scale=True)
        flat = jtfdi.calibrate(nominal, [link_only(logs[0]), link_only(logs[1], 2)])
    assert cal.link is not None and cal.link.scale is not None and flat.link is not None
    assert flat.link.scale is None and cal.dt == pytest.approx(1e-3)
    assert any("several sample periods" in note for note in cal.notes)
    with pytest.raises(jtfdi.CalibrationError, match="calibrate per rate"):
        jtfdi.calibrate(nominal, [logs[0], dataclasses.replace(logs[1], t=logs[1].t * 2, dt=2e-3)])
    held = link_only(
        jtfdi.simulate(
            true,
            3.0,
            1e-3,
            seed=11,
            alpha=1.0,
            faults=[StepFault(i, float(OFFSETS[i]), 0.0, kind="sensor") for i in range(4)],
        )
    )
    d = jtfdi.diagnose(nominal, held, calibration=cal)
    assert d.link is not None and d.link.threshold is not None and not d.link_episodes
    thr = np.asarray(d.link.threshold)
    assert thr.shape == d.link.r.shape
    # Where the held-out run's residual (the model error: it has no contact) is largest, the
    # thresholds are higher than where it is smallest, joint by joint.
    err = np.abs(d.link.corrected)
    ready = d.link.ready
    for i in range(nominal.n):
        e, th = err[ready, i], thr[ready, i]
        big, small = e > np.quantile(e, 0.9), e < np.quantile(e, 0.1)
        assert th[big].mean() > 1.1 * th[small].mean()
    obs = LinkObserver(
        nominal, cal.link.K, velocity="difference", bias=cal.link.bias, threshold=cal.link, initial="zero"
    )
    res = obs.residual(held)
    v = res.velocity
    assert v is not None
    live = np.array(
        [obs.update(held.t[k], held.q[k], v[k], held.tau_J[k]).threshold for k in range(len(held))]
    )
    np.testing.assert_allclose(live, np.broadcast_to(res.threshold, live.shape), rtol=1e-9)


def test_a_motion_scaled_threshold_at_rest_is_not_below_the_data_s_quietest_stretches(arms: tuple) -> None:
    """Learned on motion alone (the simulated runs never rest), the fitted variance's intercept
    says little about rest: the threshold at rest must still be at least the level times the
    root of the 5 % quantile of the residual's mean square over 0.1 s windows (a second
    computation of the floor, from `diagnose`'s corrected residual under the constant rule)."""
    nominal, _, logs = arms

    def link_only(log: jtfdi.Log) -> jtfdi.Log:
        return jtfdi.Log(
            robot=log.robot,
            joint_names=log.joint_names,
            dt=log.dt,
            t=log.t,
            q=log.q,
            tau_J=log.tau_J,
            tau_m=None,
        )

    train = [link_only(log) for log in logs]
    assert min(float(np.abs(np.diff(log.q, axis=0)).sum(axis=1).min()) for log in train) > 0  # never at rest
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        cal = jtfdi.calibrate(nominal, train, link_scale=True)
        flat = jtfdi.calibrate(nominal, train)
        residuals = [jtfdi.diagnose(nominal, log, calibration=flat).link for log in train]
    assert cal.link is not None and cal.link.level is not None
    windows = []
    for res in residuals:
        assert res is not None
        c2 = np.where(res.ready[:, None], res.corrected, np.nan) ** 2
        W = 100  # 0.1 s at 1 kHz
        for k in range(0, c2.shape[0] - W, 10):
            block = c2[k : k + W]
            if np.all(np.isfinite(block)):
                windows.append(block.mean(axis=0))
    quiet = np.quantile(np.array(windows), 0.05, axis=0)
    assert np.all(cal.link.threshold >= 0.9 * cal.link.level * np.sqrt(quiet)), (cal.link.threshold, quiet)
