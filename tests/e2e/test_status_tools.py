"""The operator tools around the fault state when nothing is there to answer, against real
processes: the example watcher with no router at all, and ``hexfault eval``'s ``--max-gap``
check. (Acknowledge, a reset nobody answers and a wildcard robot: ``tests/e2e/test_status.py``;
``hexfault replay --topic status``: ``tests/e2e/test_pipeline.py``; two runs in one folder and
a split recording: ``tests/cli/test_eval.py``.)
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

from support import PYTHON, REPO, free_port

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
WATCH = str(REPO / "examples" / "watch_status.py")


def test_no_router_one_line_error():
    ex = subprocess.run([PYTHON, WATCH, "--connect", f"tcp/127.0.0.1:{free_port()}", "--reset",
                         "r1"], env=ENV, capture_output=True, text=True, timeout=30)
    assert ex.returncode == 1, ex
    assert "Traceback" not in ex.stderr and len(ex.stderr.strip().splitlines()) == 1, ex.stderr
    assert "could not reach a router at tcp/127.0.0.1:" in ex.stderr
    assert "hexfault up" in ex.stderr and "hexfault router" in ex.stderr


def test_eval_refuses_non_positive_max_gap(tmp_path: Path):
    ex = subprocess.run([PYTHON, "-m", "hexfault", "eval", "--max-gap", "-1", str(tmp_path)],
                        env=ENV, capture_output=True, text=True, timeout=60)
    assert ex.returncode == 2, ex
    assert "--max-gap" in ex.stderr and "> 0 s" in ex.stderr, ex.stderr
