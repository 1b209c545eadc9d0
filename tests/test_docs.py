"""Every ```python block of README.md and docs/*.md runs, page by page.

Each page's blocks run in order in one namespace, in a fresh interpreter, from a
temporary folder (so a block that writes `run.npz` writes it there). Read-only inputs
a reader at the repository root can name (`tests/data/...`) are linked into that
folder. A block whose first line is `# requires: NAME[, NAME]` needs an optional extra
or real data and is skipped, with the reason, when that is missing; such a block must
not define anything a later block of its page uses. For the `ros` blocks, the folder
also holds `run.mcap`, a ROS 2 bag of a simulated Panda as franka_ros2 records it
(`/franka/joint_states`) with its motor torque on `/motor_torque`.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
import textwrap
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^(?P<indent>[ \t]*)```(?P<lang>[\w-]*)\s*$")
REQUIRES = re.compile(r"^#\s*requires:\s*(?P<names>[\w ,-]+)$")


def _has_module(name: str) -> bool:
    return importlib.util.find_spec(name) is not None


def _data_folder() -> str | None:
    folder = os.environ.get("JTFDI_DATA")
    return folder if folder and Path(folder).is_dir() else None


#: What each `# requires:` name needs, and the skip reason when it is missing.
REQUIREMENTS = {
    "ros": (lambda: _has_module("rosbags"), 'needs the ros extra: pip install -e ".[ros]"'),
    "dask": (
        lambda: _has_module("distributed"),
        'needs the distributed extra: pip install -e ".[distributed]"',
    ),
    "data": (lambda: _data_folder() is not None, "needs the real recordings: set JTFDI_DATA to their folder"),
    # A real Franka: its address in JTFDI_FRANKA_HOST (never guessed) and the franka extra.
    "franka-arm": (
        lambda: bool(os.environ.get("JTFDI_FRANKA_HOST")) and _has_module("franky"),
        'needs a Franka: set JTFDI_FRANKA_HOST and pip install -e ".[franka]"',
    ),
}


@dataclass(frozen=True)
class Block:
    """One fenced python block of a page."""

    page: str
    index: int
    line: int
    code: str
    requires: tuple[str, ...]

    @property
    def id(self) -> str:
        return f"{self.page}#{self.index}(line {self.line})"


def blocks_of(path: Path, root: Path = ROOT) -> list[Block]:
    """The ```python blocks of a markdown file, dedented (blocks inside list items too)."""
    lines = path.read_text().splitlines()
    page = str(path.relative_to(root))
    out: list[Block] = []
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m or not m["lang"]:
            i += 1
            continue
        start, lang, indent = i, m["lang"], m["indent"]
        i += 1
        body = []
        while i < len(lines) and lines[i].strip() != "```":
            body.append(lines[i])
            i += 1
        i += 1
        if lang != "python":
            continue
        code = textwrap.dedent("\n".join(body))
        assert all(not line or line.startswith(indent) for line in body), f"{page}:{start + 1}: ragged block"
        first = code.lstrip().splitlines()[0] if code.strip() else ""
        req = REQUIRES.match(first)
        names = tuple(n.strip() for n in req["names"].split(",")) if req else ()
        out.append(Block(page, len(out), start + 1, code, names))
    return out


ALL_BLOCKS = [b for p in PAGES for b in blocks_of(p)]

RUNNER = r"""
import json, sys, time, traceback, warnings
blocks = json.load(sys.stdin)
ns = {"__name__": "__main__"}
results = []
failed = None
for b in blocks:
    if b["skip"]:
        results.append({"status": "skipped", "detail": b["skip"]})
        continue
    if failed is not None:
        results.append({"status": "not run", "detail": f"block {failed} of this page failed"})
        continue
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            exec(compile(b["code"], b["id"], "exec"), ns)
    except BaseException:
        failed = b["index"]
        detail = traceback.format_exc()
        results.append({"status": "failed", "detail": detail, "seconds": time.perf_counter() - t0})
    else:
        results.append({"status": "passed", "detail": "", "seconds": time.perf_counter() - t0})
print("\nRESULTS " + json.dumps(results))
"""


def skip_reason(block: Block) -> str:
    reasons = []
    for name in block.requires:
        check, reason = REQUIREMENTS[name]
        if not check():
            reasons.append(reason)
    return "; ".join(reasons)


def write_panda_bag(path: Path) -> None:
    """A ROS 2 bag of a 1 s simulated Panda run: JointState q, qd, tau_J and a motor-torque array."""
    import numpy as np

    import jtfdi

    spec = importlib.util.spec_from_file_location("_rosbag_helpers", ROOT / "tests" / "io" / "test_rosbag.py")
    assert spec and spec.loader
    helpers = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(helpers)
    panda = jtfdi.load("panda")
    log = jtfdi.simulate(panda, 1.0, 1e-3, noise=jtfdi.Noise(torque_bound=0.05), seed=1)
    stamps = helpers.T0 + np.round(log.t * 1e9).astype(np.int64)
    states = [
        helpers.js(int(s), panda.joint_names, position=q, velocity=v, effort=tau)
        for s, q, v, tau in zip(stamps, log.q, log.v_true, log.tau_J, strict=True)
    ]
    motor = [(int(s) + 200_000, tau) for s, tau in zip(stamps, log.tau_m, strict=True)]
    helpers.write_bag(path, "mcap", {"/franka/joint_states": states, "/motor_torque": (helpers.F64, motor)})


@cache
def run_page(page: str, workdir: str) -> tuple[list[dict], str]:
    """Run a page's blocks in one fresh interpreter; one result per block, and its output."""
    blocks = [b for b in ALL_BLOCKS if b.page == page]
    work = Path(workdir)
    (work / "tests").mkdir(exist_ok=True)
    link = work / "tests" / "data"
    if not link.exists():
        link.symlink_to(ROOT / "tests" / "data", target_is_directory=True)
    if any("ros" in b.requires and not skip_reason(b) for b in blocks) and not (work / "run.mcap").exists():
        write_panda_bag(work / "run.mcap")
    payload = [{"id": b.id, "index": b.index, "code": b.code, "skip": skip_reason(b)} for b in blocks]
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.run(
        [sys.executable, "-c", RUNNER],
        input=json.dumps(payload),
        capture_output=True,
        text=True,
        cwd=work,
        env=env,
        timeout=600,
    )
    marker = proc.stdout.rfind("RESULTS ")
    assert marker >= 0, f"{page}: the runner died\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return json.loads(proc.stdout[marker + len("RESULTS ") :]), proc.stderr[-3000:]


def test_the_pages_have_python_blocks_and_known_requirements() -> None:
    # A doc test that finds no block would pass vacuously.
    pages = {b.page for b in ALL_BLOCKS}
    assert "README.md" in pages and len(pages) >= 6, pages
    for b in ALL_BLOCKS:
        assert set(b.requires) <= set(REQUIREMENTS), f"{b.id}: unknown requirement {b.requires}"
        assert b.code.strip(), f"{b.id} is empty"


def test_blocks_of_reads_indented_blocks_and_requirements(tmp_path: Path) -> None:
    page = tmp_path / "page.md"
    page.write_text(
        "text\n\n```python\nx = 1\n```\n\n- item\n\n  ```python\n  # requires: ros\n  y = x + 1\n  ```\n"
        "\n```text\nnot python\n```\n"
    )
    found = blocks_of(page, root=tmp_path)
    assert [b.code.strip() for b in found] == ["x = 1", "# requires: ros\ny = x + 1"]
    assert [b.requires for b in found] == [(), ("ros",)]


@pytest.fixture(scope="module")
def workdirs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    return {p: str(tmp_path_factory.mktemp(Path(p).stem)) for p in {b.page for b in ALL_BLOCKS}}


@pytest.mark.slow
@pytest.mark.parametrize("block", ALL_BLOCKS, ids=[b.id for b in ALL_BLOCKS])
def test_doc_block_runs(block: Block, workdirs: dict[str, str]) -> None:
    results, stderr = run_page(block.page, workdirs[block.page])
    result = results[block.index]
    if result["status"] == "skipped":
        pytest.skip(result["detail"])
    assert result["status"] == "passed", f"{block.id} {result['status']}:\n{result['detail']}\n{stderr}"


LINK = re.compile(r"\[[^\]]*\]\((?P<target>[^)\s]+)\)")


def slug(heading: str) -> str:
    """GitHub's anchor of a markdown heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    return {slug(m[1]) for m in re.finditer(r"^#+ (.*)$", path.read_text(), re.M)}


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_relative_links_resolve(page: Path) -> None:
    # The README once linked a page that no longer existed.
    bad = []
    for m in LINK.finditer(page.read_text()):
        target = m["target"]
        if re.match(r"^[a-z]+:", target):
            continue  # an absolute URL
        file, _, anchor = target.partition("#")
        dest = (page.parent / file).resolve() if file else page
        if not dest.exists():
            bad.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            bad.append(f"{target}: no heading #{anchor} in {dest.name}")
    assert not bad, f"{page.relative_to(ROOT)}: broken links\n" + "\n".join(bad)


def test_slug_is_githubs() -> None:
    assert slug("Noise bounds, per joint") == "noise-bounds-per-joint"
    assert slug("Real data: Kinova Gen3, friction on the rotor side") == (
        "real-data-kinova-gen3-friction-on-the-rotor-side"
    )
