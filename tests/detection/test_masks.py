"""The masks concept: one `exclude` normaliser, mask <-> intervals, one fresh rule, one hysteresis."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import jtfdi
from jtfdi.detection.friction import _as_masks
from jtfdi.detection.hysteresis import Hysteresis, episodes
from jtfdi.detection.link import calibrate_residuals, residual_from_signal
from jtfdi.detection.masks import (
    difference_velocity,
    exclusion_mask,
    exclusion_masks,
    fresh,
    is_fresh,
    mask_intervals,
)

T = np.arange(12) * 0.1
BOOLEAN = (T >= 0.2) & (T <= 0.4)
SPELLINGS = (BOOLEAN, BOOLEAN.astype(float), BOOLEAN.astype(int), [(0.2, 0.4)], np.array([[0.2, 0.4]]))


def test_a_call_on_logs_reads_exclude_as_one_log_does() -> None:
    # Per log, every spelling `diagnose` takes; a single log's own entry or a list of one per log.
    for spelling in SPELLINGS:
        want = exclusion_mask(T, spelling, 2)
        for given in ([spelling], (spelling,)):
            (got,) = exclusion_masks(given, [T], 2)
            np.testing.assert_array_equal(got, want)
        if not isinstance(spelling, list):  # [(0.2, 0.4)] alone reads as one entry per log
            (got,) = exclusion_masks(spelling, [T], 2)
            np.testing.assert_array_equal(got, want)
    # A list of intervals is the one log's own.
    (got,) = exclusion_masks([(0.2, 0.4), (0.8, 0.9)], [T])
    np.testing.assert_array_equal(got, exclusion_mask(T, [(0.2, 0.4), (0.8, 0.9)]))
    a, b = exclusion_masks([None, [(0.2, 0.4)]], [T, T[:5]])
    assert not a.any() and a.shape == (12,)
    np.testing.assert_array_equal(b, BOOLEAN[:5])
    assert [m.shape for m in exclusion_masks(None, [T, T[:5]], 3)] == [(12, 3), (5, 3)]


@pytest.mark.parametrize(
    ("exclude", "times", "error", "match"),
    [
        ([None, None], [T], jtfdi.InputError, r"one entry per log \(1\), got 2"),
        ([None, None, None], [T, T], jtfdi.CalibrationError, r"one entry per log \(2\), got 3"),
        (BOOLEAN, [T, T], jtfdi.CalibrationError, r"one entry per log \(2\), got ndarray"),
        ([None, np.zeros(3, bool)], [T, T], jtfdi.InputError, r"`exclude\[1\]` must be a mask of shape"),
        (
            [np.full(12, 0.5)],
            [T],
            jtfdi.InputError,
            r"`exclude\[0\]` as a number mask must hold only 0 and 1",
        ),
    ],
)
def test_bad_excludes_name_their_entry(exclude: object, times: list, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        exclusion_masks(exclude, times, 2, count_error=jtfdi.CalibrationError)


def test_identify_and_the_link_calibration_take_every_spelling() -> None:
    # Both route `exclude` through `exclusion_masks`: intervals and 0/1 masks mean what a bool mask means.
    signal = np.sin(np.arange(12.0))[:, None] * np.array([1.0, 2.0])
    res = residual_from_signal(T, signal, ("a", "b"))
    want = calibrate_residuals([res], [BOOLEAN])
    zeros = np.zeros((12, 2))
    log = jtfdi.Log(t=T, q=zeros, tau_m=zeros, tau_J=zeros, robot="ab", joint_names=("a", "b"), dt=0.1)
    for spelling in SPELLINGS:
        got = calibrate_residuals([res], [spelling])
        np.testing.assert_array_equal(got.threshold, want.threshold)
        (mask,) = _as_masks([spelling], [log])
        np.testing.assert_array_equal(mask, np.repeat(BOOLEAN[:, None], 2, axis=1))
    assert _as_masks(None, [log, log]) == [None, None]


def test_mask_intervals_is_the_inverse_of_exclusion_mask() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        t = np.cumsum(rng.uniform(1e-3, 2e-3, 40))  # irregular steps
        mask = rng.random(40) < 0.4
        intervals = mask_intervals(t, mask)
        assert all(a <= b for a, b in intervals)
        np.testing.assert_array_equal(exclusion_mask(t, intervals), mask)
    assert mask_intervals(T, np.zeros(12, bool)) == []
    assert mask_intervals(T, BOOLEAN) == [(T[2], T[4])]
    with pytest.raises(jtfdi.InputError, match="`mask` must be a bool array"):
        mask_intervals(T, BOOLEAN.astype(float))


def test_the_stream_and_the_batch_share_one_fresh_rule() -> None:
    rng = np.random.default_rng(5)
    q = rng.normal(size=(60, 3))
    tau = rng.normal(size=(60, 3))
    for k in rng.choice(np.arange(1, 60), 25, replace=False):  # stale rows: a repeat of the row before
        q[k], tau[k] = q[k - 1], tau[k - 1]
    q[7, 1] = q[6, 1]  # one joint's angle repeated, its torque not: fresh
    batch = fresh(q, tau)
    stream, q_f, tau_f = [], None, None
    for k in range(60):
        stream.append(is_fresh(q[k], tau[k], q_f, tau_f))
        if stream[-1]:
            q_f, tau_f = q[k], tau[k]
    np.testing.assert_array_equal(stream, batch)
    # The difference velocity is held over the stale rows and differences fresh rows only.
    t = np.arange(60) * 1e-3
    v = difference_velocity(t, q, tau)
    idx = np.flatnonzero(batch)
    for a, b in itertools.pairwise(idx):
        np.testing.assert_allclose(v[b], (q[b] - q[a]) / (t[b] - t[a]), rtol=1e-12)
    latest = np.maximum.accumulate(np.where(batch, np.arange(60), 0))  # latest fresh row at or before k
    np.testing.assert_array_equal(v, v[latest])
    assert not v[: idx[1]].any()


def test_hysteresis_boundary_an_alarm_hold_after_the_last_opens_the_next_episode() -> None:
    t = np.arange(10) * 0.25  # exact in binary: the boundary is tested exactly
    alarm = np.zeros(10, bool)
    alarm[[0, 1, 3, 5]] = True
    # 1 is 0.25 s after 0 (< hold 0.5): one episode; 3 is 0.5 s after 1 (= hold): the next one.
    assert episodes(t, alarm, 0.5) == [(0, 1, True), (3, 3, True), (5, 5, True)]
    assert episodes(t, alarm, 0.51) == [(0, 5, True)]
    # At the end of the log: closed once the hold has passed by the last sample (9 - 5 = 1 s).
    assert episodes(t, alarm, 1.0) == [(0, 5, True)]
    assert episodes(t, alarm, 1.01) == [(0, 5, False)]
    last = np.zeros(10, bool)
    last[9] = True
    assert episodes(t, last, 0.0) == [(9, 9, True)] and episodes(t, last, 0.1) == [(9, 9, False)]
    # The streaming rule, sample by sample, ends episodes at the same samples.
    rule = Hysteresis(0.5)
    steps = [rule.update(float(x), bool(a)) for x, a in zip(t, alarm, strict=True)]
    assert [k for k, (opened, _) in enumerate(steps) if opened] == [0, 3, 5]
    assert [k for k, (_, ended) in enumerate(steps) if ended] == [3, 5, 7]
