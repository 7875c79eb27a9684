"""The course: every lab of ``notebooks/`` (the students' version and the solutions) executes.

* The student files are exactly what ``scripts/make_student_notebooks.py`` generates from the
  solutions (so a solution edited without regenerating fails here).
* Each notebook runs top to bottom in a fresh Jupyter kernel (nbclient) within its time budget: an
  exception in any cell fails the test with the cell's traceback.
* Every cell tagged ``figure`` displays at least one PNG, and every lab draws a figure.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

jupytext = pytest.importorskip("jupytext")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")
pytest.importorskip("matplotlib")

ROOT = Path(__file__).resolve().parent.parent
SOLUTIONS = sorted((ROOT / "notebooks" / "solutions").glob("[0-9][0-9]_*.py"))
STUDENTS = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.py"))
LABS = [*STUDENTS, *SOLUTIONS]
#: Seconds one lab may take on the 2-core CI machine (the course asks for labs that run in under a minute).
BUDGET = 90


def test_the_course_has_its_five_labs() -> None:
    assert [p.name for p in STUDENTS] == [p.name for p in SOLUTIONS]
    assert len(SOLUTIONS) == 5


def test_student_notebooks_are_generated_from_the_solutions() -> None:
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "make_student_notebooks.py"), "--check"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, f"regenerate with scripts/make_student_notebooks.py:\n{proc.stdout}{proc.stderr}"


@pytest.mark.parametrize("lab", LABS, ids=[f"{p.parent.name}/{p.stem}" for p in LABS])
def test_student_version_has_no_solution(lab: Path) -> None:
    nb = jupytext.read(lab)
    tags = [t for c in nb.cells for t in c.metadata.get("tags", [])]
    if lab.parent.name == "solutions":
        assert "solution" in tags, "a solutions notebook without a solution cell"
    else:
        assert "solution" not in tags and "exercise" in tags


@pytest.mark.slow
@pytest.mark.parametrize("lab", LABS, ids=[f"{p.parent.name}/{p.stem}" for p in LABS])
def test_notebook_executes_and_draws_its_figures(lab: Path, tmp_path: Path, monkeypatch) -> None:
    nb = jupytext.read(lab)
    # The kernel inherits this environment: inline figures (not the tests' Agg), one torch thread.
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    start = time.perf_counter()
    client = nbclient.NotebookClient(
        nb, timeout=BUDGET, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    client.execute()
    elapsed = time.perf_counter() - start
    print(f"{lab.relative_to(ROOT)}: {elapsed:.1f} s")
    assert elapsed < BUDGET, f"{lab.name} took {elapsed:.0f} s"
    pngs = {i: sum("image/png" in o.get("data", {}) for o in c.get("outputs", [])) for i, c in enumerate(nb.cells)}
    missing = [i for i, c in enumerate(nb.cells) if "figure" in c.metadata.get("tags", []) and not pngs[i]]
    assert not missing, f"cells {missing} of {lab.name} are tagged 'figure' but displayed no PNG"
    assert sum(pngs.values()) >= 1, f"{lab.name} drew no figure"
    errors = [o for c in nb.cells for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors
