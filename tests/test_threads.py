"""One `Robot` shared by threads gives what it gives serially, bit for bit (docs/ARCHITECTURE.md, Threads)."""

from __future__ import annotations

import contextlib
import pickle
import sys
import threading
import warnings
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import jtfdi
import jtfdi.model.robot


@contextlib.contextmanager
def eager_switching() -> Iterator[None]:
    """Hand the GIL over every microsecond, so that threads interleave between any two calls."""
    previous = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        yield
    finally:
        sys.setswitchinterval(previous)


def in_threads(fn: Callable, inputs: list) -> list:
    """`[fn(x) for x in inputs]`, each in its own thread, all released at once."""
    start = threading.Barrier(len(inputs))

    def run(x: object) -> object:
        start.wait()
        return fn(x)

    with eager_switching(), ThreadPoolExecutor(max_workers=len(inputs)) as pool:
        return list(pool.map(run, inputs))


def fresh(name: str) -> jtfdi.Robot:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        return jtfdi.load(name)


def test_T_and_Tdot_from_four_threads_equal_serial(robot) -> None:
    panda = robot("panda")
    rng = np.random.default_rng(5)
    inputs = [(rng.uniform(-2, 2, (3000, 7)), rng.normal(size=(3000, 7))) for _ in range(4)]

    def work(x: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        Q, V = x
        return np.array([panda.T(q) for q in Q]), np.array(
            [panda.Tdot(q, v) for q, v in zip(Q, V, strict=True)]
        )

    serial = [work(x) for x in inputs]
    for (T, Td), (T_ser, Td_ser) in zip(in_threads(work, inputs), serial, strict=True):
        assert T.tobytes() == T_ser.tobytes() and Td.tobytes() == Td_ser.tobytes()


def test_streaming_diagnoses_in_a_thread_pool_equal_serial() -> None:
    shared = fresh("wrist3")  # bounds not computed yet: the three threads ask at once
    faults = [jtfdi.StepFault(j, 0.01, 0.5) for j in range(3)]
    logs = [
        jtfdi.simulate(shared, 1.0, 1e-3, faults=[f], noise=jtfdi.Noise(torque_bound=1e-4), seed=j)
        for j, f in enumerate(faults)
    ]

    def run(log: jtfdi.Log, r: jtfdi.Robot = shared) -> jtfdi.Diagnosis:
        return jtfdi.diagnose(r, log, batch=False, k=10, L=10, alpha=0.1, noise_bound=1e-4)

    threaded = in_threads(run, logs)
    serial = [run(log, fresh("wrist3")) for log in logs]
    for a, b in zip(threaded, serial, strict=True):
        for name in ("q_tilde", "threshold", "v", "h", "r"):
            assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
        assert a.events == b.events and a.events


def test_bounds_are_computed_once_for_all_threads(monkeypatch: pytest.MonkeyPatch) -> None:
    shared = fresh("wrist3")
    calls = []
    original = jtfdi.model.robot.workspace_bounds

    def counting(**kwargs: object) -> jtfdi.model.Bounds:
        calls.append(threading.get_ident())
        return original(**kwargs)

    monkeypatch.setattr(jtfdi.model.robot, "workspace_bounds", counting)
    results = in_threads(lambda _: shared.bounds(), list(range(4)))
    assert len(calls) == 1 and all(b is results[0] for b in results)


def test_data_is_made_on_first_use_and_a_robot_pickles(robot) -> None:
    wrist = fresh("wrist3")
    assert "data" not in vars(wrist) and not vars(wrist._local)  # no Pinocchio Data yet
    q = np.array([0.1, 0.5, -0.3])
    T = wrist.T(q)
    in_threads(lambda _: wrist.T(q), [0, 1])
    copy = pickle.loads(pickle.dumps(wrist))
    assert copy.T(q).tobytes() == T.tobytes()
    assert copy.data is copy.data and copy.data is not wrist.data
