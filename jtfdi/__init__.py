"""jtfdi: fault detection and isolation for manipulators with joint torque sensors.

The method of "Fault Diagnosis in Robotic Manipulators using Joint Torque
Sensing" (rotor model `J d/dt(T(q) qd) = tau_m - tau_J + f`, 2n-order observer,
guaranteed thresholds, signatures), corrected as in the ERRATA, for any serial
URDF.
"""

from .bounds import Bounds
from .campaign import CampaignConfig, run_campaign
from .control import ComputedTorque, SineReference
from .diagnose import Diagnosis, diagnose
from .exceptions import (
    GainError,
    InputError,
    JtfdiError,
    LogError,
    ModelWarning,
    RobotFileError,
    RobotModelError,
    RotorDataError,
    SimulationError,
)
from .faults import CustomFault, IntermittentFault, RampFault, SineFault, StepFault
from .log import Log, load_log
from .noise import Noise
from .observer import Detector, FaultEvent, Step
from .plant import AugmentedModel, Plant
from .registry import example_robot_data_dir, known_robots, load
from .robot import JointLimits, Robot, from_urdf
from .rotors import RotorData
from .simulate import simulate
from .synthetic import random_chain, random_chain_urdf
from .thresholds import ThresholdConstants
from .viz import Replay, Viewer, save_html, static_html

__version__ = "0.1.0"

__all__ = [
    "AugmentedModel",
    "Bounds",
    "CampaignConfig",
    "ComputedTorque",
    "CustomFault",
    "Detector",
    "Diagnosis",
    "FaultEvent",
    "GainError",
    "InputError",
    "IntermittentFault",
    "JointLimits",
    "JtfdiError",
    "Log",
    "LogError",
    "ModelWarning",
    "Noise",
    "Plant",
    "RampFault",
    "Replay",
    "Robot",
    "RobotFileError",
    "RobotModelError",
    "RotorData",
    "RotorDataError",
    "SimulationError",
    "SineFault",
    "SineReference",
    "Step",
    "StepFault",
    "ThresholdConstants",
    "Viewer",
    "__version__",
    "diagnose",
    "example_robot_data_dir",
    "from_urdf",
    "known_robots",
    "load",
    "load_log",
    "random_chain",
    "random_chain_urdf",
    "run_campaign",
    "save_html",
    "simulate",
    "static_html",
]
