#!/usr/bin/env bash
# Set up .venv if needed (with the ray extra, for the RLlib backend's test), lint, then
# run the default test suite (slow tests excluded).
SRB_EXTRAS=${SRB_EXTRAS:-dev,ray}
source "$(dirname "$0")/_venv.sh"
ruff check .
ruff format --check .
python -m pytest -q "$@"
