"""The rotor side: the paper's observer on the motor torque, its thresholds, gains and batch solve.

Lowest first: `thresholds` (the guaranteed bounds), `design` (the gains), `_foh` and
`_kernel` (the discretisation and the compiled step): the rotor side's arithmetic, which
imports nothing of the wing; then `detector` (`Detector`, the streaming observer, which
needs the events, the friction and the calibration type) and `batch` (the same over a
whole log, for `diagnose`). This package loads only the arithmetic; `Detector`, `Restart`,
`Step` and `foh_matrices` load on first use, so that a module below the detector may
import `rotor.thresholds` (tests/test_architecture.py). Modules of the wing import the
submodules, never this package's names.
"""

from typing import TYPE_CHECKING, Any

from .design import Design, GainChoice, calibrated_gain, design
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

if TYPE_CHECKING:
    from .detector import Detector, Restart, Step, foh_matrices

#: Names of the detector, above the arithmetic: loaded on first use (`__getattr__`).
_DETECTOR = ("Detector", "Restart", "Step", "foh_matrices")


def __getattr__(name: str) -> Any:
    if name in _DETECTOR:
        from . import detector

        return getattr(detector, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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
