"""Random serial arms as URDF: the chains that check jtfdi on arms nobody has tested, and benchmark it.

`random_chain_urdf(n, seed=...)` writes a chain of `n` revolute (or
continuous) joints with random unit axes, some parallel to their predecessor,
random link offsets and joint-frame orientations, plausible link masses and
inertias, joint limits, one `<transmission>` per joint and visual cylinders.
`random_chain(n, seed=...)` turns it into a `jtfdi.Robot`.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..exceptions import InputError
from .robot import Robot, from_urdf
from .rotors import RotorSpec

#: Gear ratios drawn for the transmissions: harmonic drives of both signs. (A chain mixing N = 1
#: and N = 100 spans J = N^2 Jr over 1e4: the per-joint thresholds handle it, the paper's eq. (40)
#: does not; pass `gear_ratio=` to `random_chain` for such chains.)
REDUCTIONS = (50.0, 100.0, -100.0, -50.0)

#: Density of the links' solid boxes [kg/m^3] (aluminium), so masses follow the sizes.
_DENSITY = 2700.0


def _fmt(x: float) -> str:
    # repr() round-trips a float exactly, so the file is the model, not an approximation of it.
    return repr(float(x))


def _vec(v: np.ndarray) -> str:
    return " ".join(_fmt(x) for x in v)


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _axis(rng: np.random.Generator) -> np.ndarray:
    """A random unit axis; a third of them along a signed principal axis (Pinocchio's RX/RY/RZ)."""
    if rng.random() < 1.0 / 3.0:
        a = np.zeros(3)
        a[rng.integers(3)] = rng.choice((-1.0, 1.0))
        return a
    return _unit(rng)


def _rpy_pointing(d: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw of a rotation whose z axis is the unit vector `d` (for a cylinder)."""
    z = d / np.linalg.norm(d)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    R = np.column_stack((x, np.cross(z, x), z))
    return np.asarray(pin.rpy.matrixToRpy(R))


def _link_inertial(rng: np.random.Generator, offset: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass [kg], centre of mass [m] and inertia tensor about it [kg m^2] of a link.

    The link is a solid box as long as the offset to the next joint, at a
    random orientation: a box's principal moments are positive and satisfy
    the triangle inequality strictly, and a rotation keeps both.
    """
    length = max(float(np.linalg.norm(offset)), 0.05)
    sides = np.array([length, rng.uniform(0.03, 0.08), rng.uniform(0.03, 0.08)])
    mass = _DENSITY * float(np.prod(sides)) * rng.uniform(0.3, 0.6)  # hollow-ish: 30-60 % full
    a2, b2, c2 = sides**2
    principal = mass / 12.0 * np.array([b2 + c2, a2 + c2, a2 + b2])
    R = np.asarray(pin.rpy.rpyToMatrix(*rng.uniform(-np.pi, np.pi, 3)))
    inertia = R @ np.diag(principal) @ R.T
    com = offset * rng.uniform(0.3, 0.7) + rng.normal(scale=0.005, size=3)
    return mass, com, 0.5 * (inertia + inertia.T)


def random_chain_urdf(
    n: int,
    *,
    seed: int = 0,
    path: str | Path | None = None,
    parallel_fraction: float = 0.3,
    continuous_fraction: float = 0.0,
) -> str:
    """URDF text of a random serial chain of `n` revolute joints.

    Links `base_link`, `link1` .. `link{n}`, then a fixed `tool` link; joints
    `joint1` .. `joint{n}`. Each joint frame has a random offset (0.05-0.3 m)
    and orientation from its parent link; its axis is a random unit vector
    (a third along a signed principal axis), or, with probability
    `parallel_fraction`, parallel (either sign) to the previous joint's axis,
    so that `T_{k,k-1} = +-1/N_k` for every `q`. Each link is a solid box
    along the offset to the next joint (mass and inertia from its size;
    inertias positive definite and satisfying the triangle inequality) with
    a visual cylinder. Joints have limits within [-3.1, 3.1] rad, or are
    continuous with probability `continuous_fraction`. Each joint has a
    `SimpleTransmission` whose `mechanicalReduction` is drawn from
    `REDUCTIONS`. The same arguments always give the same text.

    Args:
        n: number of joints (>= 1).
        seed: seed of the random generator.
        path: if given, the file the URDF is written to.
        parallel_fraction: probability that a joint (after the first) is parallel to the previous one.
        continuous_fraction: probability that a joint is continuous (no position limits).

    Returns:
        The URDF text.

    Raises:
        InputError: `n` < 1 or a fraction outside [0, 1].
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise InputError(f"`n` must be an integer >= 1, got {n!r}")
    for label, frac in (
        ("parallel_fraction", parallel_fraction),
        ("continuous_fraction", continuous_fraction),
    ):
        if not 0.0 <= frac <= 1.0:
            raise InputError(f"`{label}` must be in [0, 1], got {frac!r}")
    n = int(n)
    rng = np.random.default_rng(seed)
    name = f"random_chain_n{n}_seed{seed}"

    # Joint frames relative to their parent link: offset, orientation, axis.
    offsets = [np.array([0.0, 0.0, rng.uniform(0.05, 0.15)])]
    offsets += [_unit(rng) * rng.uniform(0.05, 0.3) for _ in range(n - 1)]
    tool_offset = _unit(rng) * rng.uniform(0.05, 0.15)
    rpys = [rng.uniform(-np.pi, np.pi, 3) for _ in range(n)]
    axes: list[np.ndarray] = []
    parallel = [False] * n
    for k in range(n):
        if k > 0 and rng.random() < parallel_fraction:
            # Parallel to joint k-1 for every q: joint k's frame sits on link k-1, which turns
            # about axes[k-1]; so axes[k] = +-R(rpy_k)^T axes[k-1] in joint k's own frame.
            R = np.asarray(pin.rpy.rpyToMatrix(*rpys[k]))
            axes.append(rng.choice((-1.0, 1.0)) * (R.T @ axes[k - 1]))
            parallel[k] = True
        else:
            axes.append(_axis(rng))
    continuous = [bool(rng.random() < continuous_fraction) for _ in range(n)]
    reductions = [float(rng.choice(REDUCTIONS)) for _ in range(n)]

    lines = [
        '<?xml version="1.0"?>',
        f"<!-- Generated by jtfdi.model.random_chain_urdf(n={n}, seed={seed}, "
        f"parallel_fraction={parallel_fraction}, continuous_fraction={continuous_fraction}).",
        "     Parallel to the previous joint: "
        + (", ".join(f"joint{k + 1}" for k in range(n) if parallel[k]) or "none")
        + ". Masses and inertias: solid aluminium boxes, 30-60 % full (assumed). -->",
        f'<robot name="{name}">',
        '  <material name="grey"><color rgba="0.6 0.6 0.6 1"/></material>',
        '  <material name="blue"><color rgba="0.2 0.4 0.8 1"/></material>',
        '  <link name="base_link">',
        "    <visual>",
        f'      <origin xyz="0 0 {_fmt(offsets[0][2] / 2)}"/>',
        f'      <geometry><cylinder radius="0.06" length="{_fmt(offsets[0][2])}"/></geometry>',
        '      <material name="grey"/>',
        "    </visual>",
        "  </link>",
    ]
    for k in range(n):  # the links, then the joints: the order of the random draws is the text's
        lines += _link_lines(rng, k + 1, offsets[k + 1] if k + 1 < n else tool_offset)
    lines.append('  <link name="tool"/>')
    for k in range(n):
        lines += _joint_lines(rng, k + 1, continuous[k], offsets[k], rpys[k], axes[k])
    lines += [
        '  <joint name="tool_joint" type="fixed">',
        f'    <parent link="link{n}"/>',
        '    <child link="tool"/>',
        f'    <origin xyz="{_vec(tool_offset)}"/>',
        "  </joint>",
    ]
    for k in range(n):
        lines += [
            f'  <transmission name="joint{k + 1}_trans">',
            "    <type>transmission_interface/SimpleTransmission</type>",
            f'    <joint name="joint{k + 1}">'
            "<hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface></joint>",
            f'    <actuator name="motor{k + 1}">'
            f"<mechanicalReduction>{_fmt(reductions[k])}</mechanicalReduction></actuator>",
            "  </transmission>",
        ]
    lines.append("</robot>")
    text = "\n".join(lines) + "\n"
    if path is not None:
        Path(path).write_text(text)
    return text


def _link_lines(rng: np.random.Generator, index: int, nxt: np.ndarray) -> list[str]:
    """URDF lines of link `index`: a solid box towards the next joint at `nxt` [m], with a visual rod."""
    mass, com, inertia = _link_inertial(rng, nxt)
    length = float(np.linalg.norm(nxt))
    return [
        f'  <link name="link{index}">',
        "    <inertial>",
        f'      <origin xyz="{_vec(com)}"/>',
        f'      <mass value="{_fmt(mass)}"/>',
        f'      <inertia ixx="{_fmt(inertia[0, 0])}" ixy="{_fmt(inertia[0, 1])}" '
        f'ixz="{_fmt(inertia[0, 2])}" iyy="{_fmt(inertia[1, 1])}" '
        f'iyz="{_fmt(inertia[1, 2])}" izz="{_fmt(inertia[2, 2])}"/>',
        "    </inertial>",
        "    <visual>",
        f'      <origin xyz="{_vec(nxt / 2)}" rpy="{_vec(_rpy_pointing(nxt))}"/>',
        f'      <geometry><cylinder radius="{_fmt(rng.uniform(0.02, 0.05))}" '
        f'length="{_fmt(length)}"/></geometry>',
        '      <material name="blue"/>',
        "    </visual>",
        "  </link>",
    ]


def _joint_lines(
    rng: np.random.Generator,
    index: int,
    continuous: bool,
    offset: np.ndarray,
    rpy: np.ndarray,
    axis: np.ndarray,
) -> list[str]:
    """URDF lines of joint `index` (revolute with random limits, or continuous) on link `index - 1`."""
    kind = "continuous" if continuous else "revolute"
    effort, velocity = rng.uniform(5.0, 200.0), rng.uniform(1.0, 4.0)
    if continuous:
        limit = f'<limit effort="{_fmt(effort)}" velocity="{_fmt(velocity)}"/>'
    else:
        lower, upper = -rng.uniform(1.5, 3.1), rng.uniform(1.5, 3.1)
        limit = (
            f'<limit lower="{_fmt(lower)}" upper="{_fmt(upper)}" '
            f'effort="{_fmt(effort)}" velocity="{_fmt(velocity)}"/>'
        )
    parent = "base_link" if index == 1 else f"link{index - 1}"
    return [
        f'  <joint name="joint{index}" type="{kind}">',
        f'    <parent link="{parent}"/>',
        f'    <child link="link{index}"/>',
        f'    <origin xyz="{_vec(offset)}" rpy="{_vec(rpy)}"/>',
        f'    <axis xyz="{_vec(axis)}"/>',
        f"    {limit}",
        "  </joint>",
    ]


def random_chain(
    n: int,
    seed: int = 0,
    *,
    rotor_inertia: RotorSpec = 5e-5,
    gear_ratio: RotorSpec = None,
    parallel_fraction: float = 0.3,
    continuous_fraction: float = 0.0,
) -> Robot:
    """The `Robot` of `random_chain_urdf(n, seed=seed, ...)`, through `jtfdi.from_urdf`.

    Gear ratios come from the URDF's transmissions unless `gear_ratio` is given. The file is written to
    `<tempdir>/jtfdi-synthetic/`, named by a hash of its text, and kept, so
    that `robot.urdf_path` stays readable and repeated calls reuse it.

    Args:
        n: number of joints (>= 1).
        seed: seed of the random generator.
        rotor_inertia: rotor polar inertia `Jr` of every joint [kg m^2] (scalar, sequence or mapping).
        gear_ratio: gear ratios `N` (scalar, sequence or mapping), instead of the transmissions'.
        parallel_fraction: see `random_chain_urdf`.
        continuous_fraction: see `random_chain_urdf`.

    Returns:
        The robot, chain `joint1` .. `joint{n}` from `base_link` to `tool`.
    """
    text = random_chain_urdf(
        n, seed=seed, parallel_fraction=parallel_fraction, continuous_fraction=continuous_fraction
    )
    folder = Path(tempfile.gettempdir()) / "jtfdi-synthetic"
    folder.mkdir(exist_ok=True)
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    path = folder / f"random_chain_n{n}_seed{seed}_{digest}.urdf"
    if not path.is_file() or path.read_text() != text:
        # Write then rename: concurrent processes never read a half-written file.
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".urdf.tmp")
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    return from_urdf(path, tip="tool", rotor_inertia=rotor_inertia, gear_ratio=gear_ratio)
