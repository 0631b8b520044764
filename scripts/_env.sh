# Sourced by the scripts: creates (once) and activates the project's virtual environment.
# The venv lives in .venv beside the repo; it is rebuilt when pyproject.toml, this file or
# scripts/constraints.txt (the exact releases tested) changes.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${TPF_VENV:-$ROOT/.venv}"
PY="${PYTHON:-python3}"
stamp="$VENV/.tpf-installed"
MAVPROXY_VERSION=1.8.75
CONSTRAINTS="$ROOT/scripts/constraints.txt"
want="$(cat "$ROOT/pyproject.toml" "${BASH_SOURCE[0]}" "$CONSTRAINTS" | sha256sum | cut -d' ' -f1)"
if [ ! -x "$VENV/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    echo "[setup] creating virtual environment in $VENV (first run only)" >&2
    "$PY" -m venv "$VENV"
    # MAVProxy without its declared dependencies (see pyproject.toml's dev extras). uv (from
    # the package index) resolves and installs the same releases as pip in about a tenth of
    # the time (measured: 10 s against 90 s on a loaded 2-core machine); where uv cannot be
    # had or fails, pip does it. uv compiles the bytecode as pip does (without it, and with
    # PYTHONDONTWRITEBYTECODE set, every process compiled its imports again: 0.8 s of CPU
    # each, 12 % more CPU over a whole run). pip's notes about unused local package indexes
    # are noise to a new user: filter them
    pyv="$VENV/bin/python"
    uv_install() {
        "$pyv" -m pip install --quiet --disable-pip-version-check -c "$CONSTRAINTS" uv \
            && "$pyv" -m uv pip install --quiet --compile-bytecode --python "$pyv" \
                -c "$CONSTRAINTS" -e "$ROOT[dev]" \
            && "$pyv" -m uv pip install --quiet --compile-bytecode --python "$pyv" --no-deps \
                "mavproxy==$MAVPROXY_VERSION"
    }
    pip_install() {
        "$pyv" -m pip install --quiet --disable-pip-version-check -c "$CONSTRAINTS" \
                -e "$ROOT[dev]" \
            && "$pyv" -m pip install --quiet --disable-pip-version-check --no-deps \
                "mavproxy==$MAVPROXY_VERSION"
    }
    if ! uv_install > "$VENV/install.log" 2>&1; then
        echo "[setup] uv could not install (log: $VENV/install-uv.log); installing with pip" >&2
        mv "$VENV/install.log" "$VENV/install-uv.log"
        if ! pip_install > "$VENV/install.log" 2>&1; then
            grep -v "^WARNING: Location" "$VENV/install.log" >&2
            echo "[setup] installation failed (log: $VENV/install.log)" >&2
            exit 1
        fi
    fi
    echo "$want" > "$stamp"
    echo "[setup] done" >&2
fi
# shellcheck disable=SC1091
source "$VENV/bin/activate"
cd "$ROOT"
# The project's own modules as bytecode (an editable install: they are imported from this tree).
# Where PYTHONDONTWRITEBYTECODE is set, as on this project's machines, no process writes it,
# and every process compiled them from source at import: 0.25 s of CPU for a companion, 0.1 s
# for a plant, every flight. compileall writes what changed since (0.04 s when nothing did)
python -m compileall -q tpf_offboard sim tests scripts >/dev/null || true
