"""The link side: a momentum observer on the measured `tau_J` and what `diagnose` builds around it.

Lowest first: `parameters` (`identify_link`, the links' inertial parameters), `_kernel` (the
compiled pass), `observer` (`LinkObserver`, bias tracking, velocity estimation). Modules of
the wing import these submodules, never this package's names.
"""

from .observer import (
    Contact,
    LinkCalibration,
    LinkObserver,
    LinkResidual,
    LinkStep,
    SlowBias,
    calibrate_link,
    calibrate_residuals,
    difference_velocity,
    find_contacts,
    residual_from_signal,
)
from .parameters import LinkFit, LinkParameters, identify_link

__all__ = [
    "Contact",
    "LinkCalibration",
    "LinkFit",
    "LinkObserver",
    "LinkParameters",
    "LinkResidual",
    "LinkStep",
    "SlowBias",
    "calibrate_link",
    "calibrate_residuals",
    "difference_velocity",
    "find_contacts",
    "identify_link",
    "residual_from_signal",
]
