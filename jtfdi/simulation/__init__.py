"""The simulation wing: the exact plant, motion control, faults, contacts and noise, sampled into a `Log`."""

from .contacts import ExternalForce
from .control import ComputedTorque, SineReference
from .faults import CustomFault, IntermittentFault, RampFault, SineFault, StepFault, fault_signals
from .noise import Noise
from .payload import Payload, with_payload
from .plant import AugmentedModel, Plant
from .simulate import simulate

__all__ = [
    "AugmentedModel",
    "ComputedTorque",
    "CustomFault",
    "ExternalForce",
    "IntermittentFault",
    "Noise",
    "Payload",
    "Plant",
    "RampFault",
    "SineFault",
    "SineReference",
    "StepFault",
    "fault_signals",
    "simulate",
    "with_payload",
]
