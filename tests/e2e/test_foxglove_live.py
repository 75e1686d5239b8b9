"""Live Foxglove view: ``hexfault up --foxglove PORT`` with a real simulator, and a real
WebSocket client speaking ``foxglove.sdk.v1`` over loopback, as the Foxglove app does.

The client sees the channels advertised (the recording's JSON channels with their schemas,
and the 3D scene), subscribes, and receives live decisions and scenes. foxglove-sdk can
refuse a subscribe sent the moment a channel is advertised (it sends the advertise before it
registers the channel for the client); the client then subscribes again, and the test counts
those refusals against the SDK's log. The healthy start is
also checked for ERROR lines in every child's log (issue #12: a clean first run).
"""

from __future__ import annotations

import base64
import json
import os
import signal
import struct
import subprocess
import time
from pathlib import Path

import pytest
from support import PYTHON, decode_protobuf, free_port, stop_process
from websockets.exceptions import InvalidStatus
from websockets.sync.client import ClientConnection, connect

from hexfault.runtime import foxglove_view, messages
from hexfault.runtime.jsonschema_rules import foxglove_schema_problems

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
SUBPROTOCOL = "foxglove.sdk.v1"
UNKNOWN_CHANNEL = "Unknown channel ID: "
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def default_model() -> Path:
    from hexfault.cli.default_model import ensure_default_model

    return ensure_default_model(progress=False)


def _connect(port: int, deadline: float) -> ClientConnection:
    while True:
        try:
            return connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL],
                           open_timeout=2, max_size=None)
        except (OSError, TimeoutError):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.3)


def test_live_pipeline_in_a_foxglove_websocket_client(default_model, tmp_path):
    zport, wsport = free_port(), free_port()
    logs = tmp_path / "logs"
    proc = subprocess.Popen(
        [PYTHON, "-m", "hexfault", "up", "--listen", f"tcp/127.0.0.1:{zport}", "--robots", "1",
         "--fault", "3@2s", "--duration", "60", "--model", str(default_model), "--no-view",
         "--foxglove", str(wsport), "--log-dir", str(logs)],
        env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    channels: dict[str, dict] = {}
    decisions: list[dict] = []
    scenes: list[dict] = []
    retries = 0  # subscriptions the server refused in the advertise race, then sent again
    try:
        deadline = time.monotonic() + 90
        with _connect(wsport, deadline) as ws:
            assert ws.subprotocol == SUBPROTOCOL
            info = json.loads(ws.recv(timeout=10))
            assert info["op"] == "serverInfo"
            subscribed: dict[int, str] = {}
            wanted = ("hexfault/r1/fault/json", foxglove_view.SCENE_TOPIC)
            while time.monotonic() < deadline and (len(decisions) < 5 or not scenes):
                try:
                    m = ws.recv(timeout=1)
                except TimeoutError:
                    continue
                if isinstance(m, str):
                    msg = json.loads(m)
                    if msg["op"] == "advertise":
                        for c in msg["channels"]:
                            channels[c["topic"]] = c
                    elif msg["op"] == "status" and msg["message"].startswith(UNKNOWN_CHANNEL):
                        # foxglove-sdk sends a new channel's advertise before it registers the
                        # channel for the client (connected_client.rs, advertise_channels), so
                        # a subscribe sent at once can be refused: subscribe again, as a
                        # client has to.
                        gone = int(msg["message"][len(UNKNOWN_CHANNEL):])
                        subscribed = {s: t for s, t in subscribed.items()
                                      if channels[t]["id"] != gone}
                        retries += 1
                    new = {100 * (retries + 1) + channels[t]["id"]: t for t in wanted
                           if t in channels and t not in subscribed.values()}
                    if new:
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": sid, "channelId": channels[t]["id"]}
                            for sid, t in new.items()]}))
                        subscribed.update(new)
                    continue
                op, sub_id, _t_ns = struct.unpack_from("<BIQ", m)
                assert op == 1  # message data
                topic, data = subscribed[sub_id], m[13:]
                if topic == foxglove_view.SCENE_TOPIC:
                    c = channels[topic]
                    scenes.append(decode_protobuf(c["schemaName"],
                                                  base64.b64decode(c["schema"]), data))
                else:
                    decisions.append(json.loads(data))
        # A client that asks for the old protocol name is refused (the SDK speaks only v1 sdk).
        with pytest.raises(InvalidStatus):
            connect(f"ws://127.0.0.1:{wsport}", subprotocols=["foxglove.websocket.v1"],
                    open_timeout=5).close()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        # A failed check above: stop hexfault up with its router and children.
        stop_process(proc, 30.0, signal.SIGINT)
    assert proc.returncode == 0, err[-3000:]
    # The channels are the recording's: a decision channel with the decision's JSON Schema,
    # which Foxglove's parser accepts, and the 3D scene as foxglove.SceneUpdate.
    fault = channels["hexfault/r1/fault/json"]
    assert fault["encoding"] == "json" and fault["schemaEncoding"] == "jsonschema"
    assert fault["schemaName"] == messages.Decision.SCHEMA
    assert json.loads(fault["schema"]) == messages.json_schema(messages.Decision.SCHEMA)
    assert foxglove_schema_problems(fault["schema"]) == []
    assert channels[foxglove_view.SCENE_TOPIC]["schemaName"] == "foxglove.SceneUpdate"
    assert len(decisions) >= 5, f"{len(decisions)} decisions, {len(scenes)} scenes"
    for d in decisions:
        messages.Decision.from_dict(d)  # a real decision, the exact msgpack mirror
        assert d["robot"] == "r1"
    assert scenes and scenes[-1]["entities"][0]["id"] == "r1"
    # A healthy start logs no ERROR anywhere (services waiting for the simulator say INFO);
    # the one ERROR is the bridge refusing our deliberately wrong client above.
    errors = [f"{p.name}: {line}" for p in sorted(logs.glob("*.log"))
              for line in p.read_text(errors="replace").splitlines() if " ERROR " in line]
    refused = [e for e in errors if e.startswith("foxglove.log") and "handshake failed" in e]
    # The SDK logs each subscribe it refused in the advertise race above as an ERROR too.
    raced = [e for e in errors if e.startswith("foxglove.log")
             and "attempted to subscribe to unknown channel" in e]
    assert len(refused) == 1 and len(raced) == retries, errors[:10]
    assert sorted(errors) == sorted(refused + raced), errors[:10]
    assert " ERROR " not in err, err[-3000:]
