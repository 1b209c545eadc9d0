"""The naming rules of docs/NAMING.md, enforced on every public signature.

Public signatures: every function and class of `jtfdi.__all__` and of each wing's
`__all__` (a class: its constructor and its public methods). Each rule below is one
test; today's violations are listed, with the reason they stay, in ALLOWED, which
the lead shrinks as branches that rename them merge. An allow-list entry that no
longer matches a violation fails too, so the list cannot go stale.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import re
from collections.abc import Callable, Iterator
from typing import Any

import pytest

import jtfdi
from jtfdi import Calibration
from jtfdi.detection import LinkCalibration

WINGS = ("model", "io", "simulation", "detection", "views", "evaluation", "live")

#: Names that mean the sample period [s]: the rule says `dt`.
#: (Not `h`, the paper's signature vector, nor `period`, an intermittent fault's own period.)
PERIOD_NAMES = {"sample_period", "sampling_period", "timestep", "time_step"}
#: Names that mean the bound on the unmodelled rotor-side torque [N m]: the rule says `noise_bound`.
NOISE_NAMES = {"c_n", "cn", "noise_bounds", "noise_limit", "torque_noise_bound"}
#: Names that mean "samples not tested": the rule says `exclude`.
EXCLUDE_NAMES = {"mask", "skip", "ignore", "exclude_mask", "excluded", "drop"}
#: The one velocity vocabulary: where a velocity comes from.
VELOCITY_WORDS = {"auto", "estimated", "measured", "difference", "true"}
#: The data arguments (robot, log, and a simulation's duration and period) after which
#: every option, i.e. every parameter with a default, is keyword-only.
#: A settings object (`Detector(robot, settings)`, as qpsolvers' `solve_problem(problem)`)
#: is the data of the call: its fields are the options, keyword-only in the convenience form.
DATA_ARGS = ("robot", "log", "logs", "duration", "dt", "settings")

# (qualified name, rule, parameter): a violation of today, kept until its owner renames it.
ALLOWED: set[tuple[str, str, str]] = {
    # `Calibration` is the one learned object; its two fields are its parts, not a second
    # spelling of `calibration=` (a user passes the whole as `calibration=`).
    ("jtfdi.detection.calibration.Calibration.__dataclass_init__", "calibration", "rotor"),
    ("jtfdi.detection.calibration.Calibration.__dataclass_init__", "calibration", "link"),
    # `calibration=`: the link side's learned thresholds (a LinkCalibration) go by
    # `link=` and `threshold=`; issue 19a unifies the learner.
    ("jtfdi.detection.diagnose.diagnose", "calibration", "link"),
    ("jtfdi.detection.link.observer.LinkObserver.__init__", "calibration", "threshold"),
    ("jtfdi.detection.link.observer.LinkResidual.with_thresholds", "calibration", "threshold"),
    ("jtfdi.detection.link.observer.residual_from_signal", "calibration", "threshold"),
    # velocity vocabulary: the link side's "rotor" is the rotor observer's estimate,
    # i.e. "estimated" (diagnose: issue 19a's plumbing).
    ("jtfdi.detection.diagnose.diagnose", "velocity", "link_velocity"),
    # keyword-only options: the baselines, the plant and the link observer.
    ("jtfdi.detection.link.observer.LinkObserver.__init__", "keyword_only", "K"),
    # The baselines and the plant: evaluation/ and simulation/plant.py (issue 23's campaign).
    ("jtfdi.evaluation.baselines.direct.DirectResidual.__init__", "keyword_only", "bandwidth"),
    ("jtfdi.evaluation.baselines.momentum.MomentumObserver.__init__", "keyword_only", "K"),
    ("jtfdi.evaluation.baselines.momentum.observer_model", "keyword_only", "link_model"),
    ("jtfdi.evaluation.baselines.momentum.observer_model", "keyword_only", "rotor_model"),
    ("jtfdi.simulation.plant.Plant.__init__", "keyword_only", "rotor_model"),
}


def public_callables() -> Iterator[tuple[str, Callable[..., Any]]]:
    """(qualified name, callable) of every public function, constructor and method, once each."""
    seen: set[int] = set()
    modules = [jtfdi]
    for wing in WINGS:
        try:
            modules.append(importlib.import_module(f"jtfdi.{wing}"))
        except ModuleNotFoundError:
            continue  # a wing not built yet on this branch (jtfdi.live)
    for module in modules:
        for name in module.__all__:
            obj = getattr(module, name)
            if inspect.isclass(obj):
                if not obj.__module__.startswith("jtfdi") or issubclass(obj, BaseException):
                    continue
                qual = f"{obj.__module__}.{obj.__qualname__}"
                init = "__dataclass_init__" if dataclasses.is_dataclass(obj) else "__init__"
                members = [(init, obj.__init__)]
                members += [(n, m) for n, m in vars(obj).items() if not n.startswith("_") and callable(m)]
                for member, fn in members:
                    fn = inspect.unwrap(getattr(fn, "__func__", fn))
                    if id(fn) in seen or not (inspect.isfunction(fn) or inspect.ismethod(fn)):
                        continue
                    if member.endswith("init__") and not getattr(fn, "__module__", "").startswith("jtfdi"):
                        continue  # object.__init__
                    seen.add(id(fn))
                    yield f"{qual}.{member}", fn
            elif inspect.isfunction(obj) and obj.__module__.startswith("jtfdi") and id(obj) not in seen:
                seen.add(id(obj))
                yield f"{obj.__module__}.{obj.__qualname__}", obj


def parameters(fn: Callable[..., Any]) -> list[inspect.Parameter]:
    params = list(inspect.signature(fn).parameters.values())
    return params[1:] if params and params[0].name in ("self", "cls") else params


def arg_doc(fn: Callable[..., Any], name: str) -> str:
    """The Google-style `Args:` entry of parameter `name` (with its continuation lines)."""
    doc = inspect.getdoc(fn) or ""
    m = re.search(rf"^(\s*){re.escape(name)}( \(.*?\))?:(.*(?:\n\1\s+.*)*)", doc, re.M)
    return m.group(3) if m else ""


#: Constructors of dataclasses (results, settings): their fields are data, not options.
DATACLASS_INIT = ".__dataclass_init__"


def check(qual: str, fn: Callable[..., Any], rule: str) -> set[tuple[str, str, str]]:
    """The violations of one rule by one signature: (qualified name, rule, parameter)."""
    out = set()
    params = parameters(fn)
    for p in params:
        annotation = str(p.annotation)
        if (
            (rule == "dt" and p.name in PERIOD_NAMES)
            or (rule == "noise_bound" and p.name in NOISE_NAMES)
            or (rule == "exclude" and p.name in EXCLUDE_NAMES)
        ):
            out.add((qual, rule, p.name))
        elif rule == "calibration" and p.name != "calibration":
            if re.search(r"\b\w*Calibration\b", annotation) or p.name in ("cal", "link_calibration"):
                out.add((qual, rule, p.name))
        elif rule == "velocity" and (p.name == "velocity" or p.name.endswith("_velocity")):
            if "str" not in annotation and "Velocity" not in annotation:
                continue  # a speed [rad/s] such as smoothing_velocity, not a source
            words = set(re.findall(r'"(\w+)"', arg_doc(fn, p.name)))  # the values, "quoted"
            if isinstance(p.default, str):
                words.add(p.default)
            if not words <= VELOCITY_WORDS:
                out.add((qual, rule, p.name))
        elif rule == "keyword_only":
            if not params or params[0].name != "robot" or qual.endswith(DATACLASS_INIT):
                break
            if (
                p.kind is inspect.Parameter.POSITIONAL_OR_KEYWORD
                and p.default is not inspect.Parameter.empty
                and p.name not in DATA_ARGS
            ):
                out.add((qual, rule, p.name))
    return out


def violations(rule: str) -> set[tuple[str, str, str]]:
    return {v for qual, fn in public_callables() for v in check(qual, fn, rule)}


RULES = ("dt", "noise_bound", "exclude", "calibration", "velocity", "keyword_only")


def test_the_walk_sees_the_public_face() -> None:
    # A rule checked over no signature would pass vacuously.
    names = {q for q, _ in public_callables()}
    for expected in (
        "jtfdi.detection.diagnose.diagnose",
        "jtfdi.detection.rotor.detector.Detector.__init__",
        "jtfdi.detection.calibration.calibrate",
        "jtfdi.simulation.simulate.simulate",
        "jtfdi.detection.rotor.design.design",
    ):
        assert expected in names
    assert len(names) > 60


@pytest.mark.parametrize("rule", RULES)
def test_public_signatures_follow_the_naming_rules(rule: str) -> None:
    found = violations(rule)
    allowed = {a for a in ALLOWED if a[1] == rule}
    new = sorted(found - allowed)
    assert not new, f"signatures against the `{rule}` rule of docs/NAMING.md:\n" + "\n".join(map(str, new))
    stale = sorted(allowed - found)
    assert not stale, "allow-list entries that no longer match (remove them):\n" + "\n".join(map(str, stale))


def test_the_rules_catch_what_they_name() -> None:
    # The checks themselves, on a throwaway signature that breaks every rule once.
    def bad(
        robot: Any,
        log: Any,
        k: float = 1.0,
        *,
        sample_period: float = 1e-3,
        c_n: float = 0.1,
        mask: Any = None,
        link: LinkCalibration | None = None,
        friction_velocity: str = "rotor",
        smoothing_velocity: float = 0.05,
        dt: float = 1e-3,
        noise_bound: float = 0.1,
        exclude: Any = None,
        calibration: Calibration | None = None,
    ) -> None:
        """Bad.

        Args:
            friction_velocity: "rotor" or "measured".
        """

    found = {(rule, p) for rule in RULES for _, rule, p in check("bad", bad, rule)}
    assert found == {
        ("keyword_only", "k"),
        ("dt", "sample_period"),
        ("noise_bound", "c_n"),
        ("exclude", "mask"),
        ("calibration", "link"),
        ("velocity", "friction_velocity"),
    }
