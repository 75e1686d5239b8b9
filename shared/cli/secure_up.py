"""The secure profile of ``hexfault up --secure``: a fleet CA and one certificate per part
(created in ``--pki DIR`` if missing), the router's access control rendered for the local
fleet, and the TLS flags of every child.

Identities: ``edge-up`` (router), ``robot-r<k>`` (featurizer, stage 1 and the truth relay of
robot ``k``), ``worker-w1`` (stage 2), ``recorder-recorder``, ``operator-up`` (the live view
and start-up checks of ``hexfault up`` itself) and ``viewer-viewer`` (for outside tools:
``hexfault up`` prints its paths).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import zenoh

from hexfault.errors import ConfigError
from hexfault.runtime import acl, pki, zconf

ROUTER_NAME = "up"
WORKER = "w1"
RECORDER = "recorder"
OPERATOR = "up"
VIEWER = "viewer"


def default_pki_dir() -> Path:
    """``$HEXFAULT_CACHE/pki`` or ``~/.cache/hexfault/pki``: reused by every secure run."""
    env = os.environ.get("HEXFAULT_CACHE")
    root = Path(env) if env else Path.home() / ".cache" / "hexfault"
    return root / "pki"


@dataclass
class SecureProfile:
    """Certificates and router config of one ``hexfault up --secure`` run.

    Attributes:
        pki_dir: the PKI directory (CA and certificates; created if missing).
        listen: the router's ``tls/`` endpoint.
        connect: the endpoint the children connect to.
        robots: robot ids.
        router_file: the rendered router config (written by :meth:`prepare`).
    """

    pki_dir: Path
    listen: str
    connect: str
    robots: list[str]
    router_file: Path | None = None

    def prepare(self, out_dir: Path) -> None:
        """Create what is missing in the PKI and write the router config into ``out_dir``."""
        self.pki_dir = self.pki_dir.resolve()  # children may run elsewhere
        if not pki.ca_exists(self.pki_dir):
            pki.init_ca(self.pki_dir, name="hexfault up local CA")
        for role, name in self.identities():
            pki.ensure(self.pki_dir, role, name)
        fleet = acl.Fleet(router_name=ROUTER_NAME, listen=[self.listen], connect=[self.connect],
                          tls_dir=str(self.pki_dir.resolve()), robots=list(self.robots),
                          workers=[WORKER], recorders=[RECORDER], viewers=[VIEWER],
                          operators=[OPERATOR]).validate()
        out_dir.mkdir(parents=True, exist_ok=True)
        self.router_file = out_dir / "edge-router.json5"
        config = acl.router_config(fleet, pki.revoked_names(self.pki_dir))
        self.router_file.write_text(json.dumps(config, indent=2) + "\n")

    def mavlink_key(self, robot: str) -> Path:
        """The MAVLink 2 signing key file of ``robot`` (created, 0600, if missing)."""
        from hexfault.runtime.mavlink import write_signing_key

        path = self.pki_dir / f"mavlink-{robot}.key"
        if not path.is_file():
            write_signing_key(path)
        return path

    def identities(self) -> list[tuple[str, str]]:
        """Every (role, name) this run uses."""
        return ([("edge", ROUTER_NAME), ("worker", WORKER), ("recorder", RECORDER),
                 ("operator", OPERATOR), ("viewer", VIEWER)]
                + [("robot", r) for r in self.robots])

    def tls(self, role: str, name: str) -> zconf.TlsFiles:
        """The TLS files of one identity."""
        ident = pki.identity_paths(self.pki_dir, role, name)
        return zconf.TlsFiles(ident.ca, ident.cert, ident.key)

    def argv(self, role: str, name: str) -> list[str]:
        """``--tls-ca/--tls-cert/--tls-key`` flags of one identity."""
        return self.tls(role, name).to_argv()

    def router_argv(self) -> list[str]:
        """Flags of the router: its rendered config file."""
        if self.router_file is None:
            raise ConfigError("SecureProfile.prepare() was not called")
        return ["--zenoh-config", str(self.router_file)]

    def session_config(self, role: str, name: str) -> zenoh.Config:
        """A client config of ``hexfault up``'s own sessions."""
        return zconf.make_config(connect=[self.connect], connect_timeout_s=10,
                                 tls=self.tls(role, name))
