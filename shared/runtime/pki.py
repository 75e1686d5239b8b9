"""A private certificate authority for a hexfault fleet (``hexfault certs``), with
``cryptography`` only (no ``openssl`` shell-outs).

Layout of a PKI directory (every key file mode 0600, the directory 0700)::

    DIR/ca.crt                  the fleet's root CA (give it to every machine)
    DIR/ca.key                  the CA's private key (keep it off the robots)
    DIR/<role>-<name>.crt       one certificate per identity, e.g. robot-r1.crt
    DIR/<role>-<name>.key       its private key
    DIR/index.json              what was issued and revoked (``hexfault certs list``)

The certificate's Common Name is ``<role>-<name>`` and is exactly the subject the router's
access-control rules name (``cert_common_names`` in Zenoh's ``access_control``), so an
identity is its certificate: robot ``r1``'s key cannot speak for ``r2``. Every certificate
carries both the server and client EKU and subject alternative names (``localhost`` and
``127.0.0.1`` plus ``hosts``), so the same file serves a router's listener, a client's mutual
TLS and a peer's listener.

Keys are ECDSA P-256 (rustls, which Zenoh uses, accepts them), stored as unencrypted PKCS#8
PEM: a service starts unattended, so the file mode is the protection.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import re
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path

from hexfault.errors import ConfigError
from hexfault.runtime import keys

#: Roles an identity can have; the access-control rules are written per role.
ROLES: tuple[str, ...] = ("robot", "edge", "worker", "recorder", "viewer", "operator")
CA_CERT = "ca.crt"
CA_KEY = "ca.key"
INDEX = "index.json"
DEFAULT_CA_DAYS = 3650
DEFAULT_DAYS = 365
DEFAULT_HOSTS: tuple[str, ...] = ("localhost", "127.0.0.1")
_NAME_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")


def common_name(role: str, name: str) -> str:
    """The Common Name (= access-control subject) of ``name`` in ``role``, e.g. ``robot-r1``."""
    if role not in ROLES:
        raise ConfigError(f"unknown role {role!r}: choose from {', '.join(ROLES)}")
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name):
        raise ConfigError(f"invalid {role} name {name!r}: must match [A-Za-z0-9_-]{{1,64}}")
    if role == "robot":
        keys.validate_robot_id(name)
    return f"{role}-{name}"


@dataclass(frozen=True)
class Identity:
    """Paths of one issued identity.

    Attributes:
        role: one of :data:`ROLES`.
        name: the robot id or instance name.
        cn: the certificate's Common Name (``<role>-<name>``).
        cert: its certificate (PEM).
        key: its private key (PEM, mode 0600).
        ca: the fleet's CA certificate.
    """

    role: str
    name: str
    cn: str
    cert: Path
    key: Path
    ca: Path


@dataclass
class IndexEntry:
    """One line of ``index.json``: an issued certificate.

    Attributes:
        cn: Common Name.
        role: role.
        name: robot id / instance name.
        serial: certificate serial number (hex).
        not_after: expiry, ISO 8601 UTC.
        revoked: ISO 8601 UTC time of ``hexfault certs revoke``, or None.
    """

    cn: str
    role: str
    name: str
    serial: str
    not_after: str
    revoked: str | None = None


def _crypto():  # noqa: ANN202 - the cryptography modules, imported late (only certs needs them)
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError as exc:  # pragma: no cover - a dependency of the package
        raise ConfigError("hexfault certs needs the 'cryptography' package") from exc
    return x509, hashes, serialization, ec, ExtendedKeyUsageOID, NameOID


def _write_private(path: Path, data: bytes) -> None:
    # Create with 0600 from the start: a chmod after writing leaves a window.
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.write(fd, data)
    finally:
        os.close(fd)
    os.chmod(path, 0o600)  # O_CREAT's mode is masked by umask and ignored for existing files


def _now() -> dt.datetime:
    return dt.datetime.now(dt.timezone.utc)


def ca_exists(pki: str | Path) -> bool:
    """True if ``pki`` holds a CA certificate and key."""
    d = Path(pki)
    return (d / CA_CERT).is_file() and (d / CA_KEY).is_file()


def init_ca(pki: str | Path, name: str = "hexfault fleet CA", days: int = DEFAULT_CA_DAYS,
            force: bool = False) -> Path:
    """Create a private root CA in ``pki``; returns the CA certificate's path.

    Args:
        pki: the PKI directory (created 0700 if missing).
        name: the CA's Common Name.
        days: validity, days.
        force: replace an existing CA (every certificate it issued stops being trusted once
            the new ``ca.crt`` is installed).
    """
    x509, hashes, serialization, ec, _, NameOID = _crypto()
    d = Path(pki)
    if ca_exists(d) and not force:
        raise ConfigError(f"a CA already exists in {d} (use --force to replace it)")
    if days <= 0:
        raise ConfigError("--days must be > 0")
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name),
                         x509.NameAttribute(NameOID.ORGANIZATION_NAME, "hexfault")])
    now = _now()
    cert = (
        x509.CertificateBuilder().subject_name(subject).issuer_name(subject)
        .public_key(key.public_key()).serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.KeyUsage(
            digital_signature=True, key_cert_sign=True, crl_sign=True, content_commitment=False,
            key_encipherment=False, data_encipherment=False, key_agreement=False,
            encipher_only=False, decipher_only=False), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                       critical=False)
        .sign(key, hashes.SHA256())
    )
    _write_private(d / CA_KEY, key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption()))
    (d / CA_CERT).write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    _save_index(d, [])
    return d / CA_CERT


def _load_ca(d: Path):  # noqa: ANN202
    x509, _, serialization, _, _, _ = _crypto()
    if not ca_exists(d):
        raise ConfigError(f"no CA in {d}: run 'hexfault certs init --pki {d}' first")
    cert = x509.load_pem_x509_certificate((d / CA_CERT).read_bytes())
    key = serialization.load_pem_private_key((d / CA_KEY).read_bytes(), password=None)
    return cert, key


def _load_index(d: Path) -> list[IndexEntry]:
    path = d / INDEX
    if not path.is_file():
        return []
    try:
        return [IndexEntry(**e) for e in json.loads(path.read_text())]
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"invalid PKI index {path}: {exc}") from exc


def _save_index(d: Path, entries: list[IndexEntry]) -> None:
    (d / INDEX).write_text(json.dumps([asdict(e) for e in entries], indent=1) + "\n")


def identity_paths(pki: str | Path, role: str, name: str) -> Identity:
    """The paths an identity has (or would have) in ``pki``."""
    d = Path(pki)
    cn = common_name(role, name)
    return Identity(role, name, cn, d / f"{cn}.crt", d / f"{cn}.key", d / CA_CERT)


def issue(pki: str | Path, role: str, name: str, days: int = DEFAULT_DAYS,
          hosts: Iterable[str] = DEFAULT_HOSTS, lifetime: dt.timedelta | None = None,
          reinstate: bool = False) -> Identity:
    """Issue (or re-issue: rotation) the certificate of ``name`` in ``role``.

    Args:
        pki: PKI directory with a CA (:func:`init_ca`).
        role: one of :data:`ROLES`.
        name: robot id or instance name; the CN is ``<role>-<name>``.
        days: validity, days (must end before the CA's).
        hosts: DNS names and IP addresses put in the subject alternative names (what a
            client connecting to this identity's listener checks).
        lifetime: validity as a duration, overriding ``days`` (tests of expiry use seconds).
        reinstate: issue a CN that was revoked. The access control knows only CNs, so this
            lets every revoked certificate of that CN back in at the next render: refused
            (:class:`ConfigError`) unless asked for.
    """
    x509, hashes, serialization, ec, EKU, NameOID = _crypto()
    d = Path(pki)
    ident = identity_paths(d, role, name)
    if not reinstate and ident.cn in revoked_names(d):
        raise ConfigError(
            f"{ident.cn} was revoked: a new certificate with that CN would let the revoked one "
            "back in too (the router's access control knows only the Common Name, and Zenoh "
            "reads no revocation list). Give the identity a new name, or replace the CA "
            "(certs init --force, then re-issue every certificate); --reinstate if the "
            "revoked key is known to be destroyed")
    if days <= 0:
        raise ConfigError("--days must be > 0")
    ca_cert, ca_key = _load_ca(d)
    now = _now()
    not_after = now + (lifetime if lifetime is not None else dt.timedelta(days=days))
    if not_after > ca_cert.not_valid_after_utc:
        raise ConfigError(f"--days {days} outlives the CA (expires {ca_cert.not_valid_after_utc})")
    sans: list[object] = []
    for h in hosts:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            sans.append(x509.DNSName(h))
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, ident.cn),
                                 x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, role),
                                 x509.NameAttribute(NameOID.ORGANIZATION_NAME, "hexfault")]))
        .issuer_name(ca_cert.subject).public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(not_after)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.KeyUsage(
            digital_signature=True, key_encipherment=False, content_commitment=False,
            data_encipherment=False, key_agreement=False, key_cert_sign=False, crl_sign=False,
            encipher_only=False, decipher_only=False), critical=True)
        .add_extension(x509.ExtendedKeyUsage([EKU.SERVER_AUTH, EKU.CLIENT_AUTH]), critical=False)
        .add_extension(x509.SubjectAlternativeName(sans), critical=False)  # type: ignore[arg-type]
        .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                       critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    _write_private(ident.key, key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption()))
    ident.cert.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    entries = [e for e in _load_index(d) if e.cn != ident.cn or e.revoked]
    entries.append(IndexEntry(ident.cn, role, name, format(cert.serial_number, "x"),
                              not_after.isoformat(timespec="seconds")))
    _save_index(d, entries)
    return ident


def ensure(pki: str | Path, role: str, name: str, days: int = DEFAULT_DAYS) -> Identity:
    """The identity's paths, issuing its certificate first if it is missing or expired."""
    ident = identity_paths(pki, role, name)
    if ident.cert.is_file() and ident.key.is_file():
        x509 = _crypto()[0]
        cert = x509.load_pem_x509_certificate(ident.cert.read_bytes())
        if cert.not_valid_after_utc > _now() + dt.timedelta(days=1):
            return ident
    return issue(pki, role, name, days)


@dataclass(frozen=True)
class CertInfo:
    """What ``hexfault certs list`` prints per certificate.

    Attributes:
        cn: Common Name.
        serial: serial (hex).
        not_after: expiry (UTC).
        status: ``valid``, ``expired``, ``revoked`` or ``foreign`` (not signed by this CA).
        path: the certificate file (None for a revoked one whose file was removed).
    """

    cn: str
    serial: str
    not_after: dt.datetime | None
    status: str
    path: Path | None


def list_certs(pki: str | Path) -> list[CertInfo]:
    """Every certificate in ``pki`` (and every revoked one in its index), sorted by CN."""
    x509, _, _, ec, _, NameOID = _crypto()
    d = Path(pki)
    ca_cert, _ = _load_ca(d)
    revoked = {e.serial: e for e in _load_index(d) if e.revoked}
    out: list[CertInfo] = []
    for path in sorted(d.glob("*.crt")):
        if path.name == CA_CERT:
            continue
        try:
            cert = x509.load_pem_x509_certificate(path.read_bytes())
        except ValueError:
            continue
        cns = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
        cn = str(cns[0].value) if cns else "?"
        serial = format(cert.serial_number, "x")
        try:
            cert.verify_directly_issued_by(ca_cert)
            status = "valid"
        except Exception:  # wrong issuer or bad signature
            status = "foreign"
        if status == "valid" and cert.not_valid_after_utc < _now():
            status = "expired"
        if serial in revoked:
            status = "revoked"
        out.append(CertInfo(cn, serial, cert.not_valid_after_utc, status, path))
    present = {c.serial for c in out}
    for e in revoked.values():
        if e.serial not in present:
            out.append(CertInfo(e.cn, e.serial, dt.datetime.fromisoformat(e.not_after),
                                "revoked", None))
    return sorted(out, key=lambda c: c.cn)


def revoked_names(pki: str | Path) -> set[str]:
    """CNs revoked in ``pki`` and not re-issued since (``deploy render`` denies them)."""
    entries = _load_index(Path(pki))
    live = {e.cn for e in entries if not e.revoked}
    return {e.cn for e in entries if e.revoked and e.cn not in live}


def revoke(pki: str | Path, cn: str) -> IndexEntry:
    """Mark the certificate with Common Name ``cn`` revoked and delete its key and certificate
    from ``pki``.

    Zenoh 1.x reads no revocation list, so the router keeps accepting the certificate until it
    expires unless its CN is taken out of the access-control rules: re-render the router's
    config (``hexfault deploy render``, which denies revoked CNs) and restart the router.
    """
    d = Path(pki)
    entries = _load_index(d)
    for e in entries:
        if e.cn == cn and not e.revoked:
            e.revoked = _now().isoformat(timespec="seconds")
            _save_index(d, entries)
            for suffix in (".crt", ".key"):
                (d / f"{cn}{suffix}").unlink(missing_ok=True)
            return e
    raise ConfigError(f"no live certificate with CN {cn!r} in {d}")
