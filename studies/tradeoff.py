"""Delay against minimum detectable step, guaranteed and calibrated thresholds, as the gain k varies.

    python studies/tradeoff.py [--quick] [--out studies/TRADEOFF.md]

On the Panda at 1 kHz with bounded uniform torque noise (`Noise(torque_bound=0.05)`):
for each gain k (L = k),

- **guaranteed**: `min_detectable` of the cascade bound (the settled step that a
  settled residual is sure to exceed) and the measured delay of a step of twice
  that on the first, a middle and the last joint;
- **calibrated**: `jtfdi.calibrate` on fault-free runs (other seeds and start
  postures than the scored runs) at 1 false alarm per hour; its minimum
  detectable step is the settled residual of a step, `f / (J k L)` (ERRATA 5),
  at the median calibrated threshold of held-out fault-free data; delay of a
  step of twice that; and the false alarms on the held-out runs.

The figure `tradeoff.png` plots delay against minimum detectable (median over
the three joints), one point per k, for both kinds. Everything is seeded.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import jtfdi

HERE = Path(__file__).resolve().parent
DT = 1e-3
NOISE = jtfdi.Noise(torque_bound=0.05)
JOINTS = (0, 3, 6)
T_FAULT = 1.0


def _runs(r: jtfdi.Robot, seeds: range, duration: float) -> list[jtfdi.Log]:
    return [
        jtfdi.simulate(r, duration, DT, noise=NOISE, seed=s, q0=r.neutral() + 0.04 * ((s % 5) - 2))
        for s in seeds
    ]


def _delay(r: jtfdi.Robot, joint: int, amp: float, seed: int, **options: object) -> float:
    log = jtfdi.simulate(
        r, T_FAULT + 1.5, DT, noise=NOISE, faults=[jtfdi.StepFault(joint, amp, T_FAULT)], seed=seed
    )
    d = jtfdi.diagnose(r, log, **options)
    if d.isolated_joint != joint or not d.events or d.events[0].t < T_FAULT:
        return float("nan")
    return float(d.events[0].t - T_FAULT)


def study(quick: bool = False) -> list[dict]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        r = jtfdi.load("panda")
    gains = [10.0, 40.0, 100.0] if quick else [5.0, 10.0, 20.0, 40.0, 70.0, 100.0, 150.0]
    train = _runs(r, range(100, 105 if quick else 106), 60.0 if quick else 70.0)
    held = _runs(r, range(200, 201 if quick else 203), 30.0)
    rows = []
    for k in gains:
        opts = {"k": k, "noise_bound": 0.05}
        c = jtfdi.Detector(r, dt=DT, **opts).constants
        md = c.min_detectable
        g_delay = [_delay(r, j, 2.0 * float(md[j]), 10 + j, **opts) for j in JOINTS]
        t0 = time.perf_counter()
        learned = jtfdi.calibrate(r, train, false_alarms_per_hour=1.0, friction=False, link=False, **opts)
        cal = learned.rotor
        assert cal is not None
        if not cal.states_rate:
            rows.append(
                {
                    "k": k,
                    "guaranteed_md": md,
                    "guaranteed_delay": g_delay,
                    "calibration_error": cal.statement(),
                }
            )
            continue
        seconds = time.perf_counter() - t0
        thr, fa, seen = [], 0, 0.0
        for log in held:
            d = jtfdi.diagnose(r, log, calibration=cal)
            settle = int(0.5 / DT)
            thr.append(np.median(d.threshold[settle:], axis=0))
            fa += len(d.episodes)
            seen += float(log.t[-1] - log.t[0])
        md_cal = np.median(np.array(thr), axis=0) * r.J * cal.k * cal.L
        c_delay = [_delay(r, j, 2.0 * float(md_cal[j]), 20 + j, calibration=cal) for j in JOINTS]
        rows.append(
            {
                "k": k,
                "guaranteed_md": md,
                "guaranteed_delay": g_delay,
                "calibrated_md": md_cal,
                "calibrated_delay": c_delay,
                "held_out_false_alarms": fa,
                "held_out_s": seen,
                "calibration_s": seconds,
                "rate_interval": cal.rate_interval,
            }
        )
    return rows


def _med(values: object) -> float:
    arr = np.asarray(values, dtype=float)
    return float(np.nanmedian(arr)) if np.any(np.isfinite(arr)) else float("nan")


def markdown(rows: list[dict], quick: bool) -> str:
    lines = [
        "# Delay against minimum detectable step (`python studies/tradeoff.py`"
        + (" --quick" if quick else "")
        + ")",
        "",
        "Panda, 1 kHz, uniform torque noise bounded by 0.05 N m, L = k. Minimum detectable and",
        "delay at twice it: the median over joints 0, 3 and 6 (per joint in brackets). Calibrated:",
        "`jtfdi.calibrate` at 1 false alarm per hour on fault-free runs that are not scored; false",
        "alarms counted on other held-out fault-free runs. A dash: not detected or not isolated.",
        "",
        "| k [1/s] | guaranteed: min detectable [N m] | delay [ms] | calibrated: min detectable [N m] "
        "| delay [ms] | held-out false alarms | calibration rate 90 % interval [1/h] |",
        "|---|---|---|---|---|---|---|",
    ]

    def per(md: np.ndarray) -> str:
        return f"{_med(md[list(JOINTS)]):.3g} ({', '.join(f'{md[j]:.3g}' for j in JOINTS)})"

    def ms(d: list[float]) -> str:
        each = ", ".join("-" if not np.isfinite(x) else f"{1e3 * x:.0f}" for x in d)
        return f"{1e3 * _med(d):.0f} ({each})"

    for row in rows:
        g = f"| {row['k']:g} | {per(row['guaranteed_md'])} | {ms(row['guaranteed_delay'])} "
        if "calibration_error" in row:
            lines.append(g + f"| calibration refused: {row['calibration_error']} | | | |")
            continue
        lo, hi = row["rate_interval"]
        lines.append(
            g
            + f"| {per(row['calibrated_md'])} | {ms(row['calibrated_delay'])} "
            + f"| {row['held_out_false_alarms']} in {row['held_out_s']:.0f} s | {lo:.2g} to {hi:.2g} |"
        )
    lines += [
        "",
        "Reading: a larger k shortens the delay of both kinds (the observer's bandwidth) but",
        "raises the discretisation bound c_d, which the guaranteed threshold must cover: its",
        "minimum detectable step grows with k beyond the noise-limited gain `jtfdi.design` picks.",
        "The calibrated threshold follows the residual's actual spread instead of its worst case.",
        "",
        "![delay against minimum detectable](tradeoff.png)",
        "",
    ]
    return "\n".join(lines)


def figure(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for kind, marker in (("guaranteed", "o"), ("calibrated", "s")):
        pts = [
            (_med(r[f"{kind}_md"][list(JOINTS)]), 1e3 * _med(r[f"{kind}_delay"]), r["k"])
            for r in rows
            if f"{kind}_md" in r
        ]
        if not pts:
            continue
        x, y, _ = zip(*pts, strict=True)
        ax.plot(x, y, marker=marker, label=kind)
        for xi, yi, ki in pts:
            ax.annotate(f"k={ki:g}", (xi, yi), textcoords="offset points", xytext=(4, 4), fontsize=7)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("minimum detectable step [N m] (median of joints 0, 3, 6)")
    ax.set_ylabel("delay at 2x min detectable [ms]")
    ax.set_title("Panda, 1 kHz: delay against sensitivity as k varies")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="three gains, less data")
    p.add_argument("--out", type=Path, default=HERE / "TRADEOFF.md")
    args = p.parse_args(argv)
    rows = study(args.quick)
    figure(rows, args.out.with_name("tradeoff.png"))
    args.out.write_text(markdown(rows, args.quick), encoding="utf-8")
    print(args.out.read_text(encoding="utf-8"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
