"""The live `ContactTracker` against the batch `find_contacts`: one hysteresis (`hysteresis.Hysteresis`)."""

from __future__ import annotations

import numpy as np
import pytest

from jtfdi.detection.link import find_contacts
from jtfdi.live import ContactTracker


def tracked(t: np.ndarray, x: np.ndarray, thr: np.ndarray, hold: float) -> list:
    """The contacts of `ContactTracker` fed sample by sample with `find_contacts`'s ratio and alarm."""
    ratio = np.abs(x) / thr
    tracker = ContactTracker(("a", "b", "c"), hold)
    out = []
    for k in range(t.size):
        _, closed = tracker.update(float(t[k]), x[k], ratio[k], bool(ratio[k].max() > 1))
        if closed is not None:
            out.append(closed)
    last = tracker.finish()
    return out if last is None else [*out, last]


@pytest.mark.parametrize("hold", [0.0, 0.25, 0.5, 0.75, 3.0])
def test_live_contacts_are_the_batch_contacts(hold: float) -> None:
    rng = np.random.default_rng(11)
    t = np.arange(200) * 0.25  # exact in binary: alarms exactly `hold` apart hit the boundary
    thr = np.array([1.0, 2.0, 0.5])
    for _ in range(20):
        x = rng.normal(size=(200, 3)) * np.where(rng.random((200, 1)) < 0.15, 3.0, 0.2)
        batch = find_contacts(t, x, thr, hold=hold, joint_names=("a", "b", "c"))
        live = tracked(t, x, thr, hold)
        assert len(live) == len(batch) > 0
        for a, b in zip(live, batch, strict=True):
            assert (a.start, a.end, a.closed, a.peak_time, a.strength) == (
                b.start,
                b.end,
                b.closed,
                b.peak_time,
                b.strength,
            )
            assert (a.significant, a.joint, a.joint_name) == (b.significant, b.joint, b.joint_name)
            np.testing.assert_array_equal(a.peak, b.peak)
