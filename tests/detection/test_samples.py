"""The one normaliser of `exclude=`, the readers' flags, the speed a log moves at."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import jtfdi
from jtfdi.detection.masks import STALE_HOLD, exclusion_mask, peak_speed, reader_flags, starts_at_rest

DATA = Path(__file__).resolve().parents[1] / "data"


def test_masks_of_every_spelling_are_the_same_mask() -> None:
    t = np.arange(10) * 0.1
    boolean = (t >= 0.2) & (t <= 0.4)
    for spelling in (
        boolean,
        boolean.astype(float),
        boolean.astype(int),
        [(0.2, 0.4)],
        np.array([[0.2, 0.4]]),
    ):
        np.testing.assert_array_equal(exclusion_mask(t, spelling), boolean)
        np.testing.assert_array_equal(exclusion_mask(t, spelling, 3), np.repeat(boolean[:, None], 3, axis=1))
    per_joint = np.zeros((10, 3))
    per_joint[5, 1] = 1.0  # a reader's float flag, one joint
    out = exclusion_mask(t, per_joint, 3)
    assert out.dtype == bool and out.sum() == 1 and out[5, 1]
    np.testing.assert_array_equal(exclusion_mask(t, per_joint), np.eye(10, dtype=bool)[5])
    assert not exclusion_mask(t, None, 3).any() and not exclusion_mask(t, [], 3).any()
    # Two intervals, both ends included.
    np.testing.assert_array_equal(np.flatnonzero(exclusion_mask(t, [(0.0, 0.1), (0.85, 2.0)])), [0, 1, 9])


@pytest.mark.parametrize(
    ("value", "match"),
    [
        (np.full(10, 0.5), r"only 0 and 1, got 0.5"),
        (np.zeros(3, bool), r"must be a mask of shape \(10,\) or \(10, 3\)"),
        (np.zeros((10, 2), bool), r"must have shape \(10,\) or \(10, 3\)"),
        ([(0.4, 0.2)], r"interval \[0.4, 0.2\] ends before it starts"),
        ([(0.1, np.nan)], r"intervals must be finite"),
        ("all", r"must be a mask or \(start, stop\) intervals"),
        (np.array(["a"] * 10), r"bool or numbers 0/1"),
    ],
)
def test_bad_exclusions_are_refused_with_their_value(value: object, match: str) -> None:
    with pytest.raises(jtfdi.InputError, match=match):
        exclusion_mask(np.arange(10) * 0.1, value, 3)


def test_kinova_stale_samples_are_flagged_with_their_hold() -> None:
    log = jtfdi.load_log(DATA / "kinova" / "opti_traj_testing1.csv.gz", format="kinova")
    events = np.asarray(log.extra["stale_sample"]) != 0
    assert events.any()
    flags = reader_flags(log, log.n)
    # Every flagged sample is an event or within STALE_HOLD after one on the same joint.
    for k, i in zip(*np.nonzero(flags), strict=True):
        before = np.flatnonzero(events[: k + 1, i])
        assert before.size and log.t[k] - log.t[before[-1]] <= STALE_HOLD + 1e-12
    assert flags[events].all()
    np.testing.assert_array_equal(reader_flags(log, log.n, hold=0.0), events)


def test_franka_repeated_rows_flag_every_joint_unless_asked_not_to() -> None:
    log = jtfdi.load_log(DATA / "franka" / "c3_head.csv.gz", format="franka")
    rep = np.asarray(log.extra["repeated"]) != 0
    assert rep.any()
    np.testing.assert_array_equal(reader_flags(log, 7, hold=0.0), np.repeat(rep[:, None], 7, axis=1))
    assert not reader_flags(log, 7, repeated=False).any()


def test_peak_speed_measured_and_differenced() -> None:
    """A known motion q = 0.3 t on joint 0: 0.3 rad/s from differences; the measured qd when given."""
    r = jtfdi.load("wrist3")
    t = np.arange(200) * 1e-3
    q = np.zeros((t.size, r.n))
    q[:, 0] = 0.3 * t
    zeros = np.zeros_like(q)
    log = jtfdi.Log(
        t=t,
        q=q,
        tau_m=zeros,
        tau_J=zeros + 1e-3 * t[:, None],
        robot=r.name,
        joint_names=r.joint_names,
        dt=1e-3,
    )
    speed, source = peak_speed(log)
    assert source == "differenced" and speed == pytest.approx(0.3, rel=1e-9)
    import dataclasses

    measured = dataclasses.replace(log, qd=np.full_like(q, 2.0))
    assert peak_speed(measured) == (pytest.approx(2.0 * np.sqrt(r.n)), "measured")
    assert not starts_at_rest(log) and not starts_at_rest(measured)
    still = dataclasses.replace(log, q=np.zeros_like(q))
    assert starts_at_rest(still)
