"""The shipped Foxglove layout is the generated one, and names only topics and fields that
the recorder and the bridge produce."""

from __future__ import annotations

import json
import subprocess
import sys

from support import REPO

from hexfault.foxglove import layout
from hexfault.runtime import foxglove_view, messages

SHIPPED = REPO / "deploy" / "foxglove" / "hexfault.json"


def _paths(doc: dict) -> list[str]:
    out = []
    for cfg in doc["configById"].values():
        out += [p["value"] for p in cfg.get("paths", [])]
        out += [cfg[k] for k in ("topicPath", "topicToRender") if k in cfg]
    return out


def test_shipped_layout_is_the_generated_one():
    assert SHIPPED.read_text(encoding="utf-8") == layout.layout_text(), (
        "regenerate: hexfault foxglove --layout-out deploy/foxglove/hexfault.json")


def test_layout_names_real_topics_and_fields():
    doc = json.loads(SHIPPED.read_text())
    decision = messages.json_schema(messages.Decision.SCHEMA)["properties"]
    for path in _paths(doc):
        topic, _, fieldname = path.partition(".")
        if topic.endswith("/fault/json"):
            assert fieldname in decision or fieldname == "", path
        elif topic.endswith("/status/json"):
            assert fieldname == "state"  # issue #10's status field
        else:
            assert topic == foxglove_view.LOG_TOPIC, path
    assert set(doc["configById"]["3D!hexfault-scene"]["topics"]) == {foxglove_view.SCENE_TOPIC}
    # Every panel id is placed in the split tree exactly once.
    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(
            node["second"])
    assert sorted(leaves(doc["layout"])) == sorted(doc["configById"])


def test_layout_for_other_robots_from_the_command_line(tmp_path):
    out = tmp_path / "mine.json"
    subprocess.run([sys.executable, "-m", "hexfault", "foxglove", "--layout-out", str(out),
                    "--robot", "alpha", "--robot", "beta"], check=True, capture_output=True)
    paths = _paths(json.loads(out.read_text()))
    assert "hexfault/alpha/fault/json.confidence" in paths
    assert "hexfault/beta/status/json.state" in paths
    assert not any("/r1/" in p for p in paths)
