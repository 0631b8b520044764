#!/usr/bin/env bash
# Runs the whole test suite: lint (ruff), types (mypy), then pytest. Sets itself up on first use.
source "$(dirname "${BASH_SOURCE[0]}")/_env.sh"
echo "== ruff"; ruff check tpf_offboard sim tests scripts
echo "== mypy"; mypy
echo "== pytest"; python -m pytest -q "$@"
