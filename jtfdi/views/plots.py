"""Figures of a diagnosis: residuals with their thresholds and the signatures (the paper's Figs. 2-4).

What a figure shows, row i for joint i (0-based, named as in `views.labels`):

- left, the residual (`q_tilde_i`, or `s_i` with measured velocity) and its
  threshold band `+-l_i(t)`; with a calibration, the calibrated band (the one
  in force) and the guaranteed one beside it. Where a joint before i fires
  (`h_j`, j < i), eq. (27) masks joint i: the background is grey and the
  residual is drawn in grey, so that a masked residual outside its band does
  not read as a missed event;
- right, `h_i` (residual outside its band, filled) and the signature `r_i`
  (eq. 27, the line); `r_i = 0` under a filled `h_i` is the mask at work;
- vertical markers: the fault onset when given, the start of each episode,
  the observer's restarts; a dot on the residual at each event;
- with the link side (`Diagnosis.link`), a third column: its residual
  `r_i - b_i` [N m] with its +-threshold and the contacts shaded; when the
  rotor side did not run (`Diagnosis.sides == ("link",)`), that column alone.

One legend for the figure, above the axes, so no band is hidden behind it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..exceptions import JtfdiError
from .labels import joint_label, joint_symbol

if TYPE_CHECKING:
    from ..detection.diagnose import Diagnosis

#: Colours and styles of the figure's elements, one place for all figures.
RESIDUAL: dict[str, Any] = {"color": "C0", "lw": 1.0}
MASKED_RESIDUAL: dict[str, Any] = {"color": "0.55", "lw": 1.0}
MASKED_BACKGROUND: dict[str, Any] = {"color": "0.88", "lw": 0}
THRESHOLD: dict[str, Any] = {"color": "C3", "lw": 1.0, "ls": "--"}
CALIBRATED: dict[str, Any] = {"color": "C3", "lw": 1.1, "ls": "-"}
GUARANTEED_BESIDE: dict[str, Any] = {"color": "C4", "lw": 0.9, "ls": (0, (4, 2, 1, 2))}
ABOVE: dict[str, Any] = {"color": "C1", "alpha": 0.35, "lw": 0}
SIGNATURE: dict[str, Any] = {"color": "C2", "lw": 1.4}
FAULT_ONSET: dict[str, Any] = {"color": "k", "lw": 1.0, "ls": ":"}
EPISODE: dict[str, Any] = {"color": "C2", "lw": 1.3, "ls": "-", "alpha": 0.55}
RESTART: dict[str, Any] = {"color": "0.45", "lw": 0.8, "ls": "--"}
EVENT: dict[str, Any] = {"marker": "o", "ms": 6, "mfc": "none", "mec": "k", "mew": 1.2, "ls": "none"}
LINK_RESIDUAL: dict[str, Any] = {"color": "C1", "lw": 1.0}
LINK_THRESHOLD: dict[str, Any] = {"color": "C3", "lw": 0.9, "ls": "--"}
CONTACT: dict[str, Any] = {"color": "C1", "alpha": 0.15, "lw": 0}
#: Events and episodes named in the title, at most.
TITLE_ITEMS = 4
#: Unit prefixes of the residual axes: scale factor and prefix.
PREFIXES = ((1.0, ""), (1e3, "m"), (1e6, "µ"), (1e9, "n"))


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt
    except ImportError as err:  # pragma: no cover - matplotlib is a dependency
        raise JtfdiError("figures need matplotlib: `pip install matplotlib`") from err
    return plt


def masked_by_signature(h: np.ndarray) -> np.ndarray:
    """(T, n) bool: joint i is masked by eq. (27) at a sample when some joint j < i fires there.

    `r_i = h_i AND NOT h_j for all j < i`: where this is True, `r_i = 0` whatever `h_i`.

    Args:
        h: (T, n) bool, residual above threshold.
    """
    h = np.asarray(h, dtype=bool)
    return (np.cumsum(h, axis=-1) - h) > 0


def unit_prefix(top: float) -> tuple[float, str]:
    """The scale and SI prefix that show an axis reaching `top` with 1 to 3 integer digits.

    Args:
        top: largest magnitude on the axis, in the base unit.

    Returns:
        `(scale, prefix)`: tick labels are `value * scale`, the unit `prefix + unit`.
    """
    for scale, prefix in PREFIXES:
        if top * scale >= 1.0:
            return scale, prefix
    return PREFIXES[-1]


def _axis_top(residual: np.ndarray, bands: list[np.ndarray]) -> float:
    """Upper y limit: all of the residual, and the bands but for their start-up peak.

    The start-up part of a threshold (ERRATA 5, `v(0) != 0`) can exceed its settled
    value by orders of magnitude for a fraction of the run; sized on it, the settled band
    and the residual would sit flat on the axis. The band's 90 % quantile over time
    keeps the settled band in view; the peak is clipped at the axis' edge.
    """
    res = np.abs(residual[np.isfinite(residual)])
    top = float(res.max()) if res.size else 0.0
    for band in bands:
        finite = band[np.isfinite(band)]
        if finite.size:
            top = max(top, float(np.quantile(finite, 0.9)))
    return 1.15 * top if top > 0 else 1.0


def _split(values: np.ndarray, masked: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`values` where not masked and where masked (NaN elsewhere), joined at the switches."""
    # A masked stretch also takes its neighbours, so the two lines meet without a gap.
    wide = masked.copy()
    wide[1:] |= masked[:-1]
    wide[:-1] |= masked[1:]
    return np.where(masked, np.nan, values), np.where(wide, values, np.nan)


def _broken(t: np.ndarray, cuts: np.ndarray, *arrays: np.ndarray) -> list[np.ndarray]:
    """`t` and the arrays with a NaN row before each cut, so that lines do not bridge gaps."""
    if cuts.size == 0:
        return [t, *arrays]
    return [np.insert(np.asarray(x, dtype=float), cuts, np.nan, axis=0) for x in (t, *arrays)]


def _title(d: Diagnosis, head: str) -> str:
    """Title: the head, then the episodes (time, isolated joint) or 'no fault detected'."""
    if not d.episodes:
        return f"{head}\nno fault detected"
    items = []
    for ep in d.episodes[:TITLE_ITEMS]:
        item = f"{ep.t_start:.3f} s: {joint_label(ep.joint, ep.joint_name)}"
        if ep.revised:
            item += f" (first crossed: {joint_label(ep.first_joint, d.joint_names[ep.first_joint])})"
        items.append(item)
    more = len(d.episodes) - TITLE_ITEMS
    tail = f"; and {more} more" if more > 0 else ""
    return f"{head}\nisolated: " + "; ".join(items) + tail


def plot_diagnosis(
    diagnosis: Diagnosis,
    *,
    path: str | Path | None = None,
    title: str | None = None,
    fault_time: float | None = None,
) -> Any:
    """Draw each joint's residual with its threshold band (left) and its h_i and signature r_i (right).

    See the module docstring for what is drawn. Without the link side the figure
    has `2 n` axes, row i for joint i: `fig.axes[2 i]` the residual,
    `fig.axes[2 i + 1]` the signature; with it, `3 n` (the link residual third);
    link side alone, `n`.

    Args:
        diagnosis: the diagnosis.
        path: file to save to (format from the suffix); not saved if None.
        title: first line of the figure title (default: the robot's name).
        fault_time: the fault's onset, drawn as a vertical line on every axis [s].

    Returns:
        The matplotlib Figure.
    """
    plt = _pyplot()
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    from matplotlib.ticker import MaxNLocator

    d = diagnosis
    n = len(d.joint_names)
    rotor = "rotor" in d.sides
    ratios = ([3, 1] if rotor else []) + ([3] if d.link is not None else [])
    t = np.asarray(d.t if rotor or d.link is None else d.link.t, dtype=float)
    residual = d.residual if rotor else np.zeros((t.size, n))
    measured = d.s is not None
    unit = "rad/s" if measured else "rad"
    sym = "s" if measured else r"\tilde q"
    calibrated = d.calibration is not None and d.guaranteed is not None
    masked = masked_by_signature(d.h)
    h = np.asarray(d.h, dtype=bool)
    r = np.asarray(d.r, dtype=bool)
    fig, axes = plt.subplots(
        n,
        len(ratios),
        figsize=(11.0 * sum(ratios) / 4.0, 1.55 * n + 1.6),
        sharex="col",
        squeeze=False,
        gridspec_kw={"width_ratios": ratios},
        layout="constrained",
    )
    span = (float(t[0]), float(t[-1])) if t[-1] > t[0] else (float(t[0]) - 0.5, float(t[0]) + 0.5)
    # Lines stop at a gap: the observer restarts after it, the samples on either side are unrelated.
    cuts = np.searchsorted(t, [rs.t for rs in d.restarts if rs.reason == "gap"])
    cuts = cuts[(cuts > 0) & (cuts < t.size)]
    events_by_joint: dict[int, list[Any]] = {}
    for e in d.events:
        events_by_joint.setdefault(e.joint, []).append(e)
    if d.link is not None:
        _link_column(d, axes[:, -1], fault_time)
    for i in range(n if rotor else 0):
        row = _Row(t, cuts, residual[:, i], masked[:, i], h[:, i], r[:, i], unit, sym, calibrated)
        _rotor_row(axes[i, 0], axes[i, 1], d, i, row, events_by_joint.get(i, ()), fault_time)
    columns = ([(0, 8), (1, 3)] if rotor else []) + ([(len(ratios) - 1, 8)] if d.link is not None else [])
    for col, bins in columns:
        axes[-1, col].set_xlim(*span)
        axes[-1, col].xaxis.set_major_locator(MaxNLocator(nbins=bins, steps=[1, 2, 2.5, 5, 10]))
        axes[-1, col].set_xlabel("t [s]")
    entries: list[tuple[Any, str]] = []
    if rotor:
        entries += _rotor_entries(d, sym, masked, h, calibrated)
    if d.link is not None:
        entries.append((Line2D([], [], **LINK_RESIDUAL), "link side: $r_i - b_i$"))
        entries.append((Line2D([], [], **LINK_THRESHOLD), r"$\pm$ link threshold"))
        if d.contacts:
            entries.append((Patch(**CONTACT), "contact"))
    if fault_time is not None:
        entries.append((Line2D([], [], **FAULT_ONSET), f"fault onset, t = {fault_time:g} s"))
    handles = [handle for handle, _ in entries]
    # Title, then the legend, in a strip above the axes that the layout leaves free (constrained
    # layout places an "outside" legend and a suptitle independently, one over the other).
    kind = f"{d.threshold_kind} thresholds" if rotor else "rotor side not run: no tau_m"
    head = title or f"{d.robot}: residuals and signatures ({kind})"
    text = _title(d, head)
    if d.link is not None:
        text += f"; contacts: {len(d.contacts)}"
    height = fig.get_figheight()
    ncol = min(4, len(handles))
    title_in = 0.08 + 0.19 * (text.count("\n") + 1)  # [in] at 10 pt
    legend_in = 0.06 + 0.19 * -(-len(handles) // ncol)  # [in] at 8 pt
    fig.suptitle(text, fontsize=10, y=1.0 - 0.04 / height, va="top", in_layout=False)
    legend = fig.legend(
        handles,
        [label for _, label in entries],
        loc="upper center",
        bbox_to_anchor=(0.5, 1.0 - title_in / height),
        ncol=ncol,
        fontsize=8,
        frameon=False,
    )
    legend.set_in_layout(False)
    fig.get_layout_engine().set(rect=(0.0, 0.0, 1.0, 1.0 - (title_in + legend_in) / height))
    if path is not None:
        fig.savefig(Path(path), dpi=110)
    return fig


@dataclass(frozen=True)
class _Row:
    """What one joint's rotor-side row draws: its samples and how to label them."""

    t: np.ndarray
    cuts: np.ndarray
    residual: np.ndarray
    masked: np.ndarray
    h: np.ndarray
    r: np.ndarray
    unit: str
    sym: str
    calibrated: bool


def _rotor_row(
    ax: Any, ax_r: Any, d: Diagnosis, i: int, row: _Row, events: Sequence[Any], fault_time: float | None
) -> None:
    """Joint i's residual with its threshold band (`ax`) and its h_i and r_i (`ax_r`)."""
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    for a in (ax, ax_r):
        if row.masked.any():
            a.fill_between(
                row.t,
                0,
                1,
                where=row.masked,
                step="post",
                transform=a.get_xaxis_transform(),
                **MASKED_BACKGROUND,
            )
    bands = [d.threshold[:, i]]
    if row.calibrated:
        assert d.guaranteed is not None
        bands.append(d.guaranteed[:, i])
    tb, active, grey, *lines = _broken(row.t, row.cuts, *_split(row.residual, row.masked), *bands)
    ax.plot(tb, active, **RESIDUAL)
    if row.masked.any():
        ax.plot(tb, grey, **MASKED_RESIDUAL)
    styles = (CALIBRATED, GUARANTEED_BESIDE) if row.calibrated else (THRESHOLD,)
    for band, style in zip(lines, styles, strict=True):
        for sign in (1, -1):
            ax.plot(tb, sign * band, **style)
    top = _axis_top(row.residual, bands)
    ax.set_ylim(-top, top)
    scale, prefix = unit_prefix(top)
    ax.yaxis.set_major_locator(MaxNLocator(nbins=5, symmetric=True, min_n_ticks=3))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _pos, s=scale: f"{v * s:.4g}"))
    ax.set_ylabel(f"{joint_symbol(row.sym, i, d.joint_names[i])}\n[{prefix}{row.unit}]", fontsize=9)
    ax.grid(alpha=0.3)
    for e in events:
        j = min(int(np.searchsorted(row.t, e.t)), row.t.size - 1)
        ax.plot([row.t[j]], [row.residual[j]], **EVENT)
        ax.annotate(
            f"{e.t:.3f} s",
            (row.t[j], row.residual[j]),
            xytext=(5, 5 if row.residual[j] >= 0 else -11),
            textcoords="offset points",
            fontsize=7,
            bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8},
        )
    ax_r.fill_between(row.t, 0, row.h.astype(float), step="post", **ABOVE)
    ax_r.step(row.t, row.r.astype(float), where="post", **SIGNATURE)
    ax_r.set_ylim(-0.15, 1.15)
    ax_r.set_yticks([0, 1])
    ax_r.set_ylabel(joint_symbol("r", i), fontsize=9)
    ax_r.grid(alpha=0.3)
    for a in (ax, ax_r):
        if fault_time is not None:
            a.axvline(fault_time, **FAULT_ONSET)
        for ep in d.episodes:
            a.axvline(ep.t_start, **EPISODE)
        for rs in d.restarts:
            a.axvline(rs.t, **RESTART)


def _rotor_entries(
    d: Diagnosis, sym: str, masked: np.ndarray, h: np.ndarray, calibrated: bool
) -> list[tuple[Any, str]]:
    """The legend entries of the rotor side's columns."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    entries: list[tuple[Any, str]] = [(Line2D([], [], **RESIDUAL), f"residual ${sym}_i$")]
    if masked.any():
        masked_handle = (Patch(**MASKED_BACKGROUND), Line2D([], [], **MASKED_RESIDUAL))
        entries.append((masked_handle, "masked by eq. (27): a lower joint fires"))
    if calibrated:
        entries.append((Line2D([], [], **CALIBRATED), r"$\pm$ calibrated threshold (in force)"))
        entries.append((Line2D([], [], **GUARANTEED_BESIDE), r"$\pm \ell_i(t)$ guaranteed threshold"))
    else:
        entries.append((Line2D([], [], **THRESHOLD), r"$\pm \ell_i(t)$ guaranteed threshold"))
    if h.any():
        entries.append((Patch(**ABOVE), r"$h_i$: residual outside its threshold"))
    entries.append((Line2D([], [], **SIGNATURE), r"$r_i$: signature, eq. (27)"))
    if d.events:
        entries.append((Line2D([], [], **EVENT), "event: first sample with $r_i = 1$"))
    if d.episodes:
        entries.append((Line2D([], [], **EPISODE), "episode start"))
    if d.restarts:
        entries.append((Line2D([], [], **RESTART), "observer restart (gap, absurd sample or overflow)"))
    return entries


def _link_column(d: Diagnosis, axes: Any, fault_time: float | None) -> None:
    """The link side's `r_i - b_i` [N m] with +-threshold per joint, contacts shaded."""
    from matplotlib.ticker import MaxNLocator

    link = d.link
    assert link is not None
    x = link.corrected
    given = link.threshold if link.threshold is not None else link.bound
    thr = np.broadcast_to(np.asarray(np.inf if given is None else given, dtype=float), x.shape)
    for i, ax in enumerate(axes):
        ax.plot(link.t, x[:, i], **LINK_RESIDUAL)
        finite = np.isfinite(thr[:, i])
        if finite.any():
            for sign in (1, -1):
                ax.plot(link.t, np.where(finite, sign * thr[:, i], np.nan), **LINK_THRESHOLD)
        for c in d.contacts:
            ax.axvspan(c.start, c.end, **CONTACT)
        if fault_time is not None:
            ax.axvline(fault_time, **FAULT_ONSET)
        ax.yaxis.set_major_locator(MaxNLocator(nbins=5, symmetric=True, min_n_ticks=3))
        ax.set_ylabel(f"{joint_symbol('r', i, d.joint_names[i])} link\n[N m]", fontsize=9)
        ax.grid(alpha=0.3)


def close(fig: Any) -> None:
    """Release a figure's memory."""
    _pyplot().close(fig)
