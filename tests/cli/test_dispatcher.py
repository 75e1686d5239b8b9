"""The command dispatcher itself: help, exit codes, --log-level anywhere, --config examples."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hexfault.cli import build_parser
from hexfault.errors import ConfigError
from hexfault.method.dataset import write_csv
from hexfault.method.synthetic import generate
from hexfault.runtime import zconf


def test_help_lists_commands() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "hexfault", "--help"], capture_output=True, text=True, check=True
    )
    assert "hexfault" in out.stdout


def test_no_command_exits_2() -> None:
    proc = subprocess.run([sys.executable, "-m", "hexfault"], capture_output=True, text=True)
    assert proc.returncode == 2


def _subparsers(parser: argparse.ArgumentParser, prefix: str = "") -> dict[str, Any]:
    """Every (sub)subcommand parser, by its command path ("mcap info")."""
    found: dict[str, Any] = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                path = f"{prefix}{name}"
                found[path] = sub
                found.update(_subparsers(sub, path + " "))
    return found


def test_log_level_is_accepted_after_every_subcommand() -> None:
    parser = build_parser()
    subs = _subparsers(parser)
    assert {"router", "stage1", "stage2", "train", "mcap info", "bench inference"} <= set(subs)
    missing = [p for p, sub in subs.items() if "--log-level" not in sub._option_string_actions]
    assert not missing, f"no --log-level after: {missing}"
    assert parser.parse_args(["router", "--log-level", "WARNING"]).log_level == "WARNING"
    # Before the subcommand still works and is not overwritten by the subparser's copy.
    assert parser.parse_args(["--log-level", "ERROR", "stage2"]).log_level == "ERROR"
    assert parser.parse_args(["stage2"]).log_level == "INFO"
    args = parser.parse_args(["--log-level", "ERROR", "mcap", "info", "x.mcap",
                              "--log-level", "DEBUG"])
    assert args.log_level == "DEBUG" and args.files == [Path("x.mcap")]


def test_log_level_after_the_subcommand_takes_effect(tmp_path: Path) -> None:
    """A real process: the level given after `benchmark` decides whether its warning shows."""
    ds = generate(runs_per_class=1, duration_s=1.0, seed=2)
    ds.extra["battery_v"] = np.full(len(ds), 12.0)  # a column no feature set uses
    data = write_csv(tmp_path / "d.csv", ds)

    def run(level: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "hexfault", "benchmark", "--data", str(data), "--models",
             "DT", "--out", str(tmp_path / "r"), "--quiet", "--log-level", level],
            capture_output=True, text=True, timeout=120,
        )

    loud, quiet = run("WARNING"), run("ERROR")
    assert loud.returncode == 0, loud.stderr
    assert quiet.returncode == 0, quiet.stderr
    assert "battery_v" in loud.stderr and "WARNING" in loud.stderr, loud.stderr
    assert "battery_v" not in quiet.stderr, quiet.stderr


def test_config_help_example_is_accepted_by_each_service(tmp_path: Path) -> None:
    """The JSON shown in each service's --config help must load with that service's flags."""
    parser = build_parser()
    subs = _subparsers(parser)
    for name in ("stage1", "stage2", "featurizer"):
        sub = subs[name]
        text = next(a.help for a in sub._actions if a.dest == "config")
        example = text.split("e.g. ", 1)[1].rsplit("); flags", 1)[0]
        cfg = tmp_path / f"{name}.json"
        cfg.write_text(example)
        args = sub.parse_args(["--config", str(cfg)])
        zconf.apply_config_file(args, sub)  # raises ConfigError on an unknown setting
        data = json.loads(example)
        for key, value in data.items():
            assert getattr(args, key) == value, (name, key)
        assert ("robot" in data) == (name != "stage2"), (name, data)
    # A log level in the file would be silently ignored (logging starts first): refused.
    cfg = tmp_path / "lvl.json"
    cfg.write_text('{"log_level": "DEBUG"}')
    sub = subs["stage2"]
    with pytest.raises(ConfigError, match="--log-level on the command line"):
        zconf.apply_config_file(sub.parse_args(["--config", str(cfg)]), sub)


def _top_level(parser: argparse.ArgumentParser) -> set[str]:
    return {p for p in _subparsers(parser) if " " not in p}


def test_the_command_table_names_the_module_of_every_command() -> None:
    """``COMMANDS`` is the truth: the full parser has exactly its commands, and building the
    parser for one command (what ``hexfault <command>`` does) registers that command."""
    from hexfault import cli

    assert _top_level(build_parser()) == set(cli.COMMANDS)
    for command, module in cli.COMMANDS.items():
        assert command in _top_level(build_parser(command)), (command, module)


def test_a_missing_command_module_is_an_error_not_a_hidden_command(monkeypatch) -> None:
    from hexfault import cli

    monkeypatch.setitem(cli.COMMANDS, "ghost", "hexfault.cli._no_such_module")
    with pytest.raises(ModuleNotFoundError, match="hexfault.cli._no_such_module"):
        build_parser()
    with pytest.raises(ModuleNotFoundError):
        cli.main(["ghost"])


@pytest.mark.parametrize("service", ["featurizer", "stage1", "stage2", "router", "up", "sim"])
def test_a_robot_side_service_loads_neither_scikit_learn_nor_mujoco(service: str) -> None:
    """``python -m hexfault.<service>`` goes through ``hexfault.cli.main`` but imports only the
    module of its own command; the launcher and the simulator's command line load MuJoCo only
    when a robot is really simulated."""
    code = (
        "import sys\n"
        "from hexfault.cli import build_parser\n"
        f"build_parser({service!r}).parse_args([{service!r}, '--help'])\n"
    )
    probe = (
        "import runpy, sys, atexit\n"
        "atexit.register(lambda: print(sorted(m for m in ('sklearn', 'mujoco', 'matplotlib') "
        "if m in sys.modules), file=sys.stderr))\n"
        f"exec({code!r})\n"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr  # argparse exits 0 after --help
    assert f"usage: hexfault {service}" in out.stdout
    loaded = out.stderr.strip().splitlines()[-1]
    # scipy is not in the list: numba imports it when it is installed (stage 1 runs without it,
    # tests/inference/test_bundle.py).
    assert not {"sklearn", "mujoco", "matplotlib"} & set(eval(loaded)), loaded


@pytest.mark.parametrize("service", ["featurizer", "stage1", "stage2", "recorder", "router"])
def test_python_dash_m_service_is_the_hexfault_subcommand(service: str) -> None:
    out = subprocess.run([sys.executable, "-m", f"hexfault.{service}", "--help"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith(f"usage: hexfault {service}"), out.stdout[:200]
    assert "--log-level" in out.stdout


def test_a_closed_pipe_ends_quietly() -> None:
    """``hexfault ... | head``: the reader is gone before we write; no traceback, exit 0."""
    proc = subprocess.Popen([sys.executable, "-m", "hexfault", "--help"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader exits at once, like `head -0`
    err = proc.stderr.read().decode()
    assert proc.wait(60) == 0, err
    assert "Traceback" not in err and "BrokenPipe" not in err, err
