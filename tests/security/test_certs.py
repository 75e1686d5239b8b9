"""hexfault certs and deploy render: real files, real X.509 (parsed back with cryptography),
the CLI as a user runs it."""

from __future__ import annotations

import datetime as dt
import json
import stat
import subprocess

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
from support import PYTHON, REPO

from hexfault.errors import ConfigError
from hexfault.runtime import acl, pki


def _cli(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([PYTHON, "-m", "hexfault", *argv], capture_output=True, text=True,
                          timeout=60)


def test_init_issue_list_revoke_through_the_cli(tmp_path):
    d = tmp_path / "pki"
    assert _cli("certs", "init", "--pki", str(d)).returncode == 0
    r = _cli("certs", "init", "--pki", str(d))
    assert r.returncode == 2 and "already exists" in r.stderr
    r = _cli("certs", "issue", "--pki", str(d), "--robot", "r1", "--days", "30")
    assert r.returncode == 0, r.stderr
    r = _cli("certs", "issue", "--pki", str(d), "--edge", "edge", "--host", "edge.local",
             "--host", "10.0.0.2")
    assert r.returncode == 0, r.stderr
    out = _cli("certs", "list", "--pki", str(d)).stdout
    assert "robot-r1" in out and "edge-edge" in out and out.count("valid") == 2
    r = _cli("certs", "revoke", "--pki", str(d), "robot-r1")
    assert r.returncode == 0 and "re-render" in r.stderr
    out = _cli("certs", "list", "--pki", str(d)).stdout
    assert "robot-r1" in out and "revoked" in out
    assert not (d / "robot-r1.key").exists()
    assert pki.revoked_names(d) == {"robot-r1"}
    # Re-issuing the CN would let the revoked certificate back in (the ACL knows only CNs):
    # refused, unless asked for (rotation after a revoke is a decision, not a slip).
    r = _cli("certs", "issue", "--pki", str(d), "--robot", "r1")
    assert r.returncode == 2 and "was revoked" in r.stderr, r.stderr
    assert pki.revoked_names(d) == {"robot-r1"}
    assert _cli("certs", "issue", "--pki", str(d), "--robot", "r1",
                "--reinstate").returncode == 0
    assert pki.revoked_names(d) == set()


def test_certificates_name_the_acl_subject_and_keys_are_private(tmp_path):
    d = tmp_path / "pki"
    pki.init_ca(d)
    ident = pki.issue(d, "edge", "edge", days=10, hosts=["edge.local", "10.0.0.2"])
    assert stat.S_IMODE(d.stat().st_mode) == 0o700
    for key in (d / pki.CA_KEY, ident.key):
        assert stat.S_IMODE(key.stat().st_mode) == 0o600, key
    cert = x509.load_pem_x509_certificate(ident.cert.read_bytes())
    ca = x509.load_pem_x509_certificate((d / pki.CA_CERT).read_bytes())
    cert.verify_directly_issued_by(ca)
    assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "edge-edge"
    left = cert.not_valid_after_utc - dt.datetime.now(dt.timezone.utc)
    assert dt.timedelta(days=9) < left <= dt.timedelta(days=10)
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "edge.local" in san.get_values_for_type(x509.DNSName)
    assert [str(a) for a in san.get_values_for_type(x509.IPAddress)] == ["10.0.0.2"]
    eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH} <= set(eku)


def test_bad_names_and_lifetimes_are_clear_errors(tmp_path):
    d = tmp_path / "pki"
    with pytest.raises(ConfigError, match="no CA"):
        pki.issue(d, "robot", "r1")
    pki.init_ca(d, days=10)
    with pytest.raises(ConfigError, match="reserved"):
        pki.issue(d, "robot", "health")
    with pytest.raises(ConfigError, match="invalid worker name"):
        pki.issue(d, "worker", "a/b")
    with pytest.raises(ConfigError, match="outlives the CA"):
        pki.issue(d, "robot", "r1", days=30)
    with pytest.raises(ConfigError, match="unknown role"):
        pki.common_name("admin", "x")


def test_list_tells_foreign_and_expired_certificates(tmp_path):
    d, other = tmp_path / "pki", tmp_path / "other"
    pki.init_ca(d)
    pki.init_ca(other)
    pki.issue(d, "robot", "r1", lifetime=dt.timedelta(seconds=-1))  # already expired
    foreign = pki.issue(other, "robot", "r2")
    (d / "robot-r2.crt").write_bytes(foreign.cert.read_bytes())
    status = {c.cn: c.status for c in pki.list_certs(d)}
    assert status == {"robot-r1": "expired", "robot-r2": "foreign"}


def test_render_default_deny_one_subject_per_cn_and_revoked_left_out(tmp_path):
    fleet = acl.load_fleet(REPO / "deploy" / "fleet.toml")
    ac = acl.access_control(fleet, revoked={"robot-r2"})
    assert ac["enabled"] and ac["default_permission"] == "deny"
    cns = {s["id"]: s["cert_common_names"] for s in ac["subjects"]}
    assert cns["robot-r1"] == ["robot-r1"] and "robot-r2" not in cns
    rules = {r["id"]: r for r in ac["rules"]}
    puts = rules["robot-r1-put"]
    assert puts["flows"] == ["ingress"] and puts["messages"] == ["put"]
    assert all(k.startswith("hexfault/r1/") or k.endswith("/r1") for k in puts["key_exprs"])
    # Read-only roles may put nothing but their own health (no ingress put elsewhere).
    for role in ("viewer", "recorder", "operator"):
        for r in ac["rules"]:
            if r["id"].startswith(role + "-") and "ingress" in r["flows"]:
                assert "put" not in r["messages"] or all(
                    k.startswith("hexfault/health/") for k in r["key_exprs"]), r
    assert not any("ingress" in r["flows"] and "put" in r["messages"]
                   for r in ac["rules"] if r["id"].startswith("viewer-"))
    for pol in ac["policies"]:
        assert set(pol["rules"]) <= set(rules) and set(pol["subjects"]) <= set(cns)
    files = acl.render(fleet, tmp_path)
    router = json.loads((tmp_path / "edge-router.json5").read_text().split("\n", 2)[2])
    assert router["scouting"]["gossip"]["enabled"] is False
    assert len(files) == 1 + sum(len(v) for v in fleet.by_role().values()) + len(fleet.robots)
    # The shipped fleet has robot routers: the robot's services connect to it on loopback,
    # it links to the edge router with the robot's certificate.
    robot = json.loads((tmp_path / "robot-r1.json5").read_text().split("\n", 2)[2])
    rr = json.loads((tmp_path / "robot-router-r1.json5").read_text().split("\n", 2)[2])
    assert robot["connect"]["endpoints"] == rr["listen"]["endpoints"] == ["tls/127.0.0.1:7447"]
    assert rr["mode"] == "router" and rr["connect"]["endpoints"] == fleet.connect
    assert rr["transport"]["link"]["tls"]["connect_certificate"].endswith("/robot-r1.crt")
    assert rr["scouting"]["gossip"]["enabled"] is False


@pytest.mark.parametrize("text, match", [
    ("[fleet]\nrobots = ['r1', 'r1']\n", "duplicate"),
    ("[router]\nlisten = ['tcp/0.0.0.0:7447']\n", "not tls/"),
    ("[fleet]\nrobot = ['r1']\n", "unknown setting fleet.robot"),
    ("[fleet]\nrobots = 'r1'\n", "list of names"),
    ("[fleet\n", "invalid fleet file"),
    ("[robot_router]\nlisten = ['tls/0.0.0.0:7447']\n", "must be tls/ on loopback"),
    ("[robot_router]\nlisten = ['tcp/127.0.0.1:7447']\n", "must be tls/ on loopback"),
    ("[robot_router]\nconnect = ['tls/127.0.0.1:7447']\n", "unknown setting robot_router"),
    ("[robot_router]\nlisten = ['tls/127.0.0.1:7447']\n[fleet]\nrobots = ['router-a']\n",
     "clash"),
])
def test_fleet_file_mistakes_are_named(tmp_path, text, match):
    f = tmp_path / "fleet.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=match):
        acl.load_fleet(f)


def test_deploy_render_cli(tmp_path):
    r = _cli("deploy", "render", "--fleet", str(REPO / "deploy" / "fleet.toml"), "--out",
             str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "edge-router.json5").is_file() and (tmp_path / "robot-r1.json5").is_file()
    r = _cli("deploy", "render", "--fleet", str(tmp_path / "missing.toml"), "--out",
             str(tmp_path))
    assert r.returncode == 2 and "fleet file not found" in r.stderr
