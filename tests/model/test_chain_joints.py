"""Joints a chain cannot hold (floating, planar, `<mimic>`), `lock` values, and URDFs with nothing in them.

Each error names the way out that works: the `base` after a floating base, the `tip`
before a planar or mimic joint, `lock` only for a joint of one coordinate.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

import jtfdi

LIMIT = '<limit lower="-2" upper="2" effort="50" velocity="2"/>'
INERTIAL = (
    '<inertial><origin xyz="0 0 0.1"/><mass value="1"/>'
    '<inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>'
)


def urdf(joints: list[tuple[str, str, str, str]], extra: dict[str, str] | None = None) -> str:
    """URDF text of `joints` as (name, type, parent, child); `extra[name]` goes inside that joint."""
    links = dict.fromkeys(link for j in joints for link in j[2:])
    body = "".join(f'<link name="{name}">{INERTIAL}</link>' for name in links)
    for name, kind, parent, child in joints:
        body += (
            f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="0 0 0.2"/><axis xyz="0 1 0"/>{LIMIT}{(extra or {}).get(name, "")}</joint>'
        )
    return f'<?xml version="1.0"?>\n<robot name="arm">{body}</robot>\n'


def write(tmp_path: Path, text: str, name: str = "arm.urdf") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def build(path: Path, **kwargs) -> jtfdi.Robot:
    return jtfdi.from_urdf(path, rotor_inertia=1e-4, gear_ratio=100, **kwargs)


FLOATING = urdf(
    [("float", "floating", "world", "base"), ("j1", "revolute", "base", "l1"), ("j2", "revolute", "l1", "l2")]
)
PLANAR = urdf(
    [("j1", "revolute", "base", "l1"), ("slide", "planar", "l1", "l2"), ("j3", "revolute", "l2", "l3")]
)
PRISMATIC = urdf(
    [("j1", "revolute", "base", "l1"), ("j2", "prismatic", "l1", "l2"), ("j3", "revolute", "l2", "l3")]
)
MIMIC = urdf(
    [("j1", "revolute", "base", "l1"), ("j2", "revolute", "l1", "l2"), ("j3", "revolute", "l2", "l3")],
    {"j3": '<mimic joint="j2" multiplier="1" offset="0"/>'},
)


def test_a_floating_base_names_the_base_after_it(tmp_path: Path) -> None:
    path = write(tmp_path, FLOATING)
    floating = r"'float' on the chain is floating.*`base='base'`"
    with pytest.raises(jtfdi.RobotModelError, match=floating) as err:
        build(path)
    assert "lock=" not in str(err.value)  # a floating joint takes no scalar: `lock` not suggested
    # Locking it, at a scalar (said "7 coordinates") or a pose (was a TypeError), names the same way out.
    for value in (0.0, [0, 0, 0, 0, 0, 0, 1]):
        with pytest.raises(jtfdi.RobotModelError, match=r"'float', which is floating.*`base='base'`"):
            build(path, lock={"float": value})
    # ... and that way out works.
    assert build(path, base="base").joint_names == ("j1", "j2")


def test_a_planar_joint_mid_chain_names_base_and_tip(tmp_path: Path) -> None:
    path = write(tmp_path, PLANAR)
    with pytest.raises(jtfdi.RobotModelError, match=r"planar.*`base='l2'`.*`tip='l1'`"):
        build(path)
    with pytest.raises(jtfdi.RobotModelError, match=r"'slide', which is planar.*`base='l2'`"):
        build(path, lock={"slide": 0.0})
    assert build(path, base="l2").joint_names == ("j3",)
    assert build(path, tip="l1").joint_names == ("j1",)


@pytest.mark.parametrize(
    ("value", "match"),
    [
        (float("nan"), r"`lock\['j2'\]` must be finite"),
        (float("inf"), r"`lock\['j2'\]` must be finite"),
        ([1.0], r"`lock\['j2'\]` must be a number.*list"),
        ("0.5", r"`lock\['j2'\]` must be a number.*str"),
        (True, r"`lock\['j2'\]` must be a number.*bool"),
    ],
)
def test_lock_values_must_be_finite_numbers(tmp_path: Path, value, match: str) -> None:
    # NaN was accepted here and made `simulate` fail in Pinocchio ("inertia should be symmetric").
    with pytest.raises(jtfdi.InputError, match=match):
        build(write(tmp_path, PRISMATIC), lock={"j2": value})


def test_a_lock_outside_the_limits_warns(tmp_path: Path) -> None:
    path = write(tmp_path, PRISMATIC)
    with pytest.warns(jtfdi.ModelWarning, match=r"joint 'j2' at 5 m, outside its limits \[-2, 2\] m"):
        r = build(path, lock={"j2": 5.0})
    assert r.locked == {"j2": 5.0}  # kept as asked: a warning, not a refusal
    with pytest.warns(jtfdi.ModelWarning, match=r"joint 'j3' at -2.5 rad, outside its limits \[-2, 2\] rad"):
        build(path, lock={"j2": 0.0, "j3": -2.5})
    with warnings.catch_warnings():
        warnings.simplefilter("error", jtfdi.ModelWarning)
        assert build(path, lock={"j2": 2.0}).locked == {"j2": 2.0}  # on the limit: no warning


def test_a_mimic_joint_on_the_chain_is_refused(tmp_path: Path) -> None:
    path = write(tmp_path, MIMIC)
    # It was taken as an independent joint with a rotor of its own, silently.
    mimics = r"'j3' on the chain mimics joint 'j2'.*`lock=\{'j3': value\}`.*`tip='l2'`"
    with pytest.raises(jtfdi.RobotModelError, match=mimics):
        build(path)
    locked = build(path, lock={"j3": 0.3})
    off_chain = build(path, tip="l2")  # a mimic joint beyond the tip (a gripper's finger) is fine
    assert locked.joint_names == off_chain.joint_names == ("j1", "j2")
    q = np.array([0.4, -0.7])
    plain = build(write(tmp_path, MIMIC.replace("<mimic", "<nomimic"), "b.urdf"), tip="l2")
    np.testing.assert_allclose(off_chain.T(q), plain.T(q))  # the same chain as without the <mimic>


def test_shipped_mimic_fingers_beyond_the_tip_still_load(robot) -> None:
    panda = robot("panda")  # panda_finger_joint2 mimics panda_finger_joint1, both off the chain
    assert panda.n == 7 and "panda_finger_joint2" in panda.locked


def test_an_empty_urdf_says_it_has_no_links(tmp_path: Path) -> None:
    # example-robot-data's ur3.urdf is such a file; it said "found 0: " (and nothing after).
    path = write(tmp_path, '<?xml version="1.0"?>\n<robot name="ur3"/>\n')
    with pytest.raises(jtfdi.RobotModelError, match=r"^no links in .*arm.urdf"):
        build(path)


def test_a_folder_is_not_a_urdf_file(tmp_path: Path) -> None:
    with pytest.raises(jtfdi.exceptions.RobotFileError, match="is a folder, not a URDF file"):
        build(tmp_path)
