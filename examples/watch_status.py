"""Watch the latched fault state of hexfault robots; optionally reset one. Needs only `zenoh`
and `msgpack`.

    pip install eclipse-zenoh msgpack
    python watch_status.py --connect tcp/127.0.0.1:7447               # every robot
    python watch_status.py --connect tcp/127.0.0.1:7447 --robot r1    # one robot
    python watch_status.py --connect tcp/127.0.0.1:7447 --reset r1 --by alice

On start it asks ``hexfault/<robot>/status`` for the current state (stage 1 answers the
query, so a late joiner does not wait for the next change), then prints every change. Each
status is one msgpack map (schema ``hexfault/status/v1``, also in the Zenoh encoding) with:
robot, state (ok / suspect / fault / unknown-fault / stale), level (OK / WARN / ERROR /
STALE), joint (-1 for none), leg, segment, joint_mask, onset_t, declared_t (robot clock, s;
-1.0 for none), confidence, reason, change (false on the 1 Hz repeat) and the evidence:
top_joints/top_p, evidence_leg, evidence_features/evidence_z/evidence_phase.
A reset is a query on ``hexfault/<robot>/status/reset?by=<name>``; the reply is the new state.
"""

import argparse
import json
import threading

import msgpack
import zenoh

SCHEMA = "hexfault/status/v1"


def show(d: dict) -> str:
    text = f"{d['robot']} t={d['t']:.1f}s {d['level']:<5} {d['state']}"
    if d["state"] in ("fault", "suspect") and d["joint"] >= 0:
        text += f" joint {d['joint']} ({d['leg']} {d['segment']})"
    text += f" conf {d['confidence']:.3f} - {d['reason']}"
    if d["state"] == "fault" and d["evidence_features"]:
        feats = ", ".join(f"{n} z={z:+.1f}" + (f" @phase {p:.2f}" if p >= 0 else "")
                          for n, z, p in zip(d["evidence_features"], d["evidence_z"],
                                             d["evidence_phase"], strict=False))
        top = ", ".join(f"J{j} {p:.2f}" for j, p in zip(d["top_joints"], d["top_p"],
                                                                strict=False))
        text += f"\n    evidence: leg {d['evidence_leg']}; top joints {top}; features {feats}"
    return text


def decode(sample: zenoh.Sample) -> dict | None:
    if not str(sample.encoding).endswith(";" + SCHEMA):
        return None  # another version or not a status: skip, do not guess
    try:
        return msgpack.unpackb(sample.payload.to_bytes(), raw=False)
    except Exception:  # noqa: BLE001 - a bad payload must not stop the watcher
        return None


def main(connect: list[str], robot: str, count: int, reset: str | None, by: str,
         as_json: bool) -> None:
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("client"))
    config.insert_json5("connect/endpoints", json.dumps(connect))
    config.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(config) as session:
        if reset:
            for reply in session.get(f"hexfault/{reset}/status/reset?by={by}", timeout=5.0):
                if reply.ok is not None and (d := decode(reply.ok)) is not None:
                    print(json.dumps(d) if as_json else "reset -> " + show(d), flush=True)
                elif reply.err is not None:
                    print(f"reset refused: {reply.err.payload.to_string()}", flush=True)
            return
        done = threading.Event()
        seen = 0
        lock = threading.Lock()

        def emit(d: dict) -> None:
            nonlocal seen
            print(json.dumps(d) if as_json else show(d), flush=True)
            with lock:
                seen += 1
                if count and seen >= count:
                    done.set()

        def on_status(sample: zenoh.Sample) -> None:
            d = decode(sample)
            if d is not None and d["change"]:
                emit(d)

        sub = session.declare_subscriber(f"hexfault/{robot}/status", on_status)
        try:
            for reply in session.get(f"hexfault/{robot}/status", timeout=2.0):
                if reply.ok is not None and (d := decode(reply.ok)) is not None:
                    emit(d)  # the current state, at once
            while not done.wait(0.2):
                pass
        except KeyboardInterrupt:
            pass
        finally:
            sub.undeclare()


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="Watch (or reset) hexfault fault states.")
    parser.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                        help="router endpoint (repeatable; default tcp/127.0.0.1:7447)")
    parser.add_argument("--robot", default="*", help="robot id (default: every robot)")
    parser.add_argument("--count", type=int, default=0, help="exit after N states")
    parser.add_argument("--reset", metavar="ROBOT", help="reset ROBOT's latched fault and exit")
    parser.add_argument("--by", default="operator", help="who resets (logged in the state)")
    parser.add_argument("--json", action="store_true", help="print each state as JSON")
    a = parser.parse_args()
    main(a.connect or ["tcp/127.0.0.1:7447"], a.robot, a.count, a.reset, a.by, a.json)
