"""Figures of a diagnosis: labels, the eq. (27) mask, markers, thresholds, ticks and the one legend."""

from __future__ import annotations

import re
import warnings

import matplotlib

matplotlib.use("Agg")

import matplotlib.colors as mcolors
import numpy as np
import pytest
from matplotlib.text import Text

import jtfdi
from jtfdi.detection.events import signature
from jtfdi.views import plots
from jtfdi.views.plots import masked_by_signature, unit_prefix

PAPER = {"k": 10.0, "L": 10.0, "thresholds": "paper"}


@pytest.fixture(scope="module")
def wrist_fault_on_0() -> tuple[jtfdi.Robot, jtfdi.Diagnosis]:
    """The paper's Fig. 2 run: a step on joint 0 leaks into joint 2 (T_20 = cos q_1), masked there."""
    w = jtfdi.load("wrist3")
    log = jtfdi.simulate(
        w,
        3.0,
        1e-3,
        faults=[jtfdi.StepFault(0, 1e-2, 1.5)],
        noise=jtfdi.Noise(torque_bound=1e-4),
        v0=np.array([0.03, 0.02, -0.03]),
        seed=3,
    )
    return w, jtfdi.diagnose(w, log, **PAPER, noise_bound=1e-4)


def same_color(a: object, b: object) -> bool:
    return bool(np.allclose(mcolors.to_rgba(a), mcolors.to_rgba(b)))  # type: ignore[arg-type]


def lines_styled(ax, style: dict) -> list:
    """The lines of `ax` drawn in `style` (its colour and width: distinct for each element)."""
    return [
        line
        for line in ax.get_lines()
        if same_color(line.get_color(), style["color"]) and line.get_linewidth() == style["lw"]
    ]


def vertical_lines_at(ax, x: float) -> list:
    return [
        line
        for line in ax.get_lines()
        if len(line.get_xdata()) == 2 and np.allclose(np.asarray(line.get_xdata(), dtype=float), x)
    ]


def all_texts(fig) -> list[str]:
    return [t.get_text() for t in fig.findobj(Text) if t.get_text()]


# ---------------------------------------------------------------- labels
def test_labels_are_0_based_with_the_joint_name(wrist_fault_on_0, tmp_path) -> None:
    w, d = wrist_fault_on_0
    fig = d.plot(tmp_path / "w.png", fault_time=1.5)
    try:
        # The wrist's joints, from its URDF in chain order: joint1, joint2, joint3 (0, 1, 2).
        names = ("joint1", "joint2", "joint3")
        assert w.joint_names == names
        for i, name in enumerate(names):
            residual_label = fig.axes[2 * i].get_ylabel()
            assert residual_label.startswith(rf"$\tilde q_{{{i}}}$ ({name})")
            assert "[mrad]" in residual_label
            assert fig.axes[2 * i + 1].get_ylabel() == f"$r_{{{i}}}$"
        subscripts = {int(m) for text in all_texts(fig) for m in re.findall(r"_\{(\d+)\}", text)}
        assert subscripts == {0, 1, 2}, "a 1-based subscript (3) or a missing joint"
        assert "joint 0 (joint1)" in fig._suptitle.get_text()
    finally:
        plots.close(fig)


def test_reproduce_titles_are_0_based_with_the_joint_name(tmp_path, monkeypatch) -> None:
    from jtfdi.evaluation.reproduce import ExampleSettings, reproduce

    titles: list[str | None] = []

    def spy(self, path=None, *, title=None, fault_time=None):
        titles.append(title)
        return plots.plot_diagnosis(self, title=title, fault_time=fault_time)

    monkeypatch.setattr(jtfdi.Diagnosis, "plot", spy)
    rows = reproduce(tmp_path, ExampleSettings(duration=2.5, t_fault=1.5))
    assert [r.faulty_joint for r in rows] == [0, 1, 2, None]
    for j, name in enumerate(("joint1", "joint2", "joint3")):
        assert f"fault on joint {j} ({name})" in titles[j]
        assert f"f_{j} = " in titles[j]
    assert titles[3] == "Fault-free run"


# ---------------------------------------------------------------- the eq. (27) mask
def test_mask_is_the_joints_after_the_first_fired_one() -> None:
    rng = np.random.default_rng(0)
    h = rng.random((200, 6)) < 0.2
    expected = np.array([[any(h[t, j] for j in range(i)) for i in range(6)] for t in range(200)])
    np.testing.assert_array_equal(masked_by_signature(h), expected)
    # Where masked, the signature is 0 whatever h (eq. 27); where not, it is h.
    r = signature(h)
    assert not np.any(r & expected)
    np.testing.assert_array_equal(r[~expected], h[~expected])


def test_a_masked_residual_outside_its_band_is_drawn_grey(wrist_fault_on_0, tmp_path) -> None:
    _, d = wrist_fault_on_0
    outside = np.abs(d.q_tilde[:, 2]) > d.threshold[:, 2]
    assert np.any(outside & ~d.r[:, 2]), "the scenario: joint 2 crosses its band but never fires"
    masked = np.array([d.h[t, :2].any() for t in range(d.t.size)])
    fig = d.plot(tmp_path / "w.png")
    try:
        ax = fig.axes[4]
        (blue,) = lines_styled(ax, plots.RESIDUAL)
        (grey,) = lines_styled(ax, plots.MASKED_RESIDUAL)
        y_blue = np.asarray(blue.get_ydata(), dtype=float)
        y_grey = np.asarray(grey.get_ydata(), dtype=float)
        assert np.all(np.isnan(y_blue[masked])) and np.all(np.isfinite(y_blue[~masked]))
        np.testing.assert_array_equal(y_grey[masked], d.q_tilde[masked, 2])
        # The grey background spans exactly the masked samples (in time).
        (patch,) = [
            c for c in ax.collections if same_color(c.get_facecolor()[0], plots.MASKED_BACKGROUND["color"])
        ]
        xs = patch.get_paths()[0].vertices[:, 0]
        t_masked = d.t[masked]
        assert xs.min() == pytest.approx(t_masked[0]) and xs.max() >= t_masked[-1]
        # Joint 0 is never masked: no grey there.
        assert not lines_styled(fig.axes[0], plots.MASKED_RESIDUAL)
    finally:
        plots.close(fig)


# ---------------------------------------------------------------- markers
def test_fault_time_episode_and_event_markers(wrist_fault_on_0, tmp_path) -> None:
    _, d = wrist_fault_on_0
    fig = d.plot(tmp_path / "w.png", fault_time=1.5)
    try:
        (ep,) = d.episodes
        for ax in fig.axes:
            assert vertical_lines_at(ax, 1.5), "fault-time marker on every axis"
            assert vertical_lines_at(ax, ep.t_start), "episode marker on every axis"
        (event,) = d.events
        marks = [ln for ln in fig.axes[2 * event.joint].get_lines() if ln.get_marker() == "o"]
        assert len(marks) == 1
        assert float(marks[0].get_xdata()[0]) == pytest.approx(event.t)
        assert f"{event.t:.3f} s" in [t.get_text() for t in fig.axes[2 * event.joint].texts]
        legend = [t.get_text() for t in fig.legends[0].get_texts()]
        assert "fault onset, t = 1.5 s" in legend and "episode start" in legend
    finally:
        plots.close(fig)


def test_no_fault_time_no_onset_marker(wrist_fault_on_0) -> None:
    _, d = wrist_fault_on_0
    fig = d.plot()
    try:
        assert not any("fault onset" in t.get_text() for t in fig.legends[0].get_texts())
        assert not any(vertical_lines_at(ax, 1.5) for ax in fig.axes)
    finally:
        plots.close(fig)


def test_lines_break_at_a_gap(wrist) -> None:
    log = jtfdi.simulate(wrist, 1.0, 1e-3, seed=1)
    keep = np.ones(log.t.size, dtype=bool)
    keep[400:500] = False
    cut = jtfdi.Log(
        t=log.t[keep],
        q=log.q[keep],
        tau_m=log.tau_m[keep],
        tau_J=log.tau_J[keep],
        robot=log.robot,
        joint_names=log.joint_names,
        dt=log.dt,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        d = jtfdi.diagnose(wrist, cut, **PAPER, noise_bound=1e-4)
    assert [r.reason for r in d.restarts] == ["gap"]
    fig = d.plot()
    try:
        (blue,) = lines_styled(fig.axes[0], plots.RESIDUAL)
        x = np.asarray(blue.get_xdata(), dtype=float)
        gap = np.flatnonzero(np.isnan(x))
        assert gap.size == 1 and x[gap[0] - 1] < log.t[400] <= log.t[499] < x[gap[0] + 1]
        assert vertical_lines_at(fig.axes[0], d.restarts[0].t)
    finally:
        plots.close(fig)


# ---------------------------------------------------------------- thresholds, calibration
def test_calibrated_and_guaranteed_thresholds_both_drawn(wrist) -> None:
    free = [
        jtfdi.simulate(wrist, 15.0, 1e-3, noise=jtfdi.Noise(torque_bound=1e-4), seed=s) for s in (1, 2, 3)
    ]
    cal = jtfdi.calibrate(wrist, free, false_alarms_per_hour=60.0, k=10.0, noise_bound=1e-4)
    log = jtfdi.simulate(wrist, 2.0, 1e-3, noise=jtfdi.Noise(torque_bound=1e-4), seed=9)
    d = jtfdi.diagnose(wrist, log, calibration=cal)
    assert d.guaranteed is not None and np.all(d.threshold[200:] < d.guaranteed[200:])
    fig = d.plot()
    try:
        for i in range(wrist.n):
            ax = fig.axes[2 * i]
            calibrated = lines_styled(ax, plots.CALIBRATED)
            guaranteed = lines_styled(ax, plots.GUARANTEED_BESIDE)
            assert len(calibrated) == 2 and len(guaranteed) == 2
            ys = sorted(np.asarray(ln.get_ydata(), dtype=float)[-1] for ln in calibrated)
            np.testing.assert_allclose(ys, [-d.threshold[-1, i], d.threshold[-1, i]])
            ys = sorted(np.asarray(ln.get_ydata(), dtype=float)[-1] for ln in guaranteed)
            np.testing.assert_allclose(ys, [-d.guaranteed[-1, i], d.guaranteed[-1, i]])
        legend = " | ".join(t.get_text() for t in fig.legends[0].get_texts())
        assert "calibrated threshold" in legend and "guaranteed threshold" in legend
        assert "calibrated thresholds" in fig._suptitle.get_text()
    finally:
        plots.close(fig)


# ---------------------------------------------------------------- ticks, legend, layout
@pytest.mark.parametrize(
    ("top", "expected"),
    [
        (2.0, (1.0, "")),
        (1.0, (1.0, "")),
        (0.5, (1e3, "m")),
        (1e-3, (1e3, "m")),
        (3e-6, (1e6, "µ")),
        (0.0, (1e9, "n")),
    ],
)
def test_unit_prefix(top: float, expected: tuple[float, str]) -> None:
    assert unit_prefix(top) == expected


def test_panda_ticks_legend_and_layout(robot, tmp_path) -> None:
    panda = robot("panda")
    log = jtfdi.simulate(
        panda, 1.5, 1e-3, faults=[jtfdi.StepFault(3, 2.0, 0.75)], noise=jtfdi.Noise(torque_bound=0.05), seed=1
    )
    d = jtfdi.diagnose(panda, log)
    fig = d.plot(tmp_path / "p.png", fault_time=0.75)
    try:
        assert len(fig.axes) == 2 * panda.n
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        # One legend, the figure's, above every axis and below the title: it hides no band.
        assert len(fig.legends) == 1 and all(ax.get_legend() is None for ax in fig.axes)
        box = fig.legends[0].get_window_extent(renderer)
        for ax in fig.axes:
            assert not box.overlaps(ax.get_window_extent(renderer))
        assert not box.overlaps(fig._suptitle.get_window_extent(renderer))
        for i, ax in enumerate(fig.axes):
            bottom = i >= 2 * (panda.n - 1)
            assert ax.get_xlabel() == ("t [s]" if bottom else "")
            assert all(lab.get_visible() == bottom for lab in ax.get_xticklabels())
        for i in range(panda.n):
            ax = fig.axes[2 * i]
            assert ax.yaxis.get_offset_text().get_text() == ""
            # Tick labels are the tick positions [rad] in the unit of the axis label.
            scale = {"[rad]": 1.0, "[mrad]": 1e3, "[µrad]": 1e6}[ax.get_ylabel().split("\n")[1]]
            locs = ax.get_yticks()
            labels = [t.get_text().replace("−", "-") for t in ax.get_yticklabels()]
            np.testing.assert_allclose([float(x) for x in labels], locs * scale, rtol=1e-3, atol=1e-9)
            assert 3 <= len(locs) <= 7
            # All of the residual is in view.
            lo, hi = ax.get_ylim()
            assert np.all(np.abs(d.q_tilde[:, i]) <= hi) and -hi == pytest.approx(lo)
        # The settled thresholds are microradians: the axis labels say so.
        assert fig.axes[0].get_ylabel().endswith("[µrad]")
    finally:
        plots.close(fig)
