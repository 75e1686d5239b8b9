"""Damaged recordings: real MCAP files from the real writer, then truncated or byte-flipped.

``hexfault eval``, ``hexfault replay`` and ``hexfault mcap recover`` must give a clear error
(exit 2) for files that are not MCAP, and for damaged files every readable message plus a
warning and counts of what was lost — never a traceback, never silent loss. Expected message
counts come from an independent walk of the undamaged file (opcode + uint64 length records,
each chunk decoded on its own), not from the reader under test.
"""

from __future__ import annotations

import io
import logging
import os
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Channel, Chunk
from mcap.records import Message as McapMessage
from mcap.stream_reader import breakup_chunk

from hexfault.cli.logeval import evaluate, format_report
from hexfault.errors import DataFormatError
from hexfault.recorder import info as mcap_info
from hexfault.recorder import writer
from hexfault.runtime import keys, messages
from hexfault.runtime import recording as rec_io

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
N_DECISIONS = 200
#: One chunk of the intact file: offset, record length, messages, raw decision messages.
ChunkRow = tuple[int, int, int, int]


def _hexfault(*argv: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hexfault", *argv], capture_output=True,
                          text=True, timeout=timeout, env=ENV)


def _write_recording(out: Path) -> Path:
    """Truth (healthy, then joint 4 from t = 10 s) and 200 decisions at 10 Hz, small chunks."""
    w = writer.RecordingWriter(out, chunk_size=2048)
    now = time.time_ns()
    for t, label in ((0.0, -1), (10.0, 4)):
        tr = messages.Truth(robot="r1", t=t, label=label,
                            fault_mode="healthy" if label < 0 else "locked",
                            onset=None if label < 0 else t)
        w.write(keys.truth("r1"), str(tr.encoding()), tr.to_bytes(), now)
    for i in range(N_DECISIONS):
        label = -1 if i < 100 else 4
        d = messages.decision_for(label, robot="r1", t=i * 0.1, seq=i, confidence=0.9,
                                  stage=1, theta=0.5, model="m", t_ingest_ns=now + i)
        w.write(keys.fault("r1"), str(d.encoding()), d.to_bytes(), now + i * 100_000_000)
    path = w.current_path
    assert path is not None
    w.close()
    return path


def _chunks(path: Path) -> list[ChunkRow]:
    """``(offset, record length, messages, raw decision messages)`` of every chunk, walked by
    hand over the intact file."""
    data = path.read_bytes()
    assert data[:8] == b"\x89MCAP0\r\n"
    pos, out = 8, []
    channels: dict[int, Channel] = {}
    while pos + 9 <= len(data):
        op = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        if op == 0x06:
            chunk = Chunk.read(ReadDataStream(io.BytesIO(data[pos + 9:pos + 9 + length])))
            n = n_fault = 0
            for r in breakup_chunk(chunk, validate_crc=True):
                if isinstance(r, Channel):
                    channels[r.id] = r
                elif isinstance(r, McapMessage):
                    n += 1
                    n_fault += channels[r.channel_id].topic == keys.fault("r1")
            out.append((pos, length, n, n_fault))
        if op == 0x02:
            break
        pos += 9 + length
    return out


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[ChunkRow]]:
    path = _write_recording(tmp_path_factory.mktemp("rec"))
    chunks = _chunks(path)
    # Channels are declared in the first chunk: damage the middle one so the test is about
    # resynchronising, not about lost channel definitions.
    assert len(chunks) >= 5, chunks
    return path, chunks


def _damaged_copy(src: Path, dst: Path, at: int, value: bytes | None = None) -> Path:
    data = bytearray(src.read_bytes())
    if value is None:
        data[at] ^= 0xFF
    else:
        data[at:at + len(value)] = value
    dst.write_bytes(bytes(data))
    return dst


def _middle(chunks: list[ChunkRow]) -> int:
    return len(chunks) // 2


def _total(chunks: list[ChunkRow]) -> int:
    return sum(c[2] for c in chunks)


def test_not_mcap_and_empty_are_clear_errors(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file at all, just text\n")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(DataFormatError, match="not an MCAP file"):
        list(rec_io.iter_file(junk))
    with pytest.raises(DataFormatError, match="empty file"):
        list(rec_io.iter_file(empty))
    for f, why in ((junk, "not an MCAP file"), (empty, "empty file")):
        p = _hexfault("eval", str(f))
        assert p.returncode == 2, p.stderr
        assert why in p.stderr and "Traceback" not in p.stderr
        p = _hexfault("mcap", "recover", str(f), "-o", str(tmp_path / "o.mcap"))
        assert p.returncode == 2 and why in p.stderr and "Traceback" not in p.stderr


def test_corrupt_middle_chunk_skipped_and_rest_read(recording, tmp_path, caplog):
    path, chunks = recording
    k = _middle(chunks)
    off, length, n_k, f_k = chunks[k]
    bad = _damaged_copy(path, tmp_path / "flip.mcap", off + 9 + length // 2)
    result = rec_io.StreamResult()
    with caplog.at_level(logging.WARNING, logger="hexfault.recorder"):
        got = list(rec_io.iter_file(bad, result))
    assert len(got) == result.messages == _total(chunks) - n_k
    assert result.damaged_chunks == 1 and result.complete_chunks == len(chunks) - 1
    assert result.finished and not result.truncated and result.damaged
    assert result.skipped_bytes == chunks[k + 1][0] - off  # the chunk and its message indexes
    warning = caplog.text
    assert "flip.mcap" in warning and f"at byte {off}" in warning and f"chunk {k + 1}" in warning
    # `mcap info` trusts the intact footer summary unless asked to verify the chunks.
    assert mcap_info.info(bad).damage == ""
    fi = mcap_info.info(bad, verify=True)
    assert fi.finished and fi.damage.startswith("1 damaged chunk(s)")
    assert fi.messages == _total(chunks) - n_k


def test_corrupt_chunk_length_resynchronises(recording, tmp_path):
    path, chunks = recording
    k = _middle(chunks)
    off, _length, n_k, _f_k = chunks[k]
    bad = _damaged_copy(path, tmp_path / "len.mcap", off + 1, struct.pack("<Q", 2**63 + 5))
    result = rec_io.StreamResult()
    got = list(rec_io.iter_file(bad, result))
    assert len(got) == _total(chunks) - n_k
    assert result.damaged_chunks == 1 and result.finished
    # Skipped: the damaged chunk and its message indexes, up to the next chunk.
    assert result.skipped_bytes == chunks[k + 1][0] - off


def test_truncated_file_gives_complete_chunks(recording, tmp_path):
    path, chunks = recording
    k = _middle(chunks)
    off, length, _n, f_k = chunks[k]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:off + 9 + length // 2])
    result = rec_io.StreamResult()
    got = list(rec_io.iter_file(cut, result))
    assert len(got) == sum(c[2] for c in chunks[:k])
    assert result.truncated and not result.finished and not result.damaged
    assert "file ends inside" in (result.error or "")


def test_recover_keeps_every_undamaged_chunk(recording, tmp_path):
    path, chunks = recording
    k = _middle(chunks)
    off, length, n_k, f_k = chunks[k]
    bad = _damaged_copy(path, tmp_path / "flip.mcap", off + 9 + length // 2)
    fixed = tmp_path / "fixed.mcap"
    p = _hexfault("mcap", "recover", str(bad), "-o", str(fixed))
    assert p.returncode == 0, p.stderr
    assert "input had a footer" in p.stdout and "1 damaged chunk(s) skipped" in p.stdout
    assert f"{len(chunks) - 1} complete chunks" in p.stdout
    with open(fixed, "rb") as f:  # the mcap library's own indexed reader checks the output
        n_fixed = sum(1 for _ in make_reader(f).iter_messages())
    assert n_fixed == _total(chunks) - n_k


def test_eval_reads_around_damage(recording, tmp_path):
    path, chunks = recording
    k = _middle(chunks)
    off, length, n_k, f_k = chunks[k]
    good = evaluate([path])
    bad = _damaged_copy(path, tmp_path / "flip.mcap", off + 9 + length // 2)
    rep = evaluate([bad])
    assert good.decisions == N_DECISIONS and good.unreadable.describe() == ""
    assert rep.unreadable.damaged_chunks == 1 and rep.unreadable.files_damaged == 1
    # Only the decisions of the damaged chunk are missing (the JSON copies are not scored).
    assert f_k > 0 and rep.decisions == N_DECISIONS - f_k
    assert "UNREADABLE: 1 damaged chunk(s)" in format_report(rep)
    p = _hexfault("eval", str(bad))
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr and "flip.mcap" in p.stderr and "damaged chunk" in p.stderr
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:off + 9 + length // 2])
    rep = evaluate([cut])
    assert rep.unreadable.truncated_files == 1
    assert rep.decisions == sum(c[3] for c in chunks[:k])


def test_replay_counts_and_exit_codes(router, zsession, recording, tmp_path):
    path, chunks = recording
    k = _middle(chunks)
    off, length, _n, f_k = chunks[k]
    bad = _damaged_copy(path, tmp_path / "flip.mcap", off + 9 + length // 2)
    # Decisions only (raw channel) give the expected replay count, from the independent walk
    # of the intact file's library reader.
    with open(path, "rb") as f:
        raw_fault = [m.data for _s, c, m in make_reader(f).iter_messages(log_time_order=False)
                     if c.topic == keys.fault("r1")]
    assert len(raw_fault) == N_DECISIONS
    session = zsession(router.endpoint)
    got: list[bytes] = []
    sub = session.declare_subscriber(keys.fault("r1"), lambda s: got.append(s.payload.to_bytes()))
    assert isinstance(session, zenoh.Session)
    try:
        base = ["replay", "--fast", "--topic", "fault", "--connect", router.endpoint,
                "--no-progress"]
        p = _hexfault(*base, str(bad))
        assert p.returncode == 1, p.stderr
        assert "flip.mcap" in p.stderr and "1 damaged chunk(s)" in p.stderr
        assert "Traceback" not in p.stderr
        time.sleep(0.3)
        expected = rec_io.StreamResult()
        n_readable = sum(c.topic == keys.fault("r1")
                         for _s, c, _m in rec_io.iter_file(bad, expected))
        assert len(got) == n_readable == N_DECISIONS - f_k
        assert got == [d for d in raw_fault if d in set(got)]  # order kept, nothing invented
        got.clear()
        p = _hexfault(*base, "--skip-damaged", str(bad))
        assert p.returncode == 0, p.stderr
        assert "1 damaged chunk(s)" in p.stderr
        junk = tmp_path / "junk.mcap"
        junk.write_bytes(b"not mcap")
        p = _hexfault(*base, str(junk))
        assert p.returncode == 2 and "not an MCAP file" in p.stderr, p.stderr
        # Header only: valid MCAP, nothing readable -> exit 2, not "replayed 0 messages".
        head = tmp_path / "head.mcap"
        head.write_bytes(path.read_bytes()[:chunks[0][0] + 20])
        p = _hexfault(*base, str(head))
        assert p.returncode == 2 and "no readable message" in p.stderr, p.stderr
    finally:
        sub.undeclare()


def test_channels_of_a_damaged_chunk(recording, tmp_path):
    """The chunk that declares the decision channel is damaged: with a footer the summary still
    names the channel; an unfinished file counts the messages it cannot attribute instead."""
    path, chunks = recording
    k = next(i for i, c in enumerate(chunks) if c[3] > 0)  # first chunk with decisions
    off, length, n_k, _f = chunks[k]
    bad = _damaged_copy(path, tmp_path / "decl.mcap", off + 9 + length // 2)
    result = rec_io.StreamResult()
    assert len(list(rec_io.iter_file(bad, result))) == _total(chunks) - n_k
    assert result.orphaned_messages == 0 and result.damaged_chunks == 1
    cut = tmp_path / "decl-cut.mcap"
    cut.write_bytes(bad.read_bytes()[:chunks[-1][0]])  # no footer, last chunk gone
    result = rec_io.StreamResult()
    got = list(rec_io.iter_file(cut, result))
    assert result.damaged_chunks == 1 and not result.finished and result.damaged
    readable = sum(c[2] for i, c in enumerate(chunks[:-1]) if i != k)
    assert len(got) + result.orphaned_messages == readable
    # Every later decision lost its channel (and so did their JSON copies).
    assert result.orphaned_messages > sum(c[3] for c in chunks[k + 1:-1]) > 0


def test_flipped_bytes_never_crash_invent_or_lose_silently(recording, tmp_path):
    """~450 single-byte flips over the whole file (header, chunks, indexes, summary, footer,
    every chunk opcode): the reader never raises, never yields a message that was not recorded, and
    whenever it yields fewer messages than recorded it says why."""
    path, chunks = recording
    data = path.read_bytes()
    with open(path, "rb") as f:
        recorded = {(c.topic, m.sequence, m.data)
                    for _s, c, m in make_reader(f).iter_messages(log_time_order=False)}
    assert len(recorded) == _total(chunks)
    bad = tmp_path / "flip.mcap"
    logging.disable(logging.WARNING)  # hundreds of warnings expected; counts checked
    try:
        # Plus every chunk's opcode turned into another record type (0x07 message index,
        # 0x0f data end, 0xf9 unknown): a whole chunk must never be skipped as something else.
        flips = [(at, 0xFF) for at in range(8, len(data), max(1, len(data) // 300))]
        flips += [(c[0], mask) for c in chunks for mask in (0x01, 0x09, 0xFF)]
        for at, mask in flips:
            flipped = bytearray(data)
            flipped[at] ^= mask
            bad.write_bytes(bytes(flipped))
            result = rec_io.StreamResult()
            got = [(c.topic, m.sequence, m.data) for _s, c, m in rec_io.iter_file(bad, result)]
            assert set(got) <= recorded, at
            if len(got) < len(recorded):
                assert result.damaged or result.truncated, (at, result)
    finally:
        logging.disable(logging.NOTSET)
