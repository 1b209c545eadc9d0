r"""How a joint is named to a user: its 0-based index (as in the Python API) and its name.

One convention for figures, tables, `jtfdi info` and the CLI's messages (issue 10):

- in a sentence: `joint 3 (panda_joint4)`;
- in a table row: the index column then the name column, `  3 panda_joint4`;
- on a figure: the paper's symbol with the 0-based index as subscript and the
  name beside it, `q~_3 (panda_joint4)` (mathtext `$\tilde q_{3}$ (panda_joint4)`).

The index is the one `FaultEvent.joint`, `StepFault(joint, ...)` and the rows of
every (T, n) array use. The paper numbers joints from 1; these labels never do.
"""

from __future__ import annotations

from collections.abc import Sequence


def joint_label(index: int, name: str) -> str:
    """A joint in a sentence: `"joint 3 (panda_joint4)"`."""
    return f"joint {index} ({name})"


def joint_labels(indices: Sequence[int], names: Sequence[str]) -> str:
    """Several joints in a sentence: `"joint 1 (joint2), joint 2 (joint3)"`.

    Args:
        indices: 0-based joint indices.
        names: (n,) names of all the robot's joints.
    """
    return ", ".join(joint_label(i, names[i]) for i in indices)


def joint_symbol(symbol: str, index: int, name: str | None = None) -> str:
    r"""A joint's quantity on a figure, in mathtext: `"$\tilde q_{3}$ (panda_joint4)"`.

    Args:
        symbol: the mathtext symbol without dollars, e.g. `"\tilde q"`, `"r"`, `"s"`.
        index: 0-based joint index (the subscript).
        name: the joint's name, shown beside it (omitted if None).
    """
    math = f"${symbol}_{{{index}}}$"
    return math if name is None else f"{math} ({name})"
