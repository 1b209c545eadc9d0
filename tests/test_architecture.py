"""The package's layering (docs/ARCHITECTURE.md), checked on the source with `ast`.

- Wings, lowest first: model -> io -> simulation, detection -> views -> evaluation, live -> cli.
  A module-level import never reaches a wing above its own (a function-level import of a
  view, for a drawing convenience such as `Diagnosis.plot`, is the one kind allowed).
- No module imports a private name (leading underscore) of another wing, nor a private
  module of it; `jtfdi._checks` and `jtfdi.exceptions` are shared by every wing.
- `import jtfdi` loads neither matplotlib nor meshcat, and needs no `jtfdi.cli`.
- `examples/` and `studies/` reach the package only as `jtfdi.X` or `jtfdi.<wing>.X` (names
  in the `__all__` of `jtfdi` or of the wing), never a private name.
"""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

import jtfdi

PACKAGE = Path(jtfdi.__file__).resolve().parent
RANK = {
    "model": 0,
    "io": 1,
    "simulation": 2,
    "detection": 2,
    "views": 3,
    "evaluation": 4,
    "live": 4,
    "cli": 5,
}
SHARED = {"_checks", "exceptions", "__init__"}


def wing_of(module: tuple[str, ...]) -> str | None:
    """The wing of a module path relative to the package, e.g. ('model', 'robot') -> 'model'."""
    if not module:
        return None
    head = module[0]
    return head if head in RANK else None


def modules() -> list[tuple[tuple[str, ...], Path]]:
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).with_suffix("")
        out.append((rel.parts, path))
    return out


def resolve(current: tuple[str, ...], node: ast.ImportFrom) -> tuple[str, ...]:
    """Absolute module path (relative to the package) of a relative `from ... import`."""
    package = current[:-1]
    base = package[: len(package) - (node.level - 1)] if node.level else ()
    return base + (tuple(node.module.split(".")) if node.module else ())


def imports(path: Path, current: tuple[str, ...]) -> list[tuple[tuple[str, ...], list[str], bool]]:
    """(target module, imported names, at module level) of each jtfdi import in a file."""
    tree = ast.parse(path.read_text())
    top = set(map(id, tree.body))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                target = resolve(current, node)
            elif node.module and node.module.split(".")[0] == "jtfdi":
                target = tuple(node.module.split(".")[1:])
            else:
                continue
            out.append((target, [a.name for a in node.names], id(node) in top))
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "jtfdi":
                    out.append((tuple(a.name.split(".")[1:]), [], id(node) in top))
    return out


def test_no_import_reaches_a_higher_wing() -> None:
    bad = []
    for current, path in modules():
        own = wing_of(current)
        if own is None:
            continue
        for target, _names, top in imports(path, current):
            other = wing_of(target)
            if other is None or other == own:
                continue
            if RANK[other] > RANK[own] and (top or other != "views"):
                bad.append(f"{'/'.join(current)} imports {'.'.join(target)}")
            if RANK[other] == RANK[own] and top:
                bad.append(f"{'/'.join(current)} imports its sibling wing {'.'.join(target)}")
    assert not bad, "imports against the layering:\n" + "\n".join(bad)


def test_no_private_name_of_another_wing_is_imported() -> None:
    bad = []
    for current, path in modules():
        own = wing_of(current)
        for target, names, _ in imports(path, current):
            if not target or target[-1] in SHARED or target == ("_checks",):
                continue
            other = wing_of(target)
            if other == own and own is not None:
                continue
            private_module = any(part.startswith("_") and part not in SHARED for part in target)
            private_names = [n for n in names if n.startswith("_")]
            if private_module or private_names:
                bad.append(f"{'/'.join(current)}: from {'.'.join(target)} import {', '.join(names)}")
    assert not bad, "private names reached across wings:\n" + "\n".join(bad)


def test_layering_test_sees_the_package() -> None:
    # A check that finds no module would pass vacuously.
    found = {wing_of(m) for m, _ in modules()}
    assert set(RANK) <= found | {"cli"} and len(modules()) > 25


# ---------------------------------------------------------------- inside the detection wing

#: The detection wing by concept, lowest first (docs/ARCHITECTURE.md). A module imports only
#: modules of its own layer or a lower one; a package's `__init__` loads only the lowest
#: layer of its modules at module level (the rest on first use, `__getattr__`), so that
#: importing any module of the package never loads a higher layer.
LAYERS: tuple[frozenset[str], ...] = tuple(
    frozenset(layer)
    for layer in (
        {"masks", "hysteresis", "metadata"},  # which samples are tested; episodes; what a log declares
        # rotor-side arithmetic
        {"rotor.thresholds", "rotor.design", "rotor._foh", "rotor._kernel", "rotor._sweep"},
        {"settings"},  # the Detector's one validated settings object (defaults from rotor.design)
        {"events"},  # the rotor side's event and episode rule
        {"friction"},
        {
            "link.parameters",
            "link.bias",
            "link.contacts",
            "link.thresholds",
            "link._kernel",
            "link._norms",
            "link._pass",
            "link.observer",
        },
        {"classification"},  # reads both sides
        {"link.setup"},  # how `diagnose` runs the link side and classifies its episodes
        {"calibration"},  # the `Calibration` type (the detector checks it) and `calibrate`
        {"rotor.detector", "rotor.batch"},
        {"diagnose"},
    )
)
#: Function-level imports that point up, each with its reason; the list only shrinks.
#: `calibrate` runs `diagnose`, while `Calibration`, in the same file, sits below the detector
#: that checks it: splitting calibration.py (others change it this round) removes both.
UPWARD = {("calibration", "diagnose"), ("calibration", "rotor.design")}
WING = PACKAGE / "detection"


def detection_layer(name: str) -> int:
    for k, layer in enumerate(LAYERS):
        if name in layer:
            return k
    raise AssertionError(f"detection/{name.replace('.', '/')}.py is in no layer of LAYERS: add it")


def wing_sources() -> list[tuple[str, bool, str]]:
    """(name relative to the wing, is a package `__init__`, source) of every module of the wing."""
    out = []
    for path in sorted(WING.rglob("*.py")):
        rel = path.relative_to(WING).with_suffix("")
        package = rel.name == "__init__"
        parts = rel.parts[:-1] if package else rel.parts
        out.append((".".join(parts), package, path.read_text()))
    return out


def wing_imports(name: str, package: bool, source: str) -> list[tuple[str, list[str], bool]]:
    """(target relative to the wing, names, at module level) of each `from` import of the wing in
    a module; those under `if TYPE_CHECKING:` (annotations, which load nothing) are left out."""
    tree = ast.parse(source)
    typing_only = {
        id(n)
        for node in ast.walk(tree)
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)
        for n in ast.walk(node)
    }
    top = set(map(id, tree.body))
    current = ("detection", *name.split("."), *(("__init__",) if package else ()))
    out = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.ImportFrom) or id(node) in typing_only:
            continue
        if node.level:
            target = resolve(tuple(p for p in current if p), node)
        elif node.module and node.module.split(".")[:2] == ["jtfdi", "detection"]:
            target = tuple(node.module.split(".")[1:])
        else:
            continue
        if target[:1] == ("detection",):
            out.append((".".join(target[1:]), [a.name for a in node.names], id(node) in top))
    return out


def is_wing_package(name: str) -> bool:
    return (WING / Path(*name.split(".")) / "__init__.py").is_file() if name else True


def layer_violations(sources: list[tuple[str, bool, str]]) -> list[str]:
    """Imports of the wing against `LAYERS` (see there)."""
    bad = []
    for name, package, source in sources:
        if not name:
            continue  # detection/__init__.py: the wing's public face, above every layer
        for target, names, top in wing_imports(name, package, source):
            if is_wing_package(target):
                subs = [f"{target}.{n}" if target else n for n in names]
                if not all((WING / Path(*s.split("."))).with_suffix(".py").is_file() for s in subs):
                    bad.append(
                        f"{name} imports names of the package {target or 'detection'} (import its modules)"
                    )
                    continue
                targets = subs
            else:
                targets = [target]
            for t in targets:
                if package:
                    own = min(detection_layer(m) for m, p, _ in sources if not p and m.startswith(name + "."))
                    if top and detection_layer(t) != own:
                        bad.append(f"{name}/__init__ loads {t} at module level, above its lowest layer")
                elif detection_layer(t) > detection_layer(name) and (top or (name, t) not in UPWARD):
                    bad.append(f"{name} imports {t}{'' if top else ' (in a function)'}, a higher layer")
    return bad


def test_detection_layers_point_one_way() -> None:
    sources = wing_sources()
    assert len(sources) > 20 and {"rotor.detector", "link.observer", "masks"} <= {n for n, _, _ in sources}
    bad = layer_violations(sources)
    assert not bad, "imports against the layers of detection/ (LAYERS):\n" + "\n".join(bad)
    used = {
        (name, t)
        for name, package, source in sources
        for t, _, top in wing_imports(name, package, source)
        if not top and name and not package
    }
    assert used >= UPWARD, f"stale UPWARD entries (remove them): {sorted(UPWARD - used)}"


def test_the_layer_check_catches_an_import_the_wrong_way() -> None:
    wrong = [
        ("masks", False, "from .diagnose import diagnose\n"),
        ("events", False, "def f():\n    from .rotor.detector import Detector\n"),
        ("classification", False, "from .link import Contact\n"),
        ("link", True, "from .setup import LinkSetup\n"),
        (
            "friction",
            False,
            "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .diagnose import Diagnosis\n",
        ),
        ("link.setup", False, "from ..classification import classify\nfrom .observer import LinkObserver\n"),
    ]
    real = [s for s in wing_sources() if s[0] not in {w[0] for w in wrong}]
    bad = layer_violations(wrong + real)
    assert len(bad) == 4, bad
    assert any("masks imports diagnose" in b for b in bad) and any("(in a function)" in b for b in bad)
    assert any("names of the package link" in b for b in bad) and any(
        "link/__init__ loads link.setup" in b for b in bad
    )


def test_import_jtfdi_loads_no_viewer_or_plotting_library() -> None:
    code = (
        "import sys, jtfdi; "
        "print(sorted(m for m in ('matplotlib', 'meshcat', 'jtfdi.cli', 'jtfdi.views') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


# ---------------------------------------------------------------- examples and studies


ROOT = PACKAGE.parent
#: What a script may name after `jtfdi.`: a wing (then a name of its `__all__`), or a name of
#: `jtfdi.__all__`. `jtfdi.live` is being built on its own branch.
SCRIPT_WINGS = (*(w for w in RANK if w != "cli"), "live")


def public_reach_violations(path: Path) -> list[str]:
    """Imports and attribute chains of `jtfdi` in a script that go past `jtfdi.X` or
    `jtfdi.<wing>.X`, or name something private."""
    bad: list[str] = []
    tree = ast.parse(path.read_text())
    inner = {id(n.value) for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    for node in ast.walk(tree):
        if id(node) in inner:
            continue  # a chain is judged whole, at its outermost attribute
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "jtfdi":
            parts = node.module.split(".")
            names = [a.name for a in node.names]
            if len(parts) > 2 or (len(parts) == 2 and parts[1] not in SCRIPT_WINGS):
                bad.append(f"line {node.lineno}: from {node.module} import {', '.join(names)}")
            elif any(n.startswith("_") for n in names):
                bad.append(f"line {node.lineno}: private name from {node.module}")
            else:
                module = importlib.import_module(node.module)
                hidden = [n for n in names if n not in getattr(module, "__all__", ()) and n != "*"]
                if hidden:
                    bad.append(f"line {node.lineno}: {node.module} does not export {', '.join(hidden)}")
        elif isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                if parts[0] == "jtfdi" and (
                    len(parts) > 2 or (len(parts) == 2 and parts[1] not in SCRIPT_WINGS)
                ):
                    bad.append(f"line {node.lineno}: import {a.name}")
        elif isinstance(node, ast.Attribute):
            chain = []
            cur: ast.AST = node
            while isinstance(cur, ast.Attribute):
                chain.append(cur.attr)
                cur = cur.value
            if not (isinstance(cur, ast.Name) and cur.id == "jtfdi"):
                continue
            chain.reverse()
            if chain[0] in SCRIPT_WINGS and len(chain) > 1:
                wing = importlib.import_module(f"jtfdi.{chain[0]}")
                if chain[1] not in getattr(wing, "__all__", ()):
                    bad.append(
                        f"line {node.lineno}: jtfdi.{'.'.join(chain[:2])} is not in its wing's __all__"
                    )
            elif chain[0] not in SCRIPT_WINGS and chain[0] not in jtfdi.__all__ and chain[0] != "__version__":
                bad.append(f"line {node.lineno}: jtfdi.{chain[0]} is not in jtfdi.__all__")
    return bad


SCRIPTS = sorted([*(ROOT / "examples").glob("*.py"), *(ROOT / "studies").glob("*.py")])


def test_there_are_examples_and_studies() -> None:
    folders = {p.parent.name for p in SCRIPTS}
    assert folders == {"examples", "studies"} and len(SCRIPTS) >= 8


@pytest.mark.parametrize("path", SCRIPTS, ids=[f"{p.parent.name}/{p.name}" for p in SCRIPTS])
def test_scripts_use_the_public_face_only(path: Path) -> None:
    bad = public_reach_violations(path)
    assert not bad, f"{path.relative_to(ROOT)} reaches past the public face:\n" + "\n".join(bad)


def test_the_public_reach_check_catches_private_imports(tmp_path: Path) -> None:
    script = tmp_path / "s.py"
    script.write_text(
        "import jtfdi\nfrom jtfdi.detection.link import LinkObserver\nfrom jtfdi.evaluation import _x\n"
        "jtfdi.detection.link.calibrate_link\njtfdi.load\njtfdi.evaluation.run_campaign\n"
    )
    bad = public_reach_violations(script)
    assert len(bad) == 3, bad
