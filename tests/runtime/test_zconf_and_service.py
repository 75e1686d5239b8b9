"""zconf and the service runtime against a real router process."""

from __future__ import annotations

import argparse
import json
import logging
import threading
import time

import pytest
import zenoh

from hexfault.errors import ConfigError
from hexfault.runtime import keys, messages, zconf
from hexfault.runtime.service import ServiceRuntime


def test_make_config_defaults():
    c = zconf.make_config()
    assert zconf.get_setting(c, "mode") == "client"
    assert zconf.get_setting(c, "scouting/multicast/enabled") is False
    assert zconf.get_setting(c, "connect/endpoints") == [zconf.DEFAULT_CONNECT]
    r = zconf.make_config(mode="router")
    assert zconf.get_setting(r, "listen/endpoints") == [zconf.DEFAULT_ROUTER_LISTEN]
    assert zconf.get_setting(r, "connect/endpoints") == []
    with pytest.raises(ConfigError):
        zconf.make_config(mode="bogus")


def test_file_and_flags(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text('// comment\n{ mode: "peer", connect: { endpoints: ["tcp/127.0.0.1:1"] },\n'
                 ' scouting: { multicast: { enabled: true } } }\n')
    c = zconf.make_config(file=f)
    assert zconf.get_setting(c, "mode") == "peer"
    assert zconf.get_setting(c, "connect/endpoints") == ["tcp/127.0.0.1:1"]
    assert zconf.get_setting(c, "scouting/multicast/enabled") is True  # the file turned it on
    c2 = zconf.make_config(mode="client", connect=["tcp/127.0.0.1:2"], file=f)
    assert zconf.get_setting(c2, "mode") == "client"
    assert zconf.get_setting(c2, "connect/endpoints") == ["tcp/127.0.0.1:2"]
    with pytest.raises(ConfigError, match="not found"):
        zconf.make_config(file=tmp_path / "missing.json5")
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(ConfigError, match="invalid Zenoh config"):
        zconf.make_config(file=bad)


def test_argparse_helpers(tmp_path):
    p = argparse.ArgumentParser()
    zconf.add_service_args(p, robot="one", model=True)
    cfg = tmp_path / "svc.json"
    cfg.write_text(json.dumps({"robot": "r9", "connect": ["tcp/127.0.0.1:3"], "mode": "peer"}))
    args = zconf.apply_config_file(p.parse_args(["--config", str(cfg), "--robot", "r1"]), p)
    assert args.robot == "r1"  # flag wins
    assert args.connect == ["tcp/127.0.0.1:3"]  # file fills the rest
    z = zconf.config_from_args(args)
    assert zconf.get_setting(z, "mode") == "peer"
    p.add_argument("--rate", type=float, default=10.0)
    p.add_argument("--dry", action="store_true")
    cfg.write_text(json.dumps({"connect": "tcp/127.0.0.1:4", "rate": 5, "dry": True,
                               "zenoh-config": None}))
    args = zconf.apply_config_file(p.parse_args(["--config", str(cfg)]), p)
    assert (args.connect, args.rate, args.dry) == (["tcp/127.0.0.1:4"], 5.0, True)
    for bad in ({"mode": "sideways"}, {"rate": "fast"}, {"dry": "yes"}, {"robot": ["a"]}):
        cfg.write_text(json.dumps(bad))
        with pytest.raises(ConfigError):
            zconf.apply_config_file(p.parse_args(["--config", str(cfg)]), p)
    cfg.write_text(json.dumps({"robt": "x"}))
    with pytest.raises(ConfigError, match="unknown setting"):
        zconf.apply_config_file(p.parse_args(["--config", str(cfg)]), p)


def test_open_session_unreachable_is_config_error():
    from support import free_port

    cfg = zconf.make_config(connect=[f"tcp/127.0.0.1:{free_port()}"])
    with pytest.raises(ConfigError, match="cannot open Zenoh session"), zconf.open_session(cfg):
        pass


def test_runtime_health_liveliness_watchdog(router, zsession, caplog):
    caplog.set_level(logging.INFO, logger="hexfault.stage1")
    watcher = zsession(router.endpoint)
    health: list[messages.Health] = []
    alive_events: list[tuple[str, str]] = []
    sub = watcher.declare_subscriber(
        keys.health("stage1", "r1"), lambda s: health.append(messages.Health.from_bytes(s.payload))
    )
    live = watcher.liveliness().declare_subscriber(
        "hexfault/alive/stage1/*",
        lambda s: alive_events.append(
            (str(s.key_expr), "PUT" if s.kind == zenoh.SampleKind.PUT else "DELETE")
        ),
    )
    svc_session = zsession(router.endpoint)
    rt = ServiceRuntime("stage1", "r1", svc_session, health_period_s=0.1)
    try:
        exp = rt.expect("features on hexfault/r1/features", within_s=0.3)
        threads = [threading.Thread(target=lambda: [rt.incr("received") for _ in range(1000)])
                   for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        rt.set("queue_depth", 3)
        rt.bad_input("hexfault/r1/features", "garbage")
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and not any(h.state == "starved" for h in health):
            time.sleep(0.05)
        assert any(h.state == "starved" for h in health), [h.state for h in health]
        # Nothing ever arrived yet: the source may not have started, so INFO, not ERROR.
        waiting = [r for r in caplog.records
                   if "no features on hexfault/r1/features for 0.3 s" in r.getMessage()]
        assert waiting and all(r.levelno == logging.INFO for r in waiting)
        exp.seen()
        rt.check_watchdog()
        assert rt.state == "ok"
        # Silence after input has flowed is an outage: ERROR.
        time.sleep(0.4)
        rt.check_watchdog()
        assert any(r.levelno == logging.ERROR and "no features" in r.getMessage()
                   for r in caplog.records)
        exp.seen()
        rt.check_watchdog()
        last = health[-1]
        assert last.counters["received"] == 4000 or rt.snapshot()["received"] == 4000
    finally:
        rt.close()
        rt.close()  # idempotent
    time.sleep(0.3)
    assert health[-1].state == "stopped"
    assert health[-1].counters["received"] == 4000
    assert health[-1].counters["queue_depth"] == 3
    assert health[-1].counters["dropped_bad_input"] == 1
    kinds = [k for key, k in alive_events if key == "hexfault/alive/stage1/r1"]
    assert kinds[:1] == ["PUT"] and kinds[-1] == "DELETE"
    sub.undeclare()
    live.undeclare()
    assert isinstance(zenoh.Encoding("application/msgpack"), zenoh.Encoding)


def test_connect_timeout_waits_for_a_late_router():
    from support import free_port, start_router, stop_process

    port = free_port()
    cfg = zconf.make_config(connect=[f"tcp/127.0.0.1:{port}"], connect_timeout_s=10)
    assert zconf.get_setting(cfg, "connect/timeout_ms") == 10000
    opened: list[float] = []
    errors: list[BaseException] = []

    def client() -> None:
        try:
            with zconf.open_session(cfg):
                opened.append(time.monotonic())
        except BaseException as exc:  # noqa: BLE001 - reported by the assertion below
            errors.append(exc)

    t = threading.Thread(target=client)
    t.start()
    time.sleep(1.0)
    assert not opened and not errors  # still waiting: nothing listens yet
    r = start_router(port)
    try:
        t.join(15)
        assert not errors, errors
        assert opened
    finally:
        stop_process(r.proc)


def test_router_health_has_no_counters_that_are_always_zero(router, zsession):
    """The router sees none of the traffic Zenoh routes: its health says so by having no
    traffic counters (start_router names it "test")."""
    s = zsession(router.endpoint)
    got: list[messages.Health] = []
    sub = s.declare_subscriber(keys.health("router", "test"),
                               lambda x: got.append(messages.Health.from_bytes(x.payload)))
    deadline = time.monotonic() + 5
    while not got and time.monotonic() < deadline:
        time.sleep(0.05)
    sub.undeclare()
    assert got and got[-1].state == "ok"
    assert not set(got[-1].counters) & {"received", "published", "dropped_bad_input"}


def test_router_defaults_apply_to_routers_only_and_yield_to_the_file(tmp_path):
    """Routers get the egress DROP rule, the size limit, a 16-batch data queue and shared
    memory off; a file's own value wins; clients get none of it."""
    from hexfault.runtime import zconf

    r = zconf.make_config(mode="router")
    assert zconf.get_setting(r, "qos/network")[0]["overwrite"]["congestion_control"] == "drop"
    assert zconf.get_setting(r, "qos/network")[0]["flows"] == ["egress"]
    assert (zconf.get_setting(r, "transport/link/rx/max_message_size")
            == zconf.ROUTER_MAX_MESSAGE_BYTES)
    assert zconf.get_setting(r, "transport/shared_memory/enabled") is False
    assert zconf.get_setting(r, "transport/link/tx/queue/size/data") == 16
    c = zconf.make_config(mode="client")
    assert zconf.get_setting(c, "transport/link/tx/queue/size/data") == 2
    assert zconf.get_setting(c, "qos/network") == []
    assert zconf.get_setting(c, "transport/link/rx/max_message_size") == 1 << 30
    f = tmp_path / "r.json5"
    f.write_text('{"mode": "router", "transport": {"link": {"rx": {"max_message_size": 100000}}}}')
    own = zconf.make_config(file=f)
    assert zconf.get_setting(own, "transport/link/rx/max_message_size") == 100000
    assert zconf.get_setting(own, "qos/network")  # the rest still applies


def test_stream_gaps_count_holes_not_jitter_or_restarts():
    import random

    from hexfault.runtime.recovery import StreamGaps

    rng = random.Random(3)
    g = StreamGaps()
    missing = 0
    for i in range(200):
        # Vectors are due every 0.1 s of sample time and come with the first telemetry sample
        # after that (50 Hz: up to 0.02 s late); the lateness does not add up.
        t = 0.1 * i + rng.uniform(0.0, 0.02)
        if 50 <= i < 57 or i == 120:
            continue  # 8 vectors never arrive
        missing += g.observe("r1", t)
    assert missing == 8
    assert g.observe("r1", 1.0) == 0  # time went back: a restarted source, nothing counted
    assert g.observe("r1", 1.1) == 0
    assert g.observe("r2", 5.0) == 0  # another robot is its own stream
