"""The detection wing: thresholds, rotor- and link-side observers, signatures and events, batch diagnosis."""

from .diagnose import Diagnosis, diagnose
from .events import FaultEvent, settling_time, signature
from .link import (
    Contact,
    LinkCalibration,
    LinkObserver,
    LinkResidual,
    LinkStep,
    SlowBias,
    calibrate_link,
    find_contacts,
    residual_from_signal,
)
from .observer import Detector, Step
from .thresholds import ThresholdConstants, ThresholdSchedule, threshold_constants

__all__ = [
    "Contact",
    "Detector",
    "Diagnosis",
    "FaultEvent",
    "LinkCalibration",
    "LinkObserver",
    "LinkResidual",
    "LinkStep",
    "SlowBias",
    "Step",
    "ThresholdConstants",
    "ThresholdSchedule",
    "calibrate_link",
    "diagnose",
    "find_contacts",
    "residual_from_signal",
    "settling_time",
    "signature",
    "threshold_constants",
]
