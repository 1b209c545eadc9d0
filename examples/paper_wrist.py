"""The paper's example (section 5): the 3-DOF spherical wrist, three step faults, one fault-free run.

Run:  python examples/paper_wrist.py [--out DIR]
"""

from __future__ import annotations

import argparse

from jtfdi.evaluation import reproduce, summary_table


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="jtfdi-out", help="output folder")
    parser.add_argument("--quick", action="store_true", help="(accepted for symmetry; the example is fast)")
    args = parser.parse_args(argv)
    rows = reproduce(args.out)
    print(summary_table(rows))
    print(f"figures and summaries in {args.out}/")


if __name__ == "__main__":
    main()
