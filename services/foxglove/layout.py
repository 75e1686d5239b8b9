"""The Foxglove/Lichtblick layout of hexfault (``deploy/foxglove/hexfault.json``).

The classic layout JSON (``configById`` + a split tree ``layout``), which both the Foxglove
app ("Import from file") and Lichtblick read. Panels, left to right:

- **3D** on ``hexfault/scene``: every robot, the suspected or faulty joint in colour;
- **fault state per robot** (State Transitions): the decision's ``label`` (-1 healthy, else
  the joint) and, once the status topic of issue #10 is published, its ``state``;
- **confidence and stage** (Plot): ``confidence`` and ``stage`` of each robot's decisions;
- **fault log** (Log) on ``hexfault/log``: one line per fault-state change;
- the latest decision of the first robot (Raw Messages).

``hexfault foxglove --layout-out FILE --robot A --robot B`` writes it for other robot ids.
The paths work the same live (``hexfault foxglove``) and on a recording.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from hexfault.runtime import keys, recording
from hexfault.runtime.foxglove_view import LOG_TOPIC, SCENE_FRAME, SCENE_TOPIC, STATUS_TOPIC

DEFAULT_ROBOTS: tuple[str, ...] = ("r1", "r2")


def _fault(robot: str) -> str:
    return keys.fault(robot) + recording.JSON_SUFFIX


def _status(robot: str) -> str:
    return f"{keys.PREFIX}/{keys.validate_robot_id(robot)}/{STATUS_TOPIC}{recording.JSON_SUFFIX}"


def layout(robots: tuple[str, ...] | list[str] = DEFAULT_ROBOTS) -> dict[str, Any]:
    """The layout document for ``robots`` (at least one)."""
    robots = [keys.validate_robot_id(r) for r in robots] or list(DEFAULT_ROBOTS)
    three_d = {
        "followTf": SCENE_FRAME, "followMode": "follow-none",
        "cameraState": {"distance": 3.0, "perspective": True, "phi": 50.0, "thetaOffset": 45.0,
                        "target": [0.0, 0.5, 0.0], "targetOffset": [0.0, 0.0, 0.0],
                        "targetOrientation": [0.0, 0.0, 0.0, 1.0], "fovy": 45.0, "near": 0.01,
                        "far": 500.0},
        "scene": {}, "transforms": {},
        "topics": {SCENE_TOPIC: {"visible": True}},
        "layers": {"grid": {"visible": True, "layerId": "foxglove.Grid", "frameLocked": True,
                            "size": 10, "divisions": 20, "lineWidth": 1,
                            "color": "#248eff66", "position": [0, 0, 0],
                            "rotation": [0, 0, 0]}},
    }
    states = {"isSynced": True, "paths": [
        p for r in robots for p in (
            {"value": f"{_fault(r)}.label", "timestampMethod": "receiveTime",
             "label": f"{r} decision (-1 healthy, else joint)"},
            {"value": f"{_status(r)}.state", "timestampMethod": "receiveTime",
             "label": f"{r} fault state"},
        )]}
    plot = {"showLegend": True, "isSynced": True,
            "xAxisVal": "timestamp", "followingViewWidth": 30, "paths": [
                p for r in robots for p in (
                    {"value": f"{_fault(r)}.confidence", "enabled": True,
                     "timestampMethod": "receiveTime", "label": f"{r} confidence"},
                    {"value": f"{_fault(r)}.stage", "enabled": True,
                     "timestampMethod": "receiveTime", "label": f"{r} stage (1 or 2)"},
                )]}
    config = {
        "3D!hexfault-scene": three_d,
        "StateTransitions!hexfault-state": states,
        "Plot!hexfault-confidence": plot,
        "RosOut!hexfault-log": {"searchTerms": [], "minLogLevel": 1,
                                "topicToRender": LOG_TOPIC},
        "RawMessages!hexfault-decision": {"topicPath": _fault(robots[0]), "diffEnabled": False,
                                          "expansion": "all"},
    }
    tree = {
        "direction": "row", "splitPercentage": 45, "first": "3D!hexfault-scene",
        "second": {
            "direction": "column", "splitPercentage": 30,
            "first": "StateTransitions!hexfault-state",
            "second": {
                "direction": "column", "splitPercentage": 45,
                "first": "Plot!hexfault-confidence",
                "second": {"direction": "row", "splitPercentage": 60,
                           "first": "RosOut!hexfault-log",
                           "second": "RawMessages!hexfault-decision"},
            },
        },
    }
    titles = {"3D!hexfault-scene": "3D scene", "StateTransitions!hexfault-state":
              "fault state per robot", "Plot!hexfault-confidence": "confidence and stage",
              "RosOut!hexfault-log": "fault log",
              "RawMessages!hexfault-decision": f"latest decision of {robots[0]}"}
    for pid, title in titles.items():
        # Foxglove and Lichtblick each read their own title key.
        config[pid] = {"foxglovePanelTitle": title, "lichtblickPanelTitle": title, **config[pid]}
    return {"configById": config, "globalVariables": {}, "userNodes": {},
            "playbackConfig": {"speed": 1.0}, "layout": tree}


def layout_text(robots: tuple[str, ...] | list[str] = DEFAULT_ROBOTS) -> str:
    """The layout as the text of ``deploy/foxglove/hexfault.json``."""
    return json.dumps(layout(robots), indent=2) + "\n"


def write_layout(path: str | Path, robots: tuple[str, ...] | list[str] = DEFAULT_ROBOTS) -> Path:
    """Write the layout for ``robots`` to ``path``."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(layout_text(robots), encoding="utf-8")
    return p
