"""Run every `benchmarks/bench_*.py` and write `benchmarks/RESULTS.md` (protocol: benchmarks/README.md).

    python benchmarks/run.py [--quick] [--only SUBSTRING ...] [--output PATH]

Each module defines `run(quick: bool) -> list[dict]`; the rows are grouped by
their `benchmark` key into tables. `measure` below is the shared timer:
interleaved repeats, median and interquartile range per call.
"""

from __future__ import annotations

import argparse
import datetime as dt
import gc
import importlib.util
import math
import os
import platform
import subprocess
import sys
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

HERE = Path(__file__).resolve().parent

#: Keys every row has, then the optional ones, in the order the tables show them.
REQUIRED = ("benchmark", "case")
COLUMNS = (
    ("case", "case"),
    ("median_us", "median [us]"),
    ("iqr_us", "IQR [us]"),
    ("baseline", "baseline"),
    ("baseline_median_us", "baseline median [us]"),
    ("baseline_iqr_us", "baseline IQR [us]"),
    ("ratio", "ratio"),
    ("value", "value"),
    ("unit", "per"),
    ("note", "note"),
)
SPECIAL = {"benchmark", "figure", *(k for k, _ in COLUMNS)}
#: How a section begins whose module is a script (no `run`): skipped, not failed.
SKIPPED = "Skipped:"


# --------------------------------------------------------------------------------------------- timing
@dataclass(frozen=True)
class Timing:
    """Per-call times of one function over the repeats [us]."""

    samples_us: tuple[float, ...]
    number: int

    @property
    def median_us(self) -> float:
        return _quantile(self.samples_us, 0.5)

    @property
    def iqr_us(self) -> float:
        return _quantile(self.samples_us, 0.75) - _quantile(self.samples_us, 0.25)


def _quantile(xs: Sequence[float], p: float) -> float:
    """Linear-interpolation quantile (numpy's default), without importing numpy here."""
    s = sorted(xs)
    if not s:
        return math.nan
    h = (len(s) - 1) * p
    lo = math.floor(h)
    hi = min(lo + 1, len(s) - 1)
    return s[lo] + (h - lo) * (s[hi] - s[lo])


def _loop_time(fn: Callable[[], object], number: int) -> float:
    """Seconds for `number` calls of `fn`, garbage collector off (as timeit does)."""
    it = range(number)
    gc_was = gc.isenabled()
    gc.disable()
    try:
        t0 = time.perf_counter()
        for _ in it:
            fn()
        return time.perf_counter() - t0
    finally:
        if gc_was:
            gc.enable()


def measure(
    fns: Mapping[str, Callable[[], object]],
    *,
    quick: bool = False,
    repeats: int | None = None,
    target_s: float | None = None,
    setup: Mapping[str, Callable[[], object]] | None = None,
    max_number: int | None = None,
) -> dict[str, Timing]:
    """Time several functions with interleaved repeats; per-call times in us.

    The repeats of all functions alternate (A B C A B C ...), so slow drifts
    of a noisy machine hit each function alike and ratios between them stay
    meaningful. Each repeat runs a function `number` times, `number` chosen
    once per function so that a repeat lasts about `target_s`.

    Args:
        fns: `{name: zero-argument callable}`.
        quick: fewer, shorter repeats (5 x 5 ms instead of 21 x 20 ms).
        repeats: number of repeats (overrides `quick`).
        target_s: duration of one repeat [s] (overrides `quick`).
        setup: `{name: zero-argument callable}` run before every timed loop of that
            function (the warm-up, the loops that choose `number`, each repeat), outside
            the timing: e.g. to put a stateful object back in the state a loop starts from.
        max_number: the most calls in one loop (e.g. the length of a replayed window);
            1 times single calls.

    Returns:
        `{name: Timing}`; `Timing.median_us`, `Timing.iqr_us` per call.
    """
    repeats = repeats or (5 if quick else 21)
    target_s = target_s or (0.005 if quick else 0.02)
    cap = max_number or 1 << 24
    setup = setup or {}

    def noop() -> None:
        return None

    numbers = {}
    for name, fn in fns.items():
        before = setup.get(name, noop)
        before()
        fn()  # warm-up: caches, lazy imports, first allocations
        number = 1
        while True:
            before()
            t = _loop_time(fn, number)
            if t >= target_s / 5 or number >= cap:
                break
            number = min(4 * number, cap)
        numbers[name] = min(cap, max(1, round(number * target_s / max(t, 1e-9))))
    samples: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            setup.get(name, noop)()
            samples[name].append(_loop_time(fn, numbers[name]) / numbers[name] * 1e6)
    return {name: Timing(tuple(samples[name]), numbers[name]) for name in fns}


# -------------------------------------------------------------------------------------------- machine
def machine() -> dict[str, str]:
    """Where the numbers were measured: CPU, cores, load, versions, commit."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count() or 0
    info = {
        "CPU": cpu,
        "cores": f"{os.cpu_count()} logical, {usable} usable by this process",
        "OS": platform.platform(),
        "python": platform.python_version(),
    }
    for mod in ("numpy", "pinocchio", "scipy", "matplotlib"):
        try:
            info[mod] = str(__import__(mod).__version__)
        except Exception:
            info[mod] = "not installed"
    try:
        import jtfdi

        info["jtfdi"] = jtfdi.__version__
    except Exception:
        info["jtfdi"] = "not importable"
    try:
        git = ["git", "-C", str(HERE.parent)]
        rev = subprocess.run(
            [*git, "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            # The outputs of this run do not count.
            [*git, "status", "--porcelain", "--", "jtfdi", "benchmarks", ":!*/RESULTS.md", ":!*.png"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        info["commit"] = rev + (" (with uncommitted changes in jtfdi/ or benchmarks/)" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        info["commit"] = "unknown"
    return info


def _load() -> str:
    try:
        return ", ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "unknown"


# ---------------------------------------------------------------------------------------------- modules
def discover(only: Sequence[str] = ()) -> list[Path]:
    """The `bench_*.py` files of this folder, sorted, filtered by substrings of their names."""
    files = sorted(HERE.glob("bench_*.py"))
    return [f for f in files if not only or any(s in f.stem for s in only)]


def import_module(path: Path) -> ModuleType:
    if str(HERE) not in sys.path:
        sys.path.insert(0, str(HERE))  # so modules can `from run import measure`
    spec = importlib.util.spec_from_file_location(f"benchmarks_{path.stem}", path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot import {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # as `import` does: dataclasses and pickle look modules up there
    spec.loader.exec_module(module)
    return module


def check_rows(rows: object, where: str) -> list[dict]:
    """Validate the protocol; fill `ratio` when a baseline median is given without it."""
    if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
        raise TypeError(f"{where}: run() must return a list of dicts, got {type(rows).__name__}")
    out = []
    for i, row in enumerate(rows):
        missing = [k for k in REQUIRED if k not in row]
        if missing:
            raise TypeError(f"{where}: row {i} lacks {', '.join(missing)}: {row}")
        if row.get("median_us") is None and row.get("value") is None:
            raise TypeError(f"{where}: row {i} has neither `median_us` nor `value`: {row}")
        row = dict(row)
        med, base = row.get("median_us"), row.get("baseline_median_us")
        numbers = isinstance(med, (int, float)) and isinstance(base, (int, float))
        if row.get("ratio") is None and numbers and base:
            row["ratio"] = med / base
        out.append(row)
    return out


# -------------------------------------------------------------------------------------------- markdown
def _cell(key: str, x: object) -> str:
    if x is None:
        return ""
    if isinstance(x, bool):
        return str(x)
    if isinstance(x, float):
        if math.isnan(x):
            return "nan"
        if key == "ratio":
            return f"{x:.2f}"
        return f"{x:.3g}" if abs(x) < 1e-2 or abs(x) >= 1e5 else f"{x:.3f}".rstrip("0").rstrip(".")
    return str(x).replace("|", "\\|").replace("\n", " ")


def table(rows: Sequence[dict]) -> list[str]:
    """One markdown table: the standard columns present in any row, then the extra keys."""
    keys = [k for k, _ in COLUMNS if any(r.get(k) is not None for r in rows)]
    extra = sorted({k for r in rows for k in r if k not in SPECIAL})
    heads = [h for k, h in COLUMNS if k in keys] + extra
    cols = [k for k, _ in COLUMNS if k in keys] + extra
    lines = ["| " + " | ".join(heads) + " |", "|" + "|".join("---" for _ in heads) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(_cell(k, r.get(k)) for k in cols) + " |")
    return lines


def render(
    sections: list[tuple[Path, ModuleType | None, list[dict], str | None, float]],
    info: Mapping[str, str],
    command: str,
    started: dt.datetime,
    load_before: str,
    quick: bool,
) -> str:
    lines = [
        "# Benchmark results",
        "",
        "Written by `benchmarks/run.py`; do not edit by hand (protocol and method: `benchmarks/README.md`).",
        "",
        f"- command: `{command}`",
        f"- date: {started.strftime('%Y-%m-%d %H:%M UTC')}",
        f"- mode: {'quick (5 repeats x 5 ms)' if quick else 'full (21 repeats x 20 ms)'}",
        f"- load average (1, 5, 15 min) before: {load_before}; after: {_load()}",
    ]
    lines += [f"- {k}: {v}" for k, v in info.items()]
    lines += [
        "",
        "Times are per call (or per the unit in the `per` column), in microseconds: the median over",
        "the repeats, and the interquartile range (IQR) of the repeats. Candidate and baseline are",
        "timed in the same run with their repeats interleaved; `ratio` = median / baseline median",
        "(below 1: faster than the baseline).",
        "",
    ]
    for path, module, rows, error, seconds in sections:
        title = (module.__doc__ or path.stem).strip().splitlines()[0] if module else path.stem
        lines += [f"## {path.name}: {title}", ""]
        if error is not None and error.startswith(SKIPPED):
            lines += [f"{error} (not part of this run).", ""]
            continue
        if error is not None:
            lines += ["**Failed:**", "", "```", error.rstrip(), "```", ""]
            continue
        lines += [f"({seconds:.0f} s)", ""]
        groups: dict[str, list[dict]] = {}
        for r in rows:
            groups.setdefault(str(r["benchmark"]), []).append(r)
        for name, group in groups.items():
            lines += [f"### {name}", "", *table(group), ""]
            figures = sorted({str(r["figure"]) for r in group if r.get("figure")})
            lines += [f"![{name}]({fig})\n" for fig in figures]
    return "\n".join(lines).rstrip() + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--quick", action="store_true", help="fewer, shorter repeats (a smoke run)")
    parser.add_argument(
        "--only",
        nargs="+",
        action="extend",
        default=[],
        metavar="SUBSTRING",
        help="run these modules only (repeatable: --only a --only b)",
    )
    parser.add_argument("--output", type=Path, default=HERE / "RESULTS.md", help="the markdown file to write")
    args = parser.parse_args(argv)
    given = sys.argv[1:] if argv is None else argv
    command = "python benchmarks/run.py" + "".join(f" {a}" for a in given)
    started = dt.datetime.now(dt.UTC)
    load_before = _load()
    info = machine()
    files = discover(args.only)
    if not files:
        print("no benchmarks/bench_*.py matched", file=sys.stderr)
        return 1
    sections: list[tuple[Path, ModuleType | None, list[dict], str | None, float]] = []
    failed = 0
    for path in files:
        t0 = time.perf_counter()
        print(f"== {path.name}", flush=True)
        module = None
        try:
            module = import_module(path)
            run = getattr(module, "run", None)
            if not callable(run):
                # A script of its own (it prints its numbers): named on the page, not run here.
                note = f"{SKIPPED} it has no `run(quick)`; it is a script: `python benchmarks/{path.name}`"
                print(f"   {note}", flush=True)
                sections.append((path, module, [], note, time.perf_counter() - t0))
                continue
            rows = check_rows(run(quick=args.quick), path.name)
            error = None
            for r in rows:
                med = r.get("median_us")
                shown = f"{med:10.3f} us" if isinstance(med, (int, float)) else f"{r.get('value')}"
                ratio = f"  ratio {r['ratio']:.2f}" if isinstance(r.get("ratio"), (int, float)) else ""
                print(f"   {r['benchmark']} | {r['case']}: {shown}{ratio}", flush=True)
        except Exception:
            rows, error = [], traceback.format_exc(limit=6)
            failed += 1
            print(error, file=sys.stderr)
        sections.append((path, module, rows, error, time.perf_counter() - t0))
    args.output.write_text(render(sections, info, command, started, load_before, args.quick))
    print(f"wrote {args.output}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
