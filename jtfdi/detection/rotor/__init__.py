"""The rotor side: the paper's observer on the motor torque, its thresholds, gains and batch solve.

Lowest first: `thresholds` (the guaranteed bounds), `design` (the gains), `_foh` and
`_kernel` (the discretisation and the compiled step), `detector` (`Detector`, the streaming
observer). Modules of the wing import these submodules, never this package's names.
"""

from .design import Design, GainChoice, calibrated_gain, design
from .detector import Detector, Restart, Step, foh_matrices
from .thresholds import (
    CascadeConstants,
    CascadeSchedule,
    JumpBound,
    MonitoredSchedule,
    ThresholdConstants,
    ThresholdSchedule,
    cascade_constants,
    threshold_constants,
)

__all__ = [
    "CascadeConstants",
    "CascadeSchedule",
    "Design",
    "Detector",
    "GainChoice",
    "JumpBound",
    "MonitoredSchedule",
    "Restart",
    "Step",
    "ThresholdConstants",
    "ThresholdSchedule",
    "calibrated_gain",
    "cascade_constants",
    "design",
    "foh_matrices",
    "threshold_constants",
]
