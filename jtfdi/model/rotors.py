"""Rotor data (ERRATA section 1): polar inertias `Jr`, gear ratios `N`, and where each came from.

Sources, first found wins, per joint and per quantity:

1. the arguments of `from_urdf` (scalar, sequence of length n, or mapping);
2. an SRDF's `<rotor_params>` (`mass` is the rotor inertia, `gear_ratio` is N);
3. the URDF's `<transmission>` mechanical reductions (gear ratio only);
4. the rotor-data file shipped in `robots/rotors.toml`, for a known robot.

Nothing is defaulted: a joint without a rotor inertia or a gear ratio is an
error that says how to give one.
"""

from __future__ import annotations

import math
import tomllib
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ..exceptions import ModelWarning, RobotFileError, RotorDataError
from .urdf import Transmission, UrdfTree, read_srdf_rotor_params

RotorSpec = float | Sequence[float] | Mapping[str, float] | np.ndarray | None

ARGUMENT = "argument"


@dataclass(frozen=True)
class RotorData:
    """Rotor parameters of a chain, joint by joint.

    Attributes:
        rotor_inertia: (n,) polar inertia `Jr` of each rotor about its axis [kg m^2].
        gear_ratio: (n,) signed gear ratio `N` (rotor turns per joint turn) [-].
        inertia_source: (n,) where each `Jr` came from.
        ratio_source: (n,) where each `N` came from.
    """

    rotor_inertia: np.ndarray
    gear_ratio: np.ndarray
    inertia_source: tuple[str, ...]
    ratio_source: tuple[str, ...]

    @property
    def J(self) -> np.ndarray:
        """(n,) joint-side rotor inertia `N^2 Jr` [kg m^2], the diagonal of `J`."""
        return self.gear_ratio**2 * self.rotor_inertia


def robots_dir() -> Path:
    """The folder of robot files shipped with jtfdi (`robots/` of the repository)."""
    return Path(str(resources.files("jtfdi.robots")))


@cache
def shipped_rotor_table() -> dict[str, Any]:
    """The parsed `robots/rotors.toml`: `{key: entry}`."""
    path = robots_dir() / "rotors.toml"
    if not path.is_file():
        raise RobotFileError(f"shipped rotor-data file not found: {path}")
    with path.open("rb") as fh:
        data = tomllib.load(fh)
    return dict(data.get("robots", {}))


def shipped_entry_for(tree: UrdfTree, joint_names: Sequence[str]) -> tuple[str, dict] | None:
    """The shipped rotor-data entry that matches a URDF, or None.

    An entry matches when its `urdf_name` is the URDF's `<robot name>` and it
    has rotor data for every joint of the chain.
    """
    for key, entry in shipped_rotor_table().items():
        if entry.get("urdf_name") != tree.name:
            continue
        table = entry.get("rotor_inertia", {})
        if all(name in table for name in joint_names):
            return key, entry
    return None


def _per_joint(spec: RotorSpec, joint_names: Sequence[str], what: str) -> dict[str, float]:
    """Expand a scalar, sequence or mapping into `{joint: value}` (mapping may be partial)."""
    n = len(joint_names)
    if spec is None:
        return {}
    if isinstance(spec, Mapping):
        unknown = [k for k in spec if k not in joint_names]
        if unknown:
            raise RotorDataError(
                f"`{what}` names joint(s) {', '.join(map(repr, unknown))} not in the chain; "
                f"joints are {', '.join(joint_names)}"
            )
        return {k: float(v) for k, v in spec.items()}
    arr = np.asarray(spec, dtype=float)
    if arr.ndim == 0:
        return dict.fromkeys(joint_names, float(arr))
    if arr.shape != (n,):
        raise RotorDataError(
            f"`{what}` must be a scalar, a sequence of length {n} or a mapping, got shape {arr.shape}"
        )
    return dict(zip(joint_names, arr.tolist(), strict=True))


def _transmission_ratios(
    tree: UrdfTree, joint_names: Sequence[str]
) -> tuple[dict[str, float], dict[str, Transmission]]:
    """Chain joints' gear ratios from simple URDF transmissions; the joints of coupled ones."""
    differential: dict[str, Transmission] = {}
    trans_ratio: dict[str, float] = {}
    for tr in tree.transmissions:
        on_chain = [j for j in tr.joints if j in joint_names]
        if not on_chain:
            continue
        if tr.is_simple:
            if tr.reductions:
                trans_ratio[on_chain[0]] = tr.reductions[0]
        else:
            for j in on_chain:
                differential[j] = tr
    return trans_ratio, differential


def _first_source(
    name: str,
    sources: Sequence[tuple[str, dict[str, float], dict[str, float]]],
    differential: dict[str, Transmission],
) -> tuple[tuple[str, float], tuple[str, float]]:
    """`(source, Jr)` and `(source, N)` of joint `name`, each from the first source that has it.

    Raises:
        RotorDataError: a value missing, non-finite, a non-positive inertia, a zero gear ratio,
            or a coupled transmission whose gear ratio would be the only source.
    """
    jr = next(((lab, d[name]) for lab, d, _ in sources if name in d), None)
    nr = next(((lab, d[name]) for lab, _, d in sources if name in d), None)
    if jr is None:
        raise RotorDataError(
            f"no rotor inertia for joint '{name}': pass `rotor_inertia=` (scalar, "
            f"sequence or {{joint: value}} in kg m^2), an SRDF with <rotor_params>, "
            f"or add the robot to robots/rotors.toml"
        )
    if nr is None and name in differential:
        tr = differential[name]
        raise RotorDataError(
            f"joint '{name}' is driven by {tr.type.split('/')[-1] or 'a coupled transmission'} "
            f"'{tr.name}' (joints {', '.join(tr.joints)}); jtfdi models one rotor per "
            f"joint: give `gear_ratio` for these joints explicitly to use that model"
        )
    if nr is None:
        raise RotorDataError(
            f"no gear ratio for joint '{name}': pass `gear_ratio=` (use 1 for a direct "
            f"drive), an SRDF with <rotor_params>, or a URDF <transmission>"
        )
    if name in differential:
        warnings.warn(
            f"joint '{name}' is driven by coupled transmission '{differential[name].name}'; "
            f"modelled as one rotor per joint with gear ratio {nr[1]:g} from {nr[0]}",
            ModelWarning,
            stacklevel=4,
        )
    if not (math.isfinite(jr[1]) and jr[1] > 0.0):
        raise RotorDataError(
            f"rotor inertia of joint '{name}' must be finite and > 0 kg m^2, got {jr[1]!r} (from {jr[0]})"
        )
    if not (math.isfinite(nr[1]) and nr[1] != 0.0):
        raise RotorDataError(
            f"gear ratio of joint '{name}' must be finite and non-zero, got {nr[1]!r} (from {nr[0]})"
        )
    return jr, nr


def resolve(
    tree: UrdfTree,
    joint_names: Sequence[str],
    *,
    rotor_inertia: RotorSpec = None,
    gear_ratio: RotorSpec = None,
    srdf: str | Path | None = None,
    argument_label: str = ARGUMENT,
    shipped: bool = True,
) -> RotorData:
    """Find `Jr` and `N` of every chain joint, first source wins.

    Args:
        tree: the URDF's tree (its transmissions are read).
        joint_names: (n,) chain joints, base first.
        rotor_inertia: `Jr` [kg m^2] as scalar, sequence of length n or mapping.
        gear_ratio: `N` [-] as scalar, sequence of length n or mapping.
        srdf: SRDF file with `<rotor_params>`, optional.
        argument_label: how to record values given as arguments.
        shipped: consult `robots/rotors.toml` last.

    Returns:
        The rotor data with the source of each value.

    Raises:
        RotorDataError: missing, non-finite, non-positive inertia or zero gear ratio;
            a differential transmission whose gear ratio would be the only source.
    """
    sources: list[tuple[str, dict[str, float], dict[str, float]]] = [
        (
            argument_label,
            _per_joint(rotor_inertia, joint_names, "rotor_inertia"),
            _per_joint(gear_ratio, joint_names, "gear_ratio"),
        )
    ]
    if srdf is not None:
        params = read_srdf_rotor_params(srdf)
        label = f"srdf:{Path(srdf).name}"
        srdf_jr = {k: v[0] for k, v in params.items() if k in joint_names and not math.isnan(v[0])}
        srdf_n = {k: v[1] for k, v in params.items() if k in joint_names and not math.isnan(v[1])}
        sources.append((label, srdf_jr, srdf_n))

    trans_ratio, differential = _transmission_ratios(tree, joint_names)
    sources.append((f"urdf-transmission:{tree.path.name}", {}, trans_ratio))

    shipped_key = None
    if shipped:
        match = shipped_entry_for(tree, joint_names)
        if match is not None:
            shipped_key, entry = match
            sources.append(
                (
                    f"robots/rotors.toml[{shipped_key}]",
                    {k: float(v) for k, v in entry.get("rotor_inertia", {}).items()},
                    {k: float(v) for k, v in entry.get("gear_ratio", {}).items()},
                )
            )

    jr_vals: list[float] = []
    n_vals: list[float] = []
    jr_src: list[str] = []
    n_src: list[str] = []
    for name in joint_names:
        jr, nr = _first_source(name, sources, differential)
        jr_vals.append(jr[1])
        jr_src.append(jr[0])
        n_vals.append(nr[1])
        n_src.append(nr[0])

    if shipped_key is not None:
        table = shipped_rotor_table()[shipped_key].get("gear_ratio", {})
        odd = [
            name
            for name, src, val in zip(joint_names, n_src, n_vals, strict=True)
            if src.startswith("urdf-transmission") and name in table and table[name] != val
        ]
        if odd:
            warnings.warn(
                f"URDF transmissions give gear ratios for {', '.join(odd)} that differ from "
                f"robots/rotors.toml[{shipped_key}] (transmissions win; ROS-control URDFs often "
                f"carry a placeholder 1); use jtfdi.load('{shipped_key}') for the curated data",
                ModelWarning,
                stacklevel=3,
            )

    return RotorData(
        rotor_inertia=np.array(jr_vals),
        gear_ratio=np.array(n_vals),
        inertia_source=tuple(jr_src),
        ratio_source=tuple(n_src),
    )
