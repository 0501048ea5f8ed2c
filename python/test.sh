#!/usr/bin/env bash
# The Python package's tests: installs the package (built by maturin against this Python) with
# its test dependencies into a virtual environment under target/, then runs pytest. Needs
# python3 with venv and pip; everything else comes from the registry.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=target/python-test
[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
# The extension is built in the workspace's target directory, so a rebuild is incremental.
CARGO_TARGET_DIR="$PWD/target/python" "$venv/bin/pip" install --quiet "./python[test]"
"$venv/bin/python" -m pytest -q python/tests "$@"
