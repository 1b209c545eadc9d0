"""The README's two set-up commands, and that CI runs the same test command."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def first_bash_block(text: str) -> list[str]:
    lines = text.splitlines()
    start = lines.index("```bash") + 1
    end = lines.index("```", start)
    return [line for line in lines[start:end] if line.strip()]


def test_readme_first_block_is_main_job_then_tests() -> None:
    block = first_bash_block((ROOT / "README.md").read_text())
    assert len(block) == 2
    assert block[0].startswith("pip install -e . && jtfdi reproduce")
    assert block[1] == 'pip install -e ".[test]" && python -m pytest -q'


def test_ci_runs_the_readme_test_command() -> None:
    ci = (ROOT / ".ci" / "run").read_text()
    block = first_bash_block((ROOT / "README.md").read_text())
    test_command = block[1].split("&&", 1)[1].strip()
    assert f"\n{test_command}\n" in ci
    assert "awk" not in ci
