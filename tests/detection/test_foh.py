"""The closed-form FOH step (`_foh.fill`) against the matrix exponential of the augmented system (scipy)."""

from __future__ import annotations

import numpy as np
import pytest

from jtfdi.detection.rotor import _foh
from jtfdi.detection.rotor.detector import foh_matrices

#: The stated tolerance: each (2, 2) block within this of its largest entry, relative ...
TOL = 1e-12
#: ... or within this absolutely: scipy's expm of the augmented matrix (norm about 1) is itself
#: only that exact on entries that have decayed to e^-20.
ATOL = 1e-15


def _close(got: np.ndarray, ref: np.ndarray) -> float:
    """Largest error of `got` over the (n, 2, 6) blocks in units of TOL x block's largest entry + ATOL."""
    worst = 0.0
    for blk in range(3):
        g, r = got[:, :, 2 * blk : 2 * blk + 2], ref[:, :, 2 * blk : 2 * blk + 2]
        allowed = TOL * np.max(np.abs(r), axis=(1, 2)) + ATOL
        worst = max(worst, float(np.max(np.max(np.abs(g - r), axis=(1, 2)) / allowed)))
    return worst


def _cases() -> list[tuple[float, np.ndarray, float]]:
    rng = np.random.default_rng(21)
    cases = []
    for _ in range(300):
        k = float(10 ** rng.uniform(0, 3.3))
        dt = float(10 ** rng.uniform(-4, -2))
        ratio = rng.choice([1.0, 1 + 1e-9, 1 - 1e-7, 0.5, 2.0, float(10 ** rng.uniform(-2, 2))])
        L = k * ratio * rng.uniform(0.9, 1.1, size=3)
        L[0] = k * ratio  # one joint exactly at the ratio (L = k included)
        cases.append((k, L, dt))
    return cases


@pytest.mark.parametrize("compiled", [False, True])
def test_closed_form_matches_expm(compiled: bool) -> None:
    fill = _foh.compiled_fill() if compiled else _foh.fill
    served = 0
    for k, L, dt in _cases():
        fm = np.full((3, 2, 6), np.nan)
        if fill(fm, k, L, dt):
            served += 1
            err = _close(fm, foh_matrices(k, L, dt))
            assert err < 1.0, (k, L, dt, err)
    assert served > 250  # the fallback to expm is the exception


def test_jittered_steps_of_a_designed_observer_are_served() -> None:
    # k h of the designed gains stays in the series' range for jitter up to 10 % (and beyond).
    k, L = 300.0, np.array([300.0, 250.0, 400.0])
    for dt in np.linspace(0.9e-3, 1.1e-3, 21):
        fm = np.empty((3, 2, 6))
        assert _foh.fill(fm, k, L, float(dt))
        assert _close(fm, foh_matrices(k, L, float(dt))) < 1.0


def test_outside_the_served_range_it_says_so() -> None:
    fm = np.empty((1, 2, 6))
    assert not _foh.fill(fm, 2000.0, np.array([2001.0]), 0.01)  # k h = 20, |k - L| h = 0.01
