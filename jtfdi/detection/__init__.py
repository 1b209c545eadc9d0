"""The detection wing: thresholds, rotor-side observer, signatures and events, batch diagnosis, friction."""

from .diagnose import Diagnosis, diagnose
from .events import FaultEvent, settling_time, signature
from .friction import FrictionModel, Identification, ResidualStats, identify
from .observer import Detector, Step
from .thresholds import ThresholdConstants, ThresholdSchedule, threshold_constants

__all__ = [
    "Detector",
    "Diagnosis",
    "FaultEvent",
    "FrictionModel",
    "Identification",
    "ResidualStats",
    "Step",
    "ThresholdConstants",
    "ThresholdSchedule",
    "diagnose",
    "identify",
    "settling_time",
    "signature",
    "threshold_constants",
]
