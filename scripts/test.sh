#!/usr/bin/env bash
# Set up .venv if needed (with the ray extra, for the RLlib backend's test, and the live
# extra, for srb-live and its browser test), lint, then run the default test suite (slow
# tests excluded). The browser test drives the system's chromium: installed here with apt
# when missing and this runs as root; otherwise that test skips and says why.
SRB_EXTRAS=${SRB_EXTRAS:-dev,ray,live}
source "$(dirname "$0")/_venv.sh"
if ! command -v chromium >/dev/null && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get install -y -q chromium >/dev/null || { apt-get update -q && apt-get install -y -q chromium; }
fi
ruff check .
ruff format --check .
python -m pytest -q "$@"
