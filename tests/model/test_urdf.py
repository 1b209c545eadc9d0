"""The URDF reader: trees that are not trees (loops, two parents, duplicated names) end in one clear error."""

from __future__ import annotations

from pathlib import Path

import pytest

import jtfdi
from jtfdi.model.urdf import UrdfJoint, UrdfTree, read_urdf

LIMIT = '<limit lower="-1" upper="1" effort="1" velocity="1"/>'


def urdf(links: list[str], joints: list[tuple[str, str, str, str]], extra: str = "") -> str:
    """URDF text: `links` by name, `joints` as (name, type, parent, child), revolute about z."""
    body = "".join(f'<link name="{name}"/>' for name in links)
    for name, kind, parent, child in joints:
        body += (
            f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<axis xyz="0 0 1"/>{LIMIT}</joint>'
        )
    return f'<robot name="bad">{body}{extra}</robot>'


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.urdf"
    path.write_text(text)
    return path


#: (id, URDF text, `from_urdf` keyword arguments, error message).
TREES = [
    (
        "two parents, tip its last link",  # walked up forever by path_joints (issue 14)
        urdf(
            ["base", "l1", "l2"],
            [
                ("j1", "revolute", "base", "l1"),
                ("j2", "revolute", "l1", "l2"),
                ("j3", "revolute", "l2", "l1"),
            ],
        ),
        {"tip": "l2"},
        "link 'l1' in bad.urdf is the child of two joints, 'j1' and 'j3'",
    ),
    (
        "two parents and a fixed leaf",  # _descends looped forever
        urdf(
            ["base", "l1", "l2", "l3"],
            [
                ("j1", "revolute", "base", "l1"),
                ("j2", "revolute", "l1", "l2"),
                ("j3", "revolute", "l2", "l1"),
                ("j4", "fixed", "l2", "l3"),
            ],
        ),
        {},
        "child of two joints, 'j1' and 'j3'",
    ),
    (
        "a loop beside the root",  # said "no movable joint below link 'base'"
        urdf(["base", "a", "b"], [("ja", "revolute", "a", "b"), ("jb", "revolute", "b", "a")]),
        {},
        r"the joints of bad.urdf form a loop through link '.': j[ab] -> j[ab]",
    ),
    (
        "a joint on itself",
        urdf(["base", "a"], [("j1", "revolute", "base", "a"), ("j2", "revolute", "a", "a")]),
        {},
        "joint 'j2' in bad.urdf joins link 'a' to itself",
    ),
    (
        "duplicated link name",  # looped forever in _descends
        urdf(["base", "l1", "l1"], [("j1", "revolute", "base", "l1"), ("j2", "revolute", "l1", "l1")]),
        {},
        "link name 'l1' is used twice in bad.urdf",
    ),
    (
        "duplicated joint name",  # said "exactly one root link"
        urdf(["base", "l1", "l2"], [("j1", "revolute", "base", "l1"), ("j1", "revolute", "l1", "l2")]),
        {},
        "joint name 'j1' is used twice in bad.urdf",
    ),
    (
        "unknown child link",
        urdf(["base", "l1"], [("j1", "revolute", "base", "l1"), ("j2", "revolute", "l1", "ghost")]),
        {},
        "joint 'j2' in bad.urdf names child link 'ghost', which is not a <link> of the file; "
        "links are base, l1",
    ),
    (
        "unknown parent link",
        urdf(["base", "l1"], [("j1", "revolute", "nowhere", "l1")]),
        {},
        "joint 'j1' in bad.urdf names parent link 'nowhere'",
    ),
    (
        "two roots",
        urdf(["base", "l1", "other"], [("j1", "revolute", "base", "l1")]),
        {},
        "must have exactly one root link .* found 2: base, other",
    ),
    (
        "link without a name",
        '<robot name="bad"><link name="base"/><link/></robot>',
        {},
        "a <link> element without a name",
    ),
    (
        "joint without a child",
        '<robot name="bad"><link name="base"/><joint name="j1" type="revolute"><parent link="base"/>'
        "</joint></robot>",
        {},
        r"joint 'j1' in bad.urdf has no <child link=",
    ),
    (
        "axis not numbers",
        urdf(["base", "l1"], [("j1", "revolute", "base", "l1")]).replace('xyz="0 0 1"', 'xyz="0 0 one"'),
        {},
        r"joint 'j1' in bad.urdf: <axis xyz=\"0 0 one\"> must be 3 number\(s\)",
    ),
    (
        "axis NaN",
        urdf(["base", "l1"], [("j1", "revolute", "base", "l1")]).replace('xyz="0 0 1"', 'xyz="0 nan 1"'),
        {},
        r"joint 'j1' in bad.urdf: <axis xyz=\"0 nan 1\"> must be finite",
    ),
    (
        "origin with two numbers",
        urdf(["base", "l1"], [("j1", "revolute", "base", "l1")]).replace("<axis", '<origin xyz="0 1"/><axis'),
        {},
        r"<origin xyz=\"0 1\"> must be 3 number\(s\)",
    ),
    (
        "limit NaN",
        urdf(["base", "l1"], [("j1", "revolute", "base", "l1")]).replace('upper="1"', 'upper="nan"'),
        {},
        r"joint 'j1' in bad.urdf: <limit upper=\"nan\"> must be finite",
    ),
    (
        "inertia not a number",
        urdf(["base", "l1"], [("j1", "revolute", "base", "l1")]).replace(
            '<link name="l1"/>',
            '<link name="l1"><inertial><mass value="1"/><inertia ixx="x" iyy="1" izz="1"/></inertial></link>',
        ),
        {},
        r"link 'l1' in bad.urdf: <inertia ixx=\"x\"> must be 1 number",
    ),
]


@pytest.mark.parametrize(("text", "kwargs", "match"), [c[1:] for c in TREES], ids=[c[0] for c in TREES])
def test_bad_trees_give_one_clear_error(tmp_path: Path, within, text: str, kwargs: dict, match: str) -> None:
    path = write(tmp_path, text)
    with within(10.0), pytest.raises(jtfdi.RobotModelError, match=match):
        jtfdi.from_urdf(path, rotor_inertia=1e-4, gear_ratio=10, **kwargs)
    with within(10.0), pytest.raises(jtfdi.RobotModelError, match=match):
        read_urdf(path)


def loop_tree() -> UrdfTree:
    """A tree built by hand (not by `read_urdf`) whose links l1 and l2 are each other's parents."""
    joints = {
        "j1": UrdfJoint("j1", "revolute", "base", "l1"),
        "j2": UrdfJoint("j2", "revolute", "l1", "l2"),
        "j3": UrdfJoint("j3", "revolute", "l2", "l1"),
        "j4": UrdfJoint("j4", "fixed", "l2", "l3"),
    }
    return UrdfTree(
        path=Path("hand.urdf"), name="hand", links=("base", "l1", "l2", "l3"), joints=joints, root="base"
    )


def test_walks_of_a_hand_built_loop_terminate(within) -> None:
    tree = loop_tree()
    with within(10.0), pytest.raises(jtfdi.RobotModelError, match=r"form a loop through link 'l."):
        tree.path_joints("base", "l2")
    with within(10.0), pytest.raises(jtfdi.RobotModelError, match="form a loop"):
        tree.default_tip("base")
    with within(10.0), pytest.raises(jtfdi.RobotModelError, match="form a loop"):
        tree.movable_path("base", "l3")


def test_a_good_tree_reads_its_axes_and_inertials(robot) -> None:
    tree = read_urdf(robot("ur5").urdf_path)
    assert tree.root == "world" or tree.root in tree.links
    assert tree.joints["shoulder_pan_joint"].axis == (0.0, 0.0, 1.0)
    assert tree.inertials["shoulder_link"].mass == pytest.approx(3.7)
    assert [j.name for j in tree.path_joints(tree.root, "wrist_3_link")][-1] == "wrist_3_joint"


def test_unreadable_file_is_a_robot_file_error(tmp_path: Path) -> None:
    path = write(tmp_path, urdf(["base", "l1"], [("j1", "revolute", "base", "l1")]))
    path.chmod(0)
    try:
        if path.open("rb"):  # root reads anything: nothing to test then
            pytest.skip("running as root: a mode-0 file is still readable")
    except PermissionError:
        pass
    try:
        with pytest.raises(jtfdi.exceptions.RobotFileError, match="cannot read URDF file"):
            read_urdf(path)
    finally:
        path.chmod(0o644)
