"""Reading URDF and SRDF XML: the kinematic tree, the serial chain, transmissions, rotor tags.

Pinocchio builds the dynamics; this module reads what Pinocchio does not give
back in a usable form: which links are leaves, which joints lie between a base
and a tip, the `<transmission>` mechanical reductions (yourdfpy 0.0.60 drops
them) and the SRDF's `<rotor_params>`.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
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
    """

    name: str
    type: str
    parent: str
    child: str
    mimic: str | None = None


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
    """

    path: Path
    name: str
    links: tuple[str, ...]
    joints: dict[str, UrdfJoint]
    root: str
    transmissions: tuple[Transmission, ...] = field(default=())

    def joint_to(self, link: str) -> UrdfJoint | None:
        """The joint whose child is `link` (None for the root)."""
        return self._child_index().get(link)

    def _child_index(self) -> dict[str, UrdfJoint]:
        return {j.child: j for j in self.joints.values()}

    def children(self, link: str) -> list[UrdfJoint]:
        """Joints whose parent is `link`, in file order."""
        return [j for j in self.joints.values() if j.parent == link]

    def leaves(self) -> list[str]:
        """Links without children, in file order."""
        parents = {j.parent for j in self.joints.values()}
        return [link for link in self.links if link not in parents]

    def path_joints(self, base: str, tip: str) -> list[UrdfJoint]:
        """Joints from `base` down to `tip`, base first.

        Raises:
            RobotModelError: if `tip` does not descend from `base`.
        """
        index = self._child_index()
        out: list[UrdfJoint] = []
        link = tip
        while link != base:
            joint = index.get(link)
            if joint is None:
                raise RobotModelError(
                    f"link '{tip}' does not descend from base link '{base}' in {self.path.name}"
                )
            out.append(joint)
            link = joint.parent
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
        index = self._child_index()
        while link != base:
            joint = index.get(link)
            if joint is None:
                return False
            link = joint.parent
        return True


def _parse_xml(path: Path, what: str) -> ET.Element:
    if not path.is_file():
        raise RobotFileError(f"{what} file not found: {path}")
    try:
        return ET.parse(path).getroot()
    except ET.ParseError as err:
        raise RobotModelError(f"malformed {what} XML in {path}: {err}") from err


def read_urdf(path: str | Path) -> UrdfTree:
    """Read the kinematic tree of a URDF file.

    Args:
        path: URDF file.

    Returns:
        The tree.

    Raises:
        RobotFileError: if the file does not exist.
        RobotModelError: if the XML is malformed or is not one tree.
    """
    path = Path(path)
    root_el = _parse_xml(path, "URDF")
    if root_el.tag != "robot":
        raise RobotModelError(f"{path} is not a URDF: root element is <{root_el.tag}>, not <robot>")
    links = tuple(el.attrib["name"] for el in root_el.findall("link") if "name" in el.attrib)
    joints: dict[str, UrdfJoint] = {}
    for el in root_el.findall("joint"):
        try:
            name = el.attrib["name"]
            parent_el, child_el = el.find("parent"), el.find("child")
            if parent_el is None or child_el is None:
                raise KeyError("parent/child")
            mimic_el = el.find("mimic")
            joints[name] = UrdfJoint(
                name=name,
                type=el.attrib.get("type", ""),
                parent=parent_el.attrib["link"],
                child=child_el.attrib["link"],
                mimic=None if mimic_el is None else mimic_el.attrib.get("joint"),
            )
        except KeyError as err:
            raise RobotModelError(f"joint element without {err} in {path}") from err
    children = {j.child for j in joints.values()}
    roots = [link for link in links if link not in children]
    if len(roots) != 1:
        raise RobotModelError(f"{path} must have exactly one root link, found {roots}")
    return UrdfTree(
        path=path,
        name=root_el.attrib.get("name", path.stem),
        links=links,
        joints=joints,
        root=roots[0],
        transmissions=tuple(_transmissions(root_el, path)),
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
