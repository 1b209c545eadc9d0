"""The evaluation wing: baseline detectors, the detection campaign and the paper's example."""

from .baselines import DirectResidual, MomentumObserver, observer_model, scaled_model
from .campaign import CampaignConfig, preset, read_csv, run_campaign
from .reproduce import ExampleSettings, reproduce, run_example, summary_table

__all__ = [
    "CampaignConfig",
    "DirectResidual",
    "ExampleSettings",
    "MomentumObserver",
    "observer_model",
    "preset",
    "read_csv",
    "reproduce",
    "run_campaign",
    "run_example",
    "scaled_model",
    "summary_table",
]
