# Sourced by the scripts: creates (once) and activates the project's virtual environment.
# The venv lives in .venv beside the repo; it is rebuilt when pyproject.toml or this file changes.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${TPF_VENV:-$ROOT/.venv}"
PY="${PYTHON:-python3}"
stamp="$VENV/.tpf-installed"
MAVPROXY_VERSION=1.8.75
want="$(cat "$ROOT/pyproject.toml" "${BASH_SOURCE[0]}" | sha256sum | cut -d' ' -f1)"
if [ ! -x "$VENV/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    echo "[setup] creating virtual environment in $VENV (first run only)" >&2
    "$PY" -m venv "$VENV"
    # pip's notes about unused local package indexes are noise to a new user: filter them
    # MAVProxy without its declared dependencies (see pyproject.toml's dev extras)
    if ! { "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check -e "$ROOT[dev]" \
           && "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps \
                "mavproxy==$MAVPROXY_VERSION"; } > "$VENV/install.log" 2>&1; then
        grep -v "^WARNING: Location" "$VENV/install.log" >&2
        echo "[setup] installation failed (log: $VENV/install.log)" >&2
        exit 1
    fi
    echo "$want" > "$stamp"
    echo "[setup] done" >&2
fi
# shellcheck disable=SC1091
source "$VENV/bin/activate"
cd "$ROOT"
