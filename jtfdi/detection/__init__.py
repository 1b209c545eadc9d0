"""The detection wing: thresholds, rotor- and link-side observers, friction, events, batch diagnosis."""

from .calibration import Calibration, CalibrationError, RotorCalibration, calibrate
from .design import Design, design
from .diagnose import Diagnosis, Evidence, Incident, LinkSetup, classify, declared_options, diagnose
from .events import Episode, FaultEvent, settling_time, signature
from .friction import FrictionModel, Identification, ResidualStats, identify
from .link import (
    Contact,
    LinkCalibration,
    LinkObserver,
    LinkResidual,
    LinkStep,
    SlowBias,
    calibrate_residuals,
    find_contacts,
    residual_from_signal,
)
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
    "Contact",
    "Design",
    "Detector",
    "Diagnosis",
    "Episode",
    "Evidence",
    "FaultEvent",
    "FrictionModel",
    "Identification",
    "Incident",
    "LinkCalibration",
    "LinkObserver",
    "LinkResidual",
    "LinkSetup",
    "LinkStep",
    "ResidualStats",
    "Restart",
    "RotorCalibration",
    "SlowBias",
    "Step",
    "ThresholdConstants",
    "ThresholdSchedule",
    "calibrate",
    "calibrate_residuals",
    "cascade_constants",
    "classify",
    "declared_options",
    "design",
    "diagnose",
    "find_contacts",
    "identify",
    "residual_from_signal",
    "settling_time",
    "signature",
    "threshold_constants",
]
