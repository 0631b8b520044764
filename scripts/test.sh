#!/usr/bin/env bash
# Runs the whole test suite: lint (ruff), types (mypy), then pytest. Sets itself up on first use:
# a virtual environment in .venv, and Debian's chromium for the dashboard's browser test.
source "$(dirname "${BASH_SOURCE[0]}")/_env.sh"
if ! command -v chromium >/dev/null; then
    echo "[setup] installing Debian's chromium for the dashboard test" >&2
    if [ "$(id -u)" = 0 ]; then
        apt-get update -qq >/dev/null && apt-get install -y -qq chromium >/dev/null
    else
        sudo apt-get update -qq >/dev/null && sudo apt-get install -y -qq chromium >/dev/null
    fi
fi
echo "== ruff"; ruff check tpf_offboard sim tests scripts
echo "== mypy"; mypy
echo "== pytest"; python -m pytest -q "$@"
