"""The ``hexfault`` command: one entry point for every program of the project.

:data:`COMMANDS` names the module that owns each subcommand. That module exposes
``register(subparsers)``, which adds its subcommands and sets ``func`` (a callable taking the
parsed namespace and returning an exit code) as the parser default; keeping registration in the
owning module means this table never changes when a subcommand's flags do. Only the module of
the command being run is imported, so ``hexfault stage1`` on a robot loads neither
scikit-learn nor MuJoCo; ``hexfault --help`` imports them all. A module that cannot be imported
is an error, never a command quietly missing from the list.

:func:`main` is also what every ``python -m hexfault.<service>`` runs: it sets up logging
(``--log-level`` before or after the subcommand, any case), turns
:class:`~hexfault.errors.HexfaultError` (bad input, flags or files) into
``hexfault <command>: error: ...`` with exit code 2, an :class:`OSError` the command did not
expect (a path that cannot be written or read) into the same one-line error with exit code 1,
and Ctrl-C into exit code 130.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import os
import sys
from collections.abc import Sequence

from hexfault import __version__
from hexfault.errors import HexfaultError

COMMANDS: dict[str, str] = {
    "benchmark": "hexfault.cli.method",
    "train": "hexfault.cli.method",
    "predict": "hexfault.cli.method",
    "demo": "hexfault.cli.method",
    "bench": "hexfault.cli.bench",
    "simulate": "hexfault.simulator.cli",
    "sim": "hexfault.simulator.cli",
    "recorder": "hexfault.recorder.cli",
    "replay": "hexfault.recorder.cli",
    "mcap": "hexfault.recorder.cli",
    "router": "hexfault.router.cli",
    "featurizer": "hexfault.featurizer.cli",
    "stage1": "hexfault.stage1.cli",
    "stage2": "hexfault.stage2.cli",
    "foxglove": "hexfault.foxglove.cli",
    "up": "hexfault.cli.up",
    "eval": "hexfault.cli.logeval",
    "certs": "hexfault.cli.certs",
    "deploy": "hexfault.cli.deploy",
    "echo": "hexfault.cli.tools",
    "list": "hexfault.cli.tools",
    "explain": "hexfault.cli.explain",
}
"""Every subcommand of ``hexfault`` and the module whose ``register`` adds it."""


LOG_LEVELS: tuple[str, ...] = ("DEBUG", "INFO", "WARNING", "ERROR")
LOG_LEVEL_HELP = "logging verbosity, any case (logs go to stderr)"
EXIT_INPUT_ERROR = 2
"""Exit code of bad input: a flag, a data file, a bundle (:class:`HexfaultError`), as argparse."""
EXIT_OS_ERROR = 1
"""Exit code of an operating-system failure the command did not foresee (:class:`OSError`)."""


def _log_level(text: str) -> str:
    """``--log-level`` value, upper-cased so ``debug`` works (``choices`` then checks it)."""
    return text.strip().upper()


def _add_log_level_everywhere(parser: argparse.ArgumentParser) -> None:
    """Accept ``--log-level`` after every (sub)subcommand too, as ``python -m hexfault.X`` does.

    The copies default to ``SUPPRESS``: argparse copies a subparser's namespace over the top
    level's, so a real default here would overwrite ``hexfault --log-level X cmd``. A parser
    that already has the flag (its own definition) is left alone.
    """
    for action in parser._actions:
        if not isinstance(action, argparse._SubParsersAction):
            continue
        for sub in dict.fromkeys(action.choices.values()):  # aliases map to one parser
            if "--log-level" not in sub._option_string_actions:
                sub.add_argument(
                    "--log-level", default=argparse.SUPPRESS, choices=LOG_LEVELS,
                    type=_log_level,
                    help=f"{LOG_LEVEL_HELP}; also accepted before the subcommand",
                )
            _add_log_level_everywhere(sub)


def _command_of(argv: Sequence[str]) -> str | None:
    """The subcommand named in ``argv`` (the first word that is not an option), if known."""
    skip = False
    for word in argv:
        if skip:
            skip = False
        elif word == "--log-level":
            skip = True  # its value is not the command
        elif not word.startswith("-"):
            return word if word in COMMANDS else None
    return None


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``hexfault`` parser with every subcommand, or only ``command``'s module's."""
    parser = argparse.ArgumentParser(
        prog="hexfault",
        description="Real-time joint fault detection and diagnosis for 18-joint hexapod robots.",
    )
    parser.add_argument("--version", action="version", version=f"hexfault {__version__}")
    parser.add_argument(
        "--log-level", default="INFO", choices=LOG_LEVELS, type=_log_level,
        help=LOG_LEVEL_HELP,
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = [COMMANDS[command]] if command in COMMANDS else list(dict.fromkeys(COMMANDS.values()))
    for name in wanted:
        importlib.import_module(name).register(sub)
    _add_log_level_everywhere(parser)
    return parser


def setup_logging(level: str) -> None:
    """One log format for every hexfault process: time, level, process name, message."""
    logging.basicConfig(
        level=getattr(logging, level),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``hexfault`` with ``argv`` (default ``sys.argv[1:]``); returns the exit code.

    A reader that closes the pipe early (``hexfault mcap info f.mcap | head``) ends the command
    quietly with exit code 0: no ``BrokenPipeError`` traceback.
    """
    try:
        return _main(argv)
    except BrokenPipeError:
        # Point stdout at /dev/null so the interpreter's final flush does not raise again.
        with contextlib.suppress(OSError, ValueError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        return 0


def describe_os_error(exc: OSError) -> str:
    """``exc`` as one line naming what failed and the path(s): ``Is a directory: out/x.csv``.

    ``str(exc)`` would read ``[Errno 21] Is a directory: 'out/x.csv'``; the errno number means
    nothing to a user, the path quoted as a Python literal hardly more.
    """
    what = exc.strerror or str(exc) or type(exc).__name__
    if exc.filename is None:
        return what
    paths = _path_text(exc.filename)
    if exc.filename2 is not None:
        paths += f" -> {_path_text(exc.filename2)}"
    return f"{what}: {paths}"


def _path_text(name: object) -> str:
    """An ``OSError`` filename (str, bytes, path, or an fd number) as text."""
    if isinstance(name, (str, bytes, os.PathLike)):
        return os.fsdecode(name)
    return str(name)


def _main(argv: Sequence[str] | None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(_command_of(argv))
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    try:
        return int(func(args) or 0)
    except HexfaultError as exc:
        print(f"hexfault {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_INPUT_ERROR
    except BrokenPipeError:
        raise  # an OSError too, but a reader that left early: main() ends quietly with 0
    except OSError as exc:
        # The traceback is for developers: --log-level DEBUG shows it, users get one line.
        logging.getLogger("hexfault.cli").debug("%s failed", args.command, exc_info=True)
        print(f"hexfault {args.command}: error: {describe_os_error(exc)}", file=sys.stderr)
        return EXIT_OS_ERROR
    except KeyboardInterrupt:
        return 130
    finally:
        sys.stdout.flush()  # a closed pipe shows here, inside main's BrokenPipeError handler


if __name__ == "__main__":
    sys.exit(main())
