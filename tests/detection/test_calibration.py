"""Calibrated thresholds: the false-alarm rate they promise, their sensitivity, files and bad inputs."""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

import jtfdi
from jtfdi.detection.calibration import gev_pwm, tail_fit

NOISE = jtfdi.Noise(torque_bound=0.05)


@cache
def training(name: str) -> tuple[jtfdi.Robot, tuple[jtfdi.Log, ...]]:
    r = jtfdi.load(name)
    # Other seeds and start postures than every run scored below: other reference motions too.
    logs = tuple(
        jtfdi.simulate(r, 40.0, 1e-3, noise=NOISE, seed=s, q0=r.neutral() + 0.05 * (s - 1)) for s in range(3)
    )
    return r, logs


def test_gev_by_probability_weighted_moments_against_known_laws() -> None:
    rng = np.random.default_rng(0)
    for c in (-0.2, 0.0, 0.15):
        x = stats.genextreme.rvs(c, loc=2.0, scale=0.5, size=20000, random_state=rng)
        cc, loc, scale = gev_pwm(x)
        assert cc == pytest.approx(c, abs=0.03) and loc == pytest.approx(2.0, abs=0.02)
        assert scale == pytest.approx(0.5, rel=0.03)


def test_tail_fit_never_assumes_a_bounded_tail() -> None:
    """Heavy or Gumbel tails keep their GEV fit; a bounded one (Weibull maxima, scipy's c > 0)
    becomes the Gumbel law of the same first two L-moments: the same mean, and l2 = scale ln 2."""
    rng = np.random.default_rng(1)
    heavy = stats.genextreme.rvs(-0.2, loc=2.0, scale=0.5, size=5000, random_state=rng)
    assert tail_fit(heavy) == gev_pwm(heavy)
    bounded = stats.genextreme.rvs(0.3, loc=2.0, scale=0.5, size=5000, random_state=rng)
    assert gev_pwm(bounded)[0] > 0.2
    c, loc, scale = tail_fit(bounded)
    assert c == 0.0
    assert stats.genextreme.mean(c, loc, scale) == pytest.approx(bounded.mean(), rel=1e-9)
    x = np.sort(bounded)
    l2 = 2 * float(np.sum(np.arange(x.size) / (x.size - 1) * x)) / x.size - x.mean()
    assert scale * np.log(2.0) == pytest.approx(l2, rel=1e-9)
    # The level it gives is higher than the bounded fit's: never less conservative.
    p = 1e-5
    assert stats.genextreme.isf(p, c, loc, scale) > stats.genextreme.isf(p, *gev_pwm(bounded))


@pytest.mark.slow
def test_measured_false_alarm_rate_is_consistent_with_the_requested_one() -> None:
    """Calibrate on 3 runs (120 s) asking for 120 false alarms per hour; score 8 other runs
    (240 s, other seeds and motions): the count of alarm episodes is a Poisson count of mean at
    most 8; we check it lies in the two-sided 99.9 % interval of Poisson(8), and is not zero (the
    levels are extrapolated, not inflated)."""
    r, train = training("ur5")
    lam = 120.0
    cal = jtfdi.calibrate(r, train, false_alarms_per_hour=lam, link=False)
    assert cal.rotor is not None and cal.states_rate
    assert cal.rotor.seen >= 100 and cal.rotor.blocks >= 100
    lo, hi = cal.rotor.rate_interval
    assert lo < lam < hi * 2
    count, seconds = 0, 0.0
    for s in range(8):
        log = jtfdi.simulate(r, 30.0, 1e-3, noise=NOISE, seed=1000 + s, q0=r.neutral() - 0.03 * s)
        d = jtfdi.diagnose(r, log, calibration=cal)
        count += len(d.episodes)
        seconds += 30.0
    mean = lam * seconds / 3600.0
    low, high = stats.poisson.ppf([0.0005, 0.9995], mean)
    assert low <= count <= high, (count, mean)


def test_small_faults_are_isolated_with_calibrated_thresholds(robot) -> None:
    """Steps of 0.1 times the guaranteed minimum detectable amplitude on the first, a middle and
    the last joint of the Panda: isolated with calibrated thresholds, invisible to the guaranteed."""
    r = robot("panda")
    train = [jtfdi.simulate(r, 25.0, 1e-3, noise=NOISE, seed=s) for s in range(2)]
    cal = jtfdi.calibrate(r, train, false_alarms_per_hour=10.0, link=False)
    md = jtfdi.Detector(r, noise_bound=0.05, dt=1e-3).constants.min_detectable
    for j in (0, 3, 6):
        log = jtfdi.simulate(
            r, 2.0, 1e-3, noise=NOISE, faults=[jtfdi.StepFault(j, 0.1 * md[j], 1.0)], seed=50 + j
        )
        d = jtfdi.diagnose(r, log, calibration=cal)
        assert d.isolated_joint == j and d.events[0].t >= 1.0, (j, d.events)
        assert not d.events[0].certified  # below what the guaranteed thresholds can promise
        assert not jtfdi.diagnose(r, log).events


def test_calibration_round_trips_and_refuses_another_robot_or_rate(robot, tmp_path) -> None:
    r, train = training("ur5")
    cal = jtfdi.calibrate(r, train[:1], false_alarms_per_hour=3600.0)
    assert cal.rotor is not None and cal.link is not None  # a simulated log has tau_m and tau_J
    path = cal.save(tmp_path / "cal.json")
    back = jtfdi.Calibration.load(path)
    assert back.to_dict() == cal.to_dict()
    data = json.loads(path.read_text())
    assert {"robot", "joint_names", "dt", "rotor", "link", "link_parameters", "version"} <= set(data)
    assert {"k", "L", "level", "scale", "method"} <= set(data["rotor"])
    with pytest.raises(jtfdi.CalibrationError, match=r"calibration is for robot 'ur5'"):
        jtfdi.Detector(robot("panda"), calibration=back)
    with pytest.raises(jtfdi.CalibrationError, match=r"sample period of 0.001 s, the data have 0.002 s"):
        jtfdi.Detector(r, calibration=back, dt=2e-3)
    slow = jtfdi.simulate(r, 1.0, 2e-3, noise=NOISE, seed=3)
    with pytest.raises(jtfdi.CalibrationError, match=r"sample period of 0.001 s"):
        jtfdi.diagnose(r, slow, calibration=back)
    with pytest.raises(jtfdi.CalibrationError, match=r"the calibration was learned with k = "):
        jtfdi.Detector(r, calibration=back, k=3.0)
    # The same names, other rotor data: refused, with the joint and both values.
    heavier = jtfdi.from_urdf(
        r.urdf_path,
        tip=r.tip,
        rotor_inertia=2.0 * r.J / r.gear_ratio**2,
        gear_ratio=r.gear_ratio,
        name=r.name,
    )
    with pytest.raises(jtfdi.CalibrationError, match=r"other rotor inertias J: joint \S+ [\d.e-]+ kg m\^2"):
        jtfdi.Detector(heavier, calibration=back)
    geared = jtfdi.from_urdf(
        r.urdf_path,
        tip=r.tip,
        rotor_inertia=r.J / (2.0 * r.gear_ratio) ** 2,
        gear_ratio=2.0 * r.gear_ratio,
        name=r.name,
    )
    with pytest.raises(jtfdi.CalibrationError, match=r"other gear ratios"):
        jtfdi.diagnose(geared, train[0], calibration=back)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("not json", r"not a readable JSON calibration"),
        ('{"format": "other"}', r"not a jtfdi-calibration file"),
        ('{"format": "jtfdi-calibration", "format_version": 9}', r"version 9 not supported"),
        ('{"format": "jtfdi-calibration", "format_version": 1}', r"version 1 not supported.*calibrate again"),
        (
            '{"format": "jtfdi-calibration", "format_version": 2, "robot": "r"}',
            r"field `joint_names` is missing",
        ),
    ],
)
def test_bad_calibration_files(tmp_path, text: str, match: str) -> None:
    (tmp_path / "c.json").write_text(text)
    with pytest.raises(jtfdi.CalibrationError, match=match):
        jtfdi.Calibration.load(tmp_path / "c.json")
    with pytest.raises(jtfdi.CalibrationError, match=r"calibration file not found"):
        jtfdi.Calibration.load(tmp_path / "missing.json")


def test_too_little_data_is_said_not_refused(robot) -> None:
    """5 s cannot state 1 false alarm/h: engineering levels (margin x the largest seen), a field and
    a warning that say so and how much more data would; the bad inputs are still refused."""
    r = robot("wrist3")
    log = jtfdi.simulate(r, 5.0, 1e-3, noise=jtfdi.Noise(torque_bound=1e-4), seed=1)
    with pytest.warns(
        jtfdi.ModelWarning, match=r"too little fault-free data to state 1 false alarms/h.* (\d+) s more"
    ):
        cal = jtfdi.calibrate(r, [log], link=False)
    rotor = cal.rotor
    assert rotor is not None and not cal.states_rate and not rotor.states_rate
    assert math.isnan(rotor.rate_interval[0]) and "no false-alarm rate" in cal.statement()
    # 0.5 s blocks, 1/h over 3 joints: 1 % of the return period is 216 blocks; 5 s give 9 after the start-up.
    assert cal.needed_seconds >= (216 - 10) * rotor.block
    # The levels are the margin times the largest normalised residual of the samples learned from.
    d = jtfdi.diagnose(r, log, link=False, calibration=rotor)
    tested = d.t >= d.t[0] + max(jtfdi.detection.settling_time(rotor.k, float(x)) for x in rotor.L)
    z = np.abs(d.q_tilde[tested]) / rotor.sigma(np.sum(d.v[tested] ** 2, axis=1), _rate2(r, log, tested))
    np.testing.assert_allclose(rotor.level, rotor.margin * z.max(axis=0), rtol=1e-9)
    with pytest.raises(jtfdi.CalibrationError, match=r"`logs` must hold at least one"):
        jtfdi.calibrate(r, [])
    with pytest.raises(jtfdi.CalibrationError, match=r"`exclude` must have one entry per log"):
        jtfdi.calibrate(r, [log, log], exclude=[None, None, None])
    with pytest.raises(jtfdi.InputError, match=r"`exclude\[0\]` must be a mask of shape"):
        jtfdi.calibrate(r, [log], exclude=[np.zeros(3, bool)], false_alarms_per_hour=1e4)
    with pytest.raises(jtfdi.InputError, match=r"`exclude\[0\]` as a number mask must hold only 0 and 1"):
        jtfdi.calibrate(r, [log], exclude=[np.full(len(log.t), 0.5)], false_alarms_per_hour=1e4)
    with pytest.raises(jtfdi.InputError, match=r"`false_alarms_per_hour` must be finite and > 0"):
        jtfdi.calibrate(r, [log], false_alarms_per_hour=0.0)
    with pytest.raises(
        jtfdi.CalibrationError, match=r"`alpha` = 0.01 rad/s is below the logs' largest speed"
    ):
        jtfdi.calibrate(r, [log], alpha=0.01, false_alarms_per_hour=1e4)


def _rate2(robot: jtfdi.Robot, log: jtfdi.Log, rows: np.ndarray) -> np.ndarray:
    """||du/dt||^2 of u = J^-1 (tau_m - tau_J), by differences (0 at the first sample) [rad^2/s^6]."""
    u = (log.tau_m - log.tau_J) / robot.J
    out = np.zeros(len(log.t))
    out[1:] = np.sum((np.diff(u, axis=0) / np.diff(log.t)[:, None]) ** 2, axis=1)
    return out[rows]


def test_excluded_samples_are_not_learned_from(robot) -> None:
    """A fault inside the calibration data, excluded by its mask, does not inflate the levels."""
    r = robot("wrist3")
    noise = jtfdi.Noise(torque_bound=1e-4)
    clean = jtfdi.simulate(r, 30.0, 1e-3, noise=noise, seed=2)
    faulty = jtfdi.simulate(
        r, 30.0, 1e-3, noise=noise, seed=2, faults=[jtfdi.StepFault(1, 5e-3, 10.0, t1=12.0)]
    )
    mask = (faulty.t >= 10.0) & (faulty.t < 12.0)
    a = jtfdi.calibrate(r, [clean], false_alarms_per_hour=3600.0, link=False).rotor
    b = jtfdi.calibrate(r, [faulty], exclude=[mask], false_alarms_per_hour=3600.0, link=False).rotor
    c = jtfdi.calibrate(r, [faulty], false_alarms_per_hour=3600.0, link=False).rotor
    # The same mask as 0/1 numbers and as an interval (one normaliser): the same calibration.
    b_float = jtfdi.calibrate(
        r, [faulty], exclude=mask.astype(float), false_alarms_per_hour=3600.0, link=False
    )
    b_span = jtfdi.calibrate(
        r, [faulty], exclude=[[(10.0, 11.9995)]], false_alarms_per_hour=3600.0, link=False
    )
    assert a is not None and b is not None and c is not None
    for other in (b_float.rotor, b_span.rotor):
        assert other is not None
        np.testing.assert_array_equal(other.level, b.level)
    # The thresholds at the fastest fault-free speed (the scale model may put the fault anywhere).
    level = {name: cal.threshold(0.1**2, 0.0)[1] for name, cal in (("a", a), ("b", b), ("c", c))}
    assert level["b"] < 2 * level["a"]
    assert level["c"] > 10 * level["a"]


def test_cli_calibrate_then_diagnose(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    from jtfdi.cli import main

    r = jtfdi.load("wrist3")
    noise = jtfdi.Noise(torque_bound=1e-4)
    for s in range(2):
        jtfdi.simulate(r, 15.0, 1e-3, noise=noise, seed=s).save(tmp_path / f"free{s}.npz")
    jtfdi.simulate(r, 2.0, 1e-3, noise=noise, faults=[jtfdi.StepFault(2, 1e-4, 1.0)], seed=9).save(
        tmp_path / "f.npz"
    )
    out = tmp_path / "cal.json"
    args = ["calibrate", str(tmp_path / "free0.npz"), str(tmp_path / "free1.npz"), "--out", str(out)]
    assert main([*args, "--false-alarms-per-hour", "3600"]) == 0
    assert "wrote" in capsys.readouterr().out and out.is_file()
    assert main(["diagnose", str(tmp_path / "f.npz"), "--calibration", str(out)]) == 0
    text = capsys.readouterr().out
    assert "calibrated thresholds beside the cascade ones" in text and "fault on joint 2" in text
    with pytest.warns(jtfdi.ModelWarning, match="too little fault-free data"):
        assert main(["calibrate", str(tmp_path / "free0.npz"), "--out", str(out)]) == 0
    assert "rotor side: no false-alarm rate" in capsys.readouterr().out


# ------------------------------------------------------------------------------ real-data excerpts
DATA = Path(__file__).resolve().parents[1] / "data"
KINOVA = [DATA / "kinova" / "opti_traj_testing1.csv.gz", DATA / "kinova" / "RunTrajectory1.csv.gz"]


@cache
def gen3() -> jtfdi.Robot:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)  # the URDF's inertias (shipped as they are)
        return jtfdi.load("gen3")


def fresh(log: jtfdi.Log) -> np.ndarray:
    """(T,) rows not flagged stale by the reader, nor within 10 ms after one (1 kHz: 10 rows)."""
    stale = (np.asarray(log.extra["stale_sample"]) != 0).any(axis=1).astype(float)
    return np.convolve(stale, np.ones(11))[: stale.size] == 0


@cache
def kinova_calibration() -> jtfdi.Calibration:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", jtfdi.ModelWarning)
        cal = jtfdi.calibrate(gen3(), KINOVA, format="kinova")
    assert any("too little fault-free data" in str(w.message) for w in caught)
    return cal


def test_kinova_excerpts_as_they_are_give_a_rotor_part_that_says_what_it_cannot_state() -> None:
    """0.3 s each, one with joint 1's torque sensor missing: calibrated, not refused; every joint
    learned from the file that has its channel; the link part needs more than its start-up."""
    r = gen3()
    cal = kinova_calibration()
    assert cal.rotor is not None and cal.link is None and not cal.states_rate
    assert np.all(np.isfinite(cal.rotor.level)) and np.all(cal.rotor.level > 0)
    assert cal.needed_seconds > 100 and "no false-alarm rate" in cal.rotor.statement()
    notes = "\n".join(cal.notes)
    assert "RunTrajectory1.csv.gz: torque channels of joint_1 missing" in notes and "no link part" in notes
    # alpha from the measured velocity of the logs (the Gen3 moves far above the default 0.1 rad/s).
    logs = [jtfdi.load_log(p, format="kinova") for p in KINOVA]
    speed = max(float(np.max(np.linalg.norm(lg.qd[fresh(lg)], axis=1))) for lg in logs)
    assert speed > 0.5 and cal.peak_speed == pytest.approx(speed) and cal.alpha == pytest.approx(1.1 * speed)
    assert cal.rotor.alpha == cal.alpha
    # A step of 10 % of the rated torque (URDF effort) on joint 1's logged tau_m: isolated to it.
    opti = logs[0]
    t0 = float(opti.t[0]) + 0.15
    faulty = jtfdi.io.add_tau_m_step(opti, 0, 0.1 * float(r.limits.effort[0]), t0)
    d = jtfdi.diagnose(r, faulty, calibration=cal)
    assert d.isolated_joint == 0 and t0 <= d.events[0].t <= t0 + 0.05, d.events
    # The reader's stale samples are not tested by default (both sides); on request they are.
    flagged = np.asarray(opti.extra["stale_sample"]) != 0
    clean = jtfdi.diagnose(r, opti, calibration=cal)
    assert np.all(np.isinf(clean.threshold[flagged]))
    raw = jtfdi.diagnose(r, opti, calibration=cal, honour_flags=False)
    assert np.all(np.isfinite(raw.threshold[flagged]))


def test_alpha_is_checked_against_the_log(capsys: pytest.CaptureFixture[str]) -> None:
    """A log faster than the alpha in force warns, naming the speed (measured, stale rows out), and
    alpha is kept (batch = streaming); the CLI widens the default itself."""
    from jtfdi.cli import main

    r = gen3()
    opti = jtfdi.load_log(KINOVA[0], format="kinova")
    speed = float(np.max(np.linalg.norm(opti.qd[fresh(opti)], axis=1)))
    for options, what in (({"alpha": 0.2}, "the given"), ({}, "the default")):
        with pytest.warns(
            jtfdi.ModelWarning, match=rf"up to {speed:.3g} rad/s \(measured velocity\), faster than {what}"
        ):
            d = jtfdi.diagnose(r, opti, noise_bound=1.0, **options)
        assert d.constants.alpha == options.get("alpha", 0.1)
    slow = dataclasses.replace(kinova_calibration().rotor, alpha=0.2)
    with pytest.warns(jtfdi.ModelWarning, match=r"faster than the calibration's alpha = 0.2 rad/s"):
        jtfdi.diagnose(r, opti, calibration=slow)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        assert (
            main(["diagnose", str(KINOVA[0]), "--format", "kinova", "--robot", "gen3", "--noise-bound", "5"])
            == 0
        )
    assert (
        f"alpha = {1.1 * speed:.3g} rad/s (1.1 x the log's largest measured speed)" in capsys.readouterr().out
    )


def test_a_log_without_tau_m_gives_the_link_part_alone() -> None:
    """The Franka excerpt, its touches excluded by the label column (0/1 floats): a link part whose
    thresholds are the margin times the largest |r - b| outside the touches, as computed directly
    (constant thresholds, the default), or in units of the motion's scale (`link_scale=True`)."""
    from jtfdi.detection.calibration import LINK_GUARD, MARGIN, _widen
    from jtfdi.detection.link import LinkObserver, SlowBias, calibrate_residuals

    r = jtfdi.load("panda")
    log = jtfdi.load_log(DATA / "franka" / "c3_head.csv.gz", format="franka")
    cal = jtfdi.calibrate(r, [log], exclude=[log.extra["label"]])
    assert cal.rotor is None and cal.link is not None and not cal.states_rate
    assert (
        "rotor side: not calibrated" in cal.statement()
        and "link side: no false-alarm rate" in cal.statement()
    )
    assert (cal.link.K, cal.link.velocity, cal.link.initial) == (50.0, "difference", "auto")
    # The same rule by hand: the observer the Franka study picked, the labels widened by the guard.
    res = LinkObserver(r, 50.0, velocity="difference", initial="rest", bias=SlowBias()).residual(log)
    label = np.asarray(log.extra["label"]) > 0.5
    by_hand = calibrate_residuals(
        [res], [_widen(label, log.t, LINK_GUARD, LINK_GUARD)], margin=MARGIN, bias=SlowBias()
    )
    assert cal.link.scale is None  # constant thresholds by default
    np.testing.assert_allclose(cal.link.threshold, by_hand.threshold, rtol=1e-12)
    # diagnose runs the link side with it (no tau_m): its observer and thresholds.
    d = jtfdi.diagnose(r, log, calibration=cal)
    scaled = jtfdi.calibrate(r, [log], exclude=[log.extra["label"]], link_scale=True)
    assert scaled.link is not None and scaled.link.scale is not None
    ds = jtfdi.diagnose(r, log, calibration=scaled)
    assert ds.link is not None and ds.link.threshold is not None
    # The same rule along the motion: outside the touches, the largest |r - b| / threshold is 1 / margin.
    keep = ds.link.ready[:, None] & ~_widen(label, log.t, LINK_GUARD, LINK_GUARD)[:, None]
    ratio = np.where(keep, np.abs(ds.link.corrected) / np.asarray(ds.link.threshold), 0.0)
    np.testing.assert_allclose(ratio.max(axis=0), 1.0 / MARGIN, rtol=1e-9)
    assert d.sides == ("link",) and d.link_setup is not None and d.link_setup.thresholds == "calibrated"
    assert d.link_setup.velocity == "difference"
    with pytest.raises(jtfdi.CalibrationError, match=r"no rotor part"):
        jtfdi.Detector(r, calibration=cal)


def test_cli_calibrates_kinova_logs_as_they_are(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from jtfdi.cli import main

    out = tmp_path / "cal.json"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        args = ["calibrate", *map(str, KINOVA), "--format", "kinova", "--robot", "gen3", "--out", str(out)]
        assert main(args) == 0
        text = capsys.readouterr().out
        assert "rotor part" in text and "no false-alarm rate" in text and out.is_file()
        assert (
            main(
                [
                    "diagnose",
                    str(KINOVA[0]),
                    "--format",
                    "kinova",
                    "--robot",
                    "gen3",
                    "--calibration",
                    str(out),
                ]
            )
            == 0
        )
    assert "calibrated thresholds beside" in capsys.readouterr().out
