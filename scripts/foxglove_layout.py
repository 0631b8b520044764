"""Writes docs/foxglove-layout.json: a Foxglove layout with the 3D view and the key plots.

Built with foxglove-sdk's ``foxglove.layouts`` (the layout format the SDK documents), so the file
is whatever that version of the format is; ``tests/test_foxglove.py`` checks that the committed
file is this script's output and that it names only topics the companion writes.

    .venv/bin/python scripts/foxglove_layout.py [--out docs/foxglove-layout.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import foxglove.layouts as fl

from tpf_offboard.telemetry import foxglove as fx
from tpf_offboard.telemetry import keys

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "foxglove-layout.json"


def _plot(title: str, y_label: str, series: list[tuple[str, str]]) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=value, label=label) for value, label in series],
        y_axis_label=y_label, x_axis_label="vehicle time [s]", show_legend=True,
        legend_display="top"))


def layout() -> fl.Layout:
    """The layout: the 3D view (path, estimate, truth; following the vehicle) beside the
    cross-track error, the speed along the path, thrust and torques, and the status."""
    topics: dict[str, fl.BaseRendererTopicSettings] = {
        fx.PATH_TOPIC: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
        fx.ESTIMATE_STYLE.scene_topic: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
        fx.TRUTH_STYLE.scene_topic: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
        fx.ESTIMATE_STYLE.payload_pose_topic: fl.BaseRendererPoseTopicSettings(
            visible=True, type="axis", axis_scale=0.15),
    }
    three_d = fl.ThreeDeePanel(title="3D: path, payload, vehicle, cable", config=fl.ThreeDeeConfig(
        topics=topics, fixed_frame=fx.WORLD_FRAME, follow_tf=fx.ESTIMATE_STYLE.vehicle_frame,
        follow_mode="follow-position",
        camera_state=fl.ThreeDeeCameraState(distance=4.0, phi=60.0, perspective=True)))
    tr, sp = keys.TRANSVERSE, keys.SETPOINT
    plots = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=_plot("Cross-track error", "[m]",
                                   [(f"{tr}.cross_track_m", "payload to path")])),
        fl.SplitItem(content=_plot("Speed along the path (eta2)", "[path units/s]",
                                   [(f"{tr}.along_speed", "eta2")])),
        fl.SplitItem(content=_plot("Thrust", "[N]", [(f"{sp}.thrust_n", "thrust"),
                                                     (f"{sp}.max_thrust_n", "limit")])),
        fl.SplitItem(content=_plot("Torques (body FLU)", "[N m]",
                                   [(f"{sp}.torque_nm[{i}]", f"tau{i + 1}") for i in range(3)])),
        fl.SplitItem(proportion=0.6, content=fl.RawMessagesPanel(
            title="Status", config=fl.RawMessagesConfig(topic_path=keys.STATUS))),
    ])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=three_d), fl.SplitItem(proportion=2, content=plots)]))


def layout_json() -> str:
    return json.dumps(json.loads(layout().to_json()), indent=2) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(layout_json(), encoding="utf-8")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
