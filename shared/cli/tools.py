"""``hexfault echo`` and ``hexfault list``: look at a running pipeline from any terminal.

``hexfault echo KEYEXPR`` prints every sample on a key expression, one line each, like
``ros2 topic echo``: the payload decoded by the schema its Zenoh encoding names
(``application/msgpack;hexfault/decision/v2``...; a msgpack map of a schema this version does
not know is printed as the plain map, text as text, anything else as its size). With
``--get`` it queries instead and prints the replies (the latest decision of each robot, the
health of each service). ``hexfault list`` prints the services alive (liveliness tokens and
their health) and the keys seen during ``--wait`` seconds with their rates and schemas.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from collections import Counter
from typing import Any

import zenoh

from hexfault.errors import ConfigError, PayloadError
from hexfault.runtime import keys, messages, zconf
from hexfault.runtime.service import install_signal_handlers


def decode_sample(encoding: str, payload: bytes) -> tuple[str, Any]:
    """``(schema or MIME type, value)`` of one sample: a hexfault map, a plain msgpack map for
    an unknown schema, text, or a byte count. Never raises."""
    schema = messages.schema_of_encoding(encoding)
    mime = encoding.partition(";")[0]
    if mime == messages.MSGPACK or schema:
        try:
            d = messages.unpack(payload)
        except PayloadError as exc:
            return schema or mime, {"undecodable": str(exc), "bytes": len(payload)}
        cls = messages.SCHEMAS.get(schema or "") or messages.LEGACY_SCHEMAS.get(schema or "")
        if cls is not None:
            try:
                return schema or "", cls.from_dict(d).to_dict()
            except PayloadError as exc:
                return schema or "", {"invalid": str(exc), "map": _jsonable(d)}
        return schema or mime, _jsonable(d)
    if mime.startswith("text/") or mime in ("application/json", "zenoh/string"):
        return mime, payload.decode("utf-8", errors="replace")
    return mime or "bytes", {"bytes": len(payload)}


def _jsonable(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.hex()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_jsonable(v) for v in value]
    return value


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, list):
        head = ", ".join(_fmt(v) for v in value[:6])
        return f"[{head}{', ...' if len(value) > 6 else ''}] ({len(value)})"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_fmt(v)}" for k, v in value.items()) + "}"
    return str(value)


def format_line(key: str, schema: str, value: Any, as_json: bool) -> str:
    """One output line of ``hexfault echo``."""
    if as_json:
        return json.dumps({"key": key, "schema": schema, "value": value}, default=str)
    if isinstance(value, dict):
        body = " ".join(f"{k}={_fmt(v)}" for k, v in value.items() if k != "schema")
    else:
        body = _fmt(value)
    return f"{key} [{schema}] {body}"


def echo(args: argparse.Namespace) -> int:
    """``hexfault echo``: print samples (or query replies) until --count or Ctrl-C."""
    try:
        zenoh.KeyExpr(args.keyexpr)
    except Exception as exc:  # zenoh.ZError: not a key expression
        raise ConfigError(f"invalid key expression {args.keyexpr!r}: {exc}") from exc
    if args.count is not None and args.count < 1:
        raise ConfigError("--count must be >= 1")
    stop = threading.Event()
    install_signal_handlers(stop)
    lock = threading.Lock()
    printed = 0

    def show(key: str, encoding: str, payload: bytes) -> None:
        nonlocal printed
        schema, value = decode_sample(encoding, payload)
        with lock:
            if stop.is_set():
                return
            print(format_line(key, schema, value, args.json), flush=True)
            printed += 1
            if args.count is not None and printed >= args.count:
                stop.set()

    with zconf.open_session(zconf.config_from_args(args)) as session:
        if args.get:
            for reply in session.get(args.keyexpr, timeout=args.timeout or 10.0):
                if reply.ok is not None:
                    s = reply.ok
                    show(str(s.key_expr), str(s.encoding), s.payload.to_bytes())
                else:
                    print(f"error reply: {reply.err.payload.to_string()}", file=sys.stderr)
                if stop.is_set():
                    break
            return 0
        sub = session.declare_subscriber(
            args.keyexpr, lambda s: show(str(s.key_expr), str(s.encoding), s.payload.to_bytes()))
        try:
            deadline = None if args.timeout is None else time.monotonic() + args.timeout
            while not stop.wait(0.1):
                if deadline is not None and time.monotonic() >= deadline:
                    break
        finally:
            sub.undeclare()
    return 0


def list_live(args: argparse.Namespace) -> int:
    """``hexfault list``: services (liveliness + health) and the keys seen in --wait s."""
    if args.wait <= 0:
        raise ConfigError("--wait must be > 0 s")
    seen: Counter[str] = Counter()
    schemas: dict[str, str] = {}
    lock = threading.Lock()

    def on_sample(s: zenoh.Sample) -> None:
        key = str(s.key_expr)
        with lock:
            seen[key] += 1
            schemas[key] = messages.schema_of_encoding(s.encoding) or str(s.encoding)

    with zconf.open_session(zconf.config_from_args(args)) as session:
        alive = sorted(str(r.ok.key_expr) for r in
                       session.liveliness().get(keys.ALL_ALIVE, timeout=2.0) if r.ok is not None)
        health: dict[tuple[str, str], messages.Health] = {}
        for r in session.get(keys.ALL_HEALTH, timeout=2.0):
            if r.ok is None:
                continue
            try:
                h = messages.Health.from_bytes(r.ok.payload)
            except PayloadError:
                continue
            health[(h.service, h.instance)] = h
        sub = session.declare_subscriber(keys.ALL, on_sample)
        time.sleep(args.wait)
        sub.undeclare()
    services = []
    for key in alive:
        parsed = keys.parse_service_key(key)
        if parsed is None:
            continue
        _, service, instance = parsed
        h = health.get((service, instance))
        services.append({"service": service, "instance": instance,
                         "state": h.state if h else "?",
                         "counters": dict(h.counters) if h else {}})
    with lock:
        topics = [{"key": k, "rate_hz": round(n / args.wait, 2), "schema": schemas[k]}
                  for k, n in sorted(seen.items())]
    if args.json:
        print(json.dumps({"services": services, "keys": topics}))
        return 0
    print(f"services ({len(services)} alive):")
    for s in services:
        c = s["counters"]
        shown = " ".join(f"{k}={c[k]}" for k in ("received", "published", "dropped_bad_input")
                         if k in c)
        print(f"  {s['service'] + '/' + s['instance']:<32} {s['state']:<9} {shown}")
    print(f"keys (seen in {args.wait:g} s):")
    for t in topics:
        print(f"  {t['key']:<40} {t['rate_hz']:>8.2f} Hz  {t['schema']}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``hexfault echo`` and ``hexfault list``."""
    e = subparsers.add_parser(
        "echo", help="print every sample on a key expression, decoded (like ros2 topic echo)",
        description=(
            "Print every sample on KEYEXPR, one line each, decoded by the schema its Zenoh "
            "encoding names (hexfault/decision/v2 ...; an unknown msgpack schema is printed "
            "as its plain map). Example: hexfault echo 'hexfault/*/fault'. With --get, query "
            "instead: the newest decision of each robot (hexfault/<robot>/fault), the health "
            "of each service (hexfault/health/**)."),
    )
    e.add_argument("keyexpr", metavar="KEYEXPR",
                   help="key expression, e.g. 'hexfault/*/fault' or 'hexfault/**' (quote it)")
    e.add_argument("--json", action="store_true",
                   help='one JSON object per line: {"key", "schema", "value"}')
    e.add_argument("--count", type=int, default=None, metavar="N",
                   help="exit after N samples (default: until Ctrl-C)")
    e.add_argument("--get", action="store_true",
                   help="query KEYEXPR once and print the replies, then exit")
    e.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="stop after S s (with --get: the query's timeout, default 10 s)")
    zconf.add_zenoh_args(e)
    e.set_defaults(func=echo)

    ls = subparsers.add_parser(
        "list", help="list the live services (liveliness, health) and keys",
        description=(
            "Print the services that are alive (their liveliness tokens "
            "hexfault/alive/<service>/<instance>, with state and counters from their health) "
            "and every key that carried data during --wait seconds, with its rate and schema."),
    )
    ls.add_argument("--wait", type=float, default=2.0, metavar="S",
                    help="listen this long for keys, s (default 2)")
    ls.add_argument("--json", action="store_true", help="one JSON document instead of text")
    zconf.add_zenoh_args(ls)
    ls.set_defaults(func=list_live)
