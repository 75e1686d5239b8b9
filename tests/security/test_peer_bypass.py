"""Why the secure profile has no peer mode (``hexfault up --secure --low-latency`` is refused):
zenoh issue 2137, checked on this machine's Zenoh. Two peers with the fleet's certificates of
robots r1 and r2, both on the secure edge router (mutual TLS, the rendered access control):
through the router, r2 reads none of r1's feature vectors and r1 gets none of r2's forged r1
decisions; as soon as r2's peer links directly to r1's (it only needs r1's listen endpoint),
r2 reads r1's vectors and r1 accepts r2's forged decisions: the router's access control is
not on that link. If a Zenoh release closes the bypass, the second half fails and the
refusal can be revisited (docs/deploy.md, "Peers and --low-latency")."""

from __future__ import annotations

import json
import subprocess
import time

import pytest
import zenoh
from support import PYTHON, free_port, stop_process, wait_port

from hexfault.runtime import acl, keys, pki, zconf


def _peer(d, robot: str, listen: str, connect: list[str]) -> zenoh.Session:
    i = pki.identity_paths(d, "robot", robot)
    return zconf.open_raw(zconf.make_config(mode="peer", listen=[listen], connect=connect,
                                            tls=zconf.TlsFiles(i.ca, i.cert, i.key)))


@pytest.fixture(scope="module")
def secure_router(tmp_path_factory):
    d = tmp_path_factory.mktemp("pki")
    pki.init_ca(d)
    for role, name in [("edge", "edge"), ("robot", "r1"), ("robot", "r2")]:
        pki.issue(d, role, name)
    port = free_port()
    ep = f"tls/127.0.0.1:{port}"
    fleet = acl.Fleet(listen=[ep], connect=[ep], tls_dir=str(d), robots=["r1", "r2"]).validate()
    cfg = d / "edge-router.json5"
    cfg.write_text(json.dumps(acl.router_config(fleet)))
    p = subprocess.Popen([PYTHON, "-m", "hexfault.router", "--zenoh-config", str(cfg),
                          "--log-level", "ERROR"])
    try:
        wait_port(port, proc=p)
        yield d, ep
    finally:
        stop_process(p)


@pytest.mark.parametrize("direct", [False, True], ids=["through-router", "direct-peer-link"])
def test_direct_peer_links_bypass_the_routers_access_control(secure_router, direct):
    d, ep = secure_router
    a_ep, b_ep = f"tls/127.0.0.1:{free_port()}", f"tls/127.0.0.1:{free_port()}"
    a = _peer(d, "r1", a_ep, [ep])
    b = _peer(d, "r2", b_ep, [ep, a_ep] if direct else [ep])
    read: list[bytes] = []
    forged: list[bytes] = []
    subs = [b.declare_subscriber(keys.features("r1"), lambda s: read.append(1)),
            a.declare_subscriber(keys.fault("r1"), lambda s: forged.append(1))]
    try:
        time.sleep(1.5)
        for _ in range(20):
            a.put(keys.features("r1"), b"r1's vector")
            b.put(keys.fault("r1"), b"forged by r2")
            time.sleep(0.02)
        time.sleep(1.0)
    finally:
        for s in subs:
            s.undeclare()
        b.close()
        a.close()
    if direct:
        assert (len(read), len(forged)) == (20, 20), "the bypass of zenoh 2137 is gone?"
    else:
        assert (len(read), len(forged)) == (0, 0)
