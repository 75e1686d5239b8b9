"""Watch the latched fault state of hexfault robots; optionally reset or acknowledge one. Needs
only `zenoh` and `msgpack`.

    pip install eclipse-zenoh msgpack
    python watch_status.py --connect tcp/127.0.0.1:7447               # every robot
    python watch_status.py --connect tcp/127.0.0.1:7447 --robot r1    # one robot
    python watch_status.py --connect tcp/127.0.0.1:7447 --reset r1 --by alice
    python watch_status.py --connect tcp/127.0.0.1:7447 --ack r1 --by alice

On start it asks ``hexfault/<robot>/status`` for the current state (stage 1 answers the
query, so a late joiner does not wait for the next change), then prints every change. Each
status is one msgpack map (schema ``hexfault/status/v1``, also in the Zenoh encoding) with:
robot, state (ok / suspect / fault / unknown-fault / stale), level (OK / WARN / ERROR /
STALE), joint (-1 for none), leg, segment, joint_mask, onset_t, declared_t (robot clock, s;
-1.0 for none), confidence, reason, latched, acknowledged, change (false on the 1 Hz repeat)
and the evidence: top_joints/top_p, evidence_leg, evidence_features/evidence_z/evidence_phase.
A reset is a query on ``hexfault/<robot>/status/reset?by=<name>``, an acknowledgement one on
``hexfault/<robot>/status/ack?by=<name>`` (the fault stays latched); the reply is the new
state. Both need one exact robot id: stage 1 does not answer a wildcard one. Exit code 1 when
no stage 1 answered, one refused, or the router could not be reached.
"""

import argparse
import getpass
import json
import re
import sys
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


def operate(session: zenoh.Session, action: str, robot: str, by: str, as_json: bool) -> int:
    """Reset or acknowledge (``action``) ``robot``'s fault state; print each stage 1's reply."""
    key = f"hexfault/{robot}/status/{action}"
    answered = refused = 0
    for reply in session.get(f"{key}?by={by}", timeout=5.0):
        answered += 1
        if reply.ok is not None and (d := decode(reply.ok)) is not None:
            note = "" if action == "reset" or d["latched"] else " (nothing latched to acknowledge)"
            print(json.dumps(d) if as_json else f"{action} by {by}{note} -> " + show(d),
                  flush=True)
        elif reply.err is not None:
            refused += 1
            print(f"{action} of {robot} refused: {reply.err.payload.to_string()}", flush=True)
        else:
            refused += 1
            print(f"{action} of {robot}: reply of an unknown schema", flush=True)
    if not answered:
        print(f"no stage 1 answered the {action} of {key} (is robot {robot} running? "
              "`hexfault list` shows the robots)", file=sys.stderr)
        return 1
    return 1 if refused else 0


def watch(session: zenoh.Session, robot: str, count: int, as_json: bool) -> int:
    """Print the current state of ``robot`` (a wildcard: every robot), then every change."""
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
    return 0


def main(config: zenoh.Config, robot: str, count: int, action: str | None, by: str,
         as_json: bool) -> int:
    """Watch ``robot``, or with ``action`` ("reset" / "ack") operate on it; the exit code."""
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        # Client mode, scouting off: without a router at the endpoint there is no session.
        where = ", ".join(json.loads(config.get_json("connect/endpoints")))
        why = str(exc).split(" at /")[0].rstrip("! ")  # zenoh appends its source line
        print(f"error: could not reach a router at {where} ({why}); start `hexfault up` or "
              "`hexfault router` first, or pass --connect", file=sys.stderr)
        return 1
    with session:
        if action is not None:
            return operate(session, action, robot, by, as_json)
        return watch(session, robot, count, as_json)


def default_user() -> str:
    """The login name, the default of --by."""
    try:
        return getpass.getuser()
    except Exception:  # noqa: BLE001 - no user name in some containers
        return "operator"


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="Watch, reset or acknowledge hexfault fault "
                                     "states.")
    parser.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                        help="router endpoint (repeatable; default tcp/127.0.0.1:7447)")
    parser.add_argument("--robot", default="*", help="robot id (default: every robot)")
    parser.add_argument("--count", type=int, default=0, help="exit after N states")
    op = parser.add_mutually_exclusive_group()
    op.add_argument("--reset", metavar="ROBOT", help="reset ROBOT's latched fault and exit")
    op.add_argument("--ack", metavar="ROBOT",
                    help="acknowledge ROBOT's latched fault (it stays latched) and exit")
    parser.add_argument("--by", default=default_user(),
                        help="who resets or acknowledges, written into the state's reason "
                        "(default: your user name, %(default)s)")
    parser.add_argument("--json", action="store_true", help="print each state as JSON")
    a = parser.parse_args()
    target = a.reset or a.ack
    if target is not None and not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", target):
        # Stage 1 answers no wildcard reset or ack, by design: it would look like a success.
        parser.error(f"{'--reset' if a.reset else '--ack'} needs one exact robot id, not "
                     f"{target!r}: stage 1 does not answer a wildcard one; `hexfault list` "
                     "shows the robots")
    if not re.fullmatch(r"[^;&=?#]{1,64}", a.by):
        parser.error("--by: 1 to 64 characters, none of ; & = ? #")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("connect/endpoints", json.dumps(a.connect or ["tcp/127.0.0.1:7447"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    action = "reset" if a.reset else "ack" if a.ack else None
    sys.exit(main(conf, target or a.robot, a.count, action, a.by, a.json))
