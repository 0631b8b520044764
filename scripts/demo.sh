#!/usr/bin/env bash
# The main job: fly the bundled sine mission (the paper's Sec. V scenario) in SITL.
#
#   tpf-offboard (the companion)  <-- MAVLink over UDP 127.0.0.1:14540 -->  tpf-sim (the plant)
#        | Zenoh peer on tcp/127.0.0.1:7447 (telemetry)      ^ truth over Zenoh (client)
#        v
#   tpf-dashboard (http://127.0.0.1:8765/)
#
# Separate processes on loopback, lockstep clock (as fast as the two can go, deterministic).
# Prints the companion's summary (from its estimate) and the plant's (from the truth), the flight
# log and the figures. Sets itself up on first use (a virtual environment in .venv).
# Options: MISSION=missions/circle.yaml MODE=torque PLANT=paper scripts/demo.sh
source "$(dirname "${BASH_SOURCE[0]}")/_env.sh"

MISSION="${MISSION:-missions/sine.yaml}"
MODE="${MODE:-rates}"
PLANT="${PLANT:-rigid}"
MAV_PORT="${MAV_PORT:-14540}"
DASH_PORT="${DASH_PORT:-8765}"
name="$(basename "$MISSION" .yaml)"
run="out/demo-$name"
mkdir -p "$run"
log="$run/flight.mcap"
rm -f "$log"

pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; wait 2>/dev/null || true; }
trap cleanup EXIT

echo "== companion: tpf-offboard --connect udpin:127.0.0.1:$MAV_PORT --mission $MISSION --mode $MODE --lockstep"
tpf-offboard --connect "udpin:127.0.0.1:$MAV_PORT" --mission "$MISSION" --mode "$MODE" \
    --lockstep --log "$log" --summary-json "$run/estimate-summary.json" \
    > "$run/companion-summary.txt" 2> >(tee "$run/companion.log" >&2) &
companion=$!
pids+=("$companion")
sleep 1

tpf-dashboard --port "$DASH_PORT" > "$run/dashboard.log" 2>&1 &
pids+=("$!")
for _ in $(seq 50); do grep -q "http://" "$run/dashboard.log" 2>/dev/null && break; sleep 0.1; done
echo "== dashboard: $(grep -o 'http://[^ ]*' "$run/dashboard.log" | head -1)  (open it in a browser)"

echo "== plant: tpf-sim --mission $MISSION --plant $PLANT --lockstep --mavlink udpout:127.0.0.1:$MAV_PORT"
tpf-sim --mission "$MISSION" --plant "$PLANT" --seed 1 --lockstep --exit-after-disarm 1 \
    --mavlink "udpout:127.0.0.1:$MAV_PORT" --zenoh --summary-json "$run/truth-summary.json" \
    --quiet > "$run/plant.log" 2>&1 &
pids+=("$!")

status=0
wait "$companion" || status=$?
echo
echo "== companion summary (exit status $status)"
grep -v "^flight log:" "$run/companion-summary.txt"
for _ in $(seq 100); do [ -s "$run/truth-summary.json" ] && break; sleep 0.1; done
echo "== plant summary (ground truth over the path-following window)"
python - "$run/truth-summary.json" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
def cm(k):
    v = s.get(k)
    return "-" if v is None else f"{v * 100:.2f} cm"
conv = s.get("converged_after_s")
print(f"  converged (within 2 cm for good) after {conv:.2f} s" if conv is not None
      else "  NOT converged")
print(f"  cross-track RMS {cm('cross_track_rms_m')}, max {cm('cross_track_max_m')}, "
      f"settled {cm('cross_track_settled_m')}")
tmin = s.get("tension_min_n")
print(f"  min tension {'-' if tmin is None else f'{tmin:.2f}'} N, slack events {s.get('slack_events_in_window')}, "
      f"offboard losses {s.get('offboard_losses')}, failsafe {s.get('failsafe')}")
print(f"   (all figures: {sys.argv[1]})")
PY
echo "== flight log: $log"
tpf-offboard plot "$log" --out "$run/plots" | sed 's/^/   figure: /'
exit "$status"
