#!/usr/bin/env bash
# Set up .venv if needed, lint, then run the default test suite (slow tests excluded).
source "$(dirname "$0")/_venv.sh"
ruff check .
ruff format --check .
python -m pytest -q "$@"
