"""The iiwa path on the tiny excerpts: read, identify, calibrate, and find a step added to tau_J."""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np

import jtfdi
from jtfdi.detection import identify_link

DATA = Path(__file__).resolve().parents[1] / "data" / "iiwa"


def test_identify_calibrate_and_find_a_step() -> None:
    robot = jtfdi.load("iiwa14")
    log = jtfdi.load_log(DATA / "joint6_7_dynamic_motion_reset.csv.gz", format="iiwa")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        params = identify_link(robot, [log], block=0.1, window=0.03)
    assert params.fit.held_out > 0 and np.all(np.isfinite(params.offsets))
    # The fit explains the excerpt at least as well as the URDF on samples it did not see.
    assert np.all(params.fit.rms_identified <= params.fit.rms_nominal * 1.05)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)  # engineering thresholds on a short excerpt
        learned = jtfdi.calibrate(robot, [log], link_parameters=params, link_gain=25.0)
    cal = learned.link
    assert cal is not None and learned.rotor is None and cal.parameters is params
    assert cal.threshold.shape == (7,) and np.all(cal.threshold > 0)
    # A step of external torque on joint 6, larger than its threshold, from row 90 on.
    onset = float(log.t[90])  # after the plan reset at row 60
    step = np.zeros_like(log.tau_J)
    step[log.t >= onset, 5] = 3.0 * cal.threshold[5] + 0.5
    d = jtfdi.diagnose(robot, dataclasses.replace(log, tau_J=log.tau_J + step), calibration=learned)
    assert d.link is not None
    alarm = (np.abs(d.link.corrected) > d.link.threshold) & d.link.ready[:, None]  # per joint
    first = np.flatnonzero(alarm[:, 5] & (d.link.t >= onset))
    assert first.size and d.link.t[first[0]] - onset <= 0.1
    assert not alarm[d.link.t < onset].any()  # nothing before the step
