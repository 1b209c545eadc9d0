"""Figures of a diagnosis: residuals with their thresholds and the signatures (the paper's Figs. 2-4)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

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
    measured = d.s is not None
    fig, axes = plt.subplots(
        n, 2, figsize=(10, 1.9 * n + 0.8), sharex=True, squeeze=False, gridspec_kw={"width_ratios": [3, 1]}
    )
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
    for a in axes[-1]:
        a.set_xlabel("t [s]")
    events = ", ".join(f"{e.joint_name} at {e.t:.3f} s (f ~ {e.amplitude:.3g} N m)" for e in d.events)
    head = title or f"{d.robot}: residuals and signatures"
    fig.suptitle(f"{head}\nevents: {events or 'none'}", fontsize=10)
    fig.tight_layout()
    if path is not None:
        fig.savefig(Path(path), dpi=110)
    return fig


def close(fig: Any) -> None:
    """Release a figure's memory."""
    _pyplot().close(fig)
