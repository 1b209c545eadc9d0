"""Physical plausibility of a URDF's numbers: the chain's joint axes, the moving links' masses and inertias.

Pinocchio accepts what the URDF says: a joint axis `0 0 0` (the joint then
moves nothing and `c' = 0`), a negative mass or inertia (torques of 1e59 N m
in simulation), a mass of 1e30 kg. `from_urdf` calls these checks before it
builds anything, so such a file is refused with the joint or link named
instead of giving a model that is silently wrong.

What is refused and what is only reported:

- refused (`RobotModelError`): a zero or non-finite axis on the chain; on a
  link that moves with the chain, a negative or non-finite mass, a mass above
  `MAX_LINK_MASS`, an inertia that is not finite or not positive
  semi-definite (a negative principal moment can make the mass matrix
  indefinite);
- reported (`ModelWarning`): principal moments that break the triangle
  inequality `I1 + I2 >= I3` (no rigid body has them, but the mass matrix
  stays positive definite, and CAD-exported URDFs often have them:
  example-robot-data's romeo, allegro and pr2 do), a massless link with a
  non-zero inertia;
- not checked: links fixed to the world (the root, links fixed to it, the
  branches off the chain above its first joint), which never move in the
  chain's model (example-robot-data's quadrupeds have a base with a
  triangle-breaking inertia and tiago an antenna with an indefinite one).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import numpy as np

from ..exceptions import ModelWarning, RobotModelError
from .urdf import Inertial, UrdfTree

#: Largest plausible mass of one link [kg] (an industrial arm's heaviest link weighs ~1e3 kg).
MAX_LINK_MASS = 1e4
#: Relative tolerance of the inertia checks: URDFs print inertias with a few digits, so a thin
#: disk's `Izz = Ixx + Iyy` may exceed the sum, or a rod's zero moment go negative, by a rounding.
INERTIA_RTOL = 1e-3
#: Absolute tolerance of the inertia checks [kg m^2], for tensors of rounding noise (1e-35).
INERTIA_ATOL = 1e-12
#: A joint axis shorter than this is zero: Pinocchio normalises any other [-].
MIN_AXIS_NORM = 1e-12


def check_chain_axes(tree: UrdfTree, chain: Sequence[str]) -> None:
    """Check that every joint of the chain has a finite, non-zero axis.

    Args:
        tree: the URDF's tree.
        chain: names of the chain's joints.

    Raises:
        RobotModelError: a chain joint's `<axis xyz>` is zero or not finite; the message names it.
    """
    for name in chain:
        axis = tree.joints[name].axis
        norm = math.sqrt(sum(a * a for a in axis))
        if not (math.isfinite(norm) and norm > MIN_AXIS_NORM):
            raise RobotModelError(
                f"joint '{name}' on the chain has axis <axis xyz=\"{' '.join(map(repr, axis))}\"> in "
                f"{tree.path.name}: a revolute joint needs a finite, non-zero axis"
            )


def inertia_matrix(inertial: Inertial) -> np.ndarray:
    """(3, 3) symmetric inertia tensor about the centre of mass [kg m^2]."""
    ixx, ixy, ixz, iyy, iyz, izz = inertial.inertia
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]], dtype=float)


def check_inertial(inertial: Inertial, where: str) -> None:
    """Check that a link's mass and inertia can belong to a rigid body.

    A body's mass is >= 0 and its inertia tensor about the centre of mass is
    positive semi-definite (within `INERTIA_RTOL` of its largest principal
    moment plus `INERTIA_ATOL`), with principal moments obeying the triangle
    inequality `I1 + I2 >= I3` (same tolerance; else a `ModelWarning`). A
    massless link with a zero inertia (a frame, a dummy link) is fine; one with
    a non-zero inertia gets a `ModelWarning` (Pinocchio keeps the inertia).

    Args:
        inertial: the link's `<inertial>`.
        where: the file name, for the message.

    Raises:
        RobotModelError: negative or non-finite mass, mass above `MAX_LINK_MASS`, an
            inertia that is not finite or not positive semi-definite; the message names
            the link.
    """
    link, mass = inertial.link, inertial.mass
    if not math.isfinite(mass) or mass < 0:
        raise RobotModelError(
            f"link '{link}' in {where} has mass {mass!r} kg; a mass must be finite and >= 0"
        )
    if mass > MAX_LINK_MASS:
        raise RobotModelError(
            f"link '{link}' in {where} has mass {mass:g} kg, above the plausibility limit of "
            f"{MAX_LINK_MASS:g} kg per link (jtfdi.model.plausibility.MAX_LINK_MASS); check the units"
        )
    tensor = inertia_matrix(inertial)
    if not np.all(np.isfinite(tensor)):
        raise RobotModelError(f"link '{link}' in {where} has a non-finite inertia {inertial.inertia}")
    moments = np.linalg.eigvalsh(tensor)  # ascending principal moments
    scale = float(np.max(np.abs(moments)))
    if scale == 0.0:
        return
    if mass == 0.0:
        warnings.warn(
            f"link '{link}' in {where} has zero mass but a non-zero inertia (principal moments "
            f"{', '.join(f'{m:.3g}' for m in moments)} kg m^2); Pinocchio keeps the inertia",
            ModelWarning,
            stacklevel=4,  # the caller of from_urdf
        )
    tol = INERTIA_RTOL * scale + INERTIA_ATOL
    if moments[0] < -tol:
        raise RobotModelError(
            f"link '{link}' in {where} has an inertia that is not positive semi-definite: principal "
            f"moments {', '.join(f'{m:.4g}' for m in moments)} kg m^2 (ixx ixy ixz iyy iyz izz = "
            f"{' '.join(map(repr, inertial.inertia))})"
        )
    if moments[0] + moments[1] < moments[2] - tol:
        listed = ", ".join(f"{m:.4g}" for m in moments)
        warnings.warn(
            f"link '{link}' in {where} has principal moments of inertia {listed} kg m^2 that break "
            f"the triangle inequality I1 + I2 >= I3 (no rigid body has them); used as given",
            ModelWarning,
            stacklevel=4,  # the caller of from_urdf
        )


def check_inertials(tree: UrdfTree, moving: Sequence[str]) -> None:
    """`check_inertial` on the links of `moving` that have an `<inertial>` (see there).

    Args:
        tree: the URDF's tree.
        moving: the links that move with the chain (`tree.subtree` of its first joint's child).
    """
    for link in moving:
        if link in tree.inertials:
            check_inertial(tree.inertials[link], tree.path.name)
