r"""The user's jtfdi folder: robots named once (`jtfdi robot add`) and the cache of workspace bounds.

The folder is `JTFDI_HOME` when set, else the platform's: `$XDG_CONFIG_HOME/jtfdi`
(default `~/.config/jtfdi`) on Linux and other Unix, `~/Library/Application
Support/jtfdi` on macOS, `%APPDATA%\\jtfdi` on Windows. It holds

- `robots/NAME.toml`: a robot given by a URDF and its options (tip, base, SRDF,
  rotor inertias, gear ratios, locked joints), so that `--robot NAME` builds it again;
- `cache/bounds-HASH.npz`: the workspace bounds (`Robot.bounds`, `Robot.coupling`) of a
  robot, keyed by a hash of everything they depend on (joint placements and limits,
  continuous joints, rotor inertias and gear ratios, the sampling settings, jtfdi's
  version), so a second command on the same robot does not recompute them.

Nothing is read or written at import time; a folder that cannot be written only
loses the cache (a `ModelWarning` says so), never the command.
"""

from __future__ import annotations

import hashlib
import math
import os
import re
import sys
import tomllib
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..exceptions import InputError, ModelWarning, RobotModelError
from ..model.bounds import Bounds
from ..model.coupling import CouplingBounds
from ..model.robot import Robot, from_urdf
from .files import atomic_write, atomic_write_text

#: Version of the cache layout (a change makes old entries unused, not wrong).
CACHE_VERSION = 1
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")
#: Keys a robot file may hold, with their types.
ROBOT_KEYS = ("urdf", "tip", "base", "srdf", "rotor_inertia", "gear_ratio", "lock", "note")


def home() -> Path:
    """The user's jtfdi folder (module docstring); not created here."""
    given = os.environ.get("JTFDI_HOME")
    if given:
        return Path(given).expanduser()
    if sys.platform == "win32":
        return Path(os.environ.get("APPDATA", Path.home() / "AppData" / "Roaming")) / "jtfdi"
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Application Support" / "jtfdi"
    return Path(os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config") / "jtfdi"


# ---------------------------------------------------------------------- named robots
def _robot_path(name: str) -> Path:
    if not isinstance(name, str) or not _NAME.match(name):
        raise InputError(
            f"robot name {name!r} must be 1-64 letters, digits, '_', '.' or '-', "
            f"starting with a letter or digit"
        )
    return home() / "robots" / f"{name}.toml"


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        if not math.isfinite(float(value)):
            raise InputError(f"robot options must be finite numbers, got {value!r}")
        return repr(float(value))
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, Sequence):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise InputError(f"cannot store robot option {value!r} ({type(value).__name__})")


def add_robot(
    name: str,
    urdf: str | Path,
    *,
    tip: str | None = None,
    base: str | None = None,
    srdf: str | Path | None = None,
    rotor_inertia: float | Sequence[float] | None = None,
    gear_ratio: float | Sequence[float] | None = None,
    lock: Mapping[str, float] | None = None,
    note: str = "",
    replace: bool = False,
) -> Robot:
    """Name a robot given by a URDF and its options, for `load_user(name)` and `--robot NAME`.

    The robot is built first (so a file that does not make a robot is not stored), then
    written to `home()/robots/NAME.toml` with absolute file paths.

    Args:
        name: the robot's name (not a robot jtfdi ships).
        urdf: URDF file.
        tip: tip link of the chain (as `jtfdi.from_urdf`).
        base: base link of the chain.
        srdf: SRDF file with `<rotor_params>`.
        rotor_inertia: rotor polar inertia `Jr` [kg m^2], scalar or (n,).
        gear_ratio: gear ratio `N` [-], scalar or (n,).
        lock: `{joint: value}` of joints locked off the chain [rad].
        note: a line saying where the rotor data come from.
        replace: overwrite a robot of that name.

    Returns:
        The robot.

    Raises:
        InputError: a bad name, a name already taken, or options that cannot be stored.
        RobotModelError, RotorDataError, RobotFileError: as `from_urdf`.
    """
    from ..model.registry import known_robots

    path = _robot_path(name)
    if name in known_robots():
        raise InputError(f"'{name}' is a robot jtfdi ships; choose another name")
    if path.exists() and not replace:
        raise InputError(f"a robot named '{name}' exists ({path}); remove it first or pass replace")
    entry: dict[str, Any] = {"urdf": str(Path(urdf).resolve())}
    for key, value in (("tip", tip), ("base", base), ("srdf", srdf)):
        if value is not None:
            entry[key] = str(Path(value).resolve()) if key == "srdf" else str(value)
    for key, spec in (("rotor_inertia", rotor_inertia), ("gear_ratio", gear_ratio)):
        if spec is not None:
            entry[key] = float(spec) if np.ndim(spec) == 0 else [float(v) for v in spec]  # type: ignore[arg-type, union-attr]
    robot = _build(name, {**entry, "lock": dict(lock or {})})
    lines = [f"# jtfdi robot '{name}' (jtfdi robot add); built with jtfdi.from_urdf", ""]
    if note:
        entry["note"] = note
    lines += [f"{key} = {_toml_value(value)}" for key, value in entry.items()]
    if lock:
        lines += ["", "[lock]"] + [f"{_toml_value(str(j))} = {_toml_value(v)}" for j, v in lock.items()]
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, "\n".join(lines) + "\n")
    return robot


def user_robots() -> dict[str, Path]:
    """`{name: file}` of the robots named with `add_robot`."""
    folder = home() / "robots"
    if not folder.is_dir():
        return {}
    return {p.stem: p for p in sorted(folder.glob("*.toml"))}


def remove_robot(name: str) -> Path:
    """Forget a named robot; returns the file removed.

    Raises:
        RobotModelError: no robot of that name.
    """
    path = _robot_path(name)
    if not path.exists():
        raise RobotModelError(f"no robot named '{name}' in {path.parent}; named robots: {_listing()}")
    path.unlink()
    return path


def _listing() -> str:
    return ", ".join(user_robots()) or "none"


def _build(name: str, entry: Mapping[str, Any]) -> Robot:
    return from_urdf(
        entry["urdf"],
        tip=entry.get("tip"),
        base=entry.get("base"),
        srdf=entry.get("srdf"),
        rotor_inertia=entry.get("rotor_inertia"),
        gear_ratio=entry.get("gear_ratio"),
        lock=entry.get("lock") or None,
        name=name,
    )


def load_user(name: str) -> Robot:
    """The robot named `name` with `add_robot`.

    Raises:
        RobotModelError: no such robot, or its file is malformed (the message names the file).
    """
    path = _robot_path(name)
    if not path.exists():
        raise RobotModelError(f"no robot named '{name}' in {path.parent}; named robots: {_listing()}")
    try:
        entry = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise RobotModelError(f"{path}: cannot read the robot file: {err}") from err
    unknown = sorted(set(entry) - set(ROBOT_KEYS))
    if unknown or "urdf" not in entry:
        raise RobotModelError(
            f"{path}: keys must be among {', '.join(ROBOT_KEYS)} with `urdf` given; got {', '.join(entry)}"
        )
    return _build(name, entry)


# ---------------------------------------------------------------------- bounds cache
def bounds_key(robot: Robot) -> str:
    """Hash of everything the workspace bounds depend on (module docstring), hex."""
    from .. import __version__

    h = hashlib.sha256()
    h.update(f"jtfdi {__version__} cache {CACHE_VERSION} n {robot.n}".encode())
    model = robot.model
    for i in range(1, model.njoints):
        h.update(np.ascontiguousarray(model.jointPlacements[i].homogeneous, dtype=float).tobytes())
        h.update(model.joints[i].shortname().encode())
    lo, hi = robot.sample_range()
    for arr in (lo, hi, robot.continuous, robot.gear_ratio, robot.rotor_inertia):
        h.update(np.ascontiguousarray(arr, dtype=float).tobytes())
    return h.hexdigest()[:32]


def _cache_file(robot: Robot) -> Path:
    return home() / "cache" / f"bounds-{bounds_key(robot)}.npz"


def load_cached_bounds(robot: Robot) -> int:
    """Fill the robot's bounds cache from the user's cache; returns the number of entries read.

    A missing or unreadable cache file reads nothing (the bounds are then computed).
    """
    path = _cache_file(robot)
    if not path.is_file():
        return 0
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as err:
        warnings.warn(f"ignoring the unreadable bounds cache {path}: {err}", ModelWarning, stacklevel=2)
        return 0
    entries = _decode(arrays)
    robot.prime_bounds(entries)
    return len(entries)


def save_cached_bounds(robot: Robot) -> Path | None:
    """Write the robot's computed bounds to the user's cache; returns the file, or None.

    Returns None (with a `ModelWarning`) when the folder cannot be written, and when
    there is nothing to write.
    """
    entries = robot.computed_bounds()
    if not entries:
        return None
    path = _cache_file(robot)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        encoded = _encode(entries)
        atomic_write(path, lambda fh: np.savez(fh, **encoded), what="bounds cache")  # type: ignore[arg-type]
    except (OSError, InputError) as err:
        warnings.warn(f"cannot write the bounds cache {path}: {err}", ModelWarning, stacklevel=2)
        return None
    return path


def _encode(entries: Mapping[tuple, Any]) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for j, (key, value) in enumerate(entries.items()):
        p = f"e{j}."
        out[p + "key"] = np.array([str(k) for k in key])
        if isinstance(value, Bounds):
            out[p + "kind"] = np.array("bounds")
            out[p + "scalars"] = np.array([value.lam_lo, value.lam_hi, value.T_max, value.c_prime])
            out[p + "ints"] = np.array([value.samples, value.seed])
            out[p + "method"] = np.array(value.method)
            for name, q in value.q_extreme.items():
                out[p + "q." + name] = np.asarray(q, dtype=float)
        elif isinstance(value, CouplingBounds):
            out[p + "kind"] = np.array("coupling")
            out[p + "dot"] = value.dot
            out[p + "triple"] = value.triple
            out[p + "ints"] = np.array([value.samples, value.seed])
            out[p + "method"] = np.array(value.method)
    return out


def _decode(arrays: Mapping[str, np.ndarray]) -> dict[tuple, Any]:
    out: dict[tuple, Any] = {}
    prefixes = sorted({k.split(".", 1)[0] for k in arrays})
    for p in prefixes:
        get = {k.split(".", 1)[1]: v for k, v in arrays.items() if k.split(".", 1)[0] == p}
        raw_key = [str(k) for k in get["key"]]
        key = tuple(k if k == "coupling" else int(k) for k in raw_key)
        kind = str(get["kind"])
        samples, seed = (int(v) for v in get["ints"])
        if kind == "bounds":
            lam_lo, lam_hi, T_max, c_prime = (float(v) for v in get["scalars"])
            q_extreme = {k[2:]: np.array(v) for k, v in get.items() if k.startswith("q.")}
            out[key] = Bounds(lam_lo, lam_hi, T_max, c_prime, samples, seed, str(get["method"]), q_extreme)
        elif kind == "coupling":
            out[key] = CouplingBounds(
                np.array(get["dot"]), np.array(get["triple"]), samples, seed, str(get["method"])
            )
    return out
