"""CLI: ``hexfault recorder``, ``router``, ``replay``, ``mcap info|recover``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from hexfault.recorder import main as recorder_main
from hexfault.recorder import mcapio
from hexfault.recorder import replay as replay_mod
from hexfault.router import main as router_main


def _run_recorder(args: argparse.Namespace) -> int:
    return recorder_main.main(recorder_main.config_from_args(args, args._parser))


def _run_router(args: argparse.Namespace) -> int:
    return router_main.main(router_main.config_from_args(args, args._parser))


def _run_replay(args: argparse.Namespace) -> int:
    return replay_mod.main(replay_mod.config_from_args(args))


def _run_info(args: argparse.Namespace) -> int:
    for path in args.files:
        fi = mcapio.info(path, verify=args.verify)
        print(json.dumps(fi.to_dict()) if args.json else mcapio.format_info(fi))
    return 0


def _run_recover(args: argparse.Namespace) -> int:
    report = mcapio.recover(args.file, args.output)
    print(json.dumps(report.__dict__) if args.json else f"{args.output}: {report.summary()}")
    return 0


def register(subparsers: Any) -> None:
    """Add the recorder, router, replay and mcap subcommands."""
    p = subparsers.add_parser("recorder", help="record hexfault/** into MCAP files")
    recorder_main.build_parser(p)
    p.set_defaults(func=_run_recorder, _parser=p)

    p = subparsers.add_parser("router", help="run a Zenoh router (Python, router mode)")
    router_main.build_parser(p)
    p.set_defaults(func=_run_router, _parser=p)

    p = subparsers.add_parser("replay", help="publish a recording back into Zenoh")
    replay_mod.build_parser(p)
    p.set_defaults(func=_run_replay)

    mcap = subparsers.add_parser("mcap", help="inspect or repair MCAP recordings",
                                 description="Inspect or repair hexfault MCAP recordings.")
    msub = mcap.add_subparsers(dest="mcap_command", metavar="ACTION", required=True)
    pi = msub.add_parser("info", help="channels, message counts, time range",
                         description="Print channels, message counts and time range of MCAP "
                         "files; unfinished files are read up to their last complete chunk.")
    pi.add_argument("files", nargs="+", type=Path, metavar="FILE.mcap")
    pi.add_argument("--json", action="store_true", help="one JSON object per file")
    pi.add_argument("--verify", action="store_true",
                    help="read and CRC-check every chunk instead of trusting the summary "
                    "(finds damaged chunks in a finished file; slower)")
    pi.set_defaults(func=_run_info)
    pr = msub.add_parser("recover", help="rewrite the complete chunks of a broken file",
                         description="Rewrite every complete, undamaged chunk of an MCAP file "
                         "whose writer was killed (no footer) or whose chunks are damaged into a "
                         "new, properly finished file. Damaged chunks are skipped (reading "
                         "resynchronises on the next chunk) and counted; exit 0 when the output "
                         "was written, 2 when the input is not MCAP.")
    pr.add_argument("file", type=Path, metavar="BROKEN.mcap")
    pr.add_argument("-o", "--output", type=Path, required=True, metavar="FIXED.mcap")
    pr.add_argument("--json", action="store_true", help="print the counts as JSON")
    pr.set_defaults(func=_run_recover)
