"""The detection wing: thresholds, the rotor-side observer, signatures and events, batch diagnosis."""

from .diagnose import Diagnosis, diagnose
from .events import FaultEvent, settling_time, signature
from .observer import Detector, Step
from .thresholds import ThresholdConstants, ThresholdSchedule, threshold_constants

__all__ = [
    "Detector",
    "Diagnosis",
    "FaultEvent",
    "Step",
    "ThresholdConstants",
    "ThresholdSchedule",
    "diagnose",
    "settling_time",
    "signature",
    "threshold_constants",
]
