"""The teaching material runs: every script in ``examples/`` and every Python block of ``docs/tutorial.md``.

* Each ``examples/*.py`` (found by glob, so a new example is tested without
  touching this file) runs in a subprocess with ``--out <tmp>`` and must exit
  with 0 and write a non-empty PNG.
* The fenced ```` ```python ```` blocks of ``docs/tutorial.md`` run in order in
  one fresh interpreter (later blocks use names from earlier ones, as a reader
  would), in a scratch folder. A ```` ```toml ```` block preceded by
  ``<!-- save as: NAME -->`` is written to ``NAME`` there first.
* The Python blocks of every other page of the documentation site (``docs/*.md``, the course's
  index) and of the README run the same way, one fresh interpreter per page.
* Every ``path: name`` reference of ``docs/theory.md`` and ``docs/extending.md``
  points at a file that exists and mentions the name.
"""

from __future__ import annotations

import ast
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))
TUTORIAL = ROOT / "docs" / "tutorial.md"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

pytest.importorskip("matplotlib")


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["MPLBACKEND"] = "Agg"
    env.setdefault("OMP_NUM_THREADS", "1")  # torch: one thread per script on a 2-core machine
    return env


def test_examples_are_found() -> None:
    names = {p.stem for p in EXAMPLES}
    assert {"phase_portrait", "boundary_layer_and_sampling", "lqr_and_ppo_cost", "unmodelled_disturbance"} <= names


@pytest.mark.parametrize("script", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_has_the_course_layout(script: Path) -> None:
    """A module docstring, ``main(argv=None)`` and the ``__main__`` guard."""
    tree = ast.parse(script.read_text(encoding="utf-8"))
    assert ast.get_docstring(tree), f"{script.name} has no module docstring"
    mains = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "main"]
    assert mains, f"{script.name} has no main()"
    args = mains[0].args
    assert [a.arg for a in args.args] == ["argv"] and len(args.defaults) == 1, "main(argv=None) expected"
    assert any(isinstance(n, ast.If) and "__main__" in ast.unparse(n.test) for n in tree.body), (
        f"{script.name} has no `if __name__ == '__main__'` guard"
    )


@pytest.mark.slow
@pytest.mark.parametrize("script", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_writes_a_png(script: Path, tmp_path: Path) -> None:
    if "oasmc_gym.agents.train" in script.read_text(encoding="utf-8"):
        pytest.importorskip("stable_baselines3")
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, str(script), "--out", str(out)],
        cwd=tmp_path,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, f"{script.name} failed:\n{proc.stdout}\n{proc.stderr}"
    pngs = sorted(out.glob("*.png"))
    assert pngs, f"{script.name} wrote no PNG into --out (stdout: {proc.stdout!r})"
    for png in pngs:
        data = png.read_bytes()
        assert data.startswith(PNG_SIGNATURE), f"{png.name} is not a PNG"
        assert len(data) > 10_000, f"{png.name} is suspiciously small ({len(data)} bytes)"


_FENCE = re.compile(r"^(?:<!-- save as: (?P<save>\S+) -->\n)?```(?P<lang>\w*)\n(?P<code>.*?)^```$", re.M | re.S)


def _blocks(text: str) -> list[tuple[str, int, str, str | None]]:
    """(language, first code line number, code, save-as name) of every fenced block."""
    out = []
    for m in _FENCE.finditer(text):
        line = text.count("\n", 0, m.start("code")) + 1
        out.append((m.group("lang"), line, m.group("code"), m.group("save")))
    return out


_DRIVER = r"""
import json, sys, traceback
blocks = json.load(open(sys.argv[1], encoding="utf-8"))
ns = {"__name__": "__tutorial__"}
for line, code in blocks:
    # Pad so that tracebacks give line numbers of docs/tutorial.md.
    src = "\n" * (line - 1) + code
    try:
        exec(compile(src, "docs/tutorial.md", "exec"), ns)
    except BaseException:
        traceback.print_exc()
        sys.exit(f"the block starting at docs/tutorial.md:{line} failed")
"""


def _run_blocks(page: Path, tmp_path: Path) -> int:
    """Run the Python blocks of ``page`` in order in one interpreter; the number of blocks run."""
    blocks = _blocks(page.read_text(encoding="utf-8"))
    python = [(line, code) for lang, line, code, _ in blocks if lang == "python"]
    for _lang, _, code, save in blocks:
        if save is not None:
            (tmp_path / save).write_text(code, encoding="utf-8")
    spec = tmp_path / "blocks.json"
    spec.write_text(json.dumps(python), encoding="utf-8")
    driver = tmp_path / "driver.py"
    driver.write_text(_DRIVER.replace("docs/tutorial.md", str(page.relative_to(ROOT))), encoding="utf-8")
    proc = subprocess.run(
        [sys.executable, str(driver), str(spec)],
        cwd=tmp_path,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert proc.returncode == 0, f"{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
    return len(python)


@pytest.mark.slow
def test_tutorial_python_blocks_run(tmp_path: Path) -> None:
    pytest.importorskip("stable_baselines3")
    assert _run_blocks(TUTORIAL, tmp_path) >= 10, "the tutorial should have its Python blocks"


#: Every page of the site with Python blocks, besides the tutorial (tested above), and the README.
PAGES = [
    p
    for p in [*sorted((ROOT / "docs").glob("*.md")), ROOT / "notebooks" / "README.md", ROOT / "README.md"]
    if p != TUTORIAL and "```python" in p.read_text(encoding="utf-8")
]


def test_site_pages_with_python_are_found() -> None:
    assert {"index.md", "benchmark.md", "extending.md", "README.md"} <= {p.name for p in PAGES}


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_site_python_blocks_run(page: Path, tmp_path: Path) -> None:
    assert _run_blocks(page, tmp_path) >= 1


_REF = re.compile(r"`((?:src|oasmc_gym|tests)/[\w/.{},]+\.(?:rs|py|toml|pyi)):\s+([^`]+)`")


@pytest.mark.parametrize("doc", ["theory.md", "extending.md"])
def test_doc_code_references_exist(doc: str) -> None:
    """`path: Name` and `path: Trait::method for Type` references name things that are there."""
    text = (ROOT / "docs" / doc).read_text(encoding="utf-8")
    refs = _REF.findall(text)
    assert refs, f"docs/{doc} has no code references"
    missing = []
    for path, what in refs:
        files = [ROOT / path]
        if "{" in path:  # src/control/{lqr,smc}.rs
            head, rest = path.split("{", 1)
            alts, tail = rest.split("}", 1)
            files = [ROOT / f"{head}{a}{tail}" for a in alts.split(",")]
        for f in files:
            if not f.is_file():
                missing.append(f"{path}: no such file")
                continue
            source = f.read_text(encoding="utf-8")
            # Every identifier of the reference (Type, Trait::method, `for Type`) must occur in the file.
            names = [w for w in re.findall(r"[A-Za-z_][A-Za-z_0-9]*", what) if w not in ("for", "impl")]
            absent = [w for w in names if not re.search(rf"\b{re.escape(w)}\b", source)]
            if absent:
                missing.append(f"{path}: {what} ({', '.join(absent)} not found)")
    assert not missing, "stale references in docs/" + doc + ":\n" + "\n".join(missing)


@pytest.mark.slow
def test_example_without_out_writes_into_figures_and_says_so(tmp_path: Path) -> None:
    """Without ``--out`` a script writes into ``figures/`` (created, git-ignored) and names the file."""
    script = ROOT / "examples" / "phase_portrait.py"
    proc = subprocess.run(
        [sys.executable, str(script)],
        cwd=tmp_path,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    pngs = sorted((tmp_path / "figures").glob("*.png"))
    assert pngs and [p.name for p in tmp_path.iterdir()] == ["figures"], "wrote outside figures/"
    assert all(f"figures/{p.name}" in proc.stdout for p in pngs), proc.stdout
    assert "/figures" in (ROOT / ".gitignore").read_text(encoding="utf-8").split()
