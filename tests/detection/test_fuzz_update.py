"""Property-based fuzzing (hypothesis) of `Detector.update`, the streaming path a robot feeds.

Whatever a sample holds (NaN, inf, 1e300, complex numbers, strings, lists, wrong
shapes, time that does not increase): an `InputError` that leaves the detector as
it was, or a `Step` whose residual, velocity estimate and state are finite; never
another exception and never a NaN. A refused sample changes nothing: a twin fed
only the accepted samples gives the same residuals, bit for bit. Seeded
(`derandomize`): every run tries the same inputs.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import jtfdi
from jtfdi.detection.rotor import _kernel

FUZZ = settings(
    max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
KERNELS = ["python", "numba"] if _kernel.AVAILABLE else ["python"]

NUMBERS = st.one_of(
    st.floats(-10.0, 10.0),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 3.4e38, 1e8, 0.0, 5e-324]),
)


def bad_vector(n: int) -> st.SearchStrategy[object]:
    """Anything a caller might pass for an (n,) vector, valid or not."""
    return st.one_of(
        st.lists(NUMBERS, min_size=n, max_size=n).map(lambda v: np.array(v, dtype=float)),
        st.lists(NUMBERS, min_size=0, max_size=n + 2).map(lambda v: np.array(v, dtype=float)),
        st.lists(st.floats(-1.0, 1.0), min_size=n, max_size=n),  # a plain list: accepted
        st.lists(st.floats(-1.0, 1.0), min_size=n, max_size=n).map(lambda v: np.array(v) + 1j),
        st.lists(st.floats(-1.0, 1.0), min_size=n, max_size=n).map(lambda v: np.array(v, dtype=np.float32)),
        st.just(np.zeros((n, 1))),
        st.sampled_from(["abc", None, 1.0, b"xyz", {"q": 1}]),
    )


TIMES = st.one_of(
    st.floats(0.0005, 0.002),  # a regular step
    st.floats(0.01, 0.5),  # a gap: the observer restarts
    st.sampled_from([0.0, -0.001, math.nan, math.inf]),  # refused
)


def sample_strategy(n: int) -> st.SearchStrategy[tuple[object, ...]]:
    return st.tuples(TIMES, bad_vector(n), bad_vector(n), bad_vector(n), st.booleans())


def finite_state(det: jtfdi.Detector) -> bool:
    return all(bool(np.all(np.isfinite(v))) for v in det.state.values())


@pytest.mark.parametrize("kernel", KERNELS)
@FUZZ
@given(data=st.data())
def test_any_sample_is_refused_cleanly_or_gives_finite_results(wrist_robot, kernel: str, data) -> None:
    robot = wrist_robot
    n = robot.n
    rng = np.random.default_rng(0)
    det = jtfdi.Detector(robot, noise_bound=1e-4, dt=1e-3, kernel=kernel)
    twin = jtfdi.Detector(robot, noise_bound=1e-4, dt=1e-3, kernel=kernel)
    t = 0.0
    accepted = []
    for dt, q, tau_m, tau_J, valid in data.draw(st.lists(sample_strategy(n), min_size=1, max_size=12)):
        if valid:  # a plausible sample between the fuzzed ones, so the observer runs
            q, tau_m, tau_J = 0.1 * rng.standard_normal(n), 1e-3 * rng.standard_normal(n), np.zeros(n)
        t_new = t + dt if math.isfinite(dt) else dt
        before = {k: v.copy() for k, v in det.state.items()}
        try:
            step = det.update(t_new, q, tau_m, tau_J)
        except jtfdi.InputError:
            after = det.state
            for key, value in before.items():
                np.testing.assert_array_equal(after[key], value, err_msg=f"a refused sample changed {key}")
            continue
        accepted.append((t_new, q, tau_m, tau_J))
        t = t_new
        assert np.all(np.isfinite(step.q_tilde)) and np.all(np.isfinite(step.v))
        assert not np.any(np.isnan(step.threshold)) and np.all(step.threshold >= 0)
        assert step.h.dtype == bool and step.r.dtype == bool
        assert finite_state(det)
    for sample in accepted:
        twin.update(*sample)
    for key, value in det.state.items():
        np.testing.assert_array_equal(twin.state[key], value, err_msg=key)
    assert [(r.t, r.reason) for r in twin.restarts] == [(r.t, r.reason) for r in det.restarts]


@pytest.mark.parametrize("kernel", KERNELS)
@FUZZ
@given(
    spikes=st.lists(
        st.tuples(
            st.integers(50, 399), st.integers(0, 2), st.sampled_from([1e8, -1e8, 3.4e38, 1e300, -1e300])
        ),
        min_size=1,
        max_size=4,
    )
)
def test_absurd_but_finite_spikes_never_blind_the_detector(
    wrist_robot, wrist_log, kernel: str, spikes
) -> None:
    """Spikes on tau_J while the wrist moves: the observer restarts or carries on, its state
    stays finite, and a fault after the spikes is still found on its joint."""
    log = wrist_log
    tau_J = log.tau_J.copy()
    for row, joint, value in spikes:
        tau_J[row, joint] = value
    det = jtfdi.Detector(wrist_robot, noise_bound=1e-4, dt=1e-3, kernel=kernel)
    for j in range(len(log.t)):
        step = det.update(float(log.t[j]), log.q[j], log.tau_m[j], tau_J[j])
        assert np.all(np.isfinite(step.q_tilde)) and np.all(np.isfinite(step.v))
    assert finite_state(det)
    late = [e for e in det.events if e.t > 2.0]
    assert late and late[0].joint == 1  # the step fault on joint 1 at t = 2 s


@pytest.fixture(scope="module")
def wrist_robot() -> jtfdi.Robot:
    return jtfdi.load("wrist3")


@pytest.fixture(scope="module")
def wrist_log(wrist_robot: jtfdi.Robot) -> jtfdi.Log:
    md = jtfdi.Detector(wrist_robot, noise_bound=1e-4, dt=1e-3).constants.min_detectable
    fault = jtfdi.StepFault(1, 3.0 * float(md[1]), 2.0)
    return jtfdi.simulate(
        wrist_robot, 3.0, 1e-3, faults=[fault], noise=jtfdi.Noise(torque_bound=1e-4), seed=3
    )
