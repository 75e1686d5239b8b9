"""The CPU wake-up latency hold (``hexfault.runtime.realtime``) and peer-mode direct links.

The hold is tested on a plain file standing in for ``/dev/cpu_dma_latency`` (it must get the
4-byte limit and stay open until close), and on the real device where this machine lets us
write it. The peer test opens real Zenoh sessions on a free loopback port.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import struct
import time

import pytest
import zenoh
from support import free_port

from hexfault.errors import ConfigError
from hexfault.runtime import realtime, zconf


@pytest.mark.parametrize(("text", "want"), [("0", 0), (" 10 ", 10), ("", None), (None, None),
                                            (5, 5)])
def test_parse_latency(text, want):
    assert realtime.parse_latency_us(text) == want


@pytest.mark.parametrize("text", ["-1", "x", "1.5", str(realtime.MAX_LATENCY_US + 1)])
def test_parse_latency_rejects(text):
    with pytest.raises(ValueError, match="latency"):
        realtime.parse_latency_us(text)


def test_hold_writes_the_limit_and_keeps_the_file_open_until_close(tmp_path):
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    hold = realtime.CpuLatencyHold(7, path=str(dev))
    assert hold.held and hold.error is None
    fd = hold._fd
    os.fstat(fd)  # open
    assert struct.unpack("i", dev.read_bytes()) == (7,)
    with hold:
        pass
    assert not hold.held
    with pytest.raises(OSError):
        os.fstat(fd)
    hold.close()  # idempotent


def test_hold_without_permission_warns_and_goes_on(tmp_path, caplog):
    hold = realtime.CpuLatencyHold(0, path=str(tmp_path / "missing" / "dev"))
    assert not hold.held
    assert "cannot open" in hold.error
    assert "not set" in caplog.text
    hold.close()


def test_nothing_asked_nothing_held(tmp_path):
    dev = tmp_path / "dev"
    hold = realtime.CpuLatencyHold(None, path=str(dev))
    assert not hold.held and hold.error is None
    assert not dev.exists()


@pytest.mark.skipif(not os.access(realtime.CPU_DMA_LATENCY, os.W_OK),
                    reason="/dev/cpu_dma_latency is not writable here")
def test_real_device_reports_zero_while_held():
    with realtime.CpuLatencyHold(0) as hold:
        assert hold.held
        assert realtime.current_limit_us() == 0


def test_flag_env_default_and_errors(monkeypatch):
    parser = realtime.add_latency_arg(argparse.ArgumentParser())
    monkeypatch.delenv(realtime.ENV_CPU_DMA_LATENCY, raising=False)
    assert realtime.latency_from_args(parser.parse_args([])) is None
    monkeypatch.setenv(realtime.ENV_CPU_DMA_LATENCY, "0")
    assert realtime.latency_from_args(parser.parse_args([])) == 0
    assert realtime.latency_from_args(parser.parse_args(["--cpu-dma-latency", "25"])) == 25
    monkeypatch.setenv(realtime.ENV_CPU_DMA_LATENCY, "soon")
    with pytest.raises(ConfigError, match="HEXFAULT_CPU_DMA_LATENCY_US"):
        realtime.latency_from_args(parser.parse_args([]))
    with pytest.raises(SystemExit):
        parser.parse_args(["--cpu-dma-latency", "-3"])
    # A --config file gives the value as JSON (an int or a string).
    ns = parser.parse_args([])
    ns.cpu_dma_latency = "12"
    assert realtime.latency_from_args(ns) == 12


def test_service_runtime_holds_the_limit_and_reports_it(monkeypatch, tmp_path):
    from hexfault.runtime import service

    dev = tmp_path / "dev"
    dev.write_bytes(b"")
    monkeypatch.setattr(service, "CpuLatencyHold",
                        lambda us: realtime.CpuLatencyHold(us, path=str(dev)))
    ep = f"tcp/127.0.0.1:{free_port()}"
    with zconf.open_session(zconf.make_config(mode="peer", listen=[ep])) as session:
        rt = service.ServiceRuntime("stage1", "rt1", session, cpu_dma_latency_us=0)
        try:
            assert rt.snapshot()["cpu_latency_held"] == 1
            assert rt._cpu_hold.held
        finally:
            rt.close()
        assert not rt._cpu_hold.held
        plain = service.ServiceRuntime("stage1", "rt2", session)
        assert "cpu_latency_held" not in plain.snapshot()
        plain.close()


def test_peers_behind_one_router_link_directly_and_clients_still_get_the_data():
    """``--mode peer`` with our config: gossip through the router links peers to each other."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    got = {"peer": 0, "client": 0}
    with zconf.open_session(zconf.make_config(mode="router", listen=[ep])), \
            zconf.open_session(zconf.make_config(mode="peer", connect=[ep])) as a, \
            zconf.open_session(zconf.make_config(mode="peer", connect=[ep])) as b, \
            zconf.open_session(zconf.make_config(connect=[ep])) as c:
        subs = [b.declare_subscriber("hexfault/t/x", lambda s: got.__setitem__(
                    "peer", got["peer"] + 1)),
                c.declare_subscriber("hexfault/t/x", lambda s: got.__setitem__(
                    "client", got["client"] + 1))]
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and str(b.info.zid()) not in {
                str(z) for z in a.info.peers_zid()}:
            time.sleep(0.05)
        assert str(b.info.zid()) in {str(z) for z in a.info.peers_zid()}, "no direct link"
        time.sleep(0.3)
        pub = a.declare_publisher("hexfault/t/x", congestion_control=zenoh.CongestionControl.BLOCK)
        for _ in range(20):
            pub.put(b"x")
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and (got["peer"] < 20 or got["client"] < 20):
            time.sleep(0.02)
        pub.undeclare()
        for s in subs:
            s.undeclare()
    # Exactly once each: the direct link and the router path do not both deliver.
    assert got == {"peer": 20, "client": 20}


@pytest.mark.parametrize(("text", "want"), [("1", {1}), ("0,2-3", {0, 2, 3}), ([0, 1], {0, 1}),
                                            ("", None), (None, None)])
def test_parse_cpus(text, want):
    got = realtime.parse_cpus(text)
    assert (set(got) if got is not None else None) == want


@pytest.mark.parametrize("text", ["x", "3-1", "-1", "1-"])
def test_parse_cpus_rejects(text):
    with pytest.raises(ValueError, match="CPU"):
        realtime.parse_cpus(text)


def test_pin_process_moves_every_thread_and_rejects_missing_cpus():
    import threading

    before = os.sched_getaffinity(0)
    ready, done = threading.Event(), threading.Event()
    t = threading.Thread(target=lambda: (ready.set(), done.wait(5)))
    t.start()
    ready.wait(5)
    try:
        assert realtime.pin_process(frozenset({0}))
        for tid in os.listdir("/proc/self/task"):
            # Threads of other libraries in this pytest process (runtime pools) may end
            # between the listing and the call: skip those, check every living one.
            with contextlib.suppress(ProcessLookupError):
                assert os.sched_getaffinity(int(tid)) == {0}
        with pytest.raises(ConfigError, match="no CPU"):
            realtime.pin_process(frozenset({os.cpu_count() + 7}))
        assert not realtime.pin_process(None)
    finally:
        done.set()
        t.join()
        for tid in os.listdir("/proc/self/task"):
            with contextlib.suppress(ProcessLookupError):
                os.sched_setaffinity(int(tid), before)


def test_a_service_pins_itself_and_says_so_in_health(tmp_path):
    """A real router process started with --cpu-affinity 0: all its threads stay on CPU 0."""
    import subprocess

    from support import PYTHON, stop_process, wait_port
    port = free_port()
    log = open(tmp_path / "router.log", "wb")  # noqa: SIM115
    proc = subprocess.Popen([PYTHON, "-m", "hexfault.router", "--listen",
                             f"tcp/127.0.0.1:{port}", "--cpu-affinity", "0",
                             "--log-level", "INFO"], stdout=log, stderr=log)
    try:
        wait_port(port, proc=proc)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and "pinned" not in (tmp_path / "router.log").read_text():
            time.sleep(0.05)
        tids = os.listdir(f"/proc/{proc.pid}/task")
        assert len(tids) > 1  # Zenoh's threads too, not just the main one
        for tid in tids:
            assert os.sched_getaffinity(int(tid)) == {0}
    finally:
        assert stop_process(proc) == 0
    assert "pinned" in (tmp_path / "router.log").read_text()
