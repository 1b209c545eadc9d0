"""Robots jtfdi knows by name: the shipped wrist and the example-robot-data arms with rotor data."""

from __future__ import annotations

import importlib.metadata
from functools import cache
from pathlib import Path

from ..exceptions import RobotFileError, RobotModelError
from .robot import Robot, from_urdf
from .rotors import robots_dir, shipped_rotor_table


@cache
def example_robot_data_dir() -> Path:
    """The `robots` folder of the installed example-robot-data distribution.

    example-robot-data >= 6 ships only data under its distribution's
    `cmeel.prefix/share/example-robot-data/robots`; the folder is found from
    the distribution's file list, never from a fixed path.

    Raises:
        RobotFileError: if example-robot-data is not installed.
    """
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as err:
        raise RobotFileError("example-robot-data is not installed: `pip install example-robot-data`") from err
    marker = ("share", "example-robot-data", "robots")
    for f in dist.files or ():
        parts = Path(str(f)).parts
        for i in range(len(parts) - 2):
            if parts[i : i + 3] == marker:
                return Path(str(dist.locate_file(Path(*parts[: i + 3]))))
    raise RobotFileError(f"example-robot-data {dist.version} has no share/example-robot-data/robots folder")


def known_robots() -> dict[str, str]:
    """`{name: note}` of the robots `load` accepts (aliases included)."""
    out: dict[str, str] = {}
    for key, entry in shipped_rotor_table().items():
        out[key] = entry.get("source", "")
        for alias in entry.get("aliases", []):
            out[alias] = f"alias of {key}"
    return out


def _entry(name: str) -> tuple[str, dict]:
    table = shipped_rotor_table()
    for key, entry in table.items():
        if name == key or name in entry.get("aliases", []):
            return key, entry
    raise RobotModelError(
        f"unknown robot '{name}'; known robots are {', '.join(sorted(known_robots()))} (a robot named with "
        "`jtfdi robot add` loads with jtfdi.io.user_config.load_user(name))"
    )


def robot_file(ref: str) -> Path:
    """Resolve a rotors.toml file reference (`jtfdi:NAME` or relative to example-robot-data)."""
    if ref.startswith("jtfdi:"):
        return robots_dir() / ref.removeprefix("jtfdi:")
    return example_robot_data_dir() / ref


def load(name: str) -> Robot:
    """The `Robot` of a robot jtfdi ships or has rotor data for.

    Rotor data come from `robots/rotors.toml` (its sources are recorded on
    `Robot.rotor`), except where the entry names an SRDF, whose
    `<rotor_params>` then win.

    Args:
        name: a key of `known_robots()`, e.g. `"wrist3"`, `"panda"`, `"ur5"`.

    Returns:
        The robot.

    Raises:
        RobotModelError: unknown name; the message lists the known ones.
    """
    key, entry = _entry(name)
    path = robot_file(entry["urdf"])
    srdf = robot_file(entry["srdf"]) if "srdf" in entry else None
    package_dirs: tuple[Path, ...] = (path.parent,)
    if not entry["urdf"].startswith("jtfdi:"):
        # `package://example-robot-data/robots/...` resolves from the folder above.
        package_dirs = (example_robot_data_dir().parent.parent, path.parent)
    label = f"robots/rotors.toml[{key}]"
    inertia = None if srdf else dict(entry["rotor_inertia"])
    ratio = None if srdf else dict(entry["gear_ratio"])
    return from_urdf(
        path,
        tip=entry.get("tip"),
        rotor_inertia=inertia,
        gear_ratio=ratio,
        srdf=srdf,
        package_dirs=[str(p) for p in package_dirs],
        name=key,
        _argument_label=label,
    )
