"""Physical plausibility of a URDF: zero axes, masses and inertias no body has are refused or reported."""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest

import jtfdi
from jtfdi.model.plausibility import MAX_LINK_MASS

BOX = '<mass value="{mass}"/><inertia ixx="{ixx}" ixy="0" ixz="0" iyy="{iyy}" iyz="0" izz="{izz}"/>'


def arm(tmp_path: Path, *, axis2: str = "1 0 0", link2: dict | None = None, base: dict | None = None) -> Path:
    """A two-joint arm; `link2`, `base`: mass and principal moments of those links' inertials."""
    good = {"mass": 1.0, "ixx": 0.01, "iyy": 0.01, "izz": 0.01}
    inertial = {"l1": good, "l2": {**good, **(link2 or {})}, "base": base}
    body = ""
    for name in ("base", "l1", "l2", "tool"):
        spec = inertial.get(name)
        body += (
            f'<link name="{name}"><inertial>{BOX.format(**spec)}</inertial></link>'
            if spec
            else f'<link name="{name}"/>'
        )
    limit = '<limit lower="-1" upper="1" effort="1" velocity="1"/>'
    body += (
        f'<joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>'
        f"{limit}</joint>"
    )
    body += (
        f'<joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.3"/>'
        f'<axis xyz="{axis2}"/>{limit}</joint>'
    )
    body += (
        '<joint name="fix" type="fixed"><parent link="l2"/><child link="tool"/><axis xyz="0 0 0"/></joint>'
    )
    path = tmp_path / "arm.urdf"
    path.write_text(f'<robot name="plausible">{body}</robot>')
    return path


def build(path: Path) -> jtfdi.Robot:
    return jtfdi.from_urdf(path, rotor_inertia=1e-4, gear_ratio=50)


def test_a_plausible_arm_loads_without_warning(tmp_path: Path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        robot = build(arm(tmp_path))  # the fixed joint's axis 0 0 0 is ignored, as URDF says
    assert robot.joint_names == ("j1", "j2")


REFUSED = [
    (
        "zero axis on the chain",
        {"axis2": "0 0 0"},
        r"joint 'j2' on the chain has axis <axis xyz=\"0.0 0.0 0.0\">",
    ),
    ("negative mass", {"link2": {"mass": -1.0}}, r"link 'l2' in arm.urdf has mass -1.0 kg; a mass must be"),
    (
        "huge mass",
        {"link2": {"mass": 1e30}},
        r"link 'l2' in arm.urdf has mass 1e\+30 kg, above the plausibility",
    ),
    (
        "negative inertia",
        {"link2": {"ixx": -0.01}},
        r"link 'l2' .* inertia that is not positive semi-definite",
    ),
]


@pytest.mark.parametrize(("kwargs", "match"), [c[1:] for c in REFUSED], ids=[c[0] for c in REFUSED])
def test_implausible_models_are_refused(tmp_path: Path, kwargs: dict, match: str) -> None:
    with pytest.raises(jtfdi.RobotModelError, match=match):
        build(arm(tmp_path, **kwargs))


def test_the_limit_is_a_plausible_heavy_link(tmp_path: Path) -> None:
    build(arm(tmp_path, link2={"mass": MAX_LINK_MASS}))


def test_triangle_inequality_is_reported(tmp_path: Path) -> None:
    with pytest.warns(jtfdi.ModelWarning, match=r"link 'l2' .* break the triangle inequality I1 \+ I2 >= I3"):
        build(arm(tmp_path, link2={"ixx": 0.001, "iyy": 0.001, "izz": 0.01}))
    # A thin disk printed with a few digits: Izz = Ixx + Iyy up to the rounding is fine.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        build(arm(tmp_path, link2={"ixx": 0.00125, "iyy": 0.00125, "izz": 0.002501}))


def test_dummy_links_load_and_a_massless_inertia_is_reported(tmp_path: Path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        build(arm(tmp_path, link2={"mass": 0.0, "ixx": 0.0, "iyy": 0.0, "izz": 0.0}))
    with pytest.warns(jtfdi.ModelWarning, match="link 'l2' in arm.urdf has zero mass but a non-zero inertia"):
        build(arm(tmp_path, link2={"mass": 0.0}))


def test_links_fixed_to_the_world_are_not_checked(tmp_path: Path) -> None:
    # The base never moves in the chain's model: its inertia has no effect (quadruped bases in
    # example-robot-data break the triangle inequality and must not block an arm on them).
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        build(arm(tmp_path, base={"mass": 1.0, "ixx": -1.0, "iyy": 0.0, "izz": 0.0}))


#: Links of the shipped arms whose vendor inertias break the triangle inequality, as published:
#: Kinova's Gen3 URDF (robots/gen3.urdf, from the kortex description) gives the shoulder and the
#: first wrist link principal moments with I1 + I2 only 36 % and 13 % of I3. Reported, not refused:
#: the mass matrix stays positive definite and the rotor side never uses link inertias.
KNOWN_TRIANGLE_BREAKERS = {"gen3": {"shoulder_link", "spherical_wrist_1_link"}}


def test_shipped_arms_pass_every_check(arm_name: str) -> None:
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        jtfdi.load(arm_name)
    ours = [str(w.message) for w in seen if "inertia" in str(w.message) or "mass" in str(w.message)]
    known = KNOWN_TRIANGLE_BREAKERS.get(arm_name, set())
    unexpected = [m for m in ours if not ("triangle inequality" in m and m.split("'")[1] in known)]
    assert unexpected == []
    assert len(ours) == len(known)
