"""Generate the course's student notebooks from the solutions.

The labs are jupytext percent-format scripts. ``notebooks/solutions/NN_*.py`` are the sources; each
exercise's answer is a cell tagged ``solution``. The student version ``notebooks/NN_*.py`` is the same
notebook with every solution cell replaced by an empty exercise cell (the lines above a ``# SOLUTION``
line of the cell, if any, are kept as a scaffold) and the ``figure`` tag, which the tests use to check
that a cell draws a figure, removed from it.

Run ``python scripts/make_student_notebooks.py`` after editing a solution; ``--check`` exits 1 when a
committed student file differs from what this script generates (the test suite runs it).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jupytext

ROOT = Path(__file__).resolve().parent.parent
SOLUTIONS = ROOT / "notebooks" / "solutions"
STUDENTS = ROOT / "notebooks"
STUB = "# Your code here (the solution is in notebooks/solutions/{name})."


def student_text(solution: Path) -> str:
    """The student version of one solutions notebook, as percent-format text."""
    nb = jupytext.read(solution)
    for cell in nb.cells:
        tags = cell.metadata.get("tags", [])
        if "solution" not in tags:
            continue
        lines = cell.source.splitlines()
        scaffold = lines[: lines.index("# SOLUTION")] if "# SOLUTION" in lines else []
        cell.source = "\n".join([*scaffold, STUB.format(name=solution.name)])
        cell.metadata["tags"] = ["exercise"]
    return jupytext.writes(nb, fmt="py:percent")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="only compare; exit 1 if a student file is stale")
    args = parser.parse_args(argv)
    stale = []
    for solution in sorted(SOLUTIONS.glob("[0-9][0-9]_*.py")):
        target = STUDENTS / solution.name
        text = student_text(solution)
        if target.is_file() and target.read_text(encoding="utf-8") == text:
            continue
        stale.append(target)
        if not args.check:
            target.write_text(text, encoding="utf-8")
    for path in stale:
        print(f"{'stale' if args.check else 'wrote'}: {path.relative_to(ROOT)}")
    return 1 if (args.check and stale) else 0


if __name__ == "__main__":
    sys.exit(main())
