"""Shutdown is an event: waiting on it so that a signal is never held up.

Programs set a :class:`threading.Event` on SIGINT/SIGTERM
(:func:`hexfault.runtime.service.install_signal_handlers`) and drain when it is set. This
module has no dependency beyond the standard library, so the simulator's pacing loop and the
MCAP replay use it as the services do.
"""

from __future__ import annotations

import threading
import time

#: Longest single wait of :func:`wait_stop`, s.
STOP_SLICE_S = 0.2


def wait_stop(stop: threading.Event, seconds: float) -> bool:
    """``stop.wait(seconds)`` in slices of at most :data:`STOP_SLICE_S`; True if ``stop`` is set.

    Why: Python runs a signal handler only in the main thread, between bytecodes. A SIGTERM
    the kernel hands to another thread (zenoh's, the signal relay's: it does so when the
    signal arrives while the process is stopped, e.g. SIGSTOP or a debugger) does not wake a
    main thread blocked in one long ``Event.wait``, so the handler, and the shutdown, waited
    for the whole timeout: measured, 4-14 of 16 processes in ``stop.wait(60)`` ignored a
    SIGTERM sent while they were stopped, and none did with these slices
    (``tests/runtime/test_signals.py``).
    """
    deadline = time.monotonic() + seconds
    while True:
        left = deadline - time.monotonic()
        if not left > 0:  # also NaN: return at once, as stop.wait(nan) does
            return stop.is_set()
        if stop.wait(min(left, STOP_SLICE_S)):
            return True
