"""The detection wing: thresholds, the rotor-side observer, signatures and events, batch diagnosis."""

from .calibration import Calibration, CalibrationError, calibrate
from .design import Design, design
from .diagnose import Diagnosis, declared_options, diagnose
from .events import Episode, FaultEvent, settling_time, signature
from .observer import Detector, Restart, Step
from .thresholds import (
    CascadeConstants,
    CascadeSchedule,
    ThresholdConstants,
    ThresholdSchedule,
    cascade_constants,
    threshold_constants,
)

__all__ = [
    "Calibration",
    "CalibrationError",
    "CascadeConstants",
    "CascadeSchedule",
    "Design",
    "Detector",
    "Diagnosis",
    "Episode",
    "FaultEvent",
    "Restart",
    "Step",
    "ThresholdConstants",
    "ThresholdSchedule",
    "calibrate",
    "cascade_constants",
    "declared_options",
    "design",
    "diagnose",
    "settling_time",
    "signature",
    "threshold_constants",
]
