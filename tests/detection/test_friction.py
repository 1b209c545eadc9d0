"""Friction model and its identification: closed forms, bounds, files, and fits on constructed logs.

The constructed logs are built from the closed-form T(q) and Td(q, v) of ERRATA 1
(`Robot.T`, `Robot.Tdot`) with analytic velocities and accelerations; `identify`
differentiates `T(q) qd` numerically (batched axes, Savitzky-Golay), so the two
computations are independent.
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from functools import cache
from pathlib import Path

import numpy as np
import pytest

import jtfdi
from jtfdi.detection.friction import (
    PARAMETERS,
    FrictionModel,
    Identification,
    _autocorrelation_time,
    identify,
)

DATA = Path(__file__).resolve().parents[1] / "data" / "kinova"


def asymmetric(n: int = 3) -> FrictionModel:
    return FrictionModel(
        offset=np.linspace(-0.2, 0.3, n),
        coulomb_pos=np.linspace(1.5, 0.8, n),
        coulomb_neg=np.linspace(2.0, 0.6, n),
        viscous=np.linspace(1.0, 0.3, n),
        stribeck=np.linspace(0.4, -0.2, n),
        stribeck_velocity=np.linspace(0.05, 0.2, n),
        smoothing_velocity=0.01,
    )


def by_hand(m: FrictionModel, v: np.ndarray) -> np.ndarray:
    """The module docstring's equation, written out with sign-like weights s+ and s-."""
    t = np.tanh(v / m.smoothing_velocity)
    s_pos, s_neg = (1 + t) / 2, (1 - t) / 2
    return (
        m.offset
        + m.coulomb_pos * s_pos
        - m.coulomb_neg * s_neg
        + m.viscous * v
        + m.stribeck * t * np.exp(-((v / m.stribeck_velocity) ** 2))
    )


def test_torque_follows_the_equation_for_vectors_and_stacks() -> None:
    m = asymmetric()
    V = np.random.default_rng(0).normal(scale=0.3, size=(50, 3))
    np.testing.assert_allclose(m.torque(V), by_hand(m, V), rtol=0, atol=1e-12)
    np.testing.assert_allclose(m.torque(V[7]), by_hand(m, V[7]), rtol=0, atol=1e-12)
    # Far from zero it is the Coulomb level of the direction plus viscous friction.
    big = np.full(3, 5.0)
    np.testing.assert_allclose(m.torque(big), m.offset + m.coulomb_pos + 5 * m.viscous, atol=1e-9)
    np.testing.assert_allclose(m.torque(-big), m.offset - m.coulomb_neg - 5 * m.viscous, atol=1e-9)


def test_regressor_is_linear_in_the_levels() -> None:
    m = asymmetric()
    V = np.random.default_rng(1).normal(scale=0.2, size=(40, 3))
    Phi = m.regressor(V)
    assert Phi.shape == (40, 3, 4)
    np.testing.assert_allclose(np.einsum("knc,nc->kn", Phi, m.parameters), m.torque(V), atol=1e-12)
    np.testing.assert_allclose(m.level_pos, m.offset + m.coulomb_pos)
    np.testing.assert_allclose(m.level_neg, m.offset - m.coulomb_neg)
    # The levels determine the function: the symmetric split of from_parameters is the same model.
    same = FrictionModel.from_parameters(
        m.parameters, stribeck_velocity=m.stribeck_velocity, smoothing_velocity=m.smoothing_velocity
    )
    np.testing.assert_allclose(same.torque(V), m.torque(V), atol=1e-12)
    np.testing.assert_allclose(same.coulomb_pos, same.coulomb_neg)
    np.testing.assert_allclose(same.offset, (m.level_pos + m.level_neg) / 2)


def test_lipschitz_bounds_the_slope() -> None:
    m = asymmetric()
    v = np.linspace(-1, 1, 400001)
    V = np.repeat(v[:, None], 3, axis=1)
    slope = np.abs(np.diff(m.torque(V), axis=0) / np.diff(v)[:, None]).max(axis=0)
    assert np.all(slope <= m.lipschitz)
    # Coulomb and viscous alone: the bound is attained at v = 0.
    plain = FrictionModel(coulomb_pos=[1.0, 2.0], coulomb_neg=[1.0, 0.5], viscous=[0.3, 0.0])
    w = np.linspace(-0.1, 0.1, 200001)
    W = np.repeat(w[:, None], 2, axis=1)
    s = np.abs(np.diff(plain.torque(W), axis=0) / np.diff(w)[:, None]).max(axis=0)
    np.testing.assert_allclose(s, plain.lipschitz, rtol=1e-4)
    # The promise an observer uses: |f(v) - f(w)| <= L |v - w|.
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(1000, 3)), rng.normal(size=(1000, 3))
    assert np.all(np.abs(m.torque(a) - m.torque(b)) <= m.lipschitz * np.abs(a - b) + 1e-12)


def test_dict_round_trip_through_json() -> None:
    m = dataclasses.replace(asymmetric(), joint_names=("a", "b", "c"))
    back = FrictionModel.from_dict(json.loads(json.dumps(m.to_dict())))
    for name in ("offset", "coulomb_pos", "coulomb_neg", "viscous", "stribeck", "stribeck_velocity"):
        np.testing.assert_array_equal(getattr(back, name), getattr(m, name))
    assert back.joint_names == ("a", "b", "c")
    assert "tanh" in m.to_dict()["equation"]
    zero = FrictionModel.zeros(4)
    assert zero.n == 4 and np.all(zero.torque(np.ones(4)) == 0) and np.all(zero.lipschitz == 0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"coulomb_pos": [1.0, 2.0], "viscous": [1.0, 2.0, 3.0]}, "share one joint count"),
        ({"coulomb_pos": [[1.0]]}, "scalar or have shape"),
        ({"viscous": [math.nan]}, "`viscous` must be finite"),
        ({"smoothing_velocity": 0.0}, "`smoothing_velocity` must be > 0"),
        ({"stribeck_velocity": -1.0}, "`stribeck_velocity` must be > 0"),
        ({"coulomb_pos": "x"}, "`coulomb_pos` must be numeric"),
        ({"coulomb_pos": [1.0, 2.0], "joint_names": ["a"]}, "must name 2 joints"),
    ],
)
def test_bad_models(kwargs: dict, match: str) -> None:
    with pytest.raises(jtfdi.InputError, match=match):
        FrictionModel(**kwargs)


def test_bad_inputs_and_dicts() -> None:
    m = asymmetric()
    with pytest.raises(jtfdi.InputError, match=r"`qd` must have shape"):
        m.torque(np.zeros(4))
    with pytest.raises(jtfdi.InputError, match=r"`qd` must be finite"):
        m.torque(np.full((2, 3), np.inf))
    with pytest.raises(jtfdi.InputError, match="unknown FrictionModel fields"):
        FrictionModel.from_dict({**m.to_dict(), "mu": 1})
    with pytest.raises(jtfdi.InputError, match="missing"):
        FrictionModel.from_dict({"offset": [0.0]})
    with pytest.raises(jtfdi.InputError, match="not a FrictionModel"):
        FrictionModel.from_dict({**m.to_dict(), "type": "Noise"})
    with pytest.raises(jtfdi.InputError, match=r"`parameters` must have shape"):
        FrictionModel.from_parameters(np.zeros((3, 5)))


# ----------------------------------------------------------------------------- identification
@cache
def constructed(seed: int, one_way: bool = False, sigma: float = 0.02) -> tuple[jtfdi.Log, FrictionModel]:
    """A log of the Gen3 whose tau_m obeys the rotor equation with friction, plus white noise.

    q(t) is a sum of sines (analytic qd, qdd); `J (T qdd + Td qd)` from the closed forms.
    """
    robot = jtfdi.load("gen3")
    n, dt, T = robot.n, 1e-3, 3000
    rng = np.random.default_rng(seed)
    t = np.arange(T) * dt
    amp = rng.uniform(0.2, 0.5, size=(n, 2))
    w = rng.uniform(1.0, 4.0, size=(n, 2))
    phase = rng.uniform(0, 2 * np.pi, size=(n, 2))
    arg = w[None] * t[:, None, None] + phase[None]
    q = (amp * np.sin(arg)).sum(-1)
    qd = (amp * w * np.cos(arg)).sum(-1)
    qdd = -(amp * w**2 * np.sin(arg)).sum(-1)
    if one_way:
        q = q + 0.6 * t[:, None]
        qd = np.abs(qd) + 0.05
        qdd = np.gradient(qd, dt, axis=0)  # consistent with the chosen qd to O(dt^2)
    model = asymmetric(n)
    pdot = np.stack([robot.T(q[k]) @ qdd[k] + robot.Tdot(q[k], qd[k]) @ qd[k] for k in range(T)])
    tau_J = rng.normal(scale=3.0, size=(T, n))
    tau_m = tau_J + robot.J * pdot + model.torque(qd) + sigma * rng.standard_normal((T, n))
    log = jtfdi.Log(
        t=t, q=q, qd=qd, tau_m=tau_m, tau_J=tau_J, robot="gen3", joint_names=robot.joint_names, dt=dt
    )
    return log, model


def truth_of(model: FrictionModel, robot: jtfdi.Robot) -> np.ndarray:
    return np.column_stack([model.parameters, robot.J, model.load, model.scale])


@pytest.mark.parametrize("inertia", [False, True])
def test_identify_recovers_a_known_law_within_its_uncertainty(robot, inertia: bool) -> None:
    gen3 = robot("gen3")
    for seed in (0, 1):
        log, model = constructed(seed)
        fit = identify(gen3, log, inertia=inertia, stribeck_velocity=model.stribeck_velocity)
        assert isinstance(fit, Identification) and fit.notes == ()
        expect = np.ones((gen3.n, 7), dtype=bool)
        expect[:, 4] = inertia
        expect[:, 5:] = False  # no load term or scale in the law: the held-out blocks keep neither
        np.testing.assert_array_equal(fit.fitted, expect)
        z = (fit.estimate - truth_of(model, gen3))[fit.fitted] / fit.std[fit.fitted]
        assert np.abs(z).max() < 3, z
        assert np.all(fit.fit.rms_after < 1.1 * 0.02) and np.all(fit.fit.rms_after > 0.9 * 0.02)
        assert np.all(fit.fit.rms_before > 20 * fit.fit.rms_after)
        # White residuals: the effective sample size is about the sample count.
        assert np.all(fit.effective_samples > 0.5 * fit.fit.samples)
        np.testing.assert_allclose(fit.J, fit.estimate[:, 4])
        if not inertia:
            np.testing.assert_array_equal(fit.J, gen3.J)


def test_estimated_velocity_and_residual(robot) -> None:
    gen3 = robot("gen3")
    log, model = constructed(2)
    fit = identify(gen3, log, velocity="estimated", stribeck_velocity=model.stribeck_velocity)
    assert "Savitzky-Golay derivative of q" in fit.settings["velocity_source"][0]
    z = (fit.estimate - truth_of(model, gen3))[fit.fitted] / fit.std[fit.fitted]
    assert np.abs(z).max() < 4
    r = fit.residual(gen3, log)
    edge = fit.settings["window"] // 2
    assert np.sqrt(np.mean(r[edge:-edge] ** 2)) < 0.05
    # Scoring the same log repeats the fit's statistics.
    again = fit.score(gen3, log)
    np.testing.assert_allclose(again.rms_after, fit.fit.rms_after, rtol=1e-12)
    np.testing.assert_array_equal(again.samples, fit.fit.samples)


def test_one_direction_is_not_identified_and_says_so(robot) -> None:
    gen3 = robot("gen3")
    log, model = constructed(3, one_way=True)
    fit = identify(gen3, log)
    assert not fit.fitted[:, 1].any() and fit.fitted[:, 0].all()
    np.testing.assert_allclose(fit.estimate[:, 1], -fit.estimate[:, 0])
    assert np.all(np.isnan(fit.std[:, 1]))
    assert len(fit.notes) == gen3.n and all("level_neg fixed" in s for s in fit.notes)
    # The positive level still comes out right (no Stribeck term here: v >= 0.05).
    assert np.all(np.abs(fit.estimate[:, 0] - model.level_pos) < 0.05 + 4 * fit.std[:, 0])


def test_exclusions_are_counted(robot) -> None:
    gen3 = robot("gen3")
    log, _ = constructed(0)
    T = len(log)
    mask = np.zeros(T, dtype=bool)
    mask[1000:1100] = True
    per_joint = np.zeros((T, gen3.n), dtype=bool)
    per_joint[:, 2] = True  # all of joint_3
    a = identify(gen3, log, exclude=mask, min_speed=0.0)
    b = identify(gen3, [log], exclude=[per_joint], min_speed=0.0)
    left = a.settings["left_out"]["joint_1"]
    assert left["exclude"] == 100 and left["filter_edge"] == 30 and left["slow"] == 0
    assert a.fit.samples[0] == T - 130
    assert not b.joints_fitted[2] and b.missing == ("joint_3",) and b.fit.samples[2] == 0
    assert any("joint_3: not fitted" in s for s in b.notes)
    assert np.isnan(b.std[2]).all() and np.all(b.friction.torque(np.ones(gen3.n))[2] == 0)
    s = b.score(gen3, log)
    assert np.isnan(s.rms_after[2]) and not np.isnan(s.rms_before[2])
    # The default leaves out the slow samples (|v| < 5 v_eps).
    c = identify(gen3, log)
    assert c.settings["min_speed"] == pytest.approx(0.05)
    assert c.settings["left_out"]["joint_1"]["slow"] == int(np.sum(np.abs(log.qd[15:-15, 0]) < 0.05))  # type: ignore[index]


def test_identify_on_recorded_kinova_excerpts(robot) -> None:
    gen3 = robot("gen3")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        opti = jtfdi.load_log(DATA / "opti_traj_testing1.csv.gz", format="kinova")
        run = jtfdi.load_log(DATA / "RunTrajectory1.csv.gz", format="kinova")
    fit = identify(gen3, run, min_direction_samples=20)
    assert fit.missing == ("joint_1",)
    left = fit.settings["left_out"]
    assert left["joint_1"]["missing_channel"] == len(run)
    # Stale rows are left out (counted after the filter edges).
    stale = run.extra["stale"] != 0
    edge = np.zeros(len(run), dtype=bool)
    edge[:15] = edge[-15:] = True
    assert left["joint_2"]["stale"] == int(np.sum(stale & ~edge))
    # On its own samples the model explains most of tau_m - tau_J (cross-file scores: benchmarks/).
    ok = fit.joints_fitted
    assert np.all(fit.fit.rms_after[ok] < 0.5 * fit.fit.rms_before[ok])
    score = fit.score(gen3, opti)
    assert np.isnan(score.rms_after[0]) and np.all(score.samples[1:] > 0)
    json.dumps(fit.to_dict())  # JSON-able, NaN as null


def test_autocorrelation_time() -> None:
    rng = np.random.default_rng(5)
    e = rng.standard_normal(200_000)
    m = np.ones(e.size, dtype=bool)
    assert _autocorrelation_time([(e, m)]) == pytest.approx(1.0, abs=0.05)
    phi = 0.8
    x = np.empty_like(e)
    x[0] = e[0]
    for k in range(1, e.size):
        x[k] = phi * x[k - 1] + e[k]
    # AR(1): tau = (1 + phi) / (1 - phi) = 9.
    assert _autocorrelation_time([(x, m)]) == pytest.approx(9.0, rel=0.1)
    gaps = m.copy()
    gaps[::7] = False
    assert _autocorrelation_time([(np.where(gaps, x, 0.0), gaps)]) == pytest.approx(9.0, rel=0.1)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"velocity": "fast"}, "`velocity` must be one of"),
        ({"window": 30}, "`window` must be odd"),
        ({"window": 3}, "`window` must be an int >= 4"),
        ({"min_speed": -1.0}, "`min_speed` must be finite and >= 0"),
        ({"stribeck_velocity": 0.0}, "`stribeck_velocity` must be > 0"),
        ({"inertia": 1}, "`inertia` must be True or False"),
        # `exclude` goes through `masks.exclusion_masks`, as for diagnose and calibrate (a 0/1 mask
        # or intervals are taken; a number mask must hold only 0 and 1).
        ({"exclude": [None, None]}, r"`exclude` must have one entry per log \(1\), got 2"),
        ({"exclude": np.zeros(5, dtype=bool)}, r"`exclude\[0\]` must be a mask of shape"),
        ({"exclude": np.full(3000, 0.5)}, r"`exclude\[0\]` as a number mask must hold only 0 and 1"),
    ],
)
def test_bad_arguments(robot, kwargs: dict, match: str) -> None:
    log, _ = constructed(0)
    with pytest.raises(jtfdi.InputError, match=match):
        identify(robot("gen3"), log, **kwargs)


def test_bad_logs(robot) -> None:
    gen3 = robot("gen3")
    log, _ = constructed(0)
    with pytest.raises(jtfdi.InputError, match="`logs` must be"):
        identify(gen3, [])
    with pytest.raises(jtfdi.LogError, match="joints"):
        identify(robot("wrist3"), log)
    no_qd = jtfdi.Log(
        t=log.t,
        q=log.q,
        tau_m=log.tau_m,
        tau_J=log.tau_J,
        robot="gen3",
        joint_names=log.joint_names,
        dt=log.dt,
    )
    with pytest.raises(jtfdi.InputError, match="no measured `qd`"):
        identify(gen3, no_qd, velocity="measured")
    short = jtfdi.Log(
        t=log.t[:10],
        q=log.q[:10],
        tau_m=log.tau_m[:10],
        tau_J=log.tau_J[:10],
        robot="gen3",
        joint_names=log.joint_names,
        dt=log.dt,
    )
    with pytest.raises(jtfdi.InputError, match="fewer than `window`"):
        identify(gen3, short)
    jitter = log.t.copy()
    jitter[100:] += 2e-4
    uneven = jtfdi.Log(
        t=jitter,
        q=log.q,
        tau_m=log.tau_m,
        tau_J=log.tau_J,
        robot="gen3",
        joint_names=log.joint_names,
        dt=log.dt,
    )
    with pytest.raises(jtfdi.InputError, match="not uniformly sampled"):
        identify(gen3, uneven)


def test_parameter_names() -> None:
    assert PARAMETERS == ("level_pos", "level_neg", "viscous", "stribeck", "J", "load", "scale")


def real_data_benchmark():
    """benchmarks/real_data_kinova.py as a module (benchmarks/ is not a package)."""
    import importlib.util
    import sys

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "real_data_kinova.py"
    spec = importlib.util.spec_from_file_location("real_data_kinova", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve their module
    spec.loader.exec_module(module)
    return module


def test_real_data_benchmark_runs_on_the_excerpts(robot) -> None:
    bench = real_data_benchmark()
    text = bench.section(DATA)
    assert text.startswith("## Real data: Kinova Gen3") and "| joint_7 |" in text
    (fold, _) = bench.rotations(DATA, robot("gen3"))
    assert fold.train == "opti_traj_testing1" and fold.test == "RunTrajectory1"
    # Semi-synthetic fault: +A on the logged tau_m is f = -A in the rotor equation.
    log = fold.test_log
    t0 = float(log.t[100])
    faulty = bench.inject_step(log, "joint_4", 3.0, t0)
    assert faulty.f is not None and faulty.tau_m is not None and log.tau_m is not None
    np.testing.assert_array_equal(faulty.tau_m[:100], log.tau_m[:100])
    np.testing.assert_allclose(faulty.tau_m[100:, 3] - log.tau_m[100:, 3], 3.0, rtol=0, atol=1e-13)
    assert np.all(faulty.f[100:, 3] == -3.0) and np.all(faulty.f[:100] == 0) and np.all(faulty.f[:, :3] == 0)
    delta = fold.fixed.residual(robot("gen3"), faulty) - fold.fixed.residual(robot("gen3"), log)
    np.testing.assert_allclose(delta[100:, 3], 3.0, atol=1e-12)
    np.testing.assert_allclose(delta[:100], 0.0, atol=1e-12)
    assert faulty.metadata["injected_fault"]["joint_name"] == "joint_4" and len(faulty.fault_labels) == 1
    cases = list(bench.injection_cases(log, [2.0, -2.0], t0))
    assert len(cases) == 2 * 6  # joint_1 has no tau_J in RunTrajectory1
    with pytest.raises(jtfdi.InputError, match="not in the log"):
        bench.inject_step(log, "joint_9", 1.0, t0)
    with pytest.raises(jtfdi.InputError, match="after the log's end"):
        bench.inject_step(log, 0, 1.0, 1e3)


def test_real_data_detection_helpers_on_the_excerpts(robot) -> None:
    bench = real_data_benchmark()
    log = bench.load_recordings(DATA)["opti_traj_testing1"]
    events = np.asarray(log.extra["stale_sample"]) != 0
    assert events.any()
    # blank_mask against a plain loop: each event row of a joint and `rows` after, that joint only.
    expected = np.zeros_like(events)
    for k in range(len(log)):
        for i in range(log.n):
            if events[max(0, k - 3) : k + 1, i].any():
                expected[k, i] = True
    np.testing.assert_array_equal(bench.blank_mask(log, rows=3), expected)
    # log_rows: every per-sample array is the slice, the rows are recorded.
    part = bench.log_rows(log, 40, 140)
    np.testing.assert_array_equal(part.t, log.t[40:140])
    np.testing.assert_array_equal(part.tau_J, np.asarray(log.tau_J)[40:140])
    np.testing.assert_array_equal(part.extra["stale_sample"], np.asarray(log.extra["stale_sample"])[40:140])
    assert part.metadata["rows"] == [40, 140]
    with pytest.raises(jtfdi.InputError, match="not inside"):
        bench.log_rows(log, 100, 100)
    # drop_stale_rows keeps exactly the rows without an event, in order.
    kept = bench.drop_stale_rows(log)
    keep = [k for k in range(len(log)) if not events[k].any()]
    np.testing.assert_array_equal(kept.t, log.t[keep])
    np.testing.assert_array_equal(kept.q, np.asarray(log.q)[keep])
    # reversals: a hand-made velocity that turns at rows 3 and 7 (row 5 too slow to count).
    qd = np.zeros((10, log.n))
    qd[:, 0] = [1, 1, 1, -1, -1, 0.0, -1, 1, 1, 1]
    assert bench.reversals(dataclasses.replace(bench.log_rows(log, 0, 10), qd=qd))[0] == [3, 7]
