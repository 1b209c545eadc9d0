"""The detection wing: fault detection and isolation from a robot's logs or samples.

By concept, lowest first (docs/ARCHITECTURE.md): masks and metadata, events, friction,
`link/`, classification, calibration, `rotor/`, diagnose.
"""

from .calibration import Calibration, CalibrationError, RotorCalibration, calibrate
from .classification import Evidence, Incident, classify
from .diagnose import Diagnosis, diagnose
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
from .link.bias import SlowBias
from .link.contacts import Contact, find_contacts
from .link.observer import LinkObserver, LinkResidual, LinkStep, residual_from_signal
from .link.parameters import LinkFit, LinkParameters, identify_link
from .link.setup import LinkSetup
from .link.thresholds import LinkCalibration, calibrate_residuals
from .metadata import declared_options
from .rotor.design import Design, GainChoice, calibrated_gain, design
from .rotor.detector import Detector, Restart, Step
from .rotor.thresholds import (
    CascadeConstants,
    CascadeSchedule,
    ThresholdConstants,
    ThresholdSchedule,
    cascade_constants,
    threshold_constants,
)
from .settings import DetectorSettings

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
