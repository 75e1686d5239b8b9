"""The secure deployment profile: Zenoh configs with mutual TLS and a default-deny
``access_control`` section, generated from a fleet description (``hexfault deploy render``).

A fleet description is a TOML file::

    [router]
    name = "edge"                              # router identity: CN edge-edge
    listen = ["tls/0.0.0.0:7447"]              # where the router listens
    connect = ["tls/edge-router.local:7447"]   # what every client connects to
    tls_dir = "/etc/hexfault/tls"              # where the certificates are on each machine
    peers = []                                 # CNs of other routers of a mesh (edge-<name>)

    [robot_router]                             # optional: a router on every robot
    listen = ["tls/127.0.0.1:7447"]            # loopback only: the robot's own services

    [fleet]
    robots = ["r1", "r2"]
    workers = ["w1", "w2"]
    recorders = ["recorder"]
    viewers = ["foxglove"]
    operators = ["ops"]

Every subject is a certificate Common Name (``<role>-<name>``, :func:`hexfault.runtime.pki.
common_name`); what each may do (everything else is denied, on every link):

=========  ===============================================================================
robot rN   put ``hexfault/rN/{telemetry,features,fault,status,truth}`` and its own services'
           health and liveliness (``hexfault/{health,alive}/{featurizer,stage1,router}/rN``,
           ``router``: its robot router); read
           its own telemetry and features; query only ``hexfault/rN/escalation`` (and get
           the replies); serve the ``hexfault/rN/status/reset`` queryable; watch the stage-2
           workers' liveliness tokens
worker wN  declare the ``hexfault/*/escalation`` queryable, receive those queries, reply; its
           own health and liveliness token (``hexfault/{health,alive}/stage2/wN``)
recorder   read everything under ``hexfault/**`` (subscribe, liveliness); its own health
           and liveliness token
viewer     read ``hexfault/*/fault`` and ``hexfault/*/status``: nothing else, no put
operator   read fault, status, health and liveliness; query ``hexfault/*/status/reset``
router     (mesh peers named in ``router.peers``) everything: each router filters its own
           clients
=========  ===============================================================================

With a ``[robot_router]`` section every robot also gets ``robot-router-<id>.json5``: a router
on the robot that listens on loopback only, links to the edge router with the robot's own
certificate (no access control of its own: see :func:`robot_router_config`). The robot's
services (``robot-<id>.json5``) connect to it, so
featurizer and stage 1 keep talking while the robot is cut off from the edge; the edge
router applies the robot's rules to the link, so a robot router can do no more than the
robot's services could.

Zenoh 1.10.2's access control filters per link and message type (``put``, ``delete``,
``declare_subscriber``, ``query``, ``declare_queryable``, ``reply``, ``liveliness_token``,
``declare_liveliness_subscriber``, ``liveliness_query``) and direction (``ingress``: from the
subject into the router; ``egress``: from the router to the subject). A declaration is
allowed only if its whole key expression lies inside an allowed one: a viewer allowed
``hexfault/*/fault`` that subscribes to ``hexfault/**`` receives nothing (tested in
``tests/security``).
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

from hexfault.errors import ConfigError
from hexfault.runtime import keys
from hexfault.runtime.pki import CA_CERT, common_name
from hexfault.runtime.recovery import ADV
from hexfault.runtime.zconf import router_defaults

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

#: Topics a robot may put, as the issue and docs/deploy.md state them.
ROBOT_PUT_TOPICS: tuple[str, ...] = (keys.TELEMETRY, keys.FEATURES, keys.FAULT, "status",
                                     keys.TRUTH)
#: Services that run on a robot with the robot id as instance name (``router``: the robot
#: router of a fleet with ``[robot_router]``, whose health and token cross the edge link).
ROBOT_SERVICES: tuple[str, ...] = ("featurizer", "stage1", "router")
#: Hosts a robot router may listen on: loopback only (its clients are the robot's own).
LOOPBACK_HOSTS: tuple[str, ...] = ("127.0.0.1", "localhost", "[::1]")
STATUS_RESET = "status/reset"
STATUS_ACK = "status/ack"
ALL_MESSAGES: tuple[str, ...] = (
    "put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
    "liveliness_token", "declare_liveliness_subscriber", "liveliness_query",
)


@dataclass
class Fleet:
    """A fleet description (see the module docstring for the TOML form).

    Attributes:
        router_name: the router's instance name (certificate CN ``edge-<name>``).
        listen: the router's listen endpoints (``tls/`` only).
        connect: the endpoints clients connect to (``tls/`` only).
        tls_dir: where the certificates are on every machine (paths in the rendered files).
        peers: CNs of other routers allowed to link (mesh).
        robots, workers, recorders, viewers, operators: names per role.
        robot_router_listen: where each robot's own router listens (loopback ``tls/``
            endpoints); empty: no robot routers, the robots' services are clients of the edge
            router (a robot cut off from the edge then stops deciding).
    """

    router_name: str = "edge"
    listen: list[str] = field(default_factory=lambda: ["tls/0.0.0.0:7447"])
    connect: list[str] = field(default_factory=lambda: ["tls/edge-router.local:7447"])
    tls_dir: str = "/etc/hexfault/tls"
    peers: list[str] = field(default_factory=list)
    robots: list[str] = field(default_factory=list)
    workers: list[str] = field(default_factory=list)
    recorders: list[str] = field(default_factory=list)
    viewers: list[str] = field(default_factory=list)
    operators: list[str] = field(default_factory=list)
    robot_router_listen: list[str] = field(default_factory=list)

    def validate(self) -> Fleet:
        """Check names and endpoints; returns self."""
        for r in self.robots:
            keys.validate_robot_id(r)
        for role, names in self.by_role().items():
            if len(set(names)) != len(names):
                raise ConfigError(f"fleet: duplicate {role} name in {names}")
            for n in names:
                common_name(role, n)
        common_name("edge", self.router_name)
        for ep in [*self.listen, *self.connect]:
            if not ep.startswith("tls/"):
                raise ConfigError(f"fleet: endpoint {ep!r} is not tls/: the secure profile "
                                  "has no plain links (deploy/zenoh/insecure-lab/ has)")
        for ep in self.robot_router_listen:
            host = ep[len("tls/"):].rsplit(":", 1)[0] if ep.startswith("tls/") else ""
            if host not in LOOPBACK_HOSTS:
                raise ConfigError(
                    f"fleet: robot_router.listen {ep!r} must be tls/ on loopback "
                    f"({', '.join(LOOPBACK_HOSTS)}): the robot router serves the robot's own "
                    "services; the robot reaches the edge through router.connect")
        clash = [r for r in self.robots if r.startswith("router-")]
        if self.robot_router_listen and clash:
            # robot-router-<id>.json5 would be robot "router-<id>"'s client file.
            raise ConfigError(f"fleet: robot id(s) {clash} clash with the robot routers' "
                              "files robot-router-<id>.json5: rename them")
        return self

    @property
    def robot_connect(self) -> list[str]:
        """What a robot's services connect to: its own router, else the edge router."""
        return list(self.robot_router_listen) or list(self.connect)

    def by_role(self) -> dict[str, list[str]]:
        """``{role: [names]}`` of every client identity."""
        return {"robot": self.robots, "worker": self.workers, "recorder": self.recorders,
                "viewer": self.viewers, "operator": self.operators}


def load_fleet(path: str | Path) -> Fleet:
    """Read a fleet TOML file; a clear :class:`ConfigError` for every mistake in it."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError as exc:
        raise ConfigError(f"fleet file not found: {p}") from exc
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"invalid fleet file {p}: {exc}") from exc
    unknown = set(data) - {"router", "fleet", "robot_router"}
    if unknown:
        raise ConfigError(f"fleet file {p}: unknown section(s) {sorted(unknown)}")
    router = data.get("router", {})
    fleet = data.get("fleet", {})
    kwargs: dict[str, object] = {}
    for key, value in router.items():
        name = {"name": "router_name"}.get(key, key)
        if name not in ("router_name", "listen", "connect", "tls_dir", "peers"):
            raise ConfigError(f"fleet file {p}: unknown setting router.{key}")
        kwargs[name] = value
    for key, value in fleet.items():
        if key not in ("robots", "workers", "recorders", "viewers", "operators"):
            raise ConfigError(f"fleet file {p}: unknown setting fleet.{key}")
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"fleet file {p}: fleet.{key} must be a list of names")
        kwargs[key] = value
    for key, value in data.get("robot_router", {}).items():
        if key != "listen":
            raise ConfigError(f"fleet file {p}: unknown setting robot_router.{key}")
        kwargs["robot_router_listen"] = value
    for key in ("listen", "connect", "peers", "robot_router_listen"):
        v = kwargs.get(key)
        if v is not None and (not isinstance(v, list) or not all(isinstance(e, str) for e in v)):
            where = "robot_router.listen" if key == "robot_router_listen" else f"router.{key}"
            raise ConfigError(f"fleet file {p}: {where} must be a list of strings")
    try:
        return Fleet(**kwargs).validate()  # type: ignore[arg-type]
    except ConfigError as exc:
        raise ConfigError(f"fleet file {p}: {exc}") from exc


def _rule(rid: str, flows: list[str], messages: list[str], key_exprs: list[str]) -> dict:
    return {"id": rid, "permission": "allow", "flows": flows, "messages": messages,
            "key_exprs": key_exprs}


def _publish(rid: str, key_exprs: list[str]) -> list[dict]:
    """Put on ``key_exprs``. The egress ``declare_subscriber`` is what lets the router tell the
    publisher that someone subscribes: Zenoh's clients drop publications nobody is known to
    want, so without it only the first sample of each publisher gets through (observed). It
    is checked against the *subscriber's* key expression (the recorder's ``hexfault/**``), so
    it is allowed on all of ``hexfault/**``: a publisher learns which key expressions are
    subscribed to, never any data."""
    return [_rule(rid, ["ingress"], ["put"], key_exprs),
            _rule(f"{rid}-interest", ["egress"], ["declare_subscriber"], [keys.ALL])]


def _subscribe(rid: str, key_exprs: list[str]) -> list[dict]:
    """Subscribe to ``key_exprs``: the declaration goes in, the samples come out. Never one
    rule with both flows and both messages: that would also allow *putting* on the keys (a
    read-only viewer could forge decisions; caught by tests/security/test_up_secure.py)."""
    return [_rule(rid, ["ingress"], ["declare_subscriber"], key_exprs),
            _rule(f"{rid}-samples", ["egress"], ["put"], key_exprs)]


def _watch_liveliness(rid: str, key_exprs: list[str]) -> list[dict]:
    """Watch liveliness tokens under ``key_exprs`` (declaring none)."""
    return [_rule(rid, ["ingress"], ["declare_liveliness_subscriber", "liveliness_query"],
                  key_exprs),
            _rule(f"{rid}-tokens", ["egress"], ["liveliness_token", "liveliness_query"],
                  key_exprs)]


def _serve(rid: str, key_exprs: list[str]) -> list[dict]:
    """Serve a queryable on ``key_exprs``: latest-value answers (a decision, a fault state, a
    health), reset/ack requests; the queries come out to the subject, its replies go in."""
    return [_rule(rid, ["ingress"], ["declare_queryable", "reply"], key_exprs),
            _rule(f"{rid}-queries", ["egress"], ["query"], key_exprs)]


def _query(rid: str, key_exprs: list[str]) -> list[dict]:
    """Query ``key_exprs`` and receive the replies (and learn that a queryable exists)."""
    return [_rule(rid, ["ingress"], ["query"], key_exprs),
            _rule(f"{rid}-replies", ["egress"], ["reply", "declare_queryable"], key_exprs)]


def _own_service_keys(services: tuple[str, ...] | list[str], instance: str) -> tuple[list[str],
                                                                                     list[str]]:
    health = [keys.health(s, instance) for s in services]
    alive = [keys.alive(s, instance) for s in services]
    return health, alive


def robot_rules(robot: str) -> list[dict]:
    """The rules of robot ``robot`` (ids prefixed ``robot-<id>-``)."""
    p = f"robot-{robot}"
    base = f"{keys.PREFIX}/{robot}"
    health, alive = _own_service_keys(ROBOT_SERVICES, robot)
    return [
        *_publish(f"{p}-put", [f"{base}/{t}" for t in ROBOT_PUT_TOPICS] + health),
        _rule(f"{p}-token", ["ingress"], ["liveliness_token"], alive),
        # Its own telemetry (a featurizer fed over Zenoh) and features (stage 1).
        *_subscribe(f"{p}-read", [f"{base}/{keys.TELEMETRY}", f"{base}/{keys.FEATURES}"]),
        # Escalations: the query goes in, only replies to it come out.
        *_query(f"{p}-query", [f"{base}/{keys.ESCALATION}", f"{base}/{STATUS_RESET}"]),
        # A robot router routes a query only to queryables it has heard of: the workers
        # declare hexfault/*/escalation, which is not inside hexfault/rN/escalation, so the
        # declaration itself must be let out (observed: no reply at all without it). It
        # tells the robot that a worker exists (as its token does), never any data.
        _rule(f"{p}-workers-queryable", ["egress"], ["declare_queryable"],
              [keys.ALL_ESCALATION]),
        # The robot side serves its fault state, reset and acknowledge queries (issue #10),
        # its latest decision and its services' health (answered on query).
        *_serve(f"{p}-serve", [f"{base}/{keys.FAULT}", f"{base}/status", f"{base}/{STATUS_RESET}",
                               f"{base}/{STATUS_ACK}"] + health),
        # Stage 1 escalates only while a stage-2 worker's token exists.
        *_watch_liveliness(f"{p}-workers", [keys.ALIVE_STAGE2]),
        *_adv_publisher(p, [f"{base}/{keys.FAULT}", f"{base}/status"]),
    ]


def _adv_publisher(p: str, published: list[str]) -> list[dict]:
    """What a ``zenoh.ext`` advanced publisher of ``published`` needs (decisions with a
    cache, :mod:`hexfault.runtime.recovery`): its token, heartbeats and cache queryable on
    ``<key>/@adv/**``, and to hear of advanced subscribers."""
    adv = [f"{k}/{ADV}/**" for k in published]
    subs = [f"{keys.PREFIX}/*/{k.rsplit('/', 1)[1]}/{ADV}/sub/**" for k in published]
    return [
        _rule(f"{p}-adv-pub", ["ingress"], ["put", "liveliness_token", "declare_queryable",
                                            "reply"], adv),
        # The cache answers a recovery query with the cached samples, on their own keys.
        _rule(f"{p}-adv-cache", ["ingress"], ["reply"], list(published)),
        _rule(f"{p}-adv-queries", ["egress"], ["query", "declare_subscriber"],
              adv + [f"{keys.PREFIX}/*/{k.rsplit('/', 1)[1]}/{ADV}/**" for k in published]),
        *_watch_liveliness(f"{p}-adv-subs", subs),
    ]


def _adv_subscriber(p: str, topics: list[str]) -> list[dict]:
    """What a recovering subscriber of ``hexfault/*/<topic>`` needs: heartbeats, queries to
    the publishers' caches and their replies, publisher tokens, its own token."""
    adv = [f"{keys.PREFIX}/*/{t}/{ADV}/**" for t in topics]
    return [
        *_subscribe(f"{p}-adv-heartbeats", adv),
        _rule(f"{p}-adv-recover", ["ingress"], ["query", "liveliness_token"], adv),
        _rule(f"{p}-adv-replies", ["egress"], ["reply", "declare_queryable"],
              adv + [f"{keys.PREFIX}/*/{t}" for t in topics]),
        *_watch_liveliness(f"{p}-adv-pubs", adv),
    ]


def worker_rules(worker: str) -> list[dict]:
    """The rules of stage-2 worker ``worker``."""
    p = f"worker-{worker}"
    return [
        _rule(f"{p}-serve", ["ingress"], ["declare_queryable", "reply"], [keys.ALL_ESCALATION]),
        _rule(f"{p}-queries", ["egress"], ["query"], [keys.ALL_ESCALATION]),
        *_publish(f"{p}-health", [keys.health("stage2", worker)]),
        _rule(f"{p}-token", ["ingress"], ["liveliness_token"], [keys.alive("stage2", worker)]),
        *_serve(f"{p}-health-queries", [keys.health("stage2", worker)]),
    ]


def recorder_rules(name: str) -> list[dict]:
    """The rules of recorder ``name``: read everything, publish only its own health."""
    p = f"recorder-{name}"
    return [
        *_subscribe(f"{p}-read", [keys.ALL]),
        *_watch_liveliness(f"{p}-alive-read", [keys.ALL_ALIVE]),
        *_adv_subscriber(p, [keys.FAULT, "status"]),
        *_publish(f"{p}-health", [keys.health("recorder", name)]),
        _rule(f"{p}-token", ["ingress"], ["liveliness_token"], [keys.alive("recorder", name)]),
        *_serve(f"{p}-health-queries", [keys.health("recorder", name)]),
    ]


def viewer_rules(name: str) -> list[dict]:
    """The rules of viewer ``name``: read decisions and fault states, nothing else."""
    read = [keys.ALL_FAULT, f"{keys.PREFIX}/*/status"]
    # Subscribe, and ask for the latest decision / fault state (a query is a read here).
    return [*_subscribe(f"viewer-{name}-read", read), *_query(f"viewer-{name}-latest", read)]


def operator_rules(name: str) -> list[dict]:
    """The rules of operator ``name``: read, and reset/acknowledge faults."""
    p = f"operator-{name}"
    return [
        *_subscribe(f"{p}-read", [keys.ALL_FAULT, f"{keys.PREFIX}/*/status", keys.ALL_HEALTH]),
        *_watch_liveliness(f"{p}-alive-read", [keys.ALL_ALIVE]),
        *_query(f"{p}-reset", [f"{keys.PREFIX}/*/{STATUS_RESET}", f"{keys.PREFIX}/*/{STATUS_ACK}",
                               keys.ALL_FAULT, f"{keys.PREFIX}/*/status", keys.ALL_HEALTH]),
    ]


_RULES = {"robot": robot_rules, "worker": worker_rules, "recorder": recorder_rules,
          "viewer": viewer_rules, "operator": operator_rules}


def access_control(fleet: Fleet, revoked: set[str] | frozenset[str] = frozenset()) -> dict:
    """The router's ``access_control`` section for ``fleet``: default deny, one subject per
    certificate CN, the rules of its role. CNs in ``revoked`` get no subject (denied)."""
    rules: list[dict] = []
    subjects: list[dict] = []
    policies: list[dict] = []
    for role, names in fleet.by_role().items():
        for name in names:
            cn = common_name(role, name)
            if cn in revoked:
                continue
            rs = _RULES[role](name)
            rules += rs
            subjects.append({"id": cn, "cert_common_names": [cn]})
            policies.append({"rules": [r["id"] for r in rs], "subjects": [cn]})
    peers = [cn for cn in fleet.peers if cn not in revoked]
    if peers:
        rules.append(_rule("router-mesh", ["ingress", "egress"], list(ALL_MESSAGES),
                           [keys.ALL]))
        subjects.append({"id": "router-peers", "cert_common_names": peers})
        policies.append({"rules": ["router-mesh"], "subjects": ["router-peers"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def _tls_block(tls_dir: str, cn: str, listen: bool) -> dict:
    block: dict[str, object] = {
        # Our CA only. (Zenoh adds it to the public WebPKI roots rather than replacing them,
        # zenoh issues 2711/2764; access control by our CNs is what shuts out certificates
        # from public CAs, which never carry a CN like "robot-r1".)
        "root_ca_certificate": f"{tls_dir}/{CA_CERT}",
        "enable_mtls": True,
        "connect_certificate": f"{tls_dir}/{cn}.crt",
        "connect_private_key": f"{tls_dir}/{cn}.key",
        "close_link_on_expiration": True,
    }
    if listen:
        block["listen_certificate"] = f"{tls_dir}/{cn}.crt"
        block["listen_private_key"] = f"{tls_dir}/{cn}.key"
    return block


def _with_router_defaults(config: dict) -> dict:
    """``config`` with :func:`hexfault.runtime.zconf.router_defaults` written in (egress DROP,
    the message size limit, shared memory off), so a router started from the file alone (a
    plain ``zenohd -c``) gets them too, not only ``hexfault router``."""
    for path, value in router_defaults().items():
        *parents, leaf = path.split("/")
        node = config
        for name in parents:
            node = node.setdefault(name, {})
        node[leaf] = value
    return config


def router_config(fleet: Fleet, revoked: set[str] | frozenset[str] = frozenset()) -> dict:
    """The edge router's Zenoh config (a dict; JSON is valid json5)."""
    cn = common_name("edge", fleet.router_name)
    return _with_router_defaults({
        "mode": "router",
        "listen": {"endpoints": list(fleet.listen)},
        "connect": {"endpoints": []},
        # Peers linking directly would bypass the router's access control (zenoh issue
        # 2137): no multicast, and no gossip telling clients about each other.
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "timestamping": {"enabled": {"router": True, "peer": False, "client": False}},
        "transport": {"link": {"tx": {"lease": 3000, "keep_alive": 4},
                               "tls": _tls_block(fleet.tls_dir, cn, listen=True)}},
        "access_control": access_control(fleet, revoked),
    })


def robot_router_config(fleet: Fleet, robot: str) -> dict:
    """The Zenoh config of robot ``robot``'s own router (``hexfault router`` on the robot):
    listens on loopback (``robot_router.listen``) for the robot's services, links to the edge
    router (``router.connect``) with the robot's certificate, so the edge router applies the
    robot's rules to everything that crosses. Featurizer and stage 1 keep reaching each
    other while the robot is cut off from the edge; the router keeps retrying the edge.

    It has no ``access_control`` of its own: with one (default deny; the robot's rules for
    its CN, everything for the edge router's CN), zenoh 1.10.2 let decisions through until
    the edge router restarted and then nothing more (29 of 100 recorded, even with every
    message allowed to the robot's CN; the same with ``default_permission: allow`` or no
    access control: 100 of 100). What guards it instead: it listens on loopback only, takes
    only certificates of the fleet CA (mutual TLS), the robot holds only its own
    certificate, and every sample that leaves the robot passes the edge router's rules for
    that certificate."""
    if not fleet.robot_router_listen:
        raise ConfigError("fleet has no [robot_router] section: no robot routers to render")
    cn = common_name("robot", robot)
    return _with_router_defaults({
        "mode": "router",
        "listen": {"endpoints": list(fleet.robot_router_listen)},
        # Retry the edge for ever, at start and after a partition: the robot runs without it.
        "connect": {"endpoints": list(fleet.connect), "timeout_ms": -1,
                    "exit_on_failure": False},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "timestamping": {"enabled": {"router": True, "peer": False, "client": False}},
        "transport": {"link": {"tx": {"lease": 3000, "keep_alive": 4},
                               "tls": _tls_block(fleet.tls_dir, cn, listen=True)}},
    })


def client_config(fleet: Fleet, role: str, name: str) -> dict:
    """The Zenoh config of one client identity (robot services, worker, recorder, ...).
    A robot's services connect to the robot's own router when the fleet has robot routers."""
    cn = common_name(role, name)
    return {
        "mode": "client",
        "connect": {"endpoints": fleet.robot_connect if role == "robot" else list(fleet.connect),
                    "timeout_ms": 30000, "exit_on_failure": True},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": 3000, "keep_alive": 4},
                               "tls": _tls_block(fleet.tls_dir, cn, listen=False)}},
    }


def render(fleet: Fleet, out: str | Path,
           revoked: set[str] | frozenset[str] = frozenset()) -> list[Path]:
    """Write ``edge-router.json5``, one ``<cn>.json5`` per client identity and, with robot
    routers, one ``robot-router-<id>.json5`` per robot into ``out``; returns the paths
    written."""
    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
    header = ("// Generated by `hexfault deploy render` from the fleet description; edit the "
              "fleet file and re-render\n// instead of this file. Secure profile: mutual TLS "
              "with the fleet CA, access control default deny.\n")
    written = []
    path = d / "edge-router.json5"
    path.write_text(header + json.dumps(router_config(fleet, revoked), indent=2) + "\n")
    written.append(path)
    for role, names in fleet.by_role().items():
        for name in names:
            cn = common_name(role, name)
            path = d / f"{cn}.json5"
            path.write_text(header + json.dumps(client_config(fleet, role, name), indent=2)
                            + "\n")
            written.append(path)
    if fleet.robot_router_listen:
        for robot in fleet.robots:
            path = d / f"robot-router-{robot}.json5"
            path.write_text(header + json.dumps(robot_router_config(fleet, robot), indent=2) + "\n")
            written.append(path)
    return written
