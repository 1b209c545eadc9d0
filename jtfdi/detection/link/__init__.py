"""The link side: a momentum observer on the measured `tau_J` and what `diagnose` builds around it.

Lowest first: `parameters` (`identify_link`, the links' inertial parameters), `bias` (the
slow bias, `SlowBias`), `contacts` (episodes, peaks, the touched link), `thresholds`
(`LinkCalibration`, learned), `_kernel` (the compiled pass), `observer` (`LinkObserver`,
the residual); these import only `masks` of the wing. Then `setup`: how `diagnose` builds
and runs the link side and classifies its episodes, above `classification`; its names
load on first use (`__getattr__`), so that importing any module of this package never
loads the classification. Modules of the wing import the submodules, never this
package's names.
"""

from typing import TYPE_CHECKING, Any

from .bias import SlowBias
from .contacts import Contact, find_contacts
from .observer import (
    LinkObserver,
    LinkResidual,
    LinkStep,
    calibrate_link,
    difference_velocity,
    residual_from_signal,
)
from .parameters import LinkFit, LinkParameters, identify_link
from .thresholds import LinkCalibration, calibrate_residuals

if TYPE_CHECKING:
    from .setup import LinkSetup, centred_difference_velocity, diagnosis_sides, link_observer

#: Names of `setup`, above the classification: loaded on first use.
_SETUP = ("LinkSetup", "centred_difference_velocity", "diagnosis_sides", "link_observer")


def __getattr__(name: str) -> Any:
    if name in _SETUP:
        from . import setup

        return getattr(setup, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "Contact",
    "LinkCalibration",
    "LinkFit",
    "LinkObserver",
    "LinkParameters",
    "LinkResidual",
    "LinkSetup",
    "LinkStep",
    "SlowBias",
    "calibrate_link",
    "calibrate_residuals",
    "centred_difference_velocity",
    "diagnosis_sides",
    "difference_velocity",
    "find_contacts",
    "identify_link",
    "link_observer",
    "residual_from_signal",
]
