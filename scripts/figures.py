#!/usr/bin/env python3
"""Runs the offline acceptance scenarios and prints the README's table of figures.

Usage: python scripts/figures.py [--seeds N]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from tpf_offboard.analysis.simulate import SimOptions, simulate
from tpf_offboard.mission.schema import load_mission

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=1, help="seeds per scenario (worst is shown)")
    args = ap.parse_args()
    print("| mission | plant | converged after (s) | cross-track RMS (cm) | max (cm) | "
          "settled, last 10 s (cm) | speed err RMS (m/s) | max thrust (N) | max torque (N m) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name in ("sine", "circle", "helix"):
        mission = load_mission(ROOT / "missions" / f"{name}.yaml")
        for plant in ("paper", "rigid"):
            runs = [simulate(mission, SimOptions(plant=plant, seed=s)).summary
                    for s in range(args.seeds)]
            worst = max(runs, key=lambda r: r["cross_track_rms_m"] or 1e9)
            def cm(v: object) -> str:
                return "-" if v is None else f"{float(v) * 100:.2f}"  # type: ignore[arg-type]
            conv = worst["converged_after_s"]
            print(f"| {name} | {plant} | {'no' if conv is None else f'{conv:.2f}'} | "
                  f"{cm(worst['cross_track_rms_m'])} | {cm(worst['cross_track_max_m'])} | "
                  f"{cm(worst['cross_track_settled_m'])} | {worst['speed_error_rms_mps']:.3f} | "
                  f"{worst['max_thrust_n']:.2f} | {worst['max_torque_nm']:.3f} |")


if __name__ == "__main__":
    main()
