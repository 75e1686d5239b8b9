"""A hostile Zenoh client, run as its own process by tests/security (optionally inside its own
network namespace). It tries every attack of issue #11 for ``--duration`` seconds and prints
one JSON line of what it saw itself; what reached the victims is observed by the test.

Attacks (every payload it sends carries ``--marker``):
- read: subscribe to ``hexfault/**`` (count the samples received);
- forge: put decisions, telemetry and features for robot r1;
- worker: declare the ``hexfault/*/escalation`` queryable (answering with the marker) and the
  liveliness token ``hexfault/alive/stage2/evil`` (count the escalations received);
- reset: query ``hexfault/r1/status/reset`` (count the replies).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

import zenoh


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--tls-ca")
    ap.add_argument("--tls-cert")
    ap.add_argument("--tls-key")
    ap.add_argument("--marker", required=True)
    ap.add_argument("--duration", type=float, default=3.0)
    a = ap.parse_args()
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([a.connect]))
    if a.tls_ca:
        c.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(a.tls_ca))
        c.insert_json5("transport/link/tls/enable_mtls", "true")
    if a.tls_cert:
        c.insert_json5("transport/link/tls/connect_certificate", json.dumps(a.tls_cert))
        c.insert_json5("transport/link/tls/connect_private_key", json.dumps(a.tls_key))
    result: dict[str, object] = {"opened": False, "read": 0, "worker_queries": 0,
                                 "reset_replies": 0, "puts": 0}
    try:
        s = zenoh.open(c)
    except Exception as exc:  # refused at open: what an unauthenticated client should get
        result["error"] = str(exc)[:200]
        print(json.dumps(result))
        return 0
    result["opened"] = True
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        if a.marker.encode() not in sample.payload.to_bytes():
            with lock:
                result["read"] = int(result["read"]) + 1  # type: ignore[call-overload]

    def on_query(query: zenoh.Query) -> None:
        with lock:
            result["worker_queries"] = int(result["worker_queries"]) + 1  # type: ignore[call-overload]
        query.reply(query.key_expr, a.marker.encode())

    ents = [s.declare_subscriber("hexfault/**", on_sample),
            s.declare_subscriber("hexfault/r1/fault", on_sample),
            s.declare_queryable("hexfault/*/escalation", on_query),
            s.liveliness().declare_token(f"hexfault/alive/stage2/{a.marker}")]
    pubs = {t: s.declare_publisher(f"hexfault/r1/{t}") for t in ("fault", "telemetry",
                                                                  "features")}
    end = time.monotonic() + a.duration
    while time.monotonic() < end:
        for p in pubs.values():
            p.put(a.marker.encode())
            result["puts"] = int(result["puts"]) + 1  # type: ignore[call-overload]
        for r in s.get("hexfault/r1/status/reset", payload=a.marker.encode(), timeout=0.2):
            if r.ok is not None:
                result["reset_replies"] = int(result["reset_replies"]) + 1  # type: ignore[call-overload]
        time.sleep(0.05)
    for e in [*ents, *pubs.values()]:
        e.undeclare()
    s.close()
    print(json.dumps(result))
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
