"""The infrastructure subcommands through the real `hexfault` dispatcher."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from hexfault.recorder import writer
from hexfault.runtime import keys, messages


def _hexfault(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hexfault", *argv], capture_output=True,
                          text=True, timeout=60)


@pytest.mark.parametrize("argv", [["router"], ["recorder"], ["replay"], ["mcap", "recover"]])
def test_help(argv):
    p = _hexfault(*argv, "--help")
    assert p.returncode == 0, p.stderr
    assert "usage: hexfault " + " ".join(argv) in p.stdout


def test_mcap_info_and_recover_via_cli(tmp_path):
    w = writer.RecordingWriter(tmp_path / "rec", chunk_size=2048)
    for i in range(300):
        d = messages.decision_for(i % 19 - 1, robot="r1", t=i * 0.1, seq=i, confidence=0.9,
                                  stage=1, theta=0.5, model="m", t_ingest_ns=1)
        w.write(keys.fault("r1"), str(d.encoding()), d.to_bytes(), time.time_ns())
    path = w.current_path
    w.close()
    p = _hexfault("mcap", "info", str(path))
    assert p.returncode == 0, p.stderr
    assert "hexfault/r1/fault " in p.stdout and "finished" in p.stdout
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    p = _hexfault("mcap", "recover", str(broken), "-o", str(tmp_path / "fixed.mcap"))
    assert p.returncode == 0, p.stderr
    assert "complete chunks" in p.stdout
    p = _hexfault("mcap", "info", str(tmp_path / "nope.mcap"))
    assert p.returncode == 2 and "hexfault mcap: error: no such file" in p.stderr
    p = _hexfault("replay", str(tmp_path / "nope.mcap"))
    assert p.returncode == 2 and "no such file" in p.stderr


def test_damage_flags_are_documented_in_help():
    p = _hexfault("replay", "--help")
    assert p.returncode == 0 and "--skip-damaged" in p.stdout
    p = _hexfault("mcap", "info", "--help")
    assert p.returncode == 0 and "--verify" in p.stdout
    p = _hexfault("mcap", "recover", "--help")
    assert p.returncode == 0 and "resynchronises" in p.stdout
    p = _hexfault("eval", "--help")
    assert p.returncode == 0 and "damaged" in p.stdout


def test_mcap_info_names_json_channels_foxglove_cannot_parse(tmp_path):
    """A recording with an old-style schema (a type list, as v1 had) is flagged; ours is not."""
    import json

    from mcap.writer import Writer

    from hexfault.recorder import info as mcap_info

    path = tmp_path / "old.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        for name, prop in [("good", {"type": "integer"}), ("old", {"type": ["integer", "null"]})]:
            sid = w.register_schema(name=name, encoding="jsonschema", data=json.dumps(
                {"type": "object", "properties": {"joint": prop}}).encode())
            cid = w.register_channel(topic=f"t/{name}/json", message_encoding="json",
                                     schema_id=sid)
            w.add_message(cid, log_time=1, data=b'{"joint": 1}', publish_time=1)
        w.finish()
    fi = mcap_info.info(path)
    assert {c.topic: bool(c.foxglove_problem) for c in fi.channels} == {
        "t/good/json": False, "t/old/json": True}
    text = mcap_info.format_info(fi)
    assert "1 JSON channel(s) Foxglove/Lichtblick cannot parse" in text
    assert "t/old/json: old.joint: unsupported type" in text
