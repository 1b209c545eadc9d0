"""Shared fixtures: the robots of the test suite, loaded once."""

from __future__ import annotations

import warnings
from collections.abc import Callable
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
