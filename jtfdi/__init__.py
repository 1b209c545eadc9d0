"""jtfdi: fault detection and isolation for manipulators with joint torque sensors.

The method of "Fault Diagnosis in Robotic Manipulators using Joint Torque
Sensing" (rotor model `J d/dt(T(q) qd) = tau_m - tau_J + f`, 2n-order observer,
guaranteed thresholds, signatures), corrected as in the ERRATA, for any serial
URDF.

The top level holds what a user calls or catches (`__all__`, 30 names): a robot
(`load`, `from_urdf`, `Robot`), logs (`load_log`, `Log`), simulation (`simulate`,
`Noise`, the common faults, `ExternalForce`), detection (`Detector`, `diagnose`,
`Diagnosis`, `FaultEvent`, `design`, `calibrate`, `Calibration`, `identify`,
`FrictionModel`) and the errors. Everything else is reached through its wing,
lowest first (docs/ARCHITECTURE.md): `jtfdi.model`, `jtfdi.io`,
`jtfdi.simulation`, `jtfdi.detection`, `jtfdi.views`, `jtfdi.evaluation`,
`jtfdi.live` and `jtfdi.exceptions`. `import jtfdi` loads neither matplotlib
nor meshcat: the views and the live wing are imported on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

from . import exceptions as exceptions
from .detection.calibration import Calibration, calibrate
from .detection.diagnose import Diagnosis, diagnose
from .detection.events import FaultEvent
from .detection.friction import FrictionModel, identify
from .detection.rotor.design import design
from .detection.rotor.detector import Detector
from .exceptions import (
    CalibrationError,
    GainError,
    InputError,
    JtfdiError,
    LogError,
    ModelWarning,
    RobotModelError,
)
from .io.log import Log, load_log
from .model.registry import known_robots, load
from .model.robot import Robot, from_urdf
from .simulation.contacts import ExternalForce
from .simulation.faults import IntermittentFault, RampFault, SineFault, StepFault
from .simulation.noise import Noise
from .simulation.simulate import simulate

__version__ = "0.1.0"

_WINGS = ("model", "io", "simulation", "detection", "views", "evaluation", "live")


def __getattr__(name: str) -> Any:
    if name in _WINGS:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(
        f"module 'jtfdi' has no attribute {name!r}; the top level holds jtfdi.__all__, the rest is "
        f"in a wing: {', '.join('jtfdi.' + w for w in _WINGS)}, jtfdi.exceptions"
    )


__all__ = [
    "Calibration",
    "CalibrationError",
    "Detector",
    "Diagnosis",
    "ExternalForce",
    "FaultEvent",
    "FrictionModel",
    "GainError",
    "InputError",
    "IntermittentFault",
    "JtfdiError",
    "Log",
    "LogError",
    "ModelWarning",
    "Noise",
    "RampFault",
    "Robot",
    "RobotModelError",
    "SineFault",
    "StepFault",
    "__version__",
    "calibrate",
    "design",
    "diagnose",
    "from_urdf",
    "identify",
    "known_robots",
    "load",
    "load_log",
    "simulate",
]
