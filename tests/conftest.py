"""Shared fixtures: the robots of the test suite, loaded once."""

from __future__ import annotations

import contextlib
import signal
import warnings
from collections.abc import Callable, Iterator
from functools import cache

import pytest

import jtfdi

#: The serial arms every model-level test runs on.
ARMS = [
    "wrist3",
    "panda",
    "ur3",
    "ur5",
    "ur10",
    "kinova",
    "xarm7",
    "z1",
    "so100",
    "talos_left_arm",
    "gen3",
]


@pytest.fixture(autouse=True, scope="session")
def _jtfdi_home(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """A jtfdi home of the session's own: the CLI's named robots and bounds cache never touch the user's."""
    patch = pytest.MonkeyPatch()
    patch.setenv("JTFDI_HOME", str(tmp_path_factory.mktemp("jtfdi-home")))
    yield
    patch.undo()


@cache
def load_robot(name: str) -> jtfdi.Robot:
    """`jtfdi.load(name)` once per session, its model warnings silenced."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        return jtfdi.load(name)


@pytest.fixture(scope="session")
def robot() -> Callable[[str], jtfdi.Robot]:
    """The cached loader: `robot("panda")` in a test body."""
    return load_robot


@pytest.fixture(params=ARMS)
def arm_name(request: pytest.FixtureRequest) -> str:
    """Each name of ARMS in turn."""
    return request.param


@pytest.fixture(params=ARMS)
def arm(request: pytest.FixtureRequest) -> jtfdi.Robot:
    """Each robot of ARMS in turn."""
    return load_robot(request.param)


@pytest.fixture
def wrist() -> jtfdi.Robot:
    return load_robot("wrist3")


class DeadlineError(Exception):
    """A call ran past the deadline of `within`."""


@pytest.fixture(scope="session")
def within() -> Callable[[float], contextlib.AbstractContextManager[None]]:
    """`with within(seconds): call()` fails the test if `call` runs longer (SIGALRM, main thread).

    The alarm interrupts a Python loop between bytecodes, so a call that would hang
    (a loop in a URDF walked forever) is stopped and reported instead of stalling the suite.
    """

    @contextlib.contextmanager
    def deadline(seconds: float) -> Iterator[None]:
        def expire(signum: int, frame: object) -> None:
            raise DeadlineError(f"still running after {seconds} s")

        previous = signal.signal(signal.SIGALRM, expire)
        signal.setitimer(signal.ITIMER_REAL, seconds)
        try:
            yield
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, previous)

    return deadline
