"""Per-joint noise bounds: each row of the cascade takes its own c_n,i (real drives differ joint by joint)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import jtfdi


def test_row_i_depends_on_its_own_bound_and_the_rows_before(robot) -> None:
    """Row 0 with c_n = [a, b, ...] equals row 0 with the scalar a; the same values as an array
    give the scalar's thresholds exactly; a larger bound further down changes nothing above it."""
    r = robot("panda")
    a, b = 0.05, 0.4
    nb = np.array([a, a, a, b, b, b, b])
    per = jtfdi.Detector(r, k=60.0, noise_bound=nb, dt=1e-3).constants
    lo = jtfdi.Detector(r, k=60.0, noise_bound=a, dt=1e-3).constants
    hi = jtfdi.Detector(r, k=60.0, noise_bound=b, dt=1e-3).constants
    same = jtfdi.Detector(r, k=60.0, noise_bound=np.full(r.n, a), dt=1e-3).constants
    np.testing.assert_array_equal(same.settled, lo.settled)
    np.testing.assert_array_equal(per.settled[:3], lo.settled[:3])
    np.testing.assert_array_equal(per.torque_bound, nb + per.sample_torque_bound)
    assert np.all(per.settled[3:] < hi.settled[3:]) and np.all(per.settled[3:] > lo.settled[3:])
    # Row 3 alone: its own bound b, and the rows before at a, below all-b's.
    assert per.min_detectable[3] == pytest.approx(hi.min_detectable[3], rel=0.2)


def test_design_meets_the_noise_rule_on_every_joint(robot) -> None:
    r = robot("panda")
    nb = np.array([2.0, 2.0, 2.0, 2.0, 0.02, 0.02, 0.02])
    d = jtfdi.design(r, 1e-3, noise_bound=nb)
    c = d.constants
    assert d.limit == "noise"
    assert np.all(c.sample_torque_bound <= 0.25 * nb * (1 + 1e-9))
    assert np.isclose(np.max(c.sample_torque_bound / nb), 0.25)
    assert "0.02 to 2 N m per joint" in d.table(r.joint_names)


def test_per_joint_bounds_bad_inputs_and_files(robot, tmp_path) -> None:
    r = robot("panda")
    with pytest.raises(jtfdi.InputError, match=r"`noise_bound` must be a number or have shape \(7,\)"):
        jtfdi.Detector(r, k=10.0, noise_bound=[0.1, 0.2])
    with pytest.raises(jtfdi.InputError, match=r"`noise_bound` must be finite and >= 0 on every joint"):
        jtfdi.Detector(r, k=10.0, noise_bound=[0.1] * 6 + [np.nan])
    with pytest.raises(jtfdi.InputError, match=r"paper's thresholds .* one noise bound"):
        jtfdi.Detector(r, k=10.0, noise_bound=[0.1] * 7, thresholds="paper")
    log = jtfdi.simulate(r, 0.5, 1e-3, noise=jtfdi.Noise(torque_bound=0.02), seed=1)
    log = dataclasses.replace(log, metadata={"noise_bound": [0.02] * 7})
    d = jtfdi.diagnose(r, log)
    assert d.constants.noise_bound.tolist() == [0.02] * 7
    path = tmp_path / "log.npz"
    log.save(path)
    assert jtfdi.diagnose(r, jtfdi.load_log(path)).constants.noise_bound.tolist() == [0.02] * 7
    assert json.dumps(jtfdi.load_log(path).metadata["noise_bound"]) == json.dumps([0.02] * 7)
