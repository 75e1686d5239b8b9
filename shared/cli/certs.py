"""``hexfault certs``: the fleet's private CA and its certificates (mutual TLS).

``init`` makes the CA, ``issue --robot r1`` (or ``--edge/--worker/--recorder/--viewer/
--operator NAME``) a certificate whose Common Name ``<role>-<name>`` is the subject the
router's access control names, ``list`` shows what was issued and when it expires, ``revoke``
takes one out. See docs/deploy.md ("Certificates") for rotation and revocation.
"""

from __future__ import annotations

import argparse
import sys

from hexfault.runtime import pki

ROLE_FLAGS: tuple[str, ...] = pki.ROLES


def _add_pki(p: argparse.ArgumentParser) -> None:
    p.add_argument("--pki", metavar="DIR", required=True,
                   help="PKI directory (made 0700; keys 0600); keep ca.key off the robots")


def build_parser(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Flags of ``hexfault certs`` and its subcommands."""
    parser.description = (
        "Private CA for a hexfault fleet. The certificate's Common Name <role>-<name> (e.g. "
        "robot-r1) is the access-control subject of the secure profile "
        "(hexfault deploy render).")
    sub = parser.add_subparsers(dest="certs_command", metavar="ACTION", required=True)

    p = sub.add_parser("init", help="create the fleet CA (ca.crt, ca.key)",
                       description="Create the fleet's root CA in --pki.")
    _add_pki(p)
    p.add_argument("--name", default="hexfault fleet CA", help="the CA's Common Name")
    p.add_argument("--days", type=int, default=pki.DEFAULT_CA_DAYS,
                   help=f"validity, days (default {pki.DEFAULT_CA_DAYS})")
    p.add_argument("--force", action="store_true",
                   help="replace an existing CA (everything it issued stops being trusted)")

    p = sub.add_parser(
        "issue", help="issue (or re-issue: rotate) one identity's certificate",
        description="Issue a certificate and key <role>-<name>.crt/.key in --pki, signed by "
        "its CA. Re-issuing the same identity rotates it (new key; the old certificate stays "
        "valid until it expires or the CA is replaced).")
    _add_pki(p)
    who = p.add_mutually_exclusive_group(required=True)
    for role in ROLE_FLAGS:
        what = {"robot": "robot id (CN robot-ID)", "edge": "edge router name (CN edge-NAME)",
                "worker": "stage-2 worker instance (CN worker-NAME)",
                "recorder": "recorder instance (CN recorder-NAME)",
                "viewer": "read-only outside tool (CN viewer-NAME)",
                "operator": "operator who may reset faults (CN operator-NAME)"}[role]
        who.add_argument(f"--{role}", metavar="NAME", help=what)
    p.add_argument("--days", type=int, default=pki.DEFAULT_DAYS,
                   help=f"validity, days (default {pki.DEFAULT_DAYS})")
    p.add_argument("--host", action="append", default=None, metavar="NAME_OR_IP",
                   help="subject alternative name clients check when connecting to this "
                   "identity's listener (repeatable; default localhost and 127.0.0.1; give "
                   "the edge router's DNS name or address)")
    p.add_argument("--reinstate", action="store_true",
                   help="issue a revoked CN again (refused otherwise: the access control "
                   "knows only the CN, so the revoked certificate would work again too)")

    p = sub.add_parser("list", help="list certificates, expiry and status",
                       description="List every certificate in --pki with its expiry and "
                       "status (valid, expired, revoked, foreign).")
    _add_pki(p)

    p = sub.add_parser(
        "revoke", help="revoke a certificate by Common Name",
        description="Mark a certificate revoked and delete its files from --pki. Zenoh reads "
        "no revocation list: re-render the router config (hexfault deploy render --pki ..., "
        "which leaves revoked CNs out of the access control) and restart the router.")
    _add_pki(p)
    p.add_argument("cn", metavar="CN", help="Common Name, e.g. robot-r1")
    return parser


def run(args: argparse.Namespace) -> int:
    """Run one ``hexfault certs`` action; 0 on success."""
    action = args.certs_command
    if action == "init":
        path = pki.init_ca(args.pki, args.name, args.days, args.force)
        print(f"CA created: {path} (key {path.with_name(pki.CA_KEY)}, mode 0600)")
    elif action == "issue":
        role = next(r for r in ROLE_FLAGS if getattr(args, r) is not None)
        hosts = args.host if args.host else pki.DEFAULT_HOSTS
        ident = pki.issue(args.pki, role, getattr(args, role), args.days, hosts,
                          reinstate=args.reinstate)
        print(f"issued {ident.cn}: {ident.cert} (key {ident.key}, mode 0600), CA {ident.ca}")
    elif action == "list":
        print(f"{'CN':<28} {'status':<8} {'expires (UTC)':<20} serial")
        for c in pki.list_certs(args.pki):
            exp = c.not_after.strftime("%Y-%m-%d %H:%M") if c.not_after else "-"
            print(f"{c.cn:<28} {c.status:<8} {exp:<20} {c.serial}")
    elif action == "revoke":
        e = pki.revoke(args.pki, args.cn)
        print(f"revoked {e.cn} (serial {e.serial}); now re-render the router config "
              "(hexfault deploy render --pki ...) and restart the router", file=sys.stderr)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``hexfault certs``."""
    parser = subparsers.add_parser("certs", help="fleet CA and certificates (mutual TLS)")
    build_parser(parser)
    parser.set_defaults(func=run)
