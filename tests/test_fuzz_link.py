"""Property-based fuzzing (hypothesis) of the link side: `diagnose(..., link=True)` on random logs.

Whatever the log holds (extreme but finite torques, jittered, gapped or two-sample
time, joints at rest or spinning, with or without measured velocity, any
`link_velocity`): a `JtfdiError` or a `Diagnosis` whose link residual has no NaN
and whose events name joints of the robot; never another exception and never a
hang (SIGALRM deadline). Seeded (`derandomize`): every run tries the same inputs.
Absurd samples (1e300 N m) may still drive `r` to inf until the link side's guard
(issue 22) lands; what is asserted here is that nothing is NaN and nothing raises
outside the documented errors.
"""

from __future__ import annotations

import contextlib
import math
import signal
import warnings
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import jtfdi

FUZZ = settings(
    max_examples=50,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
HANG = 30.0

TORQUE = st.one_of(
    st.floats(-50.0, 50.0),
    st.sampled_from([0.0, 1e8, -1e8, 3.4e38, 1e300, -1e300, 5e-324]),
)


@contextlib.contextmanager
def deadline(seconds: float) -> Iterator[None]:
    def fire(signum: int, frame: object) -> None:
        raise TimeoutError(f"a call took more than {seconds} s: a hang")

    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


@st.composite
def link_logs(draw: st.DrawFn) -> tuple[dict, dict]:
    """Arrays of a 3-joint log (t, q, tau_J, qd or None) and `diagnose` options."""
    T = draw(st.integers(2, 300))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    kind = draw(st.sampled_from(["regular", "jitter", "gap", "dense"]))
    dt = 1e-3
    steps = np.full(T - 1, dt)
    if kind == "jitter":
        steps *= 1 + 0.1 * rng.uniform(-1, 1, T - 1)
    elif kind == "gap":
        steps[rng.integers(0, T - 1)] = draw(st.sampled_from([0.05, 2.0, 1e4]))
    elif kind == "dense":
        steps = np.full(T - 1, 1e-6)
    t = np.r_[0.0, np.cumsum(steps)]
    motion = draw(st.sampled_from(["rest", "slow", "fast"]))
    amp = {"rest": 0.0, "slow": 0.1, "fast": 3.0}[motion]
    q = amp * np.sin(np.outer(t, [1.0, 2.0, 3.0]) * 2 * math.pi)
    tau_J = rng.normal(0, 0.1, (T, 3))
    for _ in range(draw(st.integers(0, 3))):
        tau_J[rng.integers(0, T), rng.integers(0, 3)] = draw(TORQUE)
    qd = None
    if draw(st.booleans()):
        qd = np.gradient(q, t, axis=0) if T > 1 else np.zeros_like(q)
        if draw(st.booleans()):
            qd[rng.integers(0, T), rng.integers(0, 3)] = draw(st.sampled_from([1e6, -1e300, 0.0]))
    arrays = {"t": t, "q": q, "tau_J": tau_J, "qd": qd}
    options = {"link_velocity": draw(st.sampled_from(["auto", "measured", "estimated", "bogus"]))}
    return arrays, options


@pytest.fixture(scope="module")
def wrist() -> jtfdi.Robot:
    return jtfdi.load("wrist3")


@FUZZ
@given(case=link_logs())
def test_link_side_on_random_logs(wrist: jtfdi.Robot, case: tuple[dict, dict]) -> None:
    arrays, options = case
    with deadline(HANG), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            log = jtfdi.Log(
                t=arrays["t"],
                q=arrays["q"],
                tau_J=arrays["tau_J"],
                qd=arrays["qd"],
                tau_m=None,
                robot="wrist3",
                joint_names=wrist.joint_names,
                dt=1e-3,
            )
            d = jtfdi.diagnose(wrist, log, link=True, **options)
        except jtfdi.JtfdiError as err:
            event(f"refused: {type(err).__name__}")
            return
    event("diagnosed")
    assert d.link is not None
    assert not np.any(np.isnan(d.link.r)), "NaN in the link residual"
    assert not np.any(np.isnan(d.link.bias))
    assert d.link.r.shape == (len(arrays["t"]), 3)
    for e in getattr(d, "link_events", ()) or ():
        assert 0 <= e.joint < 3
