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
