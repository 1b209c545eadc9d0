"""The friction model's optional terms (load-dependent Coulomb, Stribeck), their held-out selection,
non-physical fits, the readers' stale flags, and the torque-sensor lag (jtfdi.detection.friction).

The logs are constructed so that the truth is known: `q(t)` a sum of sines (analytic `qd`, `qdd`),
`tau_m = tau_J + J d/dt(T qd) + f_fric(qd, tau_J) + noise` with `d/dt(T qd)` from the closed forms
(`Robot.T`, `Robot.Tdot`), and a smooth `tau_J`.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import warnings
from functools import cache

import numpy as np
import pytest

import jtfdi
from jtfdi.detection import align_torque, estimate_lag
from jtfdi.detection.friction import FrictionModel, identify

SIGMA = 0.02


@cache
def gen3() -> jtfdi.Robot:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        return jtfdi.load("gen3")


def law(n: int, load: float) -> FrictionModel:
    return FrictionModel(
        offset=np.linspace(-0.2, 0.3, n),
        coulomb_pos=np.linspace(1.5, 0.8, n),
        coulomb_neg=np.linspace(1.4, 0.9, n),
        viscous=np.linspace(1.0, 0.3, n),
        smoothing_velocity=0.01,
        load=np.full(n, load),
        load_range=np.full(n, 20.0),
    )


def motion(seed: int, T: int = 4000) -> tuple[np.ndarray, ...]:
    robot = gen3()
    n, dt = robot.n, 1e-3
    rng = np.random.default_rng(seed)
    t = np.arange(T) * dt
    amp = rng.uniform(0.2, 0.5, size=(n, 2))
    w = rng.uniform(1.0, 4.0, size=(n, 2))
    phase = rng.uniform(0, 2 * np.pi, size=(n, 2))
    arg = w[None] * t[:, None, None] + phase[None]
    q = (amp * np.sin(arg)).sum(-1)
    qd = (amp * w * np.cos(arg)).sum(-1)
    qdd = -(amp * w**2 * np.sin(arg)).sum(-1)
    pdot = np.stack([robot.T(q[k]) @ qdd[k] + robot.Tdot(q[k], qd[k]) @ qd[k] for k in range(T)])
    # A smooth joint torque (the load the drive transmits), a few Hz, up to about 10 N m.
    ta = rng.uniform(3.0, 8.0, size=(n, 2))
    tw = rng.uniform(2.0, 6.0, size=(n, 2))
    tau_J = (ta * np.sin(tw[None] * t[:, None, None] + phase[None])).sum(-1)
    return t, q, qd, pdot, tau_J, rng.standard_normal((T, n))


def log_of(seed: int, model: FrictionModel, *, J_sign: float = 1.0, T: int = 4000) -> jtfdi.Log:
    robot = gen3()
    t, q, qd, pdot, tau_J, noise = motion(seed, T)
    tau_m = tau_J + J_sign * robot.J * pdot + model.torque(qd, tau_J) + SIGMA * noise
    return jtfdi.Log(
        t=t, q=q, qd=qd, tau_m=tau_m, tau_J=tau_J, robot="gen3", joint_names=robot.joint_names, dt=1e-3
    )


# ------------------------------------------------------------------------------- the model
def test_load_term_follows_its_equation_and_needs_tau_J() -> None:
    m = law(3, 0.05)
    rng = np.random.default_rng(0)
    v, tj = rng.normal(size=(50, 3)), rng.normal(scale=10.0, size=(50, 3))
    t = np.tanh(v / 0.01)
    by_hand = (
        m.offset
        + m.coulomb_pos * (1 + t) / 2
        - m.coulomb_neg * (1 - t) / 2
        + 0.05 * np.abs(tj) * t
        + m.viscous * v
    )
    np.testing.assert_allclose(m.torque(v, tj), by_hand, rtol=1e-13, atol=1e-13)
    assert m.has_load and not law(3, 0.0).has_load
    with pytest.raises(jtfdi.InputError, match="load-dependent Coulomb term: pass the measured `tau_J`"):
        m.torque(v)
    with pytest.raises(jtfdi.InputError, match="`tau_J` must have the shape of `qd`"):
        m.torque(v, tj[:, :2])
    # The slope bound covers the load term up to load_range (finite differences at |tau_J| = 20).
    x = np.linspace(-0.05, 0.05, 20001)
    for i in range(3):
        f = [dataclasses.replace(m).torque(np.full(3, xi), np.full(3, 20.0))[i] for xi in x[::50]]
        slope = np.max(np.abs(np.diff(f) / np.diff(x[::50])))
        assert slope <= m.lipschitz[i] * (1 + 1e-9)
    round_trip = FrictionModel.from_dict(m.to_dict())
    np.testing.assert_array_equal(round_trip.load, m.load)
    np.testing.assert_array_equal(round_trip.load_range, m.load_range)


# ------------------------------------------------------------------------------- identification
def test_identify_keeps_a_load_term_the_held_out_data_support() -> None:
    robot = gen3()
    truth = law(robot.n, 0.04)
    fit = identify(robot, log_of(3, truth))
    assert fit.fitted[:, 5].all(), fit.selection
    z = (fit.estimate[:, 5] - 0.04) / fit.std[:, 5]
    assert np.abs(z).max() < 3, z
    for name in robot.joint_names:
        record = next(r for r in fit.selection[name] if r["term"] == "load")
        assert record["kept"] and record["gain"] > 2 * record["gain_se"] > 0
        assert record["heldout_mse_with"] < record["heldout_mse_without"]
    np.testing.assert_allclose(fit.friction.load, fit.estimate[:, 5])
    # The held-out residual of the final model is the noise.
    np.testing.assert_allclose(fit.heldout_mse, SIGMA**2, rtol=0.2)
    # Scored on another log of the same law, the model with the term leaves the noise.
    other = fit.score(robot, log_of(4, truth))
    assert np.all(other.rms_after < 1.2 * SIGMA)
    without = identify(robot, log_of(3, truth), terms=())
    assert not without.fitted[:, 5].any()
    assert np.all(without.score(robot, log_of(4, truth)).rms_after > 3 * SIGMA)


def test_identify_keeps_a_torque_scale_the_data_hold() -> None:
    """A motor torque constant off by 3 %: `tau_m` carries 0.03 tau_J more; the scale G finds it."""
    robot = gen3()
    truth = dataclasses.replace(law(robot.n, 0.0), scale=np.full(robot.n, 0.03))
    fit = identify(robot, log_of(10, truth))
    assert fit.fitted[:, 6].all() and not fit.fitted[:, 5].any(), fit.selection
    assert np.abs((fit.estimate[:, 6] - 0.03) / fit.std[:, 6]).max() < 3
    np.testing.assert_allclose(fit.friction.scale, fit.estimate[:, 6])
    _, _, qd, _, tau_J, _ = motion(10)
    np.testing.assert_allclose(
        truth.torque(qd, tau_J) - law(robot.n, 0.0).torque(qd), 0.03 * tau_J, rtol=1e-12, atol=1e-12
    )


def test_identify_drops_terms_the_held_out_data_do_not_support() -> None:
    robot = gen3()
    fit = identify(robot, log_of(5, law(robot.n, 0.0)))
    assert not fit.fitted[:, 5:].any() and not fit.fitted[:, 3].any() and not fit.ripple
    for records in fit.selection.values():
        assert {r["term"] for r in records} == {"load", "scale", "stribeck", "ripple"}
        assert not any(r["kept"] for r in records)
    with pytest.raises(jtfdi.InputError, match="`terms` must be 'auto' or a sequence"):
        identify(robot, log_of(5, law(robot.n, 0.0)), terms=("coulomb",))
    with pytest.raises(jtfdi.InputError, match="`ripple_harmonics` must be positive integers"):
        identify(robot, log_of(5, law(robot.n, 0.0)), ripple_harmonics=(0,))


def test_a_negative_rotor_inertia_is_refused_and_said() -> None:
    """Issue 19: identify returned a negative J (Gen3 joint 4) without a word."""
    robot = gen3()
    fit = identify(robot, log_of(6, law(robot.n, 0.0), J_sign=-1.0), inertia=True, terms=())
    assert len(fit.flags) == robot.n and all(
        "is not positive (non-physical): refused" in f for f in fit.flags
    )
    assert not fit.fitted[:, 4].any()
    np.testing.assert_array_equal(fit.J, robot.J)
    honest = identify(robot, log_of(6, law(robot.n, 0.0)), inertia=True, terms=())
    assert honest.flags == () and honest.fitted[:, 4].all()


def test_stale_samples_flagged_by_the_reader_are_left_out() -> None:
    """`extra["stale_sample"]` (the readers' per-joint flag, float) is honoured like `exclude=`."""
    robot = gen3()
    clean = log_of(7, law(robot.n, 0.0))
    rng = np.random.default_rng(1)
    flags = np.zeros((len(clean), robot.n))
    flags[rng.choice(np.arange(100, len(clean) - 100), 40, replace=False)] = 1.0
    assert clean.tau_m is not None
    glitched = dataclasses.replace(clean, tau_m=clean.tau_m + 50.0 * flags, extra={"stale_sample": flags})
    fit = identify(robot, glitched, terms=())
    reference = identify(robot, clean, exclude=flags != 0, terms=())
    np.testing.assert_allclose(fit.estimate, reference.estimate, rtol=1e-12, atol=1e-12)
    assert fit.settings["left_out"][robot.joint_names[0]]["stale"] == 40
    assert reference.settings["left_out"][robot.joint_names[0]]["exclude"] == 40


# ------------------------------------------------------------------------------- lag
def test_estimate_lag_finds_a_known_lag_and_align_undoes_it() -> None:
    robot = gen3()
    clean = log_of(8, law(robot.n, 0.0))
    assert clean.tau_J is not None
    lag = np.array([0, 2, 3, 5, 6, 8, 4])
    late = np.column_stack(
        [
            np.concatenate([np.full(d, clean.tau_J[0, i]), clean.tau_J[: len(clean) - d, i]])
            for i, d in enumerate(lag)
        ]
    )
    lagged = dataclasses.replace(clean, tau_J=late)
    found = estimate_lag(robot, lagged, max_lag=0.01, terms=())
    np.testing.assert_array_equal(found.samples, lag)
    np.testing.assert_allclose(found.seconds, lag * 1e-3)
    assert found.cost == pytest.approx(8e-3) and "8 ms of delay" in str(found)
    aligned = found.align(lagged)
    assert len(aligned) == len(clean) - 8
    np.testing.assert_array_equal(aligned.tau_J, clean.tau_J[: len(clean) - 8])
    np.testing.assert_array_equal(aligned.tau_m, clean.tau_m[: len(clean) - 8])
    assert aligned.metadata["tau_J_lag_samples"] == lag.tolist()
    with pytest.raises(jtfdi.InputError, match="must be >= 0"):
        align_torque(clean, -1)
    with pytest.raises(jtfdi.InputError, match="leaves nothing"):
        align_torque(clean, len(clean))


# ------------------------------------------------------------------------------- the detectors
KERNELS = ["python"] + (["numba"] if importlib.util.find_spec("numba") else [])


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("where", ["measured", "estimated"])
def test_detectors_compensate_the_load_term_as_a_known_input(kernel: str, where: str) -> None:
    """Second formulation: a model with a load term on the log equals the model without it on a
    log whose `tau_m` has the load term taken out by hand (at the measured velocity)."""
    robot = gen3()
    model = law(robot.n, 0.03)
    if where == "estimated":  # a smooth sign wide enough for the observer's own velocity (Lip/J < k)
        model = dataclasses.replace(model, smoothing_velocity=np.full(robot.n, 1.0))
    log = log_of(9, model, T=800)
    assert log.tau_m is not None and log.tau_J is not None and log.qd is not None
    plain = dataclasses.replace(model, load=np.zeros(robot.n))
    t = np.tanh(log.qd / model.smoothing_velocity)
    by_hand = dataclasses.replace(log, tau_m=log.tau_m - model.load * np.abs(log.tau_J) * t)
    options = {"noise_bound": 0.1, "dt": 1e-3, "k": 100.0, "friction_velocity": "measured"}
    if where == "measured":
        a = jtfdi.diagnose(robot, log, friction=model, **options)
        b = jtfdi.diagnose(robot, by_hand, friction=plain, **options)
        np.testing.assert_allclose(a.q_tilde, b.q_tilde, rtol=0, atol=1e-12)
    det = jtfdi.Detector(robot, friction=model, kernel=kernel, **{**options, "friction_velocity": where})
    ref = jtfdi.Detector(robot, friction=model, kernel="python", **{**options, "friction_velocity": where})
    batch = jtfdi.diagnose(robot, log, friction=model, **{**options, "friction_velocity": where})
    for k in range(0, 600):
        qd = log.qd[k] if where == "measured" else None
        s = det.update(float(log.t[k]), log.q[k], log.tau_m[k], log.tau_J[k], qd)
        r = ref.update(float(log.t[k]), log.q[k], log.tau_m[k], log.tau_J[k], qd)
        np.testing.assert_allclose(s.q_tilde, r.q_tilde, rtol=1e-9, atol=1e-13)
        np.testing.assert_allclose(s.q_tilde, batch.q_tilde[k], rtol=1e-7, atol=1e-12)
    assert math.isfinite(float(np.max(np.abs(batch.q_tilde))))
