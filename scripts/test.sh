#!/usr/bin/env bash
# Sets up and runs every test of oasmc-gym on a fresh machine (Rust, Python 3.11,
# pip, maturin, pytest): installs the package with its test extra (which pulls in
# stable-baselines3 and torch: PPO integration is tested), then runs the Rust
# checks (fmt, clippy, cargo test, which needs no Python), the documentation site's
# strict build and pytest (which also executes the course notebooks).
set -euo pipefail
cd "$(dirname "$0")/.."

python3 -m pip install --disable-pip-version-check --progress-bar off ".[test]"

cargo fmt --all -- --check
cargo clippy --all-targets -- -D warnings
cargo clippy --all-targets --features python -- -D warnings
cargo test

# The documentation site: a broken link, anchor or API reference fails the build (about 15 s).
NO_MKDOCS_2_WARNING=1 python3 -m mkdocs build --strict --quiet --site-dir "$(mktemp -d)"

# Run from tests/ so that the installed package (with its compiled core) is
# imported, not the source folder.
cd tests && python3 -m pytest -q -p no:cacheprovider "$@"
