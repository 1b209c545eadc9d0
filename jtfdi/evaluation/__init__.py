"""The evaluation wing: baselines, the detection and classification campaigns, the paper's example."""

from .baselines import DirectResidual, MomentumObserver, observer_model, scaled_model
from .campaign import (
    CAUSES,
    EXPECTED_KIND,
    CampaignConfig,
    classification_preset,
    preset,
    read_csv,
    run_campaign,
    run_classification,
)
from .reproduce import ExampleSettings, reproduce, run_example, summary_table

__all__ = [
    "CAUSES",
    "EXPECTED_KIND",
    "CampaignConfig",
    "DirectResidual",
    "ExampleSettings",
    "MomentumObserver",
    "classification_preset",
    "observer_model",
    "preset",
    "read_csv",
    "reproduce",
    "run_campaign",
    "run_classification",
    "run_example",
    "scaled_model",
    "summary_table",
]
