"""Reading URDF and SRDF XML: the kinematic tree, the serial chain, transmissions, rotor tags.

Pinocchio builds the dynamics; this module reads what Pinocchio does not give
back in a usable form: which links are leaves, which joints lie between a base
and a tip, the `<transmission>` mechanical reductions (yourdfpy 0.0.60 drops
them) and the SRDF's `<rotor_params>`.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

from ..exceptions import RobotFileError, RobotModelError

MOVABLE = ("revolute", "continuous", "prismatic", "floating", "planar")


@dataclass(frozen=True)
class UrdfJoint:
    """One `<joint>` element of a URDF.

    Attributes:
        name: joint name.
        type: URDF joint type (`revolute`, `continuous`, `prismatic`, `fixed`, ...).
        parent: parent link name.
        child: child link name.
        mimic: name of the joint this one mimics, or None.
        axis: (3,) its `<axis xyz>` in the joint frame, as written (URDF default 1 0 0) [-].
    """

    name: str
    type: str
    parent: str
    child: str
    mimic: str | None = None
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)


@dataclass(frozen=True)
class Inertial:
    """The `<inertial>` element of one link, as written.

    Attributes:
        link: the link's name.
        mass: `<mass value>` [kg].
        inertia: `(ixx, ixy, ixz, iyy, iyz, izz)` about the centre of mass [kg m^2].
    """

    link: str
    mass: float
    inertia: tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class Transmission:
    """One `<transmission>` element.

    Attributes:
        name: transmission name.
        type: its `<type>` text, e.g. `transmission_interface/SimpleTransmission`.
        joints: names of the joints it drives.
        reductions: `mechanicalReduction` of each actuator, in actuator order.
    """

    name: str
    type: str
    joints: tuple[str, ...]
    reductions: tuple[float, ...]

    @property
    def is_simple(self) -> bool:
        """True for one actuator driving one joint."""
        return len(self.joints) == 1 and len(self.reductions) <= 1 and "Differential" not in self.type


@dataclass(frozen=True)
class UrdfTree:
    """The kinematic tree of a URDF file.

    Attributes:
        path: the file.
        name: the `<robot name>`.
        links: all link names, in file order.
        joints: joints by name.
        root: the one link that is nobody's child.
        transmissions: the `<transmission>` elements.
        inertials: `{link: Inertial}` of the links that have an `<inertial>`.

    `read_urdf` checks that the joints form one tree; a tree built by hand is
    walked with a guard, so a loop raises instead of hanging.
    """

    path: Path
    name: str
    links: tuple[str, ...]
    joints: dict[str, UrdfJoint]
    root: str
    transmissions: tuple[Transmission, ...] = field(default=())
    inertials: dict[str, Inertial] = field(default_factory=dict)

    def joint_to(self, link: str) -> UrdfJoint | None:
        """The joint whose child is `link` (None for the root)."""
        return self._child_index.get(link)

    @cached_property
    def _child_index(self) -> dict[str, UrdfJoint]:
        return {j.child: j for j in self.joints.values()}

    def _up(self, link: str, base: str) -> tuple[list[UrdfJoint], bool]:
        """Joints from `link` up towards `base`, tip first, and whether `base` was reached.

        Raises:
            RobotModelError: the parents of `link` loop back on themselves.
        """
        index = self._child_index
        out: list[UrdfJoint] = []
        seen = {link}
        while link != base:
            joint = index.get(link)
            if joint is None:
                return out, False
            out.append(joint)
            link = joint.parent
            if link in seen:
                loop = " -> ".join(j.name for j in out)
                raise RobotModelError(
                    f"the joints of {self.path.name} form a loop through link '{link}': {loop}"
                )
            seen.add(link)
        return out, True

    def children(self, link: str) -> list[UrdfJoint]:
        """Joints whose parent is `link`, in file order."""
        return [j for j in self.joints.values() if j.parent == link]

    def subtree(self, link: str) -> list[str]:
        """`link` and every link below it, parents before children."""
        below: dict[str, list[str]] = {}
        for j in self.joints.values():
            below.setdefault(j.parent, []).append(j.child)
        out, seen = [link], {link}
        for current in out:  # grows while it is walked: breadth first
            for child in below.get(current, ()):
                if child not in seen:
                    seen.add(child)
                    out.append(child)
        return out

    def leaves(self) -> list[str]:
        """Links without children, in file order."""
        parents = {j.parent for j in self.joints.values()}
        return [link for link in self.links if link not in parents]

    def path_joints(self, base: str, tip: str) -> list[UrdfJoint]:
        """Joints from `base` down to `tip`, base first.

        Raises:
            RobotModelError: if `tip` does not descend from `base`.
        """
        out, reached = self._up(tip, base)
        if not reached:
            raise RobotModelError(
                f"link '{tip}' does not descend from base link '{base}' in {self.path.name}"
            )
        return out[::-1]

    def movable_path(self, base: str, tip: str) -> list[UrdfJoint]:
        """Movable (non-fixed) joints from `base` to `tip`."""
        return [j for j in self.path_joints(base, tip) if j.type in MOVABLE]

    def default_tip(self, base: str) -> str:
        """The tip of the only serial chain below `base`.

        The movable joints must form one path: branches made only of fixed
        joints (tool frames, sensor frames) do not count as branches.

        Raises:
            RobotModelError: if the movable joints branch; the message lists the leaf links.
        """
        leaves = [leaf for leaf in self.leaves() if self._descends(leaf, base)]
        best: list[UrdfJoint] = []
        for leaf in leaves:
            chain = self.movable_path(base, leaf)
            short, long_ = sorted((best, chain), key=len)
            if [j.name for j in long_[: len(short)]] != [j.name for j in short]:
                raise RobotModelError(
                    f"{self.path.name} is a tree, not a serial chain: pass `tip`, one of the "
                    f"leaf links {', '.join(leaves)}"
                )
            best = long_
        if not best:
            raise RobotModelError(f"{self.path.name} has no movable joint below link '{base}'")
        return best[-1].child

    def _descends(self, link: str, base: str) -> bool:
        return self._up(link, base)[1]


def _parse_xml(path: Path, what: str) -> ET.Element:
    if path.is_dir():
        raise RobotFileError(f"{path} is a folder, not a {what} file")
    if not path.is_file():
        raise RobotFileError(f"{what} file not found: {path}")
    try:
        return ET.parse(path).getroot()
    except ET.ParseError as err:
        raise RobotModelError(f"malformed {what} XML in {path}: {err}") from err
    except OSError as err:
        raise RobotFileError(f"cannot read {what} file {path}: {err.strerror or err}") from err
    except (ValueError, LookupError) as err:  # e.g. an unknown encoding in the XML declaration
        raise RobotModelError(f"malformed {what} XML in {path}: {err}") from err


def _numbers(
    el: ET.Element | None, attr: str, count: int, default: tuple[float, ...], where: str, *, inf: bool = False
) -> tuple[float, ...]:
    """`count` numbers of attribute `attr` of `el` (`default` if either is absent).

    Raises:
        RobotModelError: not `count` numbers, or a non-finite one (NaN always; inf unless `inf`).
    """
    if el is None or attr not in el.attrib:
        return default
    text = el.attrib[attr]
    try:
        values = tuple(float(x) for x in text.split())
    except ValueError:
        values = ()
    if len(values) != count:
        raise RobotModelError(f'{where}: <{el.tag} {attr}="{text}"> must be {count} number(s)')
    if any(math.isnan(v) or (math.isinf(v) and not inf) for v in values):
        raise RobotModelError(f'{where}: <{el.tag} {attr}="{text}"> must be finite')
    return values


def _joint(el: ET.Element, path: Path) -> UrdfJoint:
    name = el.attrib.get("name")
    if name is None:
        raise RobotModelError(f"a <joint> element without a name in {path.name}")
    where = f"joint '{name}' in {path.name}"
    parent_el, child_el = el.find("parent"), el.find("child")
    for tag, sub in (("parent", parent_el), ("child", child_el)):
        if sub is None or "link" not in sub.attrib:
            raise RobotModelError(f'{where} has no <{tag} link="..."/>')
    assert parent_el is not None and child_el is not None
    origin = el.find("origin")
    _numbers(origin, "xyz", 3, (0.0, 0.0, 0.0), where)
    _numbers(origin, "rpy", 3, (0.0, 0.0, 0.0), where)
    limit = el.find("limit")
    for attr in ("lower", "upper", "effort", "velocity"):
        _numbers(limit, attr, 1, (0.0,), where, inf=True)
    mimic_el = el.find("mimic")
    axis = _numbers(el.find("axis"), "xyz", 3, (1.0, 0.0, 0.0), where)
    return UrdfJoint(
        name=name,
        type=el.attrib.get("type", ""),
        parent=parent_el.attrib["link"],
        child=child_el.attrib["link"],
        mimic=None if mimic_el is None else mimic_el.attrib.get("joint"),
        axis=(axis[0], axis[1], axis[2]),
    )


def _inertial(link: str, el: ET.Element, path: Path) -> Inertial:
    where = f"link '{link}' in {path.name}"
    origin = el.find("origin")
    _numbers(origin, "xyz", 3, (0.0, 0.0, 0.0), where)
    _numbers(origin, "rpy", 3, (0.0, 0.0, 0.0), where)
    (mass,) = _numbers(el.find("mass"), "value", 1, (0.0,), where)
    inertia_el = el.find("inertia")
    inertia = tuple(
        _numbers(inertia_el, key, 1, (0.0,), where)[0] for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
    )
    return Inertial(link=link, mass=mass, inertia=inertia)  # type: ignore[arg-type]


def _check_tree(path: Path, links: tuple[str, ...], joints: dict[str, UrdfJoint]) -> str:
    """The root link of a tree of links and joints.

    Raises:
        RobotModelError: a joint names an unknown link, a link has two parent joints,
            the joints form a loop, or there is not exactly one root.
    """
    known = set(links)
    parent_of: dict[str, UrdfJoint] = {}
    for j in joints.values():
        for role, link in (("parent", j.parent), ("child", j.child)):
            if link not in known:
                raise RobotModelError(
                    f"joint '{j.name}' in {path.name} names {role} link '{link}', which is not a <link> "
                    f"of the file; links are {', '.join(links) or 'none'}"
                )
        if j.child == j.parent:
            raise RobotModelError(f"joint '{j.name}' in {path.name} joins link '{j.child}' to itself")
        if j.child in parent_of:
            raise RobotModelError(
                f"link '{j.child}' in {path.name} is the child of two joints, '{parent_of[j.child].name}' "
                f"and '{j.name}'; a URDF is a tree (each link has at most one parent joint)"
            )
        parent_of[j.child] = j
    # Each link has at most one parent: walking up from every link either reaches a root or
    # comes back to a link of the same walk (a loop). Links already seen to reach a root are done.
    rooted: set[str] = set()
    for start in links:
        walk: list[str] = []
        on_walk: set[str] = set()
        link = start
        while link not in rooted and link in parent_of:
            if link in on_walk:
                cycle = walk[walk.index(link) :]
                names = " -> ".join(parent_of[c].name for c in cycle)
                raise RobotModelError(
                    f"the joints of {path.name} form a loop through link '{link}': {names}; a URDF is a tree"
                )
            walk.append(link)
            on_walk.add(link)
            link = parent_of[link].parent
        rooted.update(walk)
        rooted.add(link)
    roots = [link for link in links if link not in parent_of]
    if len(roots) != 1:
        raise RobotModelError(
            f"{path} must have exactly one root link (a link that is no joint's child), found "
            f"{len(roots)}: {', '.join(roots)}"
        )
    return roots[0]


def _unique(names: list[str], what: str, path: Path) -> None:
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise RobotModelError(f"{what} name '{name}' is used twice in {path.name}; names must be unique")
        seen.add(name)


def read_urdf(path: str | Path) -> UrdfTree:
    """Read the kinematic tree of a URDF file.

    Args:
        path: URDF file.

    Returns:
        The tree.

    Raises:
        RobotFileError: if the file does not exist, is a folder or cannot be read.
        RobotModelError: if the XML is malformed, the file has no `<link>`, a number is not
            a finite number, a link or joint name is used twice, or the joints do not form
            one tree (a joint naming an unknown link, a link with two parents, a loop,
            several roots); the message names the culprit.
    """
    path = Path(path)
    root_el = _parse_xml(path, "URDF")
    if root_el.tag != "robot":
        raise RobotModelError(f"{path} is not a URDF: root element is <{root_el.tag}>, not <robot>")
    link_els = root_el.findall("link")
    if any("name" not in el.attrib for el in link_els):
        raise RobotModelError(f"a <link> element without a name in {path.name}")
    links = tuple(el.attrib["name"] for el in link_els)
    if not links:
        raise RobotModelError(f"no links in {path}: its <robot> is empty, not a robot description")
    _unique(list(links), "link", path)
    joint_list = [_joint(el, path) for el in root_el.findall("joint")]
    _unique([j.name for j in joint_list], "joint", path)
    joints = {j.name: j for j in joint_list}
    root = _check_tree(path, links, joints)
    inertials = {}
    for el in link_els:
        inertial_el = el.find("inertial")
        if inertial_el is not None:
            inertials[el.attrib["name"]] = _inertial(el.attrib["name"], inertial_el, path)
    return UrdfTree(
        path=path,
        name=root_el.attrib.get("name", path.stem),
        links=links,
        joints=joints,
        root=root,
        transmissions=tuple(_transmissions(root_el, path)),
        inertials=inertials,
    )


def _transmissions(root_el: ET.Element, path: Path) -> list[Transmission]:
    out = []
    for el in root_el.findall("transmission"):
        type_el = el.find("type")
        reductions = []
        for act in el.findall("actuator"):
            red = act.find("mechanicalReduction")
            if red is not None and red.text is not None and red.text.strip():
                try:
                    reductions.append(float(red.text))
                except ValueError as err:
                    raise RobotModelError(
                        f"mechanicalReduction '{red.text}' of transmission "
                        f"'{el.attrib.get('name')}' in {path} is not a number"
                    ) from err
        out.append(
            Transmission(
                name=el.attrib.get("name", ""),
                type=(type_el.text or "").strip() if type_el is not None else "",
                joints=tuple(j.attrib["name"] for j in el.findall("joint") if "name" in j.attrib),
                reductions=tuple(reductions),
            )
        )
    return out


def read_srdf_rotor_params(path: str | Path) -> dict[str, tuple[float, float]]:
    """Read `<rotor_params>` of an SRDF file.

    The SRDF's `mass` attribute is the rotor's polar inertia [kg m^2]
    (Pinocchio's `loadRotorParameters` reads it the same way).

    Args:
        path: SRDF file.

    Returns:
        `{joint_name: (rotor_inertia, gear_ratio)}`; a missing attribute is NaN.
    """
    path = Path(path)
    root_el = _parse_xml(path, "SRDF")
    out: dict[str, tuple[float, float]] = {}
    for params in root_el.iter("rotor_params"):
        for el in params.findall("joint"):
            name = el.attrib.get("name")
            if name is None:
                continue
            try:
                out[name] = (
                    float(el.attrib.get("mass", "nan")),
                    float(el.attrib.get("gear_ratio", "nan")),
                )
            except ValueError as err:
                raise RobotModelError(f"rotor_params of '{name}' in {path}: {err}") from err
    return out
