"""Hygiene of the repository as a whole, checked on the source.

- No machine path (a home, a scratch or a shared folder of one machine, a Windows drive)
  in a tracked file: data come from `--data` or `JTFDI_DATA`, never from a path that
  exists on one machine only.
- The package's module-level imports form no cycle.
- No function is longer than 120 lines, outside the compiled kernel.

(That `examples/` and `studies/` use only the public face is in test_architecture.py.)
"""

from __future__ import annotations

import ast
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "jtfdi"

# The character classes keep this file from matching its own patterns.
MACHINE_PATH = re.compile(r"(?<![\w.~-])/(?:wor[k]|hom[e]|roo[t]|tm[p])/|\b[A-Z]:\\[A-Za-z]")
BINARY = {".png", ".gz", ".npz", ".stl", ".dae", ".obj", ".jpg", ".pdf"}
#: Files that may still name a machine path, each with the reason.
PATHS_ALLOWED: set[str] = set()


def tracked_files() -> list[str]:
    """The files git tracks (CI runs in a clone), else every file under the root but caches."""
    try:
        out = subprocess.run(
            ["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True, timeout=60
        ).stdout.split("\n")
        files = [f for f in out if f]
    except (OSError, subprocess.CalledProcessError):
        skip = {".git", ".venv-ci", "__pycache__", ".mypy_cache", ".ruff_cache", ".pytest_cache"}
        files = [
            str(p.relative_to(ROOT))
            for p in ROOT.rglob("*")
            if p.is_file() and not skip & set(p.parts) and not p.name.endswith(".egg-info")
        ]
    assert len(files) > 100, files
    return files


def test_no_machine_path_in_tracked_files() -> None:
    found = []
    for name in tracked_files():
        path = ROOT / name
        if path.suffix in BINARY or name in PATHS_ALLOWED or not path.is_file():
            continue
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            continue
        for number, line in enumerate(text.splitlines(), 1):
            if MACHINE_PATH.search(line):
                found.append(f"{name}:{number}: {line.strip()[:100]}")
    assert not found, "machine paths in the tree:\n" + "\n".join(found)
    stale = sorted(
        p for p in PATHS_ALLOWED if (ROOT / p).is_file() and not MACHINE_PATH.search((ROOT / p).read_text())
    )
    assert not stale, f"remove from PATHS_ALLOWED, they are clean now: {stale}"


@pytest.mark.parametrize(
    "line, hit",
    [
        ("data = Path('/" + "work/shared/data')", True),
        ("see /" + "home/me/notes.md", True),
        ("python x.py --csv /" + "tmp/small.csv", True),
        ("open('/" + "root/.config')", True),
        ("C:" + "\\Users\\me", True),
        ("tmp_path / 'work' / 'x'", False),
        ("docs/work/notes.md and jtfdi/tmp/x", False),
        ("https://example.org/home/page", False),
    ],
)
def test_the_machine_path_pattern(line: str, hit: bool) -> None:
    assert bool(MACHINE_PATH.search(line)) is hit


# ---------------------------------------------------------------- import cycles


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def is_package(name: str) -> bool:
    return (ROOT / Path(*name.split(".")) / "__init__.py").is_file()


def is_module(name: str) -> bool:
    return is_package(name) or (ROOT / Path(*name.split("."))).with_suffix(".py").is_file()


def top_level_imports(tree: ast.Module) -> list[ast.Import | ast.ImportFrom]:
    """Imports that run when the module is imported: its body, and inside top-level
    `try`/`if` blocks except `if TYPE_CHECKING:`."""
    out: list[ast.Import | ast.ImportFrom] = []
    stack: list[ast.stmt] = list(tree.body)
    while stack:
        node = stack.pop()
        if isinstance(node, ast.Import | ast.ImportFrom):
            out.append(node)
        elif isinstance(node, ast.If):
            if "TYPE_CHECKING" in ast.unparse(node.test):
                stack.extend(node.orelse)
            else:
                stack.extend(node.body + node.orelse)
        elif isinstance(node, ast.Try):
            stack.extend(node.body + node.orelse + node.finalbody)
            for handler in node.handlers:
                stack.extend(handler.body)
    return out


def import_graph() -> dict[str, set[str]]:
    """jtfdi module -> the jtfdi modules its module-level imports load."""
    graph: dict[str, set[str]] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        name = module_name(path)
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        edges: set[str] = set()
        for node in top_level_imports(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                edges |= {a.name for a in node.names if a.name.split(".")[0] == "jtfdi"}
                continue
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + (node.module.split(".") if node.module else []))
            elif node.module and node.module.split(".")[0] == "jtfdi":
                target = node.module
            else:
                continue
            if node.module:
                edges.add(target)
            for a in node.names:  # `from . import kinova`: the submodule itself
                if is_module(f"{target}.{a.name}"):
                    edges.add(f"{target}.{a.name}")
                elif not node.module:
                    edges.add(target)
        graph[name] = {e for e in edges if is_module(e) and e != name}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the graph as a path of names, or None (depth-first search)."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_module_level_imports_form_no_cycle() -> None:
    graph = import_graph()
    assert len(graph) > 40 and graph["jtfdi"], "the import graph sees no package"
    assert "jtfdi.io.kinova" in graph["jtfdi.io"]  # `from . import kinova` is an edge
    cycle = find_cycle(graph)
    assert cycle is None, "module-level import cycle: " + " -> ".join(cycle or [])


def test_find_cycle_finds_one() -> None:
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


# ---------------------------------------------------------------- long functions

MAX_LINES = 120
#: The compiled kernel keeps its loops whole (numba), so it is not checked.
#: Compiled (numba) kernels: one loop each, kept whole so that numba compiles one function.
UNCHECKED = {
    "jtfdi/detection/rotor/_kernel.py",
    "jtfdi/detection/link/_kernel.py",
    "jtfdi/detection/rotor/_foh.py",
}
#: Functions over the limit, each with its reason (a stale entry fails the test). Empty:
#: every function outside the compiled kernels (UNCHECKED) is within the limit.
LONG_ALLOWED: set[str] = set()


def long_functions() -> dict[str, int]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = str(path.relative_to(ROOT))
        if rel in UNCHECKED:
            continue
        tree = ast.parse(path.read_text())

        def walk(node: ast.AST, prefix: str, rel: str = rel) -> None:
            for child in ast.iter_child_nodes(node):
                if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                    qual = f"{prefix}{child.name}"
                    if not isinstance(child, ast.ClassDef):
                        length = (child.end_lineno or child.lineno) - child.lineno + 1
                        if length > MAX_LINES:
                            out[f"{rel}::{qual}"] = length
                    walk(child, qual + ".")

        walk(tree, "")
    return out


def test_no_function_over_120_lines() -> None:
    found = long_functions()
    new = {k: v for k, v in found.items() if k not in LONG_ALLOWED}
    assert not new, "functions over 120 lines (split them):\n" + "\n".join(
        f"{k}: {v}" for k, v in new.items()
    )
    stale = sorted(LONG_ALLOWED - set(found))
    assert not stale, f"remove from LONG_ALLOWED, now within {MAX_LINES} lines: {stale}"
