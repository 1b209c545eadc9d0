"""Figures of a diagnosis: residuals with their thresholds and the signatures (the paper's Figs. 2-4)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..exceptions import JtfdiError

if TYPE_CHECKING:
    from ..detection.diagnose import Diagnosis


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt
    except ImportError as err:  # pragma: no cover - matplotlib is a dependency
        raise JtfdiError("figures need matplotlib: `pip install matplotlib`") from err
    return plt


def plot_diagnosis(
    diagnosis: Diagnosis,
    *,
    path: str | Path | None = None,
    title: str | None = None,
    fault_time: float | None = None,
) -> Any:
    """Draw each joint's residual with +-l_i(t) (left) and its signature r_i (right).

    With the link side (`Diagnosis.link`), a third column: its residual `r_i - b_i`
    with +-threshold and the contacts shaded; when the rotor side did not run
    (`Diagnosis.sides == ("link",)`), that column alone.

    Args:
        diagnosis: the diagnosis.
        path: file to save to (format from the suffix); not saved if None.
        title: figure title.
        fault_time: vertical line at the fault's onset [s].

    Returns:
        The matplotlib Figure.
    """
    plt = _pyplot()
    d = diagnosis
    n = len(d.joint_names)
    rotor = "rotor" in d.sides
    ratios = ([3, 1] if rotor else []) + ([3] if d.link is not None else [])
    fig, axes = plt.subplots(
        n,
        len(ratios),
        figsize=(4.0 * sum(ratios) / 1.3, 1.9 * n + 0.8),
        sharex=True,
        squeeze=False,
        gridspec_kw={"width_ratios": ratios},
    )
    if d.link is not None:
        _link_column(d, axes[:, -1], fault_time)
    if rotor:
        _rotor_columns(d, axes[:, :2], fault_time)
    for a in axes[-1]:
        a.set_xlabel("t [s]")
    events = ", ".join(f"{e.joint_name} at {e.t:.3f} s (f ~ {e.amplitude:.3g} N m)" for e in d.events)
    head = title or f"{d.robot}: residuals and signatures"
    found = f"events: {events or 'none'}" if rotor else "rotor side not run (no tau_m)"
    if d.link is not None:
        found += f"; contacts: {len(d.contacts)}"
    fig.suptitle(f"{head}\n{found}", fontsize=10)
    fig.tight_layout()
    if path is not None:
        fig.savefig(Path(path), dpi=110)
    return fig


def _link_column(d: Diagnosis, axes: Any, fault_time: float | None) -> None:
    """The link side's `r_i - b_i` with +-threshold per joint, contacts shaded."""
    link = d.link
    assert link is not None
    x = link.corrected
    given = link.threshold if link.threshold is not None else link.bound
    thr = np.broadcast_to(np.asarray(np.inf if given is None else given, dtype=float), x.shape)
    for i, ax in enumerate(axes):
        ax.plot(link.t, x[:, i], color="C1", lw=1.0, label=f"$r_{{{i + 1}}} - b_{{{i + 1}}}$")
        ax.plot(link.t, thr[:, i], color="C3", lw=0.9, ls="--", label="$\\pm$ threshold")
        ax.plot(link.t, -thr[:, i], color="C3", lw=0.9, ls="--")
        for c in d.contacts:
            ax.axvspan(c.start, c.end, color="C1", alpha=0.15, lw=0)
        if fault_time is not None:
            ax.axvline(fault_time, color="0.5", lw=0.8, ls=":")
        ax.set_ylabel("link [N m]")
        ax.grid(alpha=0.3)
        if i == 0:
            ax.legend(loc="upper left", fontsize=8, ncol=2)
        name = d.joint_names[i]
        ax.text(0.99, 0.92, name, transform=ax.transAxes, ha="right", va="top", fontsize=8, color="0.3")


def _rotor_columns(d: Diagnosis, axes: Any, fault_time: float | None) -> None:
    """The rotor side's residual with +-l_i(t) and the signatures, per joint."""
    n = len(d.joint_names)
    measured = d.s is not None
    unit = "rad/s" if measured else "rad"
    sym = "s" if measured else r"\tilde q"
    for i in range(n):
        ax, ax_r = axes[i]
        ax.plot(d.t, d.residual[:, i], color="C0", lw=1.0, label=f"${sym}_{{{i + 1}}}$")
        ax.plot(d.t, d.threshold[:, i], color="C3", lw=0.9, ls="--", label=r"$\pm \ell_i(t)$")
        ax.plot(d.t, -d.threshold[:, i], color="C3", lw=0.9, ls="--")
        ax.set_ylabel(f"${sym}_{{{i + 1}}}$ [{unit}]")
        ax.grid(alpha=0.3)
        ax_r.step(d.t, d.r[:, i].astype(float), where="post", color="C2", lw=1.2)
        ax_r.set_ylim(-0.15, 1.15)
        ax_r.set_yticks([0, 1])
        ax_r.set_ylabel(f"$r_{{{i + 1}}}$")
        ax_r.grid(alpha=0.3)
        for a in (ax, ax_r):
            if fault_time is not None:
                a.axvline(fault_time, color="0.5", lw=0.8, ls=":")
        if i == 0:
            ax.legend(loc="upper left", fontsize=8, ncol=2)
        ax.text(
            0.99,
            0.92,
            d.joint_names[i],
            transform=ax.transAxes,
            ha="right",
            va="top",
            fontsize=8,
            color="0.3",
        )


def close(fig: Any) -> None:
    """Release a figure's memory."""
    _pyplot().close(fig)
