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
# each step's wall time, so a slow run shows where its minutes went
step() { echo "== $1 (at $SECONDS s)"; }
# A test stuck where pytest-timeout cannot break it (native code holding the GIL, a teardown
# waiting on a stuck child) is ended by tests/conftest.py's watchdog, which leaves every
# thread's stack in this folder; they are printed at the end. A tier that still does not end
# is stopped after TIER_LIMIT_S, so that a run always ends and says where it stood.
TPF_HANG_DIR="$(mktemp -d)"
export TPF_HANG_DIR
TIER_LIMIT_S=2700
hang_reports() {
    for f in "$TPF_HANG_DIR"/*.txt; do
        # a report only where the watchdog wrote its stacks (a worker that pytest-xdist ended
        # itself leaves the header alone)
        grep -qs "^Timeout (" "$f" || continue
        echo "== hang report $(basename "$f")"
        cat "$f"
    done
    rm -rf "$TPF_HANG_DIR"
}
trap hang_reports EXIT
tier() {  # tier ARGS...: one pytest run under the tier's time limit
    local rc=0
    timeout -k 30 "$TIER_LIMIT_S" "$@" || rc=$?
    if [ "$rc" = 124 ] || [ "$rc" = 137 ]; then
        echo "== the tier did not end within $TIER_LIMIT_S s and was stopped: $*"
    fi
    return "$rc"
}
step ruff; ruff check tpf_offboard sim tests scripts
step docstrings; python scripts/check_docstrings.py
step mypy; mypy
step "import contracts"; lint-imports --no-cache | grep -E "KEPT|BROKEN|^Contracts|->"
# The unit and sitl tiers run on two workers, each taking the next test when it is free
# (worksteal: slow flights do not queue behind one another on one worker). Lockstep flights do
# not depend on the wall clock, so a neighbour only slows them. The realtime tier runs one
# flight at a time; where the OS lets its flights run above the rest of the machine
# (tests/conftest.py's REALTIME_NICE: root or CAP_SYS_NICE, as on a companion computer) it runs
# beside the other tiers, which then only take the CPU it leaves; elsewhere it runs alone
# afterwards.
workers=(-n 2 --dist worksteal)
if [ "$fast" = 1 ]; then
    step "pytest (unit tier)"; python -m pytest -q -m unit "${workers[@]}" ${args[@]+"${args[@]}"}
elif [ ${#args[@]} -gt 0 ]; then
    step pytest; python -m pytest -q ${args[@]+"${args[@]}"}
else
    status=0
    realtime=(python -m pytest -q -m realtime --durations=10)
    if python -c "import os; os.nice(-1)" 2>/dev/null; then
        rt_out="$(mktemp -d)"
        step "pytest (realtime tier, one flight at a time, above the others; its report below)"
        tier "${realtime[@]}" --basetemp "$rt_out/tmp" > "$rt_out/report.txt" 2>&1 &
        rt_pid=$!
        step "pytest (unit, sitl and bench tiers, two workers)"
        tier python -m pytest -q -m "not realtime" "${workers[@]}" --durations=20 || status=$?
        rt_status=0
        wait "$rt_pid" || rt_status=$?
        step "pytest (realtime tier: its report)"
        cat "$rt_out/report.txt"
        if [ "$rt_status" = 0 ]; then rm -rf "$rt_out"; else
            echo "(the realtime tier's test directories: $rt_out/tmp)"; fi
        status=$((status ? status : rt_status))
    else
        step "pytest (unit, sitl and bench tiers, two workers)"
        tier python -m pytest -q -m "not realtime" "${workers[@]}" --durations=20 || status=$?
        step "pytest (realtime tier, one flight at a time)"
        tier "${realtime[@]}" || status=$((status ? status : $?))
    fi
    step "end"
    exit "$status"
fi
