"""The model wing: a URDF becomes a `Robot` (rotor data, joint axes, T(q), Td(q, v), workspace bounds)."""

from .bounds import Bounds, workspace_bounds
from .kinematics import AxisChain, Kinematics
from .registry import example_robot_data_dir, known_robots, load
from .robot import JointLimits, Robot, from_urdf
from .rotors import RotorData
from .synthetic import random_chain, random_chain_urdf
from .urdf import UrdfTree, read_urdf

__all__ = [
    "AxisChain",
    "Bounds",
    "JointLimits",
    "Kinematics",
    "Robot",
    "RotorData",
    "UrdfTree",
    "example_robot_data_dir",
    "from_urdf",
    "known_robots",
    "load",
    "random_chain",
    "random_chain_urdf",
    "read_urdf",
    "workspace_bounds",
]
