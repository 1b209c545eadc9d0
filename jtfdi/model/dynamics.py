"""The arm's Pinocchio model with its rotors folded into the links (ERRATA section 2).

The kinetic energy of rotor `i` is `1/2 Jr (z_i . w_{i-1} + N qd_i)^2` (`w_{i-1}`
the angular velocity of link `i-1`). Expanding the square, it equals the kinetic
energy of a polar inertia `N Jr` about `z_i` on link `i`, plus `(1 - N) Jr` about
`z_i` on link `i-1`, plus a joint armature `N (N - 1) Jr` on joint `i`. These
three are massless, so they add to the links' rotational inertias wherever the
axis passes. The equations of motion are linear in the inertias, so the chain
with those extra inertias has exactly the mass matrix `M_links + T^T J T` and the
rotor Coriolis terms, and Pinocchio's ABA, RNEA and CRBA on it are exact: the
split inertias may be negative, but ABA only divides by the joint-space inertia
of each subtree with its parent fixed, which is physical (rotor `i` then spins
at `N qd_i`). `rotor_model="armature"` is Pinocchio's diagonal armature `J`
instead (`T = I`, the rotor coupling dropped).

Both the ground-truth plant (`jtfdi.simulation.Plant`) and the link-side residual
(`jtfdi.detection.link.observer`) build their dynamics from this one model.
"""

from __future__ import annotations

from typing import Literal, get_args

import numpy as np
import pinocchio as pin

from ..exceptions import InputError
from .kinematics import local_axes
from .robot import Robot

RotorModel = Literal["exact", "armature"]
ROTOR_MODELS: tuple[str, ...] = get_args(RotorModel)


def check_rotor_model(rotor_model: object) -> RotorModel:
    """Return `rotor_model` if it is one of `ROTOR_MODELS`, else raise `InputError`."""
    if rotor_model not in ROTOR_MODELS:
        raise InputError(f"`rotor_model` must be one of {', '.join(ROTOR_MODELS)}; got {rotor_model!r}")
    return rotor_model  # type: ignore[return-value]


def _with_polar_inertia(inertia: pin.Inertia, axis: np.ndarray, value: float) -> pin.Inertia:
    """`inertia` plus a massless polar inertia `value` about `axis` (may make it indefinite)."""
    out = pin.Inertia(inertia)
    # Assigning the attribute skips Pinocchio's positivity check: the split
    # rotor inertias are indefinite on purpose (see the module docstring).
    out.inertia = inertia.inertia + value * np.outer(axis, axis)
    return out


def rotor_model(robot: Robot, kind: RotorModel = "exact", *, gravity: bool = True) -> pin.Model:
    """A copy of the robot's Pinocchio model with the rotors' inertia folded in (module docstring).

    Args:
        robot: the robot (its `gear_ratio` N and `rotor_inertia` Jr [kg m^2]).
        kind: "exact" (M = M_links + T^T J T, ERRATA 2) or "armature" (M = M_links + diag(J)).
        gravity: False: zero gravity in the copy.

    Returns:
        The model; its ABA, RNEA and CRBA give the arm's dynamics with its rotors.
    """
    kind = check_rotor_model(kind)
    model = pin.Model(robot.model)
    if not gravity:
        model.gravity = pin.Motion.Zero()
    if kind == "armature":
        model.armature = robot.J.copy()
        return model
    N = robot.gear_ratio
    Jr = robot.rotor_inertia
    axes = local_axes(robot.model)
    for i in range(1, robot.n + 1):
        k = i - 1
        model.inertias[i] = _with_polar_inertia(model.inertias[i], axes[k], N[k] * Jr[k])
        if i > 1:
            # Joint i's axis is fixed in link i-1: rotate it into frame i-1.
            axis_parent = robot.model.jointPlacements[i].rotation @ axes[k]
            split = (1.0 - N[k]) * Jr[k]
            model.inertias[i - 1] = _with_polar_inertia(model.inertias[i - 1], axis_parent, split)
    model.armature = N * (N - 1.0) * Jr
    return model
