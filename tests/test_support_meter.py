"""The test helper that tells a frozen test process (a stalled VM) from a silent service."""

from __future__ import annotations

import signal
import subprocess
import time

from support import PYTHON, REPO, StallMeter

_METER = """
import sys, time
sys.path.insert(0, sys.argv[1])
from support import StallMeter
with StallMeter() as m:
    print("up", flush=True)
    time.sleep(2.0)
print(m.frozen_s(0.0, time.monotonic()), flush=True)
"""


def test_stall_meter_counts_only_the_frozen_overlap() -> None:
    m = StallMeter()
    m.frozen = [(10.0, 12.0), (20.0, 20.5)]
    assert m.frozen_s(0.0, 30.0) == 2.5
    assert m.frozen_s(11.0, 20.25) == 1.25
    assert m.frozen_s(12.0, 20.0) == 0.0
    assert m.gap_s(9.0, 13.0) == 2.0  # a 4-s silence, 2 s of it frozen


def test_stall_meter_sees_its_process_frozen() -> None:
    # A real freeze: the process is stopped (SIGSTOP) for 0.8 s while its meter runs.
    p = subprocess.Popen([PYTHON, "-c", _METER, str(REPO / "tests")], stdout=subprocess.PIPE,
                         text=True)
    try:
        assert p.stdout is not None and p.stdout.readline().strip() == "up"
        time.sleep(0.3)
        p.send_signal(signal.SIGSTOP)
        time.sleep(0.8)
        p.send_signal(signal.SIGCONT)
        out, _ = p.communicate(timeout=30)
    finally:
        p.kill()
    assert float(out.strip()) >= 0.6
