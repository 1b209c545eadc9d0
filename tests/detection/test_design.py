"""Gain design (jtfdi.design), declared noise, constants complete at construction."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import jtfdi
from jtfdi.detection.rotor.design import HALF_RISE, MAX_K_DT, MIN_K, TOLERANCE


def test_design_rule_noise_limit(robot) -> None:
    """With noise, k is where the discretisation bound reaches `tolerance` of it on the worst joint."""
    r = robot("wrist3")
    d = jtfdi.design(r, 1e-3, noise_bound=1e-4)
    assert d.limit == "noise"
    c = d.constants
    np.testing.assert_allclose(c.sample_torque_bound.max(), TOLERANCE * 1e-4, rtol=1e-9)
    np.testing.assert_array_equal(d.L, np.full(3, d.k))
    assert d.delay == pytest.approx(HALF_RISE / d.k)
    # HALF_RISE: 1 - (1 + x) e^-x = 1/2 (eq. 23 with a double pole reaches half its final value).
    x = HALF_RISE
    assert 1 - (1 + x) * math.exp(-x) == pytest.approx(0.5, abs=1e-12)


def test_design_rule_sampling_and_slowest_limits(robot) -> None:
    r = robot("panda")
    assert jtfdi.design(r, 1e-3, noise_bound=0.0).k == pytest.approx(MAX_K_DT / 1e-3)
    d250 = jtfdi.design(r, 4e-3, noise_bound=0.05)
    assert d250.limit == "sampling" and d250.k == pytest.approx(MAX_K_DT / 4e-3)
    tiny = jtfdi.design(r, 1e-3, noise_bound=1e-9, max_delay=None)
    assert tiny.limit == "slowest" and tiny.k == MIN_K


def test_design_minimises_detectable_step_up_to_the_rule(robot) -> None:
    """Lower gains than designed buy almost no sensitivity (the rule's premise), higher ones cost it."""
    r = robot("ur5")
    d = jtfdi.design(r, 1e-3, noise_bound=0.05)
    md = d.constants.min_detectable
    slower = jtfdi.Detector(r, k=d.k / 4, noise_bound=0.05, dt=1e-3).constants.min_detectable
    faster = jtfdi.Detector(r, k=d.k * 4, noise_bound=0.05, dt=1e-3).constants.min_detectable
    assert np.all(slower >= md / (1 + TOLERANCE) - 1e-12)
    assert np.all(faster > md)


def test_detector_uses_the_design_when_no_gains_are_given(robot) -> None:
    r = robot("panda")
    det = jtfdi.Detector(r, noise_bound=0.05, dt=1e-3)
    assert det.design is not None and det.k == det.design.k
    assert det.constants.complete and np.all(det.constants.min_detectable > 0)
    explicit = jtfdi.Detector(r, k=12.0, noise_bound=0.05, dt=1e-3)
    assert explicit.design is None and explicit.k == 12.0 and np.all(explicit.L == 12.0)
    with pytest.raises(jtfdi.InputError, match=r"designed for the sample period: pass `dt="):
        jtfdi.Detector(r, noise_bound=0.05)
    with pytest.raises(jtfdi.InputError, match=r"`L` given without `k`"):
        jtfdi.Detector(r, L=5.0, noise_bound=0.05, dt=1e-3)


def test_constants_complete_at_construction_or_say_so(robot) -> None:
    r = robot("wrist3")
    known = jtfdi.Detector(r, k=10.0, noise_bound=1e-4, dt=1e-3)
    assert known.constants.complete and known.constants.dt == 1e-3
    assert np.all(known.constants.min_detectable > 0) and np.all(known.constants.settled > 0)
    unknown = jtfdi.Detector(r, k=10.0, noise_bound=0.0)
    assert not unknown.constants.complete and unknown.constants.dt is None
    z = np.zeros(3)
    unknown.update(0.0, z, z, z)
    unknown.update(1e-3, z, z, z)
    assert unknown.constants.complete and unknown.dt == 1e-3
    assert unknown.max_gap == pytest.approx(3e-3)


def test_diagnose_reads_the_declared_noise_and_warns_without_it(robot) -> None:
    r = robot("panda")
    log = jtfdi.simulate(r, 0.5, 1e-3, noise=jtfdi.Noise(torque_bound=0.05, encoder_counts=2**18), seed=2)
    assert log.metadata["noise_bound"] == 0.05
    d = jtfdi.diagnose(r, log)
    assert d.constants.noise_bound == 0.05 and d.declared["noise_bound"] == 0.05
    np.testing.assert_allclose(d.constants.q_resolution, 2 * np.pi / 2**18)
    assert d.design is not None and d.design.noise_bound == 0.05
    undeclared = dataclasses.replace(log, metadata={})
    with pytest.warns(jtfdi.ModelWarning, match=r"no noise bound declared: .*assume zero"):
        quiet = jtfdi.diagnose(r, undeclared)
    assert quiet.constants.noise_bound == 0.0
    gauss = jtfdi.simulate(r, 0.2, 1e-3, noise=jtfdi.Noise(torque_bound=0.01, torque_std=0.01), seed=2)
    with pytest.warns(jtfdi.ModelWarning, match=r"partly Gaussian, which no bound covers"):
        jtfdi.diagnose(r, gauss)


def test_undeclared_noise_is_warned_about_and_shows_as_input_jumps(robot) -> None:
    """Issue: Baxter-like case; with 0.05 N m noise in the log and no bound, zero noise is assumed.

    Before the input-jump bound (`JumpBound`) this false-alarmed. With it, every change of the
    input beyond the declared noise envelope (none here) counts as a possible jump inside a
    sample, so the undeclared noise raises the thresholds it would have crossed (1.7x to 4.2x
    their time part on this run), and no false alarm. The warning stays: the thresholds are then set by the
    data's noise, not by a bound the user stated."""
    r = robot("ur5")
    log = jtfdi.simulate(r, 2.0, 1e-3, noise=jtfdi.Noise(torque_bound=0.05), seed=7)
    assert not jtfdi.diagnose(r, log).events
    with pytest.warns(jtfdi.ModelWarning, match=r"no noise bound declared"):
        quiet = jtfdi.diagnose(r, dataclasses.replace(log, metadata={}))
    assert not quiet.events
    time_part = jtfdi.Detector(r, noise_bound=0.0, dt=1e-3).threshold_schedule(log.t)
    assert np.all(np.median(quiet.threshold[500:] / time_part[500:], axis=0) > 1.5)


def test_cli_design_and_info_print_the_gains(capsys: pytest.CaptureFixture[str]) -> None:
    from jtfdi.cli import main

    assert main(["design", "wrist3", "--rate", "1000", "--noise-bound", "1e-4"]) == 0
    out = capsys.readouterr().out
    assert "designed gains: k = 77.25 1/s" in out and "(limit: noise)" in out
    assert "   0 joint1" in out and "rule: L = k" in out
    assert main(["info", "wrist3", "--no-bounds", "--rate", "250", "--noise-bound", "1e-4"]) == 0
    # At 250 Hz the noise rule gives 19.31 1/s (0.087 s): the default delay target (50 ms, k = 33.6)
    # raises it to the sampling limit k dt = 0.1 (67 ms), and says so.
    out = capsys.readouterr().out
    assert "designed gains: k = 25 1/s, L = 25 1/s (limit: sampling)" in out
    assert "traded: the delay target raised k from 19.31 to 25 1/s (delay 0.0869 s -> 0.0671 s)" in out
    assert "the default delay target 0.05 s needs k = 33.57 1/s, beyond the sampling limit 25 1/s" in out
    assert main(["design", "wrist3", "--rate", "-5"]) == 2


def test_a_delay_target_raises_k_and_the_delay_is_met(robot) -> None:
    """Rule 4: with a small declared noise the noise rule is slow (Panda, c_n = 1e-3 N m: k about
    2 1/s, 0.8 s); `max_delay` raises k to 1.68 / max_delay, and a step of twice the new
    min_detectable is then found within the target (simulated, not only by the formula)."""
    panda = robot("panda")
    slow = jtfdi.design(panda, 1e-3, noise_bound=1e-3, max_delay=None)
    assert slow.limit == "noise" and slow.delay > 0.5
    assert jtfdi.design(panda, 1e-3, noise_bound=1e-3).k == pytest.approx(HALF_RISE / 0.05)  # the default
    fast = jtfdi.design(panda, 1e-3, noise_bound=1e-3, max_delay=0.05)
    assert fast.limit == "delay" and fast.k == pytest.approx(HALF_RISE / 0.05) and fast.delay <= 0.05 + 1e-12
    assert np.all(fast.constants.min_detectable >= slow.constants.min_detectable)  # the price
    unchanged = jtfdi.design(panda, 1e-3, noise_bound=1e-3, max_delay=5.0)  # already faster
    assert unchanged.k == slow.k and unchanged.limit == "noise"
    md = fast.constants.min_detectable
    log = jtfdi.simulate(
        panda,
        1.5,
        1e-3,
        faults=[jtfdi.StepFault(3, 2 * md[3], 1.0)],
        noise=jtfdi.Noise(torque_bound=5e-4),
        seed=2,
    )
    d = jtfdi.diagnose(panda, log, noise_bound=1e-3, max_delay=0.05)
    assert d.design is not None and d.design.k == fast.k
    assert d.isolated_joint == 3 and 0 < d.events[0].t - 1.0 <= 0.05
    with pytest.raises(jtfdi.GainError, match=r"a delay of 0.001 s needs k >= 1678 1/s, beyond the sampling"):
        jtfdi.design(panda, 1e-3, noise_bound=1e-3, max_delay=1e-3)
    with pytest.raises(jtfdi.InputError, match="`max_delay` is a target of the designed gains"):
        jtfdi.Detector(panda, k=10.0, noise_bound=1e-3, max_delay=0.05)


def test_cli_design_takes_a_delay_target(capsys: pytest.CaptureFixture[str]) -> None:
    from jtfdi.cli import main

    assert main(["design", "panda", "--rate", "1000", "--noise-bound", "0.001", "--max-delay", "0.05"]) == 0
    out = capsys.readouterr().out
    assert "(limit: delay)" in out and "delay target 0.05 s" in out
    assert main(["design", "panda", "--rate", "250", "--max-delay", "0.01"]) == 2
    assert "the fastest delay at this rate is 0.0671 s" in capsys.readouterr().err
