"""Edits of a recorded log that studies and users need: a stretch of rows, a step added to `tau_m`."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from ..exceptions import InputError
from .log import Log

#: The per-sample arrays of a `Log` (besides `t` and `extra`).
PER_SAMPLE = (
    "q",
    "tau_m",
    "tau_J",
    "qd",
    "q_true",
    "v_true",
    "tau_J_true",
    "f",
    "f_sensor",
    "tau_m_noise",
    "tau_ext_true",
)


def log_rows(log: Log, start: int, stop: int) -> Log:
    """Rows `start..stop-1` of `log`: every per-sample array and `extra` cut, times kept.

    `metadata["rows"]` records `[start, stop]` (of the log it was cut from, composed when cut again).

    Raises:
        InputError: rows outside the log, or fewer than two.
    """
    T = len(log.t)
    if not (isinstance(start, (int, np.integer)) and isinstance(stop, (int, np.integer))):
        raise InputError(f"`start` and `stop` must be row indices, got {start!r}, {stop!r}")
    if not 0 <= start < stop <= T or stop - start < 2:
        raise InputError(f"rows {start}..{stop} must lie inside the log's 0..{T}, at least two of them")
    cut = slice(int(start), int(stop))
    arrays: dict[str, Any] = {
        name: None if getattr(log, name) is None else np.asarray(getattr(log, name))[cut]
        for name in PER_SAMPLE
    }
    extra = {k: np.asarray(v)[cut] for k, v in log.extra.items()}
    base = log.metadata.get("rows", [0, T])
    meta = {**log.metadata, "rows": [int(base[0]) + int(start), int(base[0]) + int(stop)]}
    return dataclasses.replace(log, t=np.asarray(log.t)[cut], extra=extra, metadata=meta, **arrays)


def add_tau_m_step(log: Log, joint: int | str, amplitude: float, t0: float) -> Log:
    """A copy of `log` with `amplitude` added to the logged `tau_m` of one joint from `t0` on.

    The drive did not give that torque, so in the rotor equation
    `J d/dt(T qd) = tau_m - tau_J - f_fric + f` this is an actuator fault `f = -amplitude`
    from the first sample with `t >= t0` (relative tolerance 1e-12, as in `jtfdi.simulate`):
    a semi-synthetic fault on a real recording. `log.f` holds it; the label and the
    settings are in `fault_labels` and `metadata["injected_fault"]`.

    Args:
        log: a recorded log with `tau_m`.
        joint: joint index or name.
        amplitude: step added to the logged `tau_m` [N m].
        t0: onset [s], on the log's time axis.

    Raises:
        InputError: no `tau_m`, an unknown joint, a non-finite amplitude or onset, an onset
            after the log's end.
    """
    if log.tau_m is None:
        raise InputError("`log` has no `tau_m` to add a step to")
    if isinstance(joint, str):
        if joint not in log.joint_names:
            raise InputError(f"joint {joint!r} not in the log; joints are {', '.join(log.joint_names)}")
        j = log.joint_names.index(joint)
    else:
        j = int(joint)
        if not 0 <= j < log.n:
            raise InputError(f"`joint` must be in 0..{log.n - 1}, got {joint!r}")
    if not (math.isfinite(amplitude) and math.isfinite(t0)):
        raise InputError(f"`amplitude` and `t0` must be finite, got {amplitude!r}, {t0!r}")
    on = np.asarray(log.t) >= t0 - 1e-12 * max(abs(t0), 1.0)
    if not on.any():
        raise InputError(f"`t0` = {t0!r} s is after the log's end ({float(log.t[-1])!r} s)")
    tau_m = np.array(log.tau_m, dtype=float)
    tau_m[on, j] += amplitude
    f = np.zeros_like(tau_m) if log.f is None else np.array(log.f, dtype=float)
    f[on, j] -= amplitude
    name = log.joint_names[j]
    label = (
        f"step on logged tau_m of {name} (joint {j}): {amplitude:+g} N m from t0={t0:g} s "
        f"(f = {-amplitude:g})"
    )
    meta = {
        **log.metadata,
        "injected_fault": {"joint": j, "joint_name": name, "amplitude": float(amplitude), "t0": float(t0)},
    }
    return dataclasses.replace(log, tau_m=tau_m, f=f, fault_labels=(*log.fault_labels, label), metadata=meta)
