"""Release hygiene: one version, a helpful error without the compiled core, the license file."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

import oasmc_gym

ROOT = Path(__file__).resolve().parents[1]


def _cargo_version() -> str:
    text = (ROOT / "Cargo.toml").read_text(encoding="utf-8")
    m = re.search(r'^\[package\][^\[]*?^version\s*=\s*"([^"]+)"', text, flags=re.M | re.S)
    assert m, "Cargo.toml has no [package] version"
    return m.group(1)


def test_version_is_single_sourced_from_cargo_toml() -> None:
    """pyproject.toml declares the version dynamic; the runtime, the metadata and Cargo.toml agree."""
    pyproject = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    assert re.search(r'^dynamic\s*=\s*\[\s*"version"\s*\]', pyproject, flags=re.M)
    assert not re.search(r"^version\s*=", pyproject, flags=re.M)
    assert oasmc_gym.__version__ == _cargo_version() == metadata.version("oasmc-gym")


def test_source_tree_without_core_says_how_to_build(tmp_path: Path) -> None:
    """Importing a source tree whose compiled core is missing names the fix, not a bare ModuleNotFoundError."""
    src = Path(oasmc_gym.__file__).parent
    shutil.copytree(src, tmp_path / "oasmc_gym", ignore=shutil.ignore_patterns("*.so", "*.pyd", "__pycache__"))
    proc = subprocess.run(
        [sys.executable, "-c", "import oasmc_gym"], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode != 0
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("ImportError: oasmc_gym._core")
    assert "pip install ." in last and "maturin develop" in last


def test_license_file_matches_the_declared_license() -> None:
    text = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert text.startswith("MIT License")
    assert 'license = { text = "MIT" }' in (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    assert 'license = "MIT"' in (ROOT / "Cargo.toml").read_text(encoding="utf-8")


@pytest.mark.slow
def test_both_command_lines_print_the_version() -> None:
    """`oasmc-gym --version` and `oasmc-bench --version` print the package version and exit 0."""
    for module, prog in (("oasmc_gym.cli", "oasmc-gym"), ("oasmc_gym.bench.cli", "oasmc-bench")):
        proc = subprocess.run([sys.executable, "-m", module, "--version"], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.strip() == f"{prog} {oasmc_gym.__version__}"
