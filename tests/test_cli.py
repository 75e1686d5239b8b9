"""The command dispatcher itself."""

import subprocess
import sys


def test_help_lists_commands() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "hexfault", "--help"], capture_output=True, text=True, check=True
    )
    assert "hexfault" in out.stdout


def test_no_command_exits_2() -> None:
    proc = subprocess.run([sys.executable, "-m", "hexfault"], capture_output=True, text=True)
    assert proc.returncode == 2
