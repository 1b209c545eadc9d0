"""`Calibration.load` checks every field against what `calibrate` writes: a table of bad files, and a
hypothesis fuzz of mutated files (only `CalibrationError`, one line, naming the field; or a load that
round-trips)."""

from __future__ import annotations

import copy
import json
import math
import warnings
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import jtfdi


@cache
def learned() -> dict[str, Any]:
    """A calibration with both parts (3 s of a simulated 3-joint wrist; a friction model given, a
    Mahalanobis-free link part), as its JSON form."""
    robot = jtfdi.load("wrist3")
    log = jtfdi.simulate(robot, 3.0, 1e-3, noise=jtfdi.Noise(torque_bound=1e-4), seed=4)
    model = jtfdi.FrictionModel.zeros(3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        cal = jtfdi.calibrate(robot, [log], friction=model)
    assert cal.rotor is not None and cal.link is not None and cal.rotor.friction is not None
    return json.loads(json.dumps(cal.to_dict()))


@cache
def robot3() -> jtfdi.Robot:
    return jtfdi.load("wrist3")


def _load(tmp: Path, data: Any) -> jtfdi.Calibration:
    path = tmp / "cal.json"
    path.write_text(json.dumps(data))
    return jtfdi.Calibration.load(path)


def _set(data: dict, where: tuple, value: Any) -> dict:
    out = copy.deepcopy(data)
    node = out
    for key in where[:-1]:
        node = node[key]
    node[where[-1]] = value
    return out


@pytest.mark.parametrize(
    ("where", "value", "match"),
    [
        (("rotor", "scale"), "neg", r"field `rotor.scale` must be >= 0"),
        (("rotor", "level"), 0.0, r"field `rotor.level` must be > 0"),
        (("rotor", "level"), 1e9, r"field `rotor.level` must be at most 1e\+06"),
        (("rotor", "level"), "nan", r"field `rotor.level` must be finite"),
        (("rotor", "L"), "short", r"field `rotor.L` must have shape \(3,\)"),
        (("rotor", "k"), -1.0, r"field `rotor.k` must be > 0"),
        (("rotor", "torque_timing"), "sideways", r"field `rotor.torque_timing` must be one of after, before"),
        (("rotor", "states_rate"), 1, r"field `rotor.states_rate` must be true or false"),
        (("rotor", "margin"), 0.5, r"field `rotor.margin` must be >= 1"),
        (("rotor", "friction"), {"kind": "?"}, r"field `rotor.friction` is not a friction model"),
        (("link", "threshold"), [-1.0] * 3, r"field `link.threshold` must be >= 0"),
        (("link", "velocity"), "tacho", r"field `link.velocity` must be one of difference, measured"),
        (("link", "bias"), {"time_constant": -1}, r"field `link.bias` must have the keys"),
        (("J",), [0.0] * 3, r"field `J` must be > 0"),
        (("gear_ratio",), [0.0] * 3, r"field `gear_ratio` must be nonzero"),
        (("joint_names",), ["a", "a"], r"field `joint_names` must be distinct joint names"),
        (("dt",), True, r"field `dt` must be a finite number"),
        (("sample_period",), 1e-3, r"unknown field `sample_period`"),  # the old key beside the new one
        (("surprise",), 1, r"unknown field `surprise`"),
    ],
)
def test_bad_fields_are_refused_naming_the_field(
    tmp_path: Path, where: tuple, value: Any, match: str
) -> None:
    data = learned()
    node: Any = data
    for key in where[:-1]:
        node = node[key]
    old = node.get(where[-1]) if isinstance(node, dict) else None
    if value == "neg":
        value = (-np.abs(np.asarray(old)) - 1.0).tolist()
    elif value == "nan":
        value = [math.nan, *list(old[1:])]
    elif value == "short":
        value = list(old[:-1])
    elif isinstance(value, float) and isinstance(old, list):
        value = [value] * len(old)
    with pytest.raises(jtfdi.CalibrationError, match=match) as err:
        _load(tmp_path, _set(data, where, value))
    assert "\n" not in str(err.value)


def test_a_calibration_of_other_rotor_data_is_refused(tmp_path: Path) -> None:
    data = learned()
    robot = robot3()
    bad = _set(data, ("J",), (np.asarray(data["J"]) * 1.5).tolist())
    cal = _load(tmp_path, bad)  # a valid file...
    with pytest.raises(
        jtfdi.CalibrationError, match=rf"other rotor inertias J: joint {robot.joint_names[0]}"
    ):
        cal.check(robot)  # ...of another robot's rotors
    with pytest.raises(jtfdi.CalibrationError, match=r"other rotor inertias"):
        jtfdi.Detector(robot, calibration=cal)


#: JSON values a corrupted file may hold in place of a field.
JSON = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-3, 10)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=4),
    lambda inner: st.lists(inner, max_size=8) | st.dictionaries(st.text(max_size=4), inner, max_size=4),
    max_leaves=12,
)


def _paths(data: Any, prefix: tuple = ()) -> list[tuple]:
    out = []
    if isinstance(data, dict):
        for key, value in data.items():
            out.append((*prefix, key))
            out.extend(_paths(value, (*prefix, key)))
    elif isinstance(data, list) and data and not isinstance(data[0], (dict, list)):
        out.extend((*prefix, i) for i in range(min(len(data), 3)))
    return out


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data())
def test_fuzzed_files_load_or_fail_with_a_calibration_error(tmp_path: Path, data: st.DataObject) -> None:
    good = learned()
    paths = [p for p in _paths(good) if p[0] not in ("format", "format_version")]
    where = data.draw(st.sampled_from(paths))
    value = data.draw(JSON | st.floats(-1e3, 1e3))
    bad = _set(good, where, value)
    path = tmp_path / "fuzz.json"
    path.write_text(json.dumps(bad))
    try:
        cal = jtfdi.Calibration.load(path)
    except jtfdi.CalibrationError as err:
        assert "\n" not in str(err) and str(err).startswith(str(path))
        return
    # What loads is what `calibrate` could write: finite numbers where they must be, and it round-trips.
    assert cal.dt > 0 and cal.alpha > 0 and np.all(cal.J > 0)
    if cal.rotor is not None:
        assert np.all(cal.rotor.scale >= 0) and np.all(cal.rotor.scale[:, 0] > 0)
        assert np.all(cal.rotor.level > 0) and np.any(np.isfinite(cal.rotor.level))
        assert cal.rotor.k > 0 and np.all(cal.rotor.L > 0)
    if cal.link is not None:
        assert np.all(cal.link.threshold >= 0) and cal.link.K > 0
    again = tmp_path / "again.json"
    cal.save(again)
    assert jtfdi.Calibration.load(again).to_dict() == cal.to_dict()


def test_link_scale_round_trips_and_old_files_still_read(tmp_path: Path) -> None:
    """The link part's motion scale and levels are written and read back exactly; a file of before
    (the period under its old key `sample_period`, a link part without a scale) reads as it did."""
    robot = robot3()
    log = jtfdi.simulate(robot, 3.0, 1e-3, noise=jtfdi.Noise(torque_bound=1e-4), seed=4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        made = jtfdi.calibrate(robot, [log], friction=jtfdi.FrictionModel.zeros(3), link_scale=True)
    data = json.loads(json.dumps(made.to_dict()))
    assert data["link"]["scale"] is not None and "dt" in data and "sample_period" not in data
    cal = _load(tmp_path, data)
    assert cal.link is not None and cal.link.scale is not None and cal.link.level is not None
    np.testing.assert_array_equal(cal.link.scale, np.asarray(data["link"]["scale"]))
    np.testing.assert_array_equal(cal.link.level, np.asarray(data["link"]["level"]))
    assert cal.to_dict() == data
    old = copy.deepcopy(data)
    old["sample_period"] = old.pop("dt")
    for key in ("scale", "level", "freeze_level", "dt"):
        del old["link"][key]
    back = _load(tmp_path, old)
    assert back.dt == cal.dt and back.link is not None and back.link.scale is None
    np.testing.assert_array_equal(back.link.threshold, cal.link.threshold)
    with pytest.raises(jtfdi.CalibrationError, match=r"`link.scale`, `link.level` and `link.freeze_level`"):
        _load(tmp_path, _set(data, ("link", "level"), None))


def test_diagnose_warns_where_a_log_moves_faster_than_the_link_calibration(tmp_path: Path) -> None:
    """The link part records the speeds it learned from (and the file keeps them); a log that
    moves a joint faster gets a warning naming it, a log like the calibration's does not."""
    robot = robot3()
    sim = jtfdi.simulate(robot, 3.0, 1e-3, noise=jtfdi.Noise(torque_bound=1e-4), seed=4)
    # Link side only (no tau_m); the same samples stretched 4x in time: every velocity a quarter.
    fast, slow = (
        jtfdi.Log(
            t=stretch * sim.t, q=sim.q, tau_m=None, tau_J=sim.tau_J, robot=sim.robot,
            joint_names=sim.joint_names,
            dt=stretch * 1e-3,
        )
        for stretch in (1.0, 4.0)
    )  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        cal = jtfdi.calibrate(robot, [slow], link=True)
    assert cal.link is not None and cal.link.speed is not None
    v = np.abs(np.diff(slow.q, axis=0) / np.diff(slow.t)[:, None]).max(axis=0)
    assert np.all(cal.link.speed <= v + 1e-9) and np.all(cal.link.speed > 0.5 * v)  # the learned samples'
    back = _load(tmp_path, json.loads(json.dumps(cal.to_dict())))
    assert back.link is not None and back.link.speed is not None
    np.testing.assert_array_equal(back.link.speed, cal.link.speed)

    def speed_warnings(log: jtfdi.Log) -> list[str]:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            jtfdi.diagnose(robot, log, calibration=back)
        return [str(w.message) for w in caught if "faster than the link calibration" in str(w.message)]

    assert speed_warnings(slow) == []
    (message,) = speed_warnings(fast)
    assert all(name in message for name in robot.joint_names)
