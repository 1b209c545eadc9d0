"""`jtfdi info`'s text: joints named by 0-based index and name, in the table and in the T(q) pattern."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

import numpy as np

from jtfdi.views.report import T_pattern, info_text


def pattern_rows(text: str, n: int) -> list[list[str]]:
    """The rows `  i [c0  c1 ...]` of the T(q) pattern in an info text, by their index."""
    rows = {}
    for line in text.splitlines():
        m = re.fullmatch(r"\s+(\d+) \[(.*)\]", line)
        if m:
            rows[int(m.group(1))] = m.group(2).split()
    assert sorted(rows) == list(range(n))
    return [rows[i] for i in range(n)]


def test_wrist_info_names_joints_by_0_based_index(robot) -> None:
    wrist = robot("wrist3")
    text = info_text(wrist, bounds=False)
    # The URDF's revolute joints, in file order (the chain's order): index k is the k-th.
    urdf = ET.parse(wrist.urdf_path).getroot()
    names = [j.get("name") for j in urdf.iter("joint") if j.get("type") in ("revolute", "continuous")]
    assert names == ["joint1", "joint2", "joint3"]
    for k, name in enumerate(names):
        assert re.search(rf"^\s+{k} {name}\s", text, flags=re.M), f"row '{k} {name}'"
    header = next(line for line in text.splitlines() if "T(q) pattern" in line)
    assert "0-based" in header
    # The paper: T = [[1,0,0],[0,1,0],[cos q_2,0,1]] in its 1-based numbering, i.e. the entry
    # (2, 0) depends on the middle joint, 0-based index 1, and on nothing else.
    assert pattern_rows(text, 3) == [["1", "0", "0"], ["0", "1", "0"], ["f(q1)", "0", "1"]]
    q = np.zeros(3)
    for m in range(3):
        moved = q.copy()
        moved[m] = 0.7
        assert (abs(wrist.T(moved)[2, 0] - wrist.T(q)[2, 0]) > 1e-3) == (m == 1)


def test_panda_pattern_lists_the_joints_between(robot) -> None:
    """ERRATA 1: T_ij (i > j) depends on q_{j+1} .. q_{i-1} only, the same range 0- or 1-based."""
    panda = robot("panda")
    table = T_pattern(panda)
    for i in range(panda.n):
        for j in range(panda.n):
            if i > j + 1:
                assert table[i][j] == "f(" + ",".join(f"q{m}" for m in range(j + 1, i)) + ")"
            else:
                assert not table[i][j].startswith("f(")
    assert pattern_rows(info_text(panda, bounds=False), panda.n) == table
    assert "q7" not in info_text(panda, bounds=False), "a 1-based index of the Panda's last joint"
