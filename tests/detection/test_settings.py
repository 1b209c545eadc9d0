"""`DetectorSettings`: one validated settings object; `Detector(robot, settings)` and its keyword form."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import jtfdi
from jtfdi.detection import DetectorSettings
from jtfdi.exceptions import InputError


@pytest.fixture
def log(wrist: jtfdi.Robot) -> jtfdi.Log:
    return jtfdi.simulate(
        wrist, 1.5, 1e-3, faults=[jtfdi.StepFault(1, 2e-3, 0.8)], noise=jtfdi.Noise(torque_bound=1e-4), seed=3
    )


def feed(det: jtfdi.Detector, log: jtfdi.Log) -> np.ndarray:
    return np.array([det.update(float(t), q, tm, tJ).q_tilde for t, q, tm, tJ in rows(log)])


def rows(log: jtfdi.Log) -> list:
    return list(zip(log.t, log.q, log.tau_m, log.tau_J, strict=True))


def test_the_keyword_form_builds_the_same_detector_as_the_settings(wrist: jtfdi.Robot, log) -> None:
    settings = DetectorSettings(k=10.0, L=[8.0, 9.0, 10.0], noise_bound=1e-4, dt=1e-3, max_gap=0.02)
    by_settings = jtfdi.Detector(wrist, settings)
    by_keywords = jtfdi.Detector(wrist, k=10.0, L=[8.0, 9.0, 10.0], noise_bound=1e-4, dt=1e-3, max_gap=0.02)
    assert by_settings.settings is settings
    assert by_keywords.settings == settings
    np.testing.assert_array_equal(feed(by_settings, log), feed(by_keywords, log))
    assert [(e.joint, e.t) for e in by_settings.events] == [(e.joint, e.t) for e in by_keywords.events]
    assert [e.joint for e in by_settings.events] == [1]


def test_keywords_replace_fields_of_given_settings(wrist: jtfdi.Robot, log) -> None:
    base = DetectorSettings(k=10.0, noise_bound=1e-4, dt=1e-3)
    det = jtfdi.Detector(wrist, base, k=20.0)
    assert det.k == 20.0 and det.settings == dataclasses.replace(base, k=20.0) and base.k == 10.0
    np.testing.assert_array_equal(
        feed(det, log), feed(jtfdi.Detector(wrist, k=20.0, noise_bound=1e-4, dt=1e-3), log)
    )


def test_the_settings_are_frozen_and_designed_gains_need_dt(wrist: jtfdi.Robot) -> None:
    settings = DetectorSettings(noise_bound=1e-4, dt=1e-3)
    with pytest.raises(dataclasses.FrozenInstanceError):
        settings.k = 3.0  # type: ignore[misc]
    det = jtfdi.Detector(wrist, settings)
    assert det.design is not None and det.k == det.design.k and det.dt == 1e-3
    with pytest.raises(InputError, match=r"designed for the sample period: pass `dt=`"):
        jtfdi.Detector(wrist, noise_bound=1e-4)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"sample_period": 1e-3}, r"`sample_period` is now `dt`"),
        ({"noise_bnd": 0.1}, r"`noise_bnd` is not a Detector setting \(did you mean `noise_bound`\?\)"),
        ({"k": -1.0}, r"`k` must be finite and > 0, got -1"),
        ({"k": True}, r"`k` must be a number"),
        ({"L": 5.0}, r"`L` given without `k`"),
        ({"k": 5.0, "L": [1.0, 0.0, 1.0]}, r"`L` must be finite and > 0 on every joint"),
        ({"alpha": 0.0}, r"`alpha` must be finite and > 0"),
        ({"dt": float("nan")}, r"`dt` must be finite and > 0"),
        ({"max_gap": -1.0}, r"`max_gap` must be finite and > 0"),
        ({"noise_bound": -0.1}, r"`noise_bound` must be finite and >= 0"),
        ({"noise_bound": [[0.1]]}, r"`noise_bound` must be a number or one number per joint"),
        ({"sample_torque_bound": -1.0}, r"`sample_torque_bound` must be finite and >= 0"),
        ({"q_resolution": float("inf")}, r"`q_resolution` must be finite and >= 0"),
        ({"absurd_torque": 0.0}, r"`absurd_torque` must be > 0 on every joint"),
        ({"velocity": "rotor"}, r"`velocity` must be None or 'measured', got 'rotor'"),
        ({"torque_timing": "during"}, r"`torque_timing` must be 'after' or 'before'"),
        ({"thresholds": "tight"}, r"`thresholds` must be one of cascade, paper"),
        ({"kernel": "c"}, r"`kernel` must be one of auto, numba, python"),
        ({"friction_velocity": "true"}, r"`friction_velocity` must be 'estimated' or 'measured'"),
        ({"monitored": 0}, r"`monitored` must be an int >= 1"),
        ({"monitored": 2, "thresholds": "paper"}, r"`monitored`: .* needs the cascade thresholds"),
        ({"k": 10.0, "max_delay": 0.02}, r"`max_delay` is a target of the designed gains"),
        ({"calibration": object(), "velocity": "measured"}, r"a calibration works with the cascade"),
    ],
)
def test_a_bad_setting_is_refused_and_named(options: dict, message: str) -> None:
    with pytest.raises(InputError, match=message):
        DetectorSettings.from_options(options)


def test_the_detector_checks_what_needs_the_robot(wrist: jtfdi.Robot) -> None:
    with pytest.raises(InputError, match=r"`settings` must be a DetectorSettings, got dict"):
        jtfdi.Detector(wrist, {"k": 10.0})  # type: ignore[arg-type]
    with pytest.raises(InputError, match=r"`L` must be a scalar or have shape \(3,\)"):
        jtfdi.Detector(wrist, k=10.0, L=[1.0, 2.0], noise_bound=1e-4)
    with pytest.raises(InputError, match=r"`noise_bound` must be a number or have shape \(3,\)"):
        jtfdi.Detector(wrist, k=10.0, noise_bound=[1e-4, 1e-4])
    with pytest.raises(InputError, match=r"`monitored` must be at most the 3 joints, got 4"):
        jtfdi.Detector(wrist, k=10.0, noise_bound=1e-4, monitored=4)


def test_options_are_keyword_only(wrist: jtfdi.Robot) -> None:
    with pytest.raises(TypeError):
        jtfdi.Detector(wrist, DetectorSettings(), 10.0)  # type: ignore[misc]
