"""jtfdi: fault detection and isolation for manipulators with joint torque sensors.

The method of "Fault Diagnosis in Robotic Manipulators using Joint Torque
Sensing" (rotor model `J d/dt(T(q) qd) = tau_m - tau_J + f`, 2n-order observer,
guaranteed thresholds, signatures), corrected as in the ERRATA, for any serial
URDF.

The package has wings, lowest first (docs/ARCHITECTURE.md): `model` (URDF,
rotor data, Robot, kinematics, bounds), `io` (logs), `simulation` (plant,
control, faults, noise, contacts) and `detection` (thresholds, calibration,
the rotor- and link-side observers, friction, events, diagnose), `views`
(figures, MeshCat, reports) and `evaluation` (baselines, campaign, the
paper's example). This module re-exports what a user calls;
the views are imported on first use, so `import jtfdi` loads neither
matplotlib nor meshcat, and the evaluation tools are reached as
`jtfdi.evaluation.*`.
"""

from __future__ import annotations

import importlib
from typing import Any

from .detection.calibration import Calibration, CalibrationError, calibrate
from .detection.design import Design, design
from .detection.diagnose import Diagnosis, Incident, diagnose
from .detection.events import Episode, FaultEvent
from .detection.friction import FrictionModel, Identification, identify
from .detection.link import Contact, LinkCalibration, LinkObserver, LinkResidual, SlowBias
from .detection.observer import Detector, Restart, Step
from .detection.thresholds import CascadeConstants, ThresholdConstants
from .exceptions import (
    ConcurrentUseError,
    GainError,
    InputError,
    JtfdiError,
    LockError,
    LogError,
    ModelWarning,
    OutputError,
    RobotFileError,
    RobotModelError,
    RotorDataError,
    SimulationError,
)
from .io.log import Log, load_log
from .model.bounds import Bounds
from .model.registry import example_robot_data_dir, known_robots, load
from .model.robot import JointLimits, Robot, from_urdf
from .model.rotors import RotorData
from .model.synthetic import random_chain, random_chain_urdf
from .simulation.contacts import ExternalForce
from .simulation.control import ComputedTorque, SineReference
from .simulation.faults import CustomFault, IntermittentFault, RampFault, SineFault, StepFault
from .simulation.noise import Noise
from .simulation.plant import AugmentedModel, Plant
from .simulation.simulate import simulate

__version__ = "0.1.0"

#: Names of the views, imported on first use (`views.viz` needs meshcat only when drawing).
_LAZY = {
    "Replay": "views.viz",
    "Viewer": "views.viz",
    "save_html": "views.viz",
    "static_html": "views.viz",
    "replay_of": "views.viz",
    "plot_diagnosis": "views.plots",
}
_WINGS = ("model", "io", "simulation", "detection", "views", "evaluation")


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    if name in _WINGS:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'jtfdi' has no attribute {name!r}")


__all__ = [
    "AugmentedModel",
    "Bounds",
    "Calibration",
    "CalibrationError",
    "CascadeConstants",
    "ComputedTorque",
    "ConcurrentUseError",
    "Contact",
    "CustomFault",
    "Design",
    "Detector",
    "Diagnosis",
    "Episode",
    "ExternalForce",
    "FaultEvent",
    "FrictionModel",
    "GainError",
    "Identification",
    "Incident",
    "InputError",
    "IntermittentFault",
    "JointLimits",
    "JtfdiError",
    "LinkCalibration",
    "LinkObserver",
    "LinkResidual",
    "LockError",
    "Log",
    "LogError",
    "ModelWarning",
    "Noise",
    "OutputError",
    "Plant",
    "RampFault",
    "Replay",
    "Restart",
    "Robot",
    "RobotFileError",
    "RobotModelError",
    "RotorData",
    "RotorDataError",
    "SimulationError",
    "SineFault",
    "SineReference",
    "SlowBias",
    "Step",
    "StepFault",
    "ThresholdConstants",
    "Viewer",
    "__version__",
    "calibrate",
    "design",
    "diagnose",
    "example_robot_data_dir",
    "from_urdf",
    "identify",
    "known_robots",
    "load",
    "load_log",
    "plot_diagnosis",
    "random_chain",
    "random_chain_urdf",
    "replay_of",
    "save_html",
    "simulate",
    "static_html",
]
