"""One helper that builds every hexfault Zenoh configuration, from a file and/or flags.

Defaults (chosen for a robot behind an edge router; see ``docs/deploy.md``):

- mode ``client``; clients connect to ``tcp/127.0.0.1:7447`` unless told otherwise;
- a ``router`` or ``peer`` with no listen endpoint listens on loopback only
  (``tcp/127.0.0.1:7447`` / ``tcp/127.0.0.1:0``), never on every interface by accident;
- multicast scouting is OFF unless the config file explicitly sets
  ``scouting/multicast/enabled`` (endpoints are always explicit).

Flags override the file: ``--mode`` replaces the file's mode, ``--connect``/``--listen``
replace the file's endpoint lists.

TLS: ``--tls-ca``, ``--tls-cert`` and ``--tls-key`` (or the file's ``transport/link/tls``
block) make the session speak mutual TLS with the fleet's own CA (``hexfault certs``). A
session whose config holds TLS settings is *secure*: every endpoint must then be ``tls/``,
and a ``tcp/`` (or any other) endpoint from a flag is refused with a :class:`ConfigError`
rather than silently replacing the file's ``tls/`` endpoints with a plain link.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import zenoh

from hexfault.errors import ConfigError

log = logging.getLogger("hexfault.runtime.zconf")

DEFAULT_PORT = 7447
DEFAULT_CONNECT = f"tcp/127.0.0.1:{DEFAULT_PORT}"
DEFAULT_ROUTER_LISTEN = f"tcp/127.0.0.1:{DEFAULT_PORT}"
DEFAULT_PEER_LISTEN = "tcp/127.0.0.1:0"
MODES: tuple[str, ...] = ("client", "peer", "router")

_zenoh_log_initialised = False

#: Every hexfault router overwrites the congestion control of the publications it forwards
#: to DROP (Zenoh's ``qos/network`` overwrite, egress flow: applied per destination link,
#: after routing). Congestion control is a property of the message, not of the destination:
#: a BLOCK put that meets one consumer's full queue makes the router wait
#: (``transport/link/tx/queue/congestion_control/block/wait_before_close``, 5 s) on the
#: receive task of the publisher's link, so one subscriber that stops reading froze every
#: robot's decisions for 10 s (benchmarks/bench_isolation.py). With DROP on egress the
#: router waits at most ``drop/wait_before_drop`` (1 ms) for that one consumer, then drops
#: for it alone (and at once while its queue stays full). Publishers keep BLOCK on their own
#: hop to the router, so nothing is dropped before routing. What a stalled consumer misses is
#: counted as holes in its streams (stage 1 ``missed_features``, the recorder's
#: ``missed_telemetry``/``missed_features``: :class:`hexfault.runtime.recovery.StreamGaps`)
#: or recovered from stage 1's decision cache (:mod:`hexfault.runtime.recovery`). Queries
#: and replies keep their own congestion control (Zenoh cannot overwrite replies).
ROUTER_EGRESS_QOS: tuple[dict[str, object], ...] = (
    {"id": "hexfault-egress-drop", "messages": ["put", "delete"], "flows": ["egress"],
     "overwrite": {"congestion_control": "drop"}},
)


def add_zenoh_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add ``--connect``, ``--listen``, ``--mode``, ``--zenoh-config`` to ``parser``."""
    group = parser.add_argument_group("Zenoh")
    group.add_argument(
        "--connect", action="append", metavar="ENDPOINT", default=None,
        help=f"endpoint to connect to, e.g. tcp/10.0.0.2:7447 (repeatable; default "
        f"{DEFAULT_CONNECT} in client mode)",
    )
    group.add_argument(
        "--listen", action="append", metavar="ENDPOINT", default=None,
        help="endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable; routers default to "
        f"{DEFAULT_ROUTER_LISTEN})",
    )
    group.add_argument(
        "--mode", choices=MODES, default=None,
        help="Zenoh session mode (default: the config file's, else client)",
    )
    group.add_argument(
        "--zenoh-config", metavar="FILE", default=None,
        help="Zenoh json5 config file; the flags above override it",
    )
    group.add_argument(
        "--connect-timeout", type=float, metavar="S", default=None,
        help="keep retrying the connection for S seconds at start-up (default: fail at once)",
    )
    add_tls_args(group)
    return parser


def add_tls_args(group: argparse._ActionsContainer) -> None:
    """Add ``--tls-ca``, ``--tls-cert``, ``--tls-key`` (mutual TLS) to a parser or group."""
    group.add_argument(
        "--tls-ca", metavar="FILE", default=None,
        help="the fleet CA certificate (hexfault certs init): turns on mutual TLS; every "
        "endpoint must then be tls/HOST:PORT (a tcp/ endpoint is refused, never a silent "
        "downgrade)",
    )
    group.add_argument("--tls-cert", metavar="FILE", default=None,
                       help="this service's certificate (hexfault certs issue); its Common "
                       "Name is the subject the router's access control names")
    group.add_argument("--tls-key", metavar="FILE", default=None,
                       help="the private key of --tls-cert (mode 0600)")


def config_from_args(args: argparse.Namespace, default_mode: str = "client") -> zenoh.Config:
    """Build the Zenoh config from the flags added by :func:`add_zenoh_args`."""
    return ZenohOptions.from_args(args).to_config(default_mode)


def _insert(config: zenoh.Config, key: str, value: object) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except Exception as exc:  # zenoh.ZError: the value does not fit the key
        raise ConfigError(f"invalid Zenoh setting {key}={value!r}: {exc}") from exc


def make_config(
    mode: str | None = None,
    connect: Sequence[str] | None = None,
    listen: Sequence[str] | None = None,
    file: str | Path | None = None,
    connect_timeout_s: float | None = None,
    default_mode: str = "client",
    tls: TlsFiles | None = None,
) -> zenoh.Config:
    """Build a ``zenoh.Config``.

    Args:
        mode: ``client``, ``peer`` or ``router``; None keeps the file's mode, else ``default_mode``.
        connect: endpoints to connect to (replace the file's); None keeps the file's, else the
            default ``tcp/127.0.0.1:7447`` for clients.
        listen: endpoints to listen on (replace the file's); None keeps the file's, else
            loopback for routers and peers.
        file: a Zenoh json5 config file.
        connect_timeout_s: retry connecting for this long at open, s (None: Zenoh's default,
            which fails at once when nothing is reachable).
        tls: mutual-TLS files (override the file's ``transport/link/tls``); with TLS set
            (here or in the file) every endpoint must be ``tls/``.

    Raises:
        ConfigError: bad mode or file, or a non-``tls/`` endpoint in a TLS config.
    """
    if mode is not None and mode not in MODES:
        raise ConfigError(f"invalid Zenoh mode {mode!r}: choose from {', '.join(MODES)}")
    if file is not None:
        path = Path(file)
        if not path.is_file():
            raise ConfigError(f"Zenoh config file not found: {path}")
        try:
            config = zenoh.Config.from_file(str(path))
        except Exception as exc:
            raise ConfigError(f"invalid Zenoh config file {path}: {exc}") from exc
    else:
        config = zenoh.Config()

    file_mode = get_setting(config, "mode")
    effective = mode or file_mode or default_mode
    if effective not in MODES:
        raise ConfigError(f"invalid Zenoh mode {effective!r} in {file}")
    _insert(config, "mode", effective)

    if get_setting(config, "scouting/multicast/enabled") is None:
        # Unset in the file (or no file): never discover by multicast; endpoints are explicit.
        _insert(config, "scouting/multicast/enabled", False)

    if connect is not None:
        _insert(config, "connect/endpoints", list(connect))
    elif not _endpoints(config, "connect") and effective == "client":
        _insert(config, "connect/endpoints", [DEFAULT_CONNECT])

    if listen is not None:
        _insert(config, "listen/endpoints", list(listen))
    elif not _file_sets(config, "listen") and effective in ("router", "peer"):
        default = DEFAULT_ROUTER_LISTEN if effective == "router" else DEFAULT_PEER_LISTEN
        _insert(config, "listen/endpoints", [default])

    if effective == "router":
        apply_router_defaults(config)

    if connect_timeout_s is not None:
        if connect_timeout_s < 0:
            raise ConfigError("--connect-timeout must be >= 0")
        _insert(config, "connect/timeout_ms", int(connect_timeout_s * 1000))
    if tls is not None:
        tls.apply(config, effective)
    check_secure(config, file)
    return config


#: The largest message a hexfault router accepts from any link, bytes (Zenoh's
#: ``transport/link/rx/max_message_size``, default 1 GiB): a message bigger than one batch
#: (64 KiB) arrives in fragments, and one whose fragments add up to more than this is
#: dropped by the router before routing, so it reaches no subscriber and the router never
#: buffers more than this for it. 256 KiB is four times the largest payload any hexfault key
#: accepts (:mod:`hexfault.runtime.limits`, 64 KiB); messages up to a batch are not
#: fragmented and are checked by the receivers' own limits instead.
ROUTER_MAX_MESSAGE_BYTES = 262144


#: Batches in each link's transmit queue for data-priority messages on a hexfault router
#: (Zenoh's ``transport/link/tx/queue/size/data``, default 2; 16 is the most Zenoh accepts).
#: With egress DROP (:data:`ROUTER_EGRESS_QOS`), a message for a consumer is dropped when
#: that link's queue has no free batch for 1 ms; batches close after 1 ms
#: (``batching/time_limit``), so with 2 a router whose transmit task is descheduled for a few
#: milliseconds during a burst dropped a run of samples for a recorder that was keeping up
#: (a flaky CI test; ``benchmarks/bench_router_burst.py``, a router starved on purpose: 6 of
#: 20 trials lost samples with 2, 1 of 20 with 16). The queue is allocated lazily, so the
#: cost is at most 16 x 64 KiB per link while a consumer lags, and a consumer that stops
#: reading is still dropped for.
ROUTER_TX_DATA_BATCHES = 16


def router_defaults() -> dict[str, object]:
    """hexfault's router settings (Zenoh config key -> value): :data:`ROUTER_EGRESS_QOS`,
    :data:`ROUTER_MAX_MESSAGE_BYTES`, :data:`ROUTER_TX_DATA_BATCHES` and shared memory off.

    Shared memory (on in Zenoh by default) would let a client on the router's host put any
    payload of 3 KiB or more into shared memory and send only a reference, which the size
    limit never sees (observed: the first 1 MB put was dropped, every later one delivered),
    and it held a router's RSS 45-55 MiB above its level after one burst of garbage
    (benchmarks/bench_isolation.py --router-only). hexfault's payloads are under 3 KiB.
    """
    return {"qos/network": [dict(r) for r in ROUTER_EGRESS_QOS],
            "transport/link/rx/max_message_size": ROUTER_MAX_MESSAGE_BYTES,
            "transport/link/tx/queue/size/data": ROUTER_TX_DATA_BATCHES,
            "transport/shared_memory/enabled": False}


def apply_router_defaults(config: zenoh.Config) -> None:
    """Put :func:`router_defaults` into a router's config, each unless the file sets it
    (to anything but Zenoh's own default)."""
    zenoh_default = zenoh.Config()
    for key, value in router_defaults().items():
        if get_setting(config, key) == get_setting(zenoh_default, key):
            _insert(config, key, value)


def is_secure(config: zenoh.Config) -> bool:
    """True if the config names a root CA or turns on mutual TLS (a TLS profile)."""
    tls = get_setting(config, "transport/link/tls") or {}
    return bool(isinstance(tls, dict) and (tls.get("root_ca_certificate")
                                            or tls.get("enable_mtls")))


def check_secure(config: zenoh.Config, file: str | Path | None = None) -> None:
    """Refuse a TLS profile with a non-TLS endpoint, and a ``tls/`` endpoint with no CA.

    Zenoh would open a plain link next to (or instead of) the TLS ones without a word; a
    ``--connect tcp/...`` from an environment file replacing a file's ``tls/`` endpoints is
    the classic way a "secure" deployment runs in clear text.
    """
    eps = endpoints_of(config)
    every = [e for section in ("connect", "listen") for e in eps[section]]
    if is_secure(config):
        plain = [e for e in every if not str(e).startswith("tls/")]
        if plain:
            where = f" (file {file})" if file else ""
            raise ConfigError(
                f"refusing non-TLS endpoint(s) {', '.join(plain)} in a TLS profile{where}: "
                "use tls/HOST:PORT, or drop the TLS settings to run the insecure lab profile")
    elif any(str(e).startswith("tls/") for e in every):
        raise ConfigError(
            "tls/ endpoint without a CA: give --tls-ca/--tls-cert/--tls-key (hexfault certs) "
            "or a Zenoh file with transport/link/tls")


@dataclass(frozen=True)
class TlsFiles:
    """The mutual-TLS files of one session (``hexfault certs`` makes them).

    Attributes:
        ca: the fleet's root CA certificate (PEM).
        cert: this session's certificate (PEM); its CN is its access-control subject.
        key: the certificate's private key (PEM).
    """

    ca: str | Path
    cert: str | Path | None = None
    key: str | Path | None = None

    def apply(self, config: zenoh.Config, mode: str) -> None:
        """Write the ``transport/link/tls`` block for ``mode`` into ``config``."""
        if (self.cert is None) != (self.key is None):
            raise ConfigError("--tls-cert and --tls-key go together")
        for what, path in (("--tls-ca", self.ca), ("--tls-cert", self.cert),
                           ("--tls-key", self.key)):
            if path is not None and not Path(path).is_file():
                raise ConfigError(f"{what} {path}: file not found")
        base = "transport/link/tls"
        _insert(config, f"{base}/root_ca_certificate", str(self.ca))
        _insert(config, f"{base}/enable_mtls", True)
        if self.cert is not None:
            # A router/peer presents the certificate on its listeners and on the links it opens
            # (router mesh, peer links); a client only on the link it opens.
            _insert(config, f"{base}/connect_certificate", str(self.cert))
            _insert(config, f"{base}/connect_private_key", str(self.key))
            if mode in ("router", "peer"):
                _insert(config, f"{base}/listen_certificate", str(self.cert))
                _insert(config, f"{base}/listen_private_key", str(self.key))
        # Close a link when its peer's certificate expires, instead of keeping it forever.
        _insert(config, f"{base}/close_link_on_expiration", True)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> TlsFiles | None:
        """From ``--tls-ca/--tls-cert/--tls-key``; None when none of them is given."""
        ca = getattr(args, "tls_ca", None)
        cert = getattr(args, "tls_cert", None)
        key = getattr(args, "tls_key", None)
        if ca is None and cert is None and key is None:
            return None
        if ca is None:
            raise ConfigError("--tls-cert/--tls-key need --tls-ca (the fleet CA)")
        return cls(ca, cert, key)

    def to_argv(self) -> list[str]:
        """The same files as command-line flags."""
        argv = ["--tls-ca", str(self.ca)]
        if self.cert is not None:
            argv += ["--tls-cert", str(self.cert), "--tls-key", str(self.key)]
        return argv


def get_setting(config: zenoh.Config, key: str) -> object:
    """A config value as a Python object (``Config.get_json`` returns JSON text; unset is None)."""
    return json.loads(config.get_json(key))


def _endpoints(config: zenoh.Config, section: str) -> list[str]:
    value = get_setting(config, f"{section}/endpoints")
    if isinstance(value, dict):  # per-mode form {"router": [...], "peer": [...]}
        return list(value.get(str(get_setting(config, "mode") or "peer")) or [])
    return list(value or [])


def _file_sets(config: zenoh.Config, section: str) -> bool:
    # Zenoh's built-in listen default is a per-mode dict on every interface ("tcp/[::]:7447");
    # a file that sets listen endpoints gives a list.
    value = get_setting(config, f"{section}/endpoints")
    return isinstance(value, list)


def endpoints_of(config: zenoh.Config) -> dict[str, list[str]]:
    """``{"connect": [...], "listen": [...]}`` of a config, for logs and errors."""
    return {"connect": _endpoints(config, "connect"), "listen": _endpoints(config, "listen")}


def _init_zenoh_logging(level: str = "error") -> None:
    """Route Zenoh's own (Rust) logs to stderr at ``level`` unless RUST_LOG says otherwise."""
    global _zenoh_log_initialised
    if not _zenoh_log_initialised:
        with contextlib.suppress(Exception):  # already initialised by another caller
            zenoh.init_log_from_env_or(level)
        _zenoh_log_initialised = True


def open_raw(config: zenoh.Config) -> zenoh.Session:
    """``zenoh.open`` with a clear :class:`ConfigError` when nothing is reachable."""
    _init_zenoh_logging()
    try:
        return zenoh.open(config)
    except Exception as exc:  # zenoh.ZError ("Unable to connect to any of ...")
        eps = endpoints_of(config)
        hint = ""
        if is_secure(config):
            # Zenoh says only "Unable to connect" when the TLS handshake is refused.
            hint = ("; with TLS this is also what a refused handshake looks like: check that "
                    "the certificate is signed by the router's CA and not expired (hexfault "
                    "certs list), that the key matches it, and the endpoint's host is in the "
                    "router certificate's names")
        raise ConfigError(
            f"cannot open Zenoh session (mode {get_setting(config, 'mode')}, connect "
            f"{eps['connect']}, listen {eps['listen']}): {exc}{hint}"
        ) from exc


@contextlib.contextmanager
def open_session(
    config: zenoh.Config, undeclare: Sequence[object] | None = None
) -> Iterator[zenoh.Session]:
    """Open a session and always close it, even on error.

    Closing a session whose FIFO subscriber is not drained can hang, and a process that exits
    with an open session can abort with a pyo3 panic, so the entities in ``undeclare`` (a
    list the caller may append to while the block runs) are undeclared first, newest first.
    """
    session = open_raw(config)
    tracked = undeclare if undeclare is not None else []
    try:
        yield session
    finally:
        for obj in reversed(list(tracked)):
            with contextlib.suppress(Exception):
                obj.undeclare()  # type: ignore[attr-defined]
        try:
            session.close()
        except Exception as exc:  # closing must never mask the block's own error
            log.warning("closing Zenoh session failed: %s", exc)


def _config_example(*, robot: str | None = None, model: bool = False) -> str:
    """A ``--config`` example (JSON text) made only of settings the service accepts.

    ``robot`` and ``model`` as in :func:`add_service_args`; ``connect`` every service has.
    """
    example: dict[str, object] = {"connect": ["tcp/10.0.0.2:7447"]}
    if robot == "one":
        example["robot"] = "r1"
    elif robot == "many":
        example["robot"] = ["r1", "r2"]
    if model:
        example["model"] = "models/default"
    # argparse %-formats help strings; JSON text has no %, but keep it safe anyway.
    return json.dumps(example).replace("%", "%%")


def add_service_args(
    parser: argparse.ArgumentParser,
    *,
    robot: str | None = None,
    model: bool = False,
) -> argparse.ArgumentParser:
    """Add the common service flags: ``--config FILE`` plus the Zenoh flags, and optionally
    ``--robot`` (``robot="one"`` a single id, ``robot="many"`` repeatable) and ``--model DIR``.

    Call :func:`apply_config_file` on the parsed namespace to merge the ``--config`` file.
    """
    parser.add_argument(
        "--config", metavar="FILE", default=None,
        help="JSON file of settings named like the long flags (e.g. "
        f"{_config_example(robot=robot, model=model)}); flags given on the command line win",
    )
    if robot == "one":
        parser.add_argument("--robot", metavar="ID", default=None, help="robot id")
    elif robot == "many":
        parser.add_argument(
            "--robot", metavar="ID", action="append", default=None,
            help="robot id (repeatable; default: every robot)",
        )
    if model:
        parser.add_argument("--model", metavar="DIR", default=None, help="model bundle directory")
    add_zenoh_args(parser)
    from hexfault.runtime.realtime import add_realtime_args  # late: realtime needs nothing of Zenoh

    add_realtime_args(parser)
    return parser


def apply_config_file(
    args: argparse.Namespace, parser: argparse.ArgumentParser
) -> argparse.Namespace:
    """Fill every setting not given on the command line from ``args.config`` (a JSON object).

    Keys are flag names with ``-`` or ``_`` (``zenoh-config`` or ``zenoh_config``). Unknown
    keys raise :class:`ConfigError`, so a typo in a deployed file is not silently ignored.
    """
    path = getattr(args, "config", None)
    if not path:
        return args
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError as exc:
        raise ConfigError(f"config file not found: {path}") from exc
    except (OSError, ValueError) as exc:
        raise ConfigError(f"invalid config file {path}: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a JSON object")
    # Every long option name (and dest) -> dest; argparse has no public accessor for these.
    actions: dict[str, argparse.Action] = {}
    for action in parser._actions:
        actions[action.dest] = action
        for opt in action.option_strings:
            if opt.startswith("--"):
                actions[opt[2:].replace("-", "_")] = action
    for raw_key, value in data.items():
        action = actions.get(str(raw_key).replace("-", "_"))
        if action is not None and action.dest == "log_level":
            # Logging is set up before the file is read; accepting the key would ignore it.
            raise ConfigError(
                f"config file {path}: {raw_key!r} is not a config-file setting; "
                "pass --log-level on the command line"
            )
        if action is None or action.dest in ("help", "config"):
            raise ConfigError(f"config file {path}: unknown setting {raw_key!r}")
        if getattr(args, action.dest, None) == parser.get_default(action.dest):
            setattr(args, action.dest, _coerce(action, value, f"config file {path}: {raw_key}"))
    return args


def _coerce(action: argparse.Action, value: object, where: str) -> object:
    """Convert a JSON value the way argparse would convert the flag's text."""
    if isinstance(action, argparse._AppendAction):
        items = value if isinstance(value, list) else [value]
        return [_coerce_one(action, v, where) for v in items]
    if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false")
        return value
    if value is None:
        return None
    return _coerce_one(action, value, where)


def _coerce_one(action: argparse.Action, value: object, where: str) -> object:
    if isinstance(value, (dict, list)):
        raise ConfigError(f"{where} must be a single value")
    if action.type is not None and not isinstance(value, bool):
        try:
            value = action.type(value)  # type: ignore[misc]
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{where}: {exc}") from exc
    if action.choices is not None and value not in action.choices:
        raise ConfigError(f"{where} must be one of {', '.join(map(str, action.choices))}")
    return value


@dataclass
class ZenohOptions:
    """How a service reaches Zenoh: the Zenoh part of every service config, the router's too.

    Built from the flags of :func:`add_zenoh_args` (the router defines its own subset).

    Attributes:
        mode: ``client`` (default), ``peer`` or ``router``; None keeps the file's.
        connect: endpoints to connect to (None: the file's, else ``tcp/127.0.0.1:7447`` for
            clients).
        listen: endpoints to listen on (None: the file's, else loopback for routers and peers).
        zenoh_config: a Zenoh json5 file (the other fields override it).
        connect_timeout_s: keep retrying the connection at start-up for this long, s.
        tls: mutual-TLS files (None: the file's TLS block, if any, else plain links).
    """

    mode: str | None = None
    connect: list[str] | None = None
    listen: list[str] | None = None
    zenoh_config: str | Path | None = None
    connect_timeout_s: float | None = None
    tls: TlsFiles | None = None

    def to_config(self, default_mode: str = "client") -> zenoh.Config:
        """The ``zenoh.Config`` (see :func:`make_config`; multicast scouting off unless the
        file turns it on)."""
        return make_config(
            mode=self.mode, connect=self.connect, listen=self.listen, file=self.zenoh_config,
            connect_timeout_s=self.connect_timeout_s, default_mode=default_mode, tls=self.tls,
        )

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> ZenohOptions:
        """From the flags of :func:`add_zenoh_args`; a flag the parser lacks counts as unset."""
        return cls(
            mode=getattr(args, "mode", None) or None, connect=getattr(args, "connect", None),
            listen=getattr(args, "listen", None),
            zenoh_config=getattr(args, "zenoh_config", None),
            connect_timeout_s=getattr(args, "connect_timeout", None),
            tls=TlsFiles.from_args(args),
        )

    def to_argv(self) -> list[str]:
        """The same options as command-line flags (for starting a service process)."""
        argv: list[str] = []
        if self.mode:
            argv += ["--mode", self.mode]
        for ep in self.connect or []:
            argv += ["--connect", ep]
        for ep in self.listen or []:
            argv += ["--listen", ep]
        if self.zenoh_config:
            argv += ["--zenoh-config", str(self.zenoh_config)]
        if self.connect_timeout_s is not None:
            argv += ["--connect-timeout", str(self.connect_timeout_s)]
        if self.tls is not None:
            argv += self.tls.to_argv()
        return argv
