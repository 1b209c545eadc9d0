"""Shared fixtures: the robots of the test suite, loaded once."""

from __future__ import annotations

import warnings
from functools import cache

import pytest

import jtfdi

#: The serial arms every model-level test runs on (issue "Robot model").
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
]


@cache
def robot(name: str) -> jtfdi.Robot:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        return jtfdi.load(name)


@pytest.fixture(params=ARMS)
def arm(request: pytest.FixtureRequest) -> jtfdi.Robot:
    return robot(request.param)


@pytest.fixture
def wrist() -> jtfdi.Robot:
    return robot("wrist3")
