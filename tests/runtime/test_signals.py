"""SIGTERM stops a process whose main loop waits on its stop event, every time.

Setting a ``threading.Event`` from inside a signal handler deadlocks when the signal lands
while the main thread is in ``stop.wait()`` holding the event's lock: with the handler that
did so, 16 of 30 such processes hung (measured on the 2-core Intel Xeon VM, 2026-12-17), so
ten processes all stopping is a test that fails on that handler.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

from support import StallMeter

# The tightest loop a service can have: the main thread is almost always inside stop.wait.
CHILD = """
import sys, threading
from hexfault.runtime.service import install_signal_handlers
stop = threading.Event()
install_signal_handlers(stop, lambda signum: print("got", signum, flush=True))
print("ready", flush=True)
while not stop.is_set():
    stop.wait(0)
print("stopped", flush=True)
"""


def test_sigterm_always_stops_a_loop_on_stop_wait() -> None:
    procs = [subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(10)]
    try:
        for p in procs:
            assert p.stdout is not None
            assert p.stdout.readline().strip() == "ready", p.stderr.read() if p.stderr else ""
        time.sleep(0.2)  # every child deep in its loop
        for p in procs:
            p.send_signal(signal.SIGTERM)
        hung = []
        for p in procs:
            try:
                p.wait(10.0)
            except subprocess.TimeoutExpired:
                hung.append(p.pid)
        assert not hung, f"{len(hung)} of {len(procs)} processes ignored SIGTERM (deadlocked)"
        for p in procs:
            out = p.stdout.read() if p.stdout else ""
            assert p.returncode == 0
            assert out.split() == ["got", str(int(signal.SIGTERM)), "stopped"], out
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()


FORKED = """
import os, signal, sys, threading
from hexfault.runtime.service import install_signal_handlers
stop = threading.Event()
install_signal_handlers(stop)
pid = os.fork()
if pid == 0:  # the child inherits the handler, not the parent's relay thread
    os.kill(os.getpid(), signal.SIGTERM)
    os._exit(0 if stop.wait(5.0) else 3)
_, status = os.waitpid(pid, 0)
sys.exit(os.waitstatus_to_exitcode(status))
"""


def test_a_forked_child_still_stops_on_sigterm() -> None:
    proc = subprocess.run([sys.executable, "-c", FORKED], capture_output=True, text=True,
                          timeout=30)
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-2000:])


# argv[1]: "sliced" waits with hexfault.shutdown.wait_stop, "long" with one stop.wait(60).
WAITER = """
import sys, threading
from hexfault.runtime.service import install_signal_handlers
from hexfault.shutdown import wait_stop
stop = threading.Event()
install_signal_handlers(stop)
print("ready", flush=True)
if sys.argv[1] == "sliced":
    wait_stop(stop, 60.0)
else:
    stop.wait(60.0)
print("stopped", flush=True)
"""


def _ignored_while_stopped(mode: str, n: int = 16) -> int:
    """How many of ``n`` waiting processes, sent SIGTERM while stopped (SIGSTOP, then
    SIGCONT), were still running 2 s later."""
    procs = [subprocess.Popen([sys.executable, "-c", WAITER, mode], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(n)]
    try:
        for p in procs:
            assert p.stdout is not None
            assert p.stdout.readline().strip() == "ready", p.stderr.read() if p.stderr else ""
        time.sleep(0.3)
        for p in procs:
            p.send_signal(signal.SIGSTOP)
            p.send_signal(signal.SIGTERM)  # pending until SIGCONT, then any thread may take it
        time.sleep(0.2)
        for p in procs:
            p.send_signal(signal.SIGCONT)
        # 2 s of time this process was not frozen itself (a stopped VM is not a lost signal).
        with StallMeter() as meter:
            t0 = time.monotonic()
            while (meter.gap_s(t0, time.monotonic()) < 2.0
                   and any(p.poll() is None for p in procs)):
                time.sleep(0.05)
        return sum(p.poll() is None for p in procs)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait()


def test_sigterm_to_a_stopped_process_is_not_held_up_by_a_long_wait() -> None:
    """A SIGTERM that arrives while the process is stopped is taken by whichever thread runs
    first on SIGCONT; if that is not the main thread, a main thread in one long ``wait`` runs
    the handler only when the wait ends. ``wait_stop`` waits in 0.2-s slices."""
    assert _ignored_while_stopped("sliced") == 0
    # The control: the same processes in one long wait miss it (4-14 of 16 in six runs
    # here), so the check above can fail.
    assert _ignored_while_stopped("long") > 0
