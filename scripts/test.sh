#!/usr/bin/env bash
# The README's test command: lint (ruff), types (mypy), layer contracts (import-linter), then
# pytest. Sets itself up on first use: a virtual environment in .venv, and Debian's chromium for
# the dashboard's browser tests.
#
#   scripts/test.sh            every tier: unit, sitl and bench on two workers, then realtime alone
#   scripts/test.sh --fast     the unit tier only (in-process tests, no child processes)
#   scripts/test.sh ARGS...    one pytest run with these arguments (e.g. -m sitl, -k circle)
source "$(dirname "${BASH_SOURCE[0]}")/_env.sh"
args=()
fast=0
for a in "$@"; do
    if [ "$a" = "--fast" ]; then fast=1; else args+=("$a"); fi
done
if [ "$fast" = 0 ] && ! command -v chromium >/dev/null; then
    echo "[setup] installing Debian's chromium for the dashboard test" >&2
    if [ "$(id -u)" = 0 ]; then
        apt-get update -qq >/dev/null && apt-get install -y -qq chromium >/dev/null
    else
        sudo apt-get update -qq >/dev/null && sudo apt-get install -y -qq chromium >/dev/null
    fi
fi
echo "== ruff"; ruff check tpf_offboard sim tests scripts
echo "== docstrings"; python scripts/check_docstrings.py
echo "== mypy"; mypy
echo "== import contracts"; lint-imports --no-cache | grep -E "KEPT|BROKEN|^Contracts|->"
# The unit and sitl tiers run on two workers, each taking the next test when it is free
# (worksteal: slow flights do not queue behind one another on one worker). Lockstep flights do
# not depend on the wall clock, so a neighbour only slows them; the realtime tier runs alone
# afterwards, one flight at a time.
workers=(-n 2 --dist worksteal)
if [ "$fast" = 1 ]; then
    echo "== pytest (unit tier)"; python -m pytest -q -m unit "${workers[@]}" ${args[@]+"${args[@]}"}
elif [ ${#args[@]} -gt 0 ]; then
    echo "== pytest"; python -m pytest -q ${args[@]+"${args[@]}"}
else
    status=0
    echo "== pytest (unit, sitl and bench tiers, two workers)"
    python -m pytest -q -m "not realtime" "${workers[@]}" --durations=20 || status=$?
    echo "== pytest (realtime tier, one flight at a time)"
    python -m pytest -q -m realtime --durations=10 || status=$((status ? status : $?))
    exit "$status"
fi
