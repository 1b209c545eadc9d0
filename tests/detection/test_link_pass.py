"""The compiled link-side pass against the reference path, and the restart after a gap."""

from __future__ import annotations

import math
import warnings
from dataclasses import replace
from functools import cache

import numpy as np
import pytest

import jtfdi
from jtfdi.detection.link import LinkObserver, LinkResidual, SlowBias
from jtfdi.detection.link.observer import LinkStep

K = 50.0
#: A bias that freezes on touches, re-anchors on a steady step within the log, starts quickly.
BIAS = SlowBias(time_constant=1.0, hold=0.05, init_time=0.05, steady_time=0.15, steady_band=1.0)


@cache
def arm(name: str) -> jtfdi.Robot:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        return jtfdi.model.random_chain(6, seed=3) if name == "random" else jtfdi.load(name)


def hard_log(robot: jtfdi.Robot, seed: int = 1) -> tuple[jtfdi.Log, int]:
    """A log with all that the loop must survive; returns it and the index of the sample after the gap.

    A touch (a bump of `tau_J` on the last joint but one, 0.35-0.55 s), a steady offset step
    (0.8 s on), stale samples (rows repeating the previous `q` and `tau_J`), an absurd sample,
    and a gap of 60 ms at 1.1 s.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        log = jtfdi.simulate(robot, 1.6, 1e-3, noise=jtfdi.Noise(torque_std=0.01), seed=seed)
    t, q, tau, v = log.t.copy(), log.q.copy(), log.tau_J.copy(), log.v_true.copy()
    j = robot.n - 2
    tau[:, j] += 3.0 * np.clip(np.sin(math.pi * (t - 0.35) / 0.2), 0.0, None) * ((t > 0.35) & (t < 0.55))
    tau[t >= 0.8, 1] += 0.8
    for k in (300, 301, 302, 700, 701):  # stale: the logger wrote the previous state again
        q[k], tau[k] = q[k - 1], tau[k - 1]
    tau[650, 0] = 3.4e38
    keep = (t < 1.1) | (t >= 1.16)
    gap = int(np.flatnonzero(t >= 1.16)[0] - np.count_nonzero(~keep))
    fields = {"t": t[keep], "q": q[keep], "tau_m": log.tau_m[keep], "tau_J": tau[keep], "v_true": v[keep]}
    return jtfdi.Log(robot=log.robot, joint_names=log.joint_names, dt=log.dt, **fields), gap


def assert_same(a: LinkResidual, b: LinkResidual, tol: float) -> None:
    for name in ("r", "bias"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=tol, atol=tol, err_msg=name)
    if a.bound is None or b.bound is None:
        assert a.bound is None and b.bound is None
    else:
        np.testing.assert_allclose(a.bound, b.bound, rtol=tol, atol=tol, err_msg="bound")
    for name in ("frozen", "ready", "settled"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.restarts == b.restarts and a.releases == b.releases


SETTINGS = {
    "fixed thresholds, slow bias, difference velocity": dict(velocity="difference", bias=BIAS, threshold=0.4),
    "guaranteed bound, slow bias frozen on it": dict(velocity="true", bias=BIAS, model_error=0.05),
    "known bias, held sampling, start at rest": dict(
        velocity="true", bias=0.1, threshold=0.4, sampling="held", initial="rest"
    ),
}


@pytest.mark.parametrize("name", ["panda", "ur5", "random"])
@pytest.mark.parametrize("label", list(SETTINGS))
def test_compiled_pass_is_the_reference_batch_and_streaming(name: str, label: str) -> None:
    """Compiled == reference to 1e-9 (batch and streaming); compiled streaming == compiled batch exactly."""
    robot = arm(name)
    log, gap = hard_log(robot)
    settings = SETTINGS[label]
    fast = LinkObserver(robot, K, kernel="numba", **settings)
    ref = LinkObserver(robot, K, kernel="python", **settings)
    batch = fast.residual(log)
    reference = ref.residual(log)
    assert_same(batch, reference, 1e-9)
    assert batch.restarts == (float(log.t[gap]),)
    if settings.get("threshold") is not None:  # the touch is seen; the gap raises nothing new
        assert batch.alarm().any()
        corrected = np.abs(batch.r - batch.bias) > settings["threshold"]
        # The gap (60 ms, within the start-up window) holds the residual over it: the joints
        # above the threshold right after it are those right before it.
        before, after = corrected[gap - 5 : gap].any(axis=0), corrected[gap : gap + 50].any(axis=0)
        np.testing.assert_array_equal(after, before)
        assert batch.frozen.any() or not isinstance(settings["bias"], SlowBias)
    v = batch.velocity
    assert v is not None
    for obs, want, exact in ((fast, batch, True), (ref, reference, False)):
        steps = [
            obs.update(float(t), q, w, tj) for t, q, w, tj in zip(log.t, log.q, v, log.tau_J, strict=True)
        ]
        check = np.testing.assert_array_equal if exact else np.testing.assert_allclose
        check(np.array([s.r for s in steps]), want.r)
        check(np.array([s.bias for s in steps]), want.bias)
        np.testing.assert_array_equal([s.frozen for s in steps], want.frozen)
        np.testing.assert_array_equal([s.ready for s in steps], want.ready)
        np.testing.assert_array_equal(np.flatnonzero([s.restarted for s in steps]), [gap])
        np.testing.assert_array_equal(np.flatnonzero([s.absurd for s in steps]), [650])
        if want.bound is not None:
            check(np.array([s.bound for s in steps]), want.bound)
        alarm = np.array([s.alarm for s in steps])
        if want.threshold is not None or want.bound is not None:
            np.testing.assert_array_equal(alarm.any(axis=1), want.alarm())
        assert_ratio_is_numpy_s(steps)


def numpy_ratio(step: LinkStep) -> np.ndarray:
    """`|r - b| / threshold` by numpy from the step's fields: 0 untested, inf over a threshold 0."""
    x = step.r - step.bias
    if not step.ready or step.threshold is None:
        return np.zeros(x.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(step.threshold > 0, np.abs(x) / step.threshold, np.where(x != 0, np.inf, 0.0))


def assert_ratio_is_numpy_s(steps: list[LinkStep]) -> None:
    """`corrected` and `ratio` (computed inside the compiled step) are numpy's on the step's fields, bit
    for bit, and the ratio is above 1 exactly where `alarm` is (positive thresholds)."""
    for s in steps:
        np.testing.assert_array_equal(s.corrected, s.r - s.bias)
        np.testing.assert_array_equal(s.ratio, numpy_ratio(s))
        if s.threshold is not None and np.all(s.threshold > 0):
            np.testing.assert_array_equal(s.ratio > 1, s.alarm)


def test_step_ratio_with_zero_and_inf_thresholds_and_steps_independent_of_later_ones() -> None:
    """A threshold 0 gives inf where r != b, inf gives 0; a step's arrays do not change with later
    steps, and the shared no-alarm array is read-only."""
    robot = arm("panda")
    log, _ = hard_log(robot)
    threshold = np.full(robot.n, 0.4)
    threshold[0], threshold[3] = 0.0, np.inf
    for kernel in ("numba", "python"):
        obs = LinkObserver(robot, K, kernel=kernel, velocity="true", bias=BIAS, threshold=threshold)
        rows = list(zip((float(t) for t in log.t), log.q, log.v_true, log.tau_J, strict=True))
        steps, kept = [], []
        for row in rows:  # each step's arrays copied as it comes, compared once the stream is done
            s = obs.update(*row)
            steps.append(s)
            kept.append((s.r.copy(), s.bias.copy(), s.alarm.copy(), s.corrected.copy(), s.ratio.copy()))
        assert_ratio_is_numpy_s(steps)
        ratio = np.array([s.ratio for s in steps])
        ready = np.array([s.ready for s in steps])
        assert np.isinf(ratio[ready, 0]).any() and not ratio[:, 3].any()
        for s, copies in zip(steps, kept, strict=True):
            for got, want in zip((s.r, s.bias, s.alarm, s.corrected, s.ratio), copies, strict=True):
                np.testing.assert_array_equal(got, want)
        quiet = [s for s in steps if not s.alarm.any()]
        assert quiet and all(s.alarm.flags.writeable is (kernel == "python") for s in quiet)


def test_the_window_of_a_long_freeze_grows_alike() -> None:
    """A residual frozen far longer than the window's first buffer (256 samples): both paths agree."""
    robot = arm("panda")
    log, _ = hard_log(robot, seed=2)
    tau = log.tau_J.copy()
    tau[(log.t > 0.2) & (log.t < 0.9), 3] += 2.0 * np.sin(40 * log.t[(log.t > 0.2) & (log.t < 0.9)])
    log = replace(log, tau_J=tau)
    bias = SlowBias(hold=0.05, init_time=0.05, steady_time=0.5)
    fast = LinkObserver(robot, K, velocity="true", bias=bias, threshold=0.4, kernel="numba").residual(log)
    ref = LinkObserver(robot, K, velocity="true", bias=bias, threshold=0.4, kernel="python").residual(log)
    assert fast.frozen.sum() > 600
    assert_same(fast, ref, 1e-9)


# ------------------------------------------------------------------------------ gaps
def gapped(robot: jtfdi.Robot, start: float, end: float) -> tuple[jtfdi.Log, int]:
    """A simulated 1.2 s log without the samples in [start, end); returns it and the index after the gap."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        full = jtfdi.simulate(robot, 1.2, 1e-3, seed=6)
    keep = (full.t < start) | (full.t >= end)
    fields = {f: getattr(full, f)[keep] for f in ("t", "q", "tau_m", "tau_J", "v_true")}
    log = jtfdi.Log(robot=full.robot, joint_names=full.joint_names, dt=full.dt, **fields)
    return log, int(np.flatnonzero(log.t >= end)[0])


def test_after_a_long_gap_the_residual_is_that_of_a_fresh_observer() -> None:
    """Second formulation: after a gap longer than the start-up window (5/K = 0.1 s), the
    residual is a new observer's on the rest of the log.

    And without the restart (`max_gap=inf`) the integral across the gap makes a phantom contact.
    """
    robot = arm("panda")
    log, gap = gapped(robot, 0.6, 0.75)
    for kernel in ("numba", "python"):
        settings = dict(velocity="true", sampling="held", threshold=0.02, kernel=kernel)
        res = LinkObserver(robot, K, **settings).residual(log)
        tail = {f: getattr(log, f)[gap:] for f in ("t", "q", "tau_m", "tau_J", "v_true")}
        fresh = LinkObserver(robot, K, **settings).residual(
            jtfdi.Log(robot=log.robot, joint_names=log.joint_names, dt=log.dt, **tail)
        )
        np.testing.assert_allclose(res.r[gap:], fresh.r, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(res.ready[gap:], fresh.ready)
        assert res.restarts == (float(log.t[gap]),) and res.contacts() == []
        unbroken = LinkObserver(robot, K, max_gap=math.inf, **settings).residual(log)
        assert unbroken.restarts == () and unbroken.alarm()[gap:].any()
    # The rule is the rotor side's: GAP_PERIODS nominal periods (the first step without one).
    obs = LinkObserver(robot, K)
    assert obs.max_gap == math.inf
    obs.update(0.0, log.q[0], log.v_true[0], log.tau_J[0])
    obs.update(0.002, log.q[1], log.v_true[1], log.tau_J[1])
    assert obs.max_gap == pytest.approx(jtfdi.detection.masks.GAP_PERIODS * 0.002)
    assert LinkObserver(robot, K, dt=0.01).max_gap == pytest.approx(0.03)


@pytest.mark.parametrize("velocity", ["true", "difference"])
def test_over_a_short_gap_the_residual_holds_and_goes_on(velocity: str) -> None:
    """A gap within the start-up window (90 ms < 5/K): the residual goes on from its value before it.

    Second formulation, by linearity of the recursion in r: after the gap, r is a fresh
    observer's on the rest of the log plus the held value decaying as exp(-K (t - t_a)), t_a
    the sample the momentum is re-anchored at: the one after the gap, or with a differenced
    velocity (which spans the gap there) the next one. The residual is tested at once (no
    new start-up window) and the gap raises no contact; without the restart it does.
    """
    robot = arm("panda")
    log, gap = gapped(robot, 0.6, 0.69)
    a = gap + (1 if velocity == "difference" else 0)
    for kernel in ("numba", "python"):
        settings = dict(velocity=velocity, sampling="held", threshold=0.02, kernel=kernel)
        res = LinkObserver(robot, K, **settings).residual(log)
        assert res.restarts == (float(log.t[gap]),)
        tail = {f: getattr(log, f)[a:] for f in ("t", "q", "tau_m", "tau_J", "v_true")}
        tail_log = jtfdi.Log(robot=log.robot, joint_names=log.joint_names, dt=log.dt, **tail)
        # The fresh observer's velocity is the one the whole log's residual used.
        fresh = LinkObserver(robot, K, **settings).residual(tail_log, velocity=res.velocity[a:])
        held = res.r[gap - 1]
        np.testing.assert_array_equal(res.r[gap : a + 1], np.tile(held, (a + 1 - gap, 1)))
        decay = np.exp(-K * (log.t[a:] - log.t[a]))[:, None] * held
        np.testing.assert_allclose(res.r[a:], fresh.r + decay, rtol=0, atol=1e-9)
        assert res.ready[gap:].all() and res.contacts() == []
        unbroken = LinkObserver(robot, K, max_gap=math.inf, **settings).residual(log)
        assert unbroken.restarts == () and unbroken.alarm()[gap:].any()


def numpy_recursion(obs: LinkObserver, log: jtfdi.Log) -> np.ndarray:
    """Second formulation of the residual with a backward-differenced velocity, in numpy.

    `r_k = a r_{k-1} + (1 - a) ((p_k - p_{k-1}) / h_k - (tau_k + tau_{k-1}) / 2 - (beta_k + beta_{k-1}) / 2)`,
    a = exp(-K h_k): the momentum term telescopes (as K -> 0 it sums to K (p_k - p_0)) whatever the steps.
    """
    t, q = log.t, log.q
    v = jtfdi.detection.masks.difference_velocity(t, q, log.tau_J)
    terms = [obs.terms(q[k], v[k]) for k in range(t.size)]
    r = np.zeros((t.size, q.shape[1]))
    for k in range(1, t.size):
        h = t[k] - t[k - 1]
        a = np.exp(-K * h)
        (p, beta), (p0, beta0) = terms[k][:2], terms[k - 1][:2]
        u = (p - p0) / h - 0.5 * (log.tau_J[k] + log.tau_J[k - 1]) - 0.5 * (beta + beta0)
        r[k] = a * r[k - 1] + (1 - a) * u
    return r


def test_dropped_samples_keep_the_momentum_telescoping() -> None:
    """A third of the samples dropped at random on a fast Panda motion (steps of 1-3 ms, no gap).

    Both kernels equal the numpy recursion, whose momentum term telescopes over any steps.
    (Spacing the momenta of a differenced velocity by (h + h_prev) / 2, the time between
    the middles of two steps, lowered the error here 2-3x but breaks the telescoping: on the
    Franka touch logs, 200 Hz with jitter and repeated rows, it lost 4 of 183 touches and
    5 ms of median onset, so it is not done.)
    """
    robot = arm("panda")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        full = jtfdi.simulate(robot, 1.0, 1e-3, seed=6, alpha=1.0)
    keep = np.random.default_rng(0).random(full.t.size) > 0.35
    keep[:2] = True
    fields = {f: getattr(full, f)[keep] for f in ("t", "q", "tau_m", "tau_J", "v_true")}
    log = jtfdi.Log(robot=full.robot, joint_names=full.joint_names, dt=full.dt, **fields)
    options = dict(velocity="difference", dt=1e-3, max_gap=math.inf)
    want = numpy_recursion(LinkObserver(robot, K, kernel="python", **options), log)
    for kernel in ("numba", "python"):
        res = LinkObserver(robot, K, kernel=kernel, **options).residual(log)
        np.testing.assert_allclose(res.r, want, rtol=0, atol=1e-9)


def test_diagnose_restarts_both_sides_at_the_same_gaps() -> None:
    """diagnose: the link side restarts where the rotor side does; alone, it reports the gaps too."""
    robot = arm("panda")
    log, gap = hard_log(robot, seed=3)
    log = replace(log, tau_J=np.where(np.abs(log.tau_J) > 1e30, 0.0, log.tau_J))
    link = LinkObserver(robot, K, velocity="true", threshold=0.4, bias=BIAS)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        both = jtfdi.diagnose(robot, log, link=link, noise_bound=0.05)
        alone = jtfdi.diagnose(robot, replace(log, tau_m=None), link=link)
    assert both.link is not None and alone.link is not None
    assert both.link.restarts == tuple(r.t for r in both.gaps) == (float(log.t[gap]),)
    assert tuple(r.t for r in alone.gaps) == alone.link.restarts == both.link.restarts
    np.testing.assert_array_equal(alone.link.r, both.link.r)


@pytest.mark.parametrize("name", ["panda", "ur5", "random"])
def test_compiled_bound_matrices_and_norms_are_pinocchios(name: str) -> None:
    """P = M - J T, Pinocchio's Coriolis matrix C and g, and the certified spectral norms, per sample."""
    import pinocchio as pin

    from jtfdi.detection.link import _norms as _link_norms

    robot = arm(name)
    obs = LinkObserver(robot, kernel="python", model_error=0.05)
    chain = LinkObserver(robot, kernel="numba")._chain
    rng = np.random.default_rng(11)
    n = robot.n
    xP, xC, work = np.zeros(n), np.zeros(n), np.empty(_link_norms.work_size(n))
    bound_norms = _link_norms.compiled()
    for _ in range(30):
        q, v = rng.uniform(-3, 3, n), rng.uniform(-2, 2, n)
        cfg = obs._kin.configuration(q)
        M = pin.crba(obs.model, obs.data, cfg).copy()
        M = np.triu(M) + np.triu(M, 1).T
        P, C, g = np.empty((n, n)), np.empty((n, n)), np.empty(n)
        _link_norms.matrices(*chain, q, v, P, C, g, work)
        np.testing.assert_allclose(P, M - robot.J[:, None] * robot.T(q), rtol=0, atol=1e-12)
        np.testing.assert_allclose(
            C, pin.computeCoriolisMatrix(obs.model, obs.data, cfg, v), rtol=0, atol=1e-12
        )
        np.testing.assert_allclose(
            g, pin.computeGeneralizedGravity(obs.model, obs.data, cfg), rtol=0, atol=1e-11
        )
        _, _, m, c, gn = obs.terms(q, v)
        m2, s2 = bound_norms(*chain, q, v, xP, xC, work)
        np.testing.assert_allclose([m2, s2], [m, c + gn], rtol=1e-10)


def test_an_absurd_velocity_is_refused_naming_joint_and_time() -> None:
    """A measured qd no arm reaches (here -1e300, found by the fuzz test) is a LogError naming the
    sample, on both kernels, not an overflowed residual of inf and NaN."""
    robot = jtfdi.load("wrist3")
    log = jtfdi.simulate(robot, 0.05, 1e-3, seed=1)
    qd = np.array(log.qd if log.qd is not None else log.v_true, dtype=float)
    qd[10, 1] = -1e300
    bad = replace(log, qd=qd)
    for kernel in ("python", "auto"):
        with pytest.raises(jtfdi.LogError, match=r"velocity -1e\+300 rad/s of joint2 at t = 0\.01"):
            LinkObserver(robot, 50.0, kernel=kernel).residual(bad, velocity="measured")


@pytest.mark.parametrize("name", ["panda", "ur5", "random"])
def test_bound_terms_from_the_bound_s_matrices_equal_their_own_pass(name: str) -> None:
    """With a model error, p and beta come from the bound's P, C, g (`_norms.terms_from`): the
    residual equals that of the separate pass (`_kernel.terms_into`, the path before) to 1e-12,
    the bound and every flag exactly."""
    from jtfdi.detection.link import _pass as _link_pass

    robot = arm(name)
    log, _ = hard_log(robot)
    for settings in (
        dict(velocity="true", bias=BIAS, model_error=0.05),
        dict(velocity="difference", model_error=0.05),
    ):
        shared = LinkObserver(robot, K, kernel="numba", **settings)
        own = LinkObserver(robot, K, kernel="numba", **settings)
        assert shared._cfg[_link_pass.G_SHARED] == 1.0
        own._cfg[_link_pass.G_SHARED] = 0.0
        a, b = shared.residual(log), own.residual(log)
        np.testing.assert_allclose(a.r, b.r, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.bias, b.bias, rtol=0, atol=1e-12)
        assert a.bound is not None and b.bound is not None
        np.testing.assert_array_equal(a.bound, b.bound)
        for flag in ("frozen", "ready", "settled"):
            np.testing.assert_array_equal(getattr(a, flag), getattr(b, flag))
        np.testing.assert_array_equal(a.alarm(), b.alarm())


def _norm2_every_check(A: np.ndarray, x: np.ndarray) -> float:
    """`_norms.norm2` as it was: the certificate's factorisation tried at every power step."""
    from jtfdi.detection.link import _norms

    n = A.shape[0]
    G = np.array([[sum(A[k, a] * A[k, b] for k in range(n)) for b in range(n)] for a in range(n)])
    if np.max(np.abs(G)) == 0.0:
        return 0.0
    nx = math.sqrt(sum(x[a] * x[a] for a in range(n)))
    if not nx > 0.0:
        x[:], nx = 1.0, math.sqrt(float(n))
    x /= nx
    L = np.empty((n, n))
    for _ in range(_norms.POWER_STEPS):
        y = np.array([sum(G[a, b] * x[b] for b in range(n)) for a in range(n)])
        theta = sum(x[a] * y[a] for a in range(n))
        ny = math.sqrt(sum(s * s for s in y))
        if not ny > 0.0:
            break
        x[:] = y / ny
        if theta > 0.0:
            W = -G
            W[np.diag_indices(n)] += theta * (1.0 + _norms.SLACK)
            if _norms._positive_definite.py_func(W, L):
                return math.sqrt(theta)
    return math.sqrt(max(_norms._jacobi_max.py_func(G, W), 0.0))


def test_norm2_skips_only_factorisations_that_fail() -> None:
    """The power iteration skips the certificate where ||G x|| > sigma proves it fails: the same
    norm and the same next start vector, bit for bit, as trying it at every step."""
    from jtfdi.detection.link import _norms

    robot = arm("panda")
    chain = LinkObserver(robot, kernel="numba")._chain
    _norms.compiled()
    n = robot.n
    log = jtfdi.simulate(robot, 0.2, 1e-3, seed=5)
    work = np.empty(_norms.work_size(n))
    P, C, g = np.empty((n, n)), np.empty((n, n)), np.empty(n)
    G, W, L, y = np.empty((n, n)), np.empty((n, n)), np.empty((n, n)), np.empty(n)
    starts = {"P": (np.zeros(n), np.zeros(n)), "C": (np.zeros(n), np.zeros(n))}
    for k in range(0, log.t.size, 4):
        _norms.matrices(*chain, log.q[k], log.v_true[k], P, C, g, work)
        for label, A in (("P", P), ("C", C)):
            fast, slow = starts[label]
            assert _norms.norm2(A, fast, G, W, L, y) == _norm2_every_check(A.copy(), slow)
            np.testing.assert_array_equal(fast, slow)


def test_update_takes_other_inputs_as_before_and_refuses_bad_ones() -> None:
    """`update`'s fast path: long-double vectors, lists and strided views give the float64
    sample's step; a NaN, a wrong length or a time that does not increase is an InputError and
    leaves the stream as it was."""
    robot = arm("panda")
    log = jtfdi.simulate(robot, 0.1, 1e-3, seed=6)
    rows = list(zip((float(t) for t in log.t), log.q, log.v_true, log.tau_J, strict=True))
    plain = LinkObserver(robot, K, kernel="numba", threshold=0.4, bias=BIAS)
    other = LinkObserver(robot, K, kernel="numba", threshold=0.4, bias=BIAS)
    for k, (t, q, v, tau) in enumerate(rows):
        want = plain.update(t, q, v, tau)
        if k == 20:
            for bad in (
                (t, q, np.full(robot.n, np.nan), tau),
                (t, q[:-1], v, tau),
                (math.nan, q, v, tau),
                (math.inf, q, v, tau),
            ):
                with pytest.raises(jtfdi.InputError):
                    other.update(*bad)
        strided = np.repeat(v, 2)[::2]  # a float64 view that is not contiguous
        if k % 3 == 0:
            got = other.update(t, q.astype(np.longdouble), v.tolist(), tau)
        elif k % 3 == 1:
            got = other.update(np.float64(t), q, strided, tau.astype(np.longdouble))
        else:
            got = other.update(t, q.copy(), strided, list(tau))
        for name in ("r", "bias", "alarm"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name))
        assert (got.t, got.frozen, got.ready, got.absurd, got.restarted) == (
            want.t,
            want.frozen,
            want.ready,
            want.absurd,
            want.restarted,
        )
        if k == 30:
            with pytest.raises(jtfdi.InputError, match="must increase"):
                other.update(t, q, v, tau)


def step_arrays(s: LinkStep) -> tuple[object, ...]:
    """Everything a step holds, arrays as bytes (compared bit for bit)."""
    arrays = (s.r, s.bias, s.alarm, s.corrected, s.ratio, s.bound, s.threshold)
    data = tuple(None if a is None else (a.dtype.str, a.tobytes()) for a in arrays)
    return (s.t, s.frozen, s.ready, s.absurd, s.restarted, *data)


@pytest.mark.parametrize("bound", [False, True])
def test_a_copied_pickled_or_reset_observer_streams_on_as_the_original(bound: bool) -> None:
    """The compiled step's workspace (its bias window grown during a long freeze) survives
    `copy.deepcopy`, pickle and `reset`: the copies' steps are the original's bit for bit, its
    steps are the batch residual's exactly, each alarm is `|r - b| > threshold` on its joints
    (shared read-only arrays, one per pattern), and a reset observer streams as a new one."""
    import copy
    import pickle

    from jtfdi.detection.link import _pass

    robot = arm("panda")
    log, _ = hard_log(robot, seed=2)
    tau = log.tau_J.copy()
    touch = (log.t > 0.2) & (log.t < 0.9)
    tau[touch, 3] += 2.0 * np.sin(40 * log.t[touch])
    log = replace(log, tau_J=tau)
    bias = SlowBias(hold=0.05, init_time=0.05, steady_time=0.5)
    settings = dict(model_error=0.005) if bound else dict(threshold=0.4)
    obs = LinkObserver(robot, K, velocity="true", bias=bias, kernel="numba", **settings)  # type: ignore[arg-type]
    batch = obs.residual(log)
    rows = list(zip((float(t) for t in log.t), log.q, log.v_true, log.tau_J, strict=True))
    first = [obs.update(*row) for row in rows[:700]]
    assert bound or int(obs._ws[1]) > _pass.WINDOW  # the window grew while frozen
    copies = [copy.deepcopy(obs), pickle.loads(pickle.dumps(obs))]
    steps = first + [obs.update(*row) for row in rows[700:]]
    for other in copies:
        assert [step_arrays(s) for s in (other.update(*row) for row in rows[700:])] == [
            step_arrays(s) for s in steps[700:]
        ]
    np.testing.assert_array_equal([s.r for s in steps], batch.r)
    np.testing.assert_array_equal([s.bias for s in steps], batch.bias)
    np.testing.assert_array_equal([s.frozen for s in steps], batch.frozen)
    assert sum(s.alarm.any() for s in steps) > (0 if bound else 50)
    for s in steps:
        assert s.threshold is not None
        np.testing.assert_array_equal(s.alarm, (np.abs(s.r - s.bias) > s.threshold) & s.ready)
        assert not s.alarm.flags.writeable
    obs.reset()
    again = [obs.update(*row) for row in rows]
    assert [step_arrays(s) for s in again] == [step_arrays(s) for s in steps]


# The link terms before their scalar rewrite (the old loop, kept to pin the new one's bits).
def _cross_into(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


def _terms_by_arrays(
    R0: np.ndarray,
    p0: np.ndarray,
    axis: np.ndarray,
    mass: np.ndarray,
    com: np.ndarray,
    inertia: np.ndarray,
    armature: np.ndarray,
    gravity: np.ndarray,
    J: np.ndarray,
    Ninv: np.ndarray,
    Q: np.ndarray,
    V: np.ndarray,
    P: np.ndarray,
    B: np.ndarray,
    work: np.ndarray,
) -> None:
    """`_kernel.terms_into` as it was before its 3-vectors and 3x3 matrices became scalars."""
    T, n = Q.shape
    R = work[0:9].reshape((3, 3))
    Bm = work[9:18].reshape((3, 3))
    Rn = work[18:27].reshape((3, 3))
    Rot = work[27:36].reshape((3, 3))
    tmp = work[36:45].reshape((3, 3))
    at = 45
    step = 3 * n
    o = work[at : at + step].reshape((n, 3))
    z = work[at + step : at + 2 * step].reshape((n, 3))
    w = work[at + 2 * step : at + 3 * step].reshape((n, 3))
    vo = work[at + 3 * step : at + 4 * step].reshape((n, 3))  # velocity of the point of body i at the origin
    hw = work[at + 4 * step : at + 5 * step].reshape((n, 3))  # angular momentum of body i about the origin
    hl = work[at + 5 * step : at + 6 * step].reshape((n, 3))  # linear momentum of body i
    mx = work[at + 6 * step : at + 7 * step].reshape((n, 3))  # m_i x_i
    at += 7 * step
    po = work[at : at + 3]
    wp = work[at + 3 : at + 6]
    vp = work[at + 6 : at + 9]
    d = work[at + 9 : at + 12]
    xc = work[at + 12 : at + 15]
    r = work[at + 15 : at + 18]
    c3 = work[at + 18 : at + 21]
    vc = work[at + 21 : at + 24]
    Iw = work[at + 24 : at + 27]
    Hw = work[at + 27 : at + 30]
    Hl = work[at + 30 : at + 33]
    MX = work[at + 33 : at + 36]
    sv = work[at + 36 : at + 39]
    ang = work[at + 39 : at + 42]
    lin = work[at + 42 : at + 45]
    e = work[at + 45 : at + 48]
    for k in range(T):
        for a in range(3):
            po[a] = 0.0
            wp[a] = 0.0
            vp[a] = 0.0
            for b in range(3):
                R[a, b] = 1.0 if a == b else 0.0
        for i in range(n):
            x, y, zz = axis[i, 0], axis[i, 1], axis[i, 2]
            c, s = np.cos(Q[k, i]), np.sin(Q[k, i])
            t = 1.0 - c
            Rot[0, 0] = c + x * x * t
            Rot[0, 1] = x * y * t - zz * s
            Rot[0, 2] = x * zz * t + y * s
            Rot[1, 0] = y * x * t + zz * s
            Rot[1, 1] = c + y * y * t
            Rot[1, 2] = y * zz * t - x * s
            Rot[2, 0] = zz * x * t - y * s
            Rot[2, 1] = zz * y * t + x * s
            Rot[2, 2] = c + zz * zz * t
            qd = V[k, i]
            for a in range(3):
                # o_i = o_{i-1} + R_{i-1} p0_i; B = R_{i-1} R0_i
                o[i, a] = po[a] + R[a, 0] * p0[i, 0] + R[a, 1] * p0[i, 1] + R[a, 2] * p0[i, 2]
                for b in range(3):
                    Bm[a, b] = R[a, 0] * R0[i, 0, b] + R[a, 1] * R0[i, 1, b] + R[a, 2] * R0[i, 2, b]
            for a in range(3):
                z[i, a] = Bm[a, 0] * x + Bm[a, 1] * y + Bm[a, 2] * zz
                for b in range(3):
                    Rn[a, b] = Bm[a, 0] * Rot[0, b] + Bm[a, 1] * Rot[1, b] + Bm[a, 2] * Rot[2, b]
                d[a] = o[i, a] - po[a]
                w[i, a] = wp[a] + z[i, a] * qd
            # Velocity of o_i: that of o_{i-1} plus w_{i-1} x (o_i - o_{i-1}) (joint i does not move it).
            _cross_into(wp, d, c3)
            for a in range(3):
                vp[a] = vp[a] + c3[a]  # now the velocity of o_i
                r[a] = Rn[a, 0] * com[i, 0] + Rn[a, 1] * com[i, 1] + Rn[a, 2] * com[i, 2]
                xc[a] = o[i, a] + r[a]
            _cross_into(w[i], r, c3)
            for a in range(3):
                vc[a] = vp[a] + c3[a]
                hl[i, a] = mass[i] * vc[a]
                mx[i, a] = mass[i] * xc[a]
            # Angular momentum about the centre: Rn I Rn^T w.
            for a in range(3):
                for b in range(3):
                    tmp[a, b] = (
                        Rn[a, 0] * inertia[i, 0, b]
                        + Rn[a, 1] * inertia[i, 1, b]
                        + Rn[a, 2] * inertia[i, 2, b]
                    )
            for a in range(3):
                e[a] = Rn[0, a] * w[i, 0] + Rn[1, a] * w[i, 1] + Rn[2, a] * w[i, 2]
            for a in range(3):
                Iw[a] = tmp[a, 0] * e[0] + tmp[a, 1] * e[1] + tmp[a, 2] * e[2]
            _cross_into(xc, hl[i], c3)
            for a in range(3):
                hw[i, a] = Iw[a] + c3[a]
            _cross_into(w[i], o[i], c3)
            for a in range(3):
                vo[i, a] = vp[a] - c3[a]
                po[a] = o[i, a]
                wp[a] = w[i, a]
                for b in range(3):
                    R[a, b] = Rn[a, b]
        for a in range(3):
            Hw[a] = 0.0
            Hl[a] = 0.0
            MX[a] = 0.0
        Mt = 0.0
        for i in range(n - 1, -1, -1):
            for a in range(3):
                Hw[a] += hw[i, a]
                Hl[a] += hl[i, a]
                MX[a] += mx[i, a]
            Mt += mass[i]
            _cross_into(o[i], z[i], sv)  # linear part of S_i
            momentum = armature[i] * V[k, i]
            coupling = 0.0  # z_i . w_{i-1}: (T v)_i = v_i + coupling / N_i
            for a in range(3):
                momentum += z[i, a] * Hw[a] + sv[a] * Hl[a]
                if i > 0:
                    coupling += z[i, a] * w[i - 1, a]
            P[k, i] = momentum - J[i] * (V[k, i] + coupling * Ninv[i])
            # S_i x V_i = (z x w, z x vo + sv x w); (C^T v)_i = -(S_i x V_i) . H_i.
            _cross_into(z[i], w[i], ang)
            _cross_into(z[i], vo[i], lin)
            _cross_into(sv, w[i], c3)
            ctv = 0.0
            for a in range(3):
                ctv -= ang[a] * Hw[a] + (lin[a] + c3[a]) * Hl[a]
                d[a] = MX[a] - Mt * o[i, a]
            _cross_into(d, gravity, c3)
            g = -(z[i, 0] * c3[0] + z[i, 1] * c3[1] + z[i, 2] * c3[2])
            B[k, i] = ctv - g


def test_link_terms_are_those_of_the_loop_over_arrays_bit_for_bit() -> None:
    """`terms_into` (3-vectors and 3x3 matrices as scalars) gives the bits of the loop it replaced
    (`_terms_by_arrays`, the same operations through scratch arrays), compiled alike, on three arms."""
    from numba import njit

    from jtfdi.detection.link import _kernel

    old = njit(_terms_by_arrays)
    globals()["_cross_into"] = njit(_cross_into)  # resolved when `old` compiles (at its first call)
    new = _kernel.compiled_into()
    for name in ("panda", "ur5", "random"):
        robot = arm(name)
        log, _ = hard_log(robot)
        obs = LinkObserver(robot, K, kernel="numba")
        Q, V = log.q[:400], 100.0 * log.v_true[:400]  # fast too: every term matters
        got = np.empty(Q.shape), np.empty(Q.shape)
        want = np.empty(Q.shape), np.empty(Q.shape)
        work = np.full(_kernel.work_size(robot.n), np.nan)
        new(*obs._chain, Q, V, *got, work)
        old(*obs._chain, Q, V, *want, work)
        for a, b in zip(got, want, strict=True):
            assert a.tobytes() == b.tobytes()
