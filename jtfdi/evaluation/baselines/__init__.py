"""Baseline fault detectors to compare jtfdi with: the momentum observer and the direct residual."""

from ._common import BaselineAlarm, BaselineEvent, BaselineResult
from .direct import DirectResidual
from .momentum import MomentumObserver, observer_model, scaled_model

__all__ = [
    "BaselineAlarm",
    "BaselineEvent",
    "BaselineResult",
    "DirectResidual",
    "MomentumObserver",
    "observer_model",
    "scaled_model",
]
