"""The detection wing: thresholds, rotor- and link-side observers, friction, events, batch diagnosis."""

from .calibration import Calibration, CalibrationError, RotorCalibration, calibrate
from .classification import Evidence, Incident, classify
from .design import Design, GainChoice, calibrated_gain, design
from .diagnose import Diagnosis, LinkSetup, declared_options, diagnose
from .events import Episode, FaultEvent, settling_time, signature
from .friction import (
    FrictionModel,
    Identification,
    ResidualStats,
    TorqueLag,
    align_torque,
    estimate_lag,
    identify,
)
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
from .link_parameters import LinkFit, LinkParameters, identify_link
from .observer import Detector, Restart, Step
from .settings import DetectorSettings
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
    "DetectorSettings",
    "Diagnosis",
    "Episode",
    "Evidence",
    "FaultEvent",
    "FrictionModel",
    "GainChoice",
    "Identification",
    "Incident",
    "LinkCalibration",
    "LinkFit",
    "LinkObserver",
    "LinkParameters",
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
    "TorqueLag",
    "align_torque",
    "calibrate",
    "calibrate_residuals",
    "calibrated_gain",
    "cascade_constants",
    "classify",
    "declared_options",
    "design",
    "diagnose",
    "estimate_lag",
    "find_contacts",
    "identify",
    "identify_link",
    "residual_from_signal",
    "settling_time",
    "signature",
    "threshold_constants",
]
