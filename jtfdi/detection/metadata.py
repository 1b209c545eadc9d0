"""What a log declares about its own samples: noise bound, encoder resolution, torque timing.

The log-metadata policy of `diagnose` and the link side (`declared_options`): a log of
`jtfdi.simulate` records the bounds of its noise and its encoder; a recorded log may
carry the same keys. Lowest in the wing with `masks`: it reads a log's metadata and
imports nothing of the wing.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np

from .._checks import describe_bound
from ..exceptions import LogError, ModelWarning


def declared_options(log: Any) -> dict[str, Any]:
    """Detector settings a log declares in its metadata: noise bound, encoder resolution, timing.

    `jtfdi.simulate` records them (`noise_bound` = bounds of the torque-sensor and
    motor noise, `q_resolution` = 2 pi / encoder counts, `torque_timing`); a recorded
    log may carry the same keys. Gaussian noise has no bound: its log declares the
    bounded part only, and this warns.

    Raises:
        LogError: a declared value is not a number (or list of numbers), e.g. `noise_bound: "lots"`.
    """
    try:
        return _declared_options(log)
    except (TypeError, ValueError) as err:
        if isinstance(err, LogError):
            raise
        raise LogError(f"the log's metadata is malformed: {err}") from err


def _number(meta: Mapping, key: str, *, scalar: bool = False) -> Any:
    """`meta[key]` as a float, or a float array when a list (a per-joint value)."""
    value = meta[key]
    if isinstance(value, (list, tuple)) and not scalar:
        try:
            return np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            pass
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    raise LogError(f"the log's metadata `{key}` must be a number or a list of numbers, got {value!r}")


def _declared_options(log: Any) -> dict[str, Any]:
    meta = getattr(log, "metadata", None) or {}
    out: dict[str, Any] = {}
    if meta.get("torque_timing") is not None:
        out["torque_timing"] = meta["torque_timing"]
    noise = meta.get("noise") if isinstance(meta.get("noise"), Mapping) else {}
    if meta.get("noise_bound") is not None:
        out["noise_bound"] = _number(meta, "noise_bound")
    elif noise:
        out["noise_bound"] = _number({"torque_bound": 0.0, **noise}, "torque_bound", scalar=True) + _number(
            {"motor_bound": 0.0, **noise}, "motor_bound", scalar=True
        )
    if noise and (
        _number({"torque_std": 0.0, **noise}, "torque_std", scalar=True) > 0
        or _number({"motor_std": 0.0, **noise}, "motor_std", scalar=True) > 0
    ):
        warnings.warn(
            "the log's noise is partly Gaussian, which no bound covers: the declared noise bound is "
            f"its bounded part ({describe_bound(out.get('noise_bound', 0.0), 'N m')}); "
            "pass `noise_bound=` or calibrate",
            ModelWarning,
            stacklevel=4,
        )
    if meta.get("q_resolution") is not None:
        resolution = _number(meta, "q_resolution")  # a list stays a list, as the metadata had it
        out["q_resolution"] = resolution.tolist() if isinstance(resolution, np.ndarray) else resolution
    elif noise and noise.get("encoder_counts") is not None:
        counts = _number(noise, "encoder_counts")
        out["q_resolution"] = (
            (2.0 * math.pi / counts).tolist() if np.ndim(counts) else 2.0 * math.pi / float(counts)
        )
    return out
