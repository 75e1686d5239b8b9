"""hexfault echo's decoding and line format (the live commands are tested in tests/e2e)."""

from __future__ import annotations

import json

import msgpack

from hexfault.cli.tools import decode_sample, format_line
from hexfault.runtime import messages


def test_decode_every_kind_of_payload():
    d = messages.decision_for(-1, robot="r1", t=1.0, seq=2, confidence=0.9, stage=1, theta=0.6,
                              model="m", t_ingest_ns=1, t_decided_ns=2)
    schema, value = decode_sample(str(d.encoding()), d.to_bytes())
    assert schema == "hexfault/decision/v2" and value == d.to_dict()
    line = format_line("hexfault/r1/fault", schema, value, as_json=False)
    assert line.startswith("hexfault/r1/fault [hexfault/decision/v2] robot=r1 t=1 seq=2")
    assert json.loads(format_line("k", schema, value, as_json=True))["value"]["joint"] == -1
    # A schema this version does not know (a later version): the plain map.
    enc = "application/msgpack;hexfault/status/v9"
    assert decode_sample(enc, msgpack.packb({"schema": "hexfault/status/v9", "state": "ok"})) \
        == ("hexfault/status/v9", {"schema": "hexfault/status/v9", "state": "ok"})
    # Broken bytes, an invalid map of a known schema, text and opaque bytes: shown, no raise.
    assert "undecodable" in decode_sample(str(d.encoding()), b"\xc1")[1]
    assert "invalid" in decode_sample(str(d.encoding()), msgpack.packb({"schema": "x"}))[1]
    assert decode_sample("text/plain", b"hello") == ("text/plain", "hello")
    assert decode_sample("", b"\x00\x01") == ("bytes", {"bytes": 2})
