#!/usr/bin/env bash
# Set up .venv if needed, then run the main job on the built-in DeepMimic clips.
source "$(dirname "$0")/_venv.sh"
srb-ref walk run jump --out-dir out/reference
