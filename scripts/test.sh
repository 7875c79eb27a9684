#!/usr/bin/env bash
# Sets up and runs every test of oasmc-gym on a fresh machine (Rust, Python 3.11,
# pip, maturin, pytest): installs the package with its test extra (which pulls in
# stable-baselines3 and torch: PPO integration is tested), then runs ruff (lint and
# format) and mypy, the Rust checks (fmt, clippy, cargo test, which needs no Python),
# the documentation site's strict build, a check of the core's type stubs against the
# built module, and all of pytest (which also executes the course notebooks;
# `pytest -m "not slow"` is the inner loop).
set -euo pipefail
cd "$(dirname "$0")/.."

python3 -m pip install --disable-pip-version-check --progress-bar off ".[test]"

# Python quality gates (configured in pyproject.toml): lint, formatting, types.
python3 -m ruff check .
python3 -m ruff format --check .
python3 -m mypy

cargo fmt --all -- --check
cargo clippy --all-targets -- -D warnings
cargo clippy --all-targets --features python -- -D warnings
cargo test

# The documentation site: a broken link, anchor or API reference fails the build (about 15 s).
NO_MKDOCS_2_WARNING=1 python3 -m mkdocs build --strict --quiet --site-dir "$(mktemp -d)"

# Run from tests/ so that the installed package (with its compiled core) is
# imported, not the source folder.
cd tests
# The stubs of the compiled core (oasmc_gym/_core.pyi) match what the installed module exports.
python3 -m mypy.stubtest oasmc_gym._core
python3 -m pytest -q -p no:cacheprovider "$@"
