"""A Foxglove layout for refrec's replay MCAP (issue 6: "opening it in Foxglove shows the room,
LEDs, trajectories and camera image without hand set-up").

An MCAP file cannot carry a layout, and Foxglove's 3D panel shows no topic until it is switched
on, so ``refrec replay --out RUN.mcap`` writes ``RUN.foxglove-layout.json`` beside it
(Foxglove: Layouts -> Import from file).  The layout is the JSON the Foxglove app exports
(``configById`` with one entry per panel, ``layout`` the split tree):

- ``3D!scene``: the room frame fixed (``followTf: room``), the room, floor zones and LEDs
  (``/room/scene``), the truth and every estimator's path and current pose, the /tf tree
  (room -> body -> camera) and the camera frustum from ``/cam0/calibration``;
- ``Image!cam0``: the JPEG preview with the camera calibration;
- ``Plot!nis``: the NIS of every fix update against its gate threshold (``/filter/update``);
- ``Plot!xy``: x and y of the truth and of each estimator against time.

Pure: ``foxglove_layout(estimators)`` returns the document; ``write_foxglove_layout`` writes it.
Topic names are those of ``tools.logs.mcap_io`` (the README's Commands table, ``refrec replay --out``).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

# one colour per estimator, the truth black (the rerun recording uses the same order)
_COLORS = {"truth": "#000000", "fused": "#1f77b4", "vlp": "#d62728", "pdr": "#2ca02c",
           "smoothed": "#9467bd"}
_FALLBACK = ("#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")


def _color(name: str, i: int) -> str:
    return _COLORS.get(name, _FALLBACK[i % len(_FALLBACK)])


def _series(topic_field: str, label: str, color: str) -> dict:
    return {"value": topic_field, "enabled": True, "timestampMethod": "receiveTime",
            "label": label, "color": color}


def _plot(title: str, paths: list[dict]) -> dict:
    return {"title": title, "paths": paths, "showXAxisLabels": True, "showYAxisLabels": True,
            "showLegend": True, "legendDisplay": "floating", "showPlotValuesInLegend": False,
            "isSynced": True, "xAxisVal": "timestamp", "sidebarDimension": 240}


def foxglove_layout(estimators: Sequence[str], *, with_truth: bool = True) -> dict:
    """The layout document for a replay MCAP holding ``estimators`` (names as in
    ``/estimate/NAME``) and, with ``with_truth``, ``/truth/path`` and ``/truth/state``."""
    names = list(dict.fromkeys(estimators))
    topics: dict[str, dict] = {
        "/room/scene": {"visible": True},
        "/cam0/calibration": {"visible": True, "distance": 0.3, "color": "#ff9900"},
    }
    if with_truth:
        topics["/truth/path"] = {"visible": True, "type": "line", "lineWidth": 0.02,
                                 "gradient": [_COLORS["truth"], _COLORS["truth"]]}
    for i, name in enumerate(names):
        c = _color(name, i)
        topics[f"/estimate/{name}/path"] = {"visible": True, "type": "line", "lineWidth": 0.02,
                                            "gradient": [c, c]}
        topics[f"/estimate/{name}/pose"] = {"visible": True, "type": "arrow", "arrowScale": [0.3, 0.05, 0.05],
                                            "color": c}
    scene = {
        "followTf": "room",
        "followMode": "follow-none",
        "scene": {"transforms": {"showLabel": True, "axisScale": 0.3}},
        "transforms": {},
        "topics": topics,
        "layers": {"grid": {"visible": True, "frameLocked": True, "label": "Grid", "instanceId": "grid",
                            "layerId": "foxglove.Grid", "size": 10, "divisions": 20, "lineWidth": 1,
                            "color": "#248eff80", "position": [0, 0, 0], "rotation": [0, 0, 0], "order": 1}},
        "cameraState": {"perspective": True, "distance": 9.0, "phi": 50.0, "thetaOffset": 45.0,
                        "targetOffset": [0, 0, 0], "target": [0, 0, 0], "targetOrientation": [0, 0, 0, 1],
                        "fovy": 45, "near": 0.05, "far": 500},
    }
    image = {"imageMode": {"imageTopic": "/cam0/preview", "calibrationTopic": "/cam0/calibration"}}
    nis = _plot("Fix updates: NIS and gate threshold", [
        _series("/filter/update.nis", "NIS", "#1f77b4"),
        _series("/filter/update.extra.threshold", "threshold", "#d62728"),
    ])
    xy_paths = []
    sources = ([("truth", "/truth/state")] if with_truth else []) + [(n, f"/estimate/{n}") for n in names]
    for i, (name, topic) in enumerate(sources):
        c = _color(name, i)
        xy_paths.append(_series(f"{topic}.p_m[0]", f"{name} x", c))
        xy_paths.append(_series(f"{topic}.p_m[1]", f"{name} y", c))
    xy = _plot("Position x, y [m]", xy_paths)
    return {
        "configById": {"3D!scene": scene, "Image!cam0": image, "Plot!nis": nis, "Plot!xy": xy},
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": {"direction": "row", "first": "3D!scene", "splitPercentage": 55,
                   "second": {"direction": "column", "first": "Image!cam0", "splitPercentage": 45,
                              "second": {"direction": "column", "first": "Plot!nis", "second": "Plot!xy",
                                         "splitPercentage": 50}}},
    }


def layout_path_for(mcap_path: str | Path) -> Path:
    """``RUN.mcap`` -> ``RUN.foxglove-layout.json`` (beside it)."""
    p = Path(mcap_path)
    return p.with_name(p.stem + ".foxglove-layout.json")


def write_foxglove_layout(path: str | Path, estimators: Sequence[str], *, with_truth: bool = True) -> Path:
    path = Path(path)
    path.write_text(json.dumps(foxglove_layout(estimators, with_truth=with_truth), indent=2) + "\n")
    return path
