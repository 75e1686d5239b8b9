"""The bridge's handling of one sample, with an isolated foxglove-sdk context and a stand-in
for the server's status list (the real WebSocket path is tests/e2e/test_foxglove_live.py)."""

from __future__ import annotations

import pytest
from foxglove import Context, StatusLevel

from hexfault.foxglove.main import Bridge
from hexfault.runtime import messages


class _Runtime:
    def __init__(self) -> None:
        self.counters: dict[str, int] = {}

    def incr(self, name: str, n: int = 1) -> None:
        self.counters[name] = self.counters.get(name, 0) + n

    def bad_input(self, what: str, error: object) -> None:
        self.incr("dropped_bad_input")


class _Server:
    def __init__(self) -> None:
        self.statuses: list[tuple[str, StatusLevel, str | None]] = []

    def publish_status(self, message: str, level: StatusLevel, id: str | None = None) -> None:
        self.statuses.append((message, level, id))


def _status(level: str, change: bool) -> bytes:
    """A full ``hexfault/status/v1`` map (the stage-1 message class)."""
    assert level == "ERROR"
    return messages.Status(
        robot="r1", seq=1, t=1.0, state="fault", level=level, joint=2, leg="L1",
        segment="tibia", joint_mask=4, onset_t=0.5, declared_t=1.0, confidence=0.9,
        p_healthy=0.01, latched=True, acknowledged=False, auto_clear_s=0.0,
        reason="tibia stuck", change=change, novelty=0.5, decisions=10, top_joints=[2],
        top_p=[0.9], evidence_leg="L1", evidence_features=[], evidence_z=[],
        evidence_phase=[], model="m", t_pub_ns=1).to_bytes()


@pytest.fixture
def bridge():
    server, rt = _Server(), _Runtime()
    b = Bridge(server, rt, robots=["r1"], context=Context())
    yield b, server, rt
    b.close()


def test_status_changes_become_status_messages_and_bad_input_is_counted(bridge):
    b, server, rt = bridge
    enc = "application/msgpack;hexfault/status/v1"
    b.handle("hexfault/r1/status", enc, _status("ERROR", True), 1)
    b.handle("hexfault/r1/status", enc, _status("ERROR", False), 2)  # the 1 Hz repeat
    b.handle("hexfault/r1/status", enc, b"\xc1", 3)
    assert server.statuses == [("r1: tibia stuck", StatusLevel.Error, "r1")]
    assert rt.counters["dropped_bad_input"] == 1
    # A decision for a robot not bridged is ignored; a broken decision is counted.
    d = messages.decision_for(2, robot="r9", t=0.0, seq=0, confidence=0.5, stage=1, theta=0.6,
                              model="m", t_ingest_ns=0)
    b.handle("hexfault/r9/fault", str(d.encoding()), d.to_bytes(), 4)
    b.handle("hexfault/r1/fault", str(d.encoding()), b"\x00", 5)
    assert rt.counters["dropped_bad_input"] == 2
    assert "hexfault/r9/fault/json" not in b._channels
    good = messages.decision_for(2, robot="r1", t=0.0, seq=0, confidence=0.5, stage=1,
                                 theta=0.6, model="m", t_ingest_ns=0)
    b.handle("hexfault/r1/fault", str(good.encoding()), good.to_bytes(), 6)
    assert {"hexfault/r1/fault/json", "hexfault/scene", "hexfault/log"} <= set(b._channels)
