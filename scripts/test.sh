#!/usr/bin/env bash
# The whole test suite: set up (or reuse) the venv, install the package, run pytest.
# Extra arguments go to pytest, e.g. `scripts/test.sh -m "not network"`.
source "$(dirname "$0")/env.sh"
cd "$CMDF_ROOT"
exec "$CMDF_VENV/bin/python" -m pytest -ra "$@"
