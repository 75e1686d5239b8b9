"""Print hexfault fault decisions: a minimal subscriber needing only `zenoh` and `msgpack`.

    pip install eclipse-zenoh msgpack
    python subscribe_faults.py --connect tcp/127.0.0.1:7447            # every robot
    python subscribe_faults.py --connect tcp/10.0.0.2:7447 --robot r1  # one robot

Each decision on ``hexfault/<robot>/fault`` is one msgpack map (schema
``hexfault/decision/v2``, also named in the Zenoh encoding
``application/msgpack;hexfault/decision/v2``) with at least: robot, t (source time, s), seq,
label (-1 healthy, 0..17 the faulty joint), joint, leg, segment, fault, confidence,
stage (1 or 2), theta, model, degraded. Copy this file into your own tool.
"""

import argparse
import json
import threading

import msgpack
import zenoh

# The decision's leg is an index 0..5; these are the names the status and the live view use.
LEGS = ("L1", "L2", "L3", "R1", "R2", "R3")


def main(connect: list[str], robot: str, count: int, as_json: bool) -> None:
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("client"))
    config.insert_json5("connect/endpoints", json.dumps(connect))
    config.insert_json5("scouting/multicast/enabled", "false")
    done = threading.Event()
    seen = 0
    lock = threading.Lock()

    def on_decision(sample: zenoh.Sample) -> None:
        nonlocal seen
        encoding = str(sample.encoding)
        if not encoding.endswith(";hexfault/decision/v2"):
            return  # another version or not a decision: skip, do not guess
        try:
            d = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
        except Exception as exc:  # noqa: BLE001 - a bad payload must not stop the subscriber
            print(f"bad payload on {sample.key_expr}: {exc}", flush=True)
            return
        if as_json:
            print(json.dumps(d), flush=True)
        elif d["fault"]:
            print(f"{d['robot']} t={d['t']:.2f}s FAULT J{d['joint']} {LEGS[d['leg']]}-"
                  f"{d['segment']} conf {d['confidence']:.2f} stage {d['stage']}"
                  f"{' DEGRADED' if d['degraded'] else ''}", flush=True)
        else:
            print(f"{d['robot']} t={d['t']:.2f}s healthy conf {d['confidence']:.2f}", flush=True)
        with lock:
            seen += 1
            if count and seen >= count:
                done.set()

    with zenoh.open(config) as session:
        sub = session.declare_subscriber(f"hexfault/{robot}/fault", on_decision)
        try:
            while not done.wait(0.2):
                pass
        except KeyboardInterrupt:
            pass
        finally:
            sub.undeclare()


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="Print hexfault fault decisions.")
    parser.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                        help="router endpoint (repeatable; default tcp/127.0.0.1:7447)")
    parser.add_argument("--robot", default="*", help="robot id (default: every robot)")
    parser.add_argument("--count", type=int, default=0, help="exit after N decisions")
    parser.add_argument("--json", action="store_true", help="print each decision as JSON")
    a = parser.parse_args()
    main(a.connect or ["tcp/127.0.0.1:7447"], a.robot, a.count, a.json)
