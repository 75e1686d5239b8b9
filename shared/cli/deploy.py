"""``hexfault deploy render``: the secure profile's Zenoh files from a fleet description."""

from __future__ import annotations

import argparse

from hexfault.runtime import acl, pki


def build_parser(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Flags of ``hexfault deploy``."""
    parser.description = "Deployment files of the secure profile (mutual TLS, access control)."
    sub = parser.add_subparsers(dest="deploy_command", metavar="ACTION", required=True)
    p = sub.add_parser(
        "render", help="write the router's and every client's Zenoh config",
        description="Write edge-router.json5 (mutual TLS, access_control default deny, one "
        "subject per certificate CN), <role>-<name>.json5 per client identity and, with a "
        "[robot_router] section, robot-router-<id>.json5 per robot (a router on the robot, "
        "loopback only, linked to the edge with the robot's certificate; the robot's files "
        "then connect to it) from a fleet TOML file (format: docs/deploy.md, example "
        "deploy/fleet.toml).")
    p.add_argument("--fleet", metavar="FILE", required=True, help="fleet description (TOML)")
    p.add_argument("--out", metavar="DIR", required=True, help="output directory")
    p.add_argument("--pki", metavar="DIR", default=None,
                   help="PKI directory: CNs revoked there get no access (hexfault certs revoke)")
    return parser


def run(args: argparse.Namespace) -> int:
    """Render the files; 0 on success."""
    fleet = acl.load_fleet(args.fleet)
    revoked = pki.revoked_names(args.pki) if args.pki else set()
    for path in acl.render(fleet, args.out, revoked):
        print(path)
    if revoked:
        print(f"denied (revoked): {', '.join(sorted(revoked))}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``hexfault deploy``."""
    parser = subparsers.add_parser("deploy", help="render the secure deployment files")
    build_parser(parser)
    parser.set_defaults(func=run)
