# Sourced by the other scripts: creates .venv on first use and installs the
# project into it (editable, with the extras in SRB_EXTRAS, default "dev"), with torch
# held to the CPU build of scripts/constraints-cpu.txt. Idempotent and quick on reruns.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
PY=${PYTHON:-python3}
extras=${SRB_EXTRAS:-dev}
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
stamp=".venv/.srb-track-installed-${extras//,/-}"
constraints=scripts/constraints-cpu.txt
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ "$constraints" -nt "$stamp" ]; then
    .venv/bin/pip install --quiet -c "$constraints" -e ".[$extras]"
    touch "$stamp"
fi
export PATH="$PWD/.venv/bin:$PATH"
