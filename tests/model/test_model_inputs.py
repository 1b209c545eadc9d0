"""Rotor-data sources and the table of bad inputs of `from_urdf` and `Robot`."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import jtfdi
from jtfdi.model.urdf import read_srdf_rotor_params, read_urdf

ERD = jtfdi.model.example_robot_data_dir()
PANDA = ERD / "panda_description/urdf/panda.urdf"
TALOS = ERD / "talos_data/robots/talos_left_arm.urdf"
TALOS_SRDF = ERD / "talos_data/srdf/talos.srdf"
Z1 = ERD / "z1_description/urdf/z1.urdf"
WRIST = jtfdi.model.rotors.robots_dir() / "wrist3.urdf"

TWO_LINK = """<?xml version="1.0"?>
<robot name="{name}">
  <link name="a"/><link name="b"/><link name="c"/>
  <joint name="j1" type="revolute"><parent link="a"/><child link="b"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="j2" type="{type2}"><parent link="b"/><child link="c"/>
    <axis xyz="1 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
</robot>
"""


def write(tmp_path: Path, text: str, name: str = "arm.urdf") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_srdf_rotor_params_match_pinocchio() -> None:
    """Our SRDF reader against Pinocchio's own loadRotorParameters."""
    params = read_srdf_rotor_params(TALOS_SRDF)
    model = pin.buildModelFromUrdf(str(TALOS))
    pin.loadRotorParameters(model, str(TALOS_SRDF), False)
    for jid in range(1, model.njoints):
        name = model.names[jid]
        if name in params:
            iv = model.joints[jid].idx_v
            assert params[name] == (model.rotorInertia[iv], model.rotorGearRatio[iv])


def test_talos_rotor_data_from_srdf(robot) -> None:
    talos = robot("talos_left_arm")
    assert set(talos.rotor.inertia_source) == {"srdf:talos.srdf"}
    np.testing.assert_allclose(talos.J, 100.0**2 * 1e-5)


def test_talos_differential_transmission(tmp_path: Path) -> None:
    # An unknown robot (renamed copy) whose wrist has only a differential transmission.
    text = TALOS.read_text().replace('<robot name="talos"', '<robot name="talos_copy"', 1)
    copy = write(tmp_path, text, "talos_copy.urdf")
    with pytest.raises(jtfdi.exceptions.RotorDataError, match="DifferentialTransmission 'wrist_left_trans'"):
        jtfdi.from_urdf(copy, tip="arm_left_7_link", rotor_inertia=1e-5)
    # With the SRDF the one-rotor-per-joint model is used, and the user is told.
    with pytest.warns(jtfdi.ModelWarning, match="coupled transmission 'wrist_left_trans'"):
        jtfdi.from_urdf(TALOS, tip="arm_left_7_link", srdf=TALOS_SRDF)


def test_transmission_reductions_read_from_xml(robot) -> None:
    tree = read_urdf(robot("kinova").urdf_path)
    simple = {t.joints[0]: t.reductions[0] for t in tree.transmissions if t.is_simple}
    assert simple["j2s6s200_joint_1"] == 160.0
    z1 = read_urdf(Z1)
    assert {t.joints[0]: t.reductions for t in z1.transmissions}["joint1"] == (1.0,)
    # from_urdf on kinova without arguments: N from the transmissions, Jr from rotors.toml.
    kinova = jtfdi.from_urdf(robot("kinova").urdf_path, tip="j2s6s200_end_effector")
    assert kinova.rotor.ratio_source[0] == "urdf-transmission:kinova.urdf"
    assert kinova.rotor.inertia_source[0] == "robots/rotors.toml[kinova]"
    np.testing.assert_array_equal(kinova.gear_ratio, [160.0] * 6)


def test_placeholder_transmission_warns() -> None:
    with pytest.warns(jtfdi.ModelWarning, match=r"jtfdi.load\('z1'\)"):
        z1 = jtfdi.from_urdf(Z1, tip="link06")
    np.testing.assert_array_equal(z1.gear_ratio, np.ones(6))


def test_sources_first_found_wins(tmp_path: Path) -> None:
    # Argument mapping for one joint, the SRDF for the rest.
    srdf = write(
        tmp_path,
        """<robot name="wrist3"><rotor_params>
      <joint name="joint1" mass="2e-5" gear_ratio="50"/>
      <joint name="joint2" mass="3e-5" gear_ratio="-80"/>
      <joint name="joint3" mass="4e-5" gear_ratio="100"/>
    </rotor_params></robot>""",
        "w.srdf",
    )
    w = jtfdi.from_urdf(WRIST, rotor_inertia={"joint2": 7e-5}, srdf=srdf)
    np.testing.assert_array_equal(w.rotor_inertia, [2e-5, 7e-5, 4e-5])
    np.testing.assert_array_equal(w.gear_ratio, [50, -80, 100])
    assert w.rotor.inertia_source == ("srdf:w.srdf", "argument", "srdf:w.srdf")
    # Nothing given: the transmissions (N = 1) and the shipped file (Jr = 1e-3).
    plain = jtfdi.from_urdf(WRIST)
    assert plain.rotor.ratio_source == ("urdf-transmission:wrist3.urdf",) * 3
    assert plain.rotor.inertia_source == ("robots/rotors.toml[wrist3]",) * 3


def test_rotor_data_forms(tmp_path: Path) -> None:
    path = write(tmp_path, TWO_LINK.format(name="x", type2="revolute"))
    a = jtfdi.from_urdf(path, rotor_inertia=1e-4, gear_ratio=[10, -20])
    b = jtfdi.from_urdf(path, rotor_inertia=[1e-4, 1e-4], gear_ratio={"j1": 10, "j2": -20})
    np.testing.assert_array_equal(a.J, b.J)
    np.testing.assert_array_equal(a.J, [1e-2, 4e-2])


BAD_MODEL = [
    (
        "missing file",
        lambda p: jtfdi.from_urdf(p / "nope.urdf", rotor_inertia=1, gear_ratio=1),
        jtfdi.exceptions.RobotFileError,
        "URDF file not found",
    ),
    (
        "malformed XML",
        lambda p: jtfdi.from_urdf(write(p, "<robot><link name='a'></robot>"), rotor_inertia=1, gear_ratio=1),
        jtfdi.RobotModelError,
        "malformed URDF XML",
    ),
    (
        "not a robot",
        lambda p: jtfdi.from_urdf(write(p, "<foo/>")),
        jtfdi.RobotModelError,
        "root element is <foo>",
    ),
    (
        "tree without tip",
        lambda p: jtfdi.from_urdf(PANDA, rotor_inertia=1e-5, gear_ratio=100),
        jtfdi.RobotModelError,
        "leaf links .*panda_leftfinger.*panda_rightfinger",
    ),
    (
        "unknown tip",
        lambda p: jtfdi.from_urdf(PANDA, tip="panda_link99"),
        jtfdi.RobotModelError,
        "tip link 'panda_link99' not in panda.urdf; links are panda_link0",
    ),
    (
        "unknown base",
        lambda p: jtfdi.from_urdf(PANDA, base="nowhere", tip="panda_hand"),
        jtfdi.RobotModelError,
        "base link 'nowhere'",
    ),
    (
        "prismatic on chain",
        lambda p: jtfdi.from_urdf(PANDA, tip="panda_leftfinger", rotor_inertia=1e-5, gear_ratio=100),
        jtfdi.RobotModelError,
        "joint 'panda_finger_joint1' on the chain is prismatic",
    ),
    (
        "prismatic in own URDF",
        lambda p: jtfdi.from_urdf(
            write(p, TWO_LINK.format(name="x", type2="prismatic")), rotor_inertia=1, gear_ratio=1
        ),
        jtfdi.RobotModelError,
        "joint 'j2' on the chain is prismatic",
    ),
    (
        "rotor data wrong length",
        lambda p: jtfdi.from_urdf(WRIST, rotor_inertia=[1e-3, 1e-3]),
        jtfdi.exceptions.RotorDataError,
        r"sequence of length 3 or a mapping, got shape \(2,\)",
    ),
    (
        "unknown joint in mapping",
        lambda p: jtfdi.from_urdf(WRIST, gear_ratio={"joint9": 2.0}),
        jtfdi.exceptions.RotorDataError,
        "'joint9' not in the chain; joints are joint1, joint2, joint3",
    ),
    (
        "non-positive inertia",
        lambda p: jtfdi.from_urdf(WRIST, rotor_inertia=[1e-3, 0.0, 1e-3]),
        jtfdi.exceptions.RotorDataError,
        "rotor inertia of joint 'joint2' must be finite and > 0",
    ),
    (
        "negative inertia",
        lambda p: jtfdi.from_urdf(WRIST, rotor_inertia=-1e-3),
        jtfdi.exceptions.RotorDataError,
        "rotor inertia of joint 'joint1'",
    ),
    (
        "NaN inertia",
        lambda p: jtfdi.from_urdf(WRIST, rotor_inertia=float("nan")),
        jtfdi.exceptions.RotorDataError,
        "must be finite",
    ),
    (
        "zero gear ratio",
        lambda p: jtfdi.from_urdf(WRIST, gear_ratio={"joint3": 0}),
        jtfdi.exceptions.RotorDataError,
        "gear ratio of joint 'joint3' must be finite and non-zero",
    ),
    (
        "no rotor inertia anywhere",
        lambda p: jtfdi.from_urdf(
            write(p, TWO_LINK.format(name="unknown_bot", type2="revolute")), gear_ratio=1
        ),
        jtfdi.exceptions.RotorDataError,
        "no rotor inertia for joint 'j1': pass `rotor_inertia=`",
    ),
    (
        "no gear ratio anywhere",
        lambda p: jtfdi.from_urdf(
            write(p, TWO_LINK.format(name="unknown_bot", type2="revolute")), rotor_inertia=1e-4
        ),
        jtfdi.exceptions.RotorDataError,
        "no gear ratio for joint 'j1'",
    ),
    (
        "unknown joint in lock",
        lambda p: jtfdi.from_urdf(PANDA, tip="panda_hand", lock={"x": 1}),
        jtfdi.RobotModelError,
        "`lock` names joint",
    ),
    (
        "missing SRDF",
        lambda p: jtfdi.from_urdf(WRIST, srdf=p / "none.srdf"),
        jtfdi.exceptions.RobotFileError,
        "SRDF file not found",
    ),
    (
        "unknown robot name",
        lambda p: jtfdi.load("r2d2"),
        jtfdi.RobotModelError,
        "unknown robot 'r2d2'; known robots are .*panda.*wrist3",
    ),
]


@pytest.mark.parametrize("case", BAD_MODEL, ids=[c[0] for c in BAD_MODEL])
def test_bad_model_inputs(tmp_path: Path, case) -> None:
    _, call, error, match = case
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        with pytest.raises(error, match=match):
            call(tmp_path)


BAD_Q = [
    ("q wrong shape", lambda r: r.T(np.zeros(4)), r"`q` must have shape \(3,\), got \(4,\)"),
    ("q 2-D", lambda r: r.T(np.zeros((3, 1))), r"`q` must have shape \(3,\), got \(3, 1\)"),
    ("NaN in q", lambda r: r.T(np.array([0.0, np.nan, 0.0])), "`q` must be finite"),
    ("inf in q", lambda r: r.axes(np.array([0.0, np.inf, 0.0])), "`q` must be finite"),
    ("huge q overflow path", lambda r: r.T(np.array([1e200, np.nan, 0.0])), "`q` must be finite"),
    ("v wrong shape", lambda r: r.Tdot(np.zeros(3), np.zeros(2)), r"`v` must have shape \(3,\)"),
    ("NaN in v", lambda r: r.Tdot(np.zeros(3), np.array([np.nan, 0, 0])), "`v` must be finite"),
    ("list q wrong length", lambda r: r.T([0.0, 0.0]), r"got \(2,\)"),
]


# inf . 0 in the fast finiteness check warns "invalid value" before the InputError.
@pytest.mark.filterwarnings("ignore:invalid value encountered in matmul:RuntimeWarning")
@pytest.mark.parametrize("case", BAD_Q, ids=[c[0] for c in BAD_Q])
def test_bad_configuration_inputs(wrist: jtfdi.Robot, case) -> None:
    _, call, match = case
    with pytest.raises(jtfdi.InputError, match=match):
        call(wrist)


def test_errors_are_builtin_subclasses() -> None:
    assert issubclass(jtfdi.RobotModelError, ValueError)
    assert issubclass(jtfdi.exceptions.RobotFileError, FileNotFoundError)
    assert issubclass(jtfdi.InputError, ValueError)
    for cls in (jtfdi.RobotModelError, jtfdi.exceptions.RotorDataError, jtfdi.InputError):
        assert issubclass(cls, jtfdi.JtfdiError)


def test_empty_revolute_range_is_unlimited_with_a_warning() -> None:
    path = ERD / "double_pendulum_description/urdf/double_pendulum.urdf"
    with pytest.warns(jtfdi.ModelWarning, match="joint1, joint2 have an empty range"):
        r = jtfdi.from_urdf(path, rotor_inertia=1e-4, gear_ratio=50)
    assert np.all(np.isinf(r.limits.lower)) and np.all(np.isinf(r.limits.upper))
    lo, hi = r.sample_range()
    np.testing.assert_allclose(hi - lo, 2 * np.pi)
