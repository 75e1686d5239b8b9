"""Low-latency host tuning a service can apply while it runs: a CPU wake-up latency limit
and CPU affinity.

Linux lets a process cap how deep idle CPUs may sleep by writing a 32-bit limit in µs to
``/dev/cpu_dma_latency`` and keeping the file open (the PM QoS interface; ``cyclictest`` and
tuned's ``latency-performance`` profile do the same). With ``0`` an idle CPU polls instead of
halting, so a message that arrives wakes its process at once instead of after a deep-idle
exit, which shortens a Zenoh round trip between two processes (``benchmarks/bench_hops.py``;
measured: benchmarks/results/measurements.md#runtime-realtime). The cost is power: idle cores spin.
The limit ends when the file is closed, at the latest when the process exits, so a crash
cannot leave the machine tuned.

Writing the file needs root (or write permission on the device). Without it a service logs one
warning and runs untuned; it never fails to start for this.

CPU affinity (``--cpu-affinity``) keeps a service's threads on the CPUs given, so a hand-off
between two services on one core wakes a process on the core that just ran, with its caches
filled. Whether that pays off depends on the machine and the load: it shortens a single hop,
but need not change the whole pipeline's latency (measured with ``bench_hops.py`` and
``bench_pipeline.py``: benchmarks/results/measurements.md#runtime-realtime,
docs/pipeline.md). Any user may set it.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import struct

from hexfault.argtypes import from_parser
from hexfault.closing import Closing
from hexfault.errors import ConfigError

log = logging.getLogger("hexfault.runtime.realtime")

CPU_DMA_LATENCY = "/dev/cpu_dma_latency"
ENV_CPU_DMA_LATENCY = "HEXFAULT_CPU_DMA_LATENCY_US"
"""Environment variable giving the default of ``--cpu-dma-latency`` (µs), e.g. from
``deploy/hexfault.env``."""
MAX_LATENCY_US = 2_000_000_000  # the kernel's limit fits an s32


def parse_latency_us(text: str | int | None) -> int | None:
    """``"0"`` -> 0; empty or None -> None; raises ``ValueError`` on anything else."""
    if text is None:
        return None
    if isinstance(text, int) and not isinstance(text, bool):
        value = text
    else:
        s = str(text).strip()
        if not s:
            return None
        try:
            value = int(s)
        except ValueError:
            raise ValueError(f"CPU wake-up latency must be a whole number of µs, got {text!r}") \
                from None
    if not 0 <= value <= MAX_LATENCY_US:
        raise ValueError(f"CPU wake-up latency must be 0..{MAX_LATENCY_US} µs, got {value}")
    return value


def _default_latency_us() -> int | None:
    """The limit named by ``$HEXFAULT_CPU_DMA_LATENCY_US`` (None when unset or empty)."""
    return parse_latency_us(os.environ.get(ENV_CPU_DMA_LATENCY))


class CpuLatencyHold(Closing):
    """Holds a CPU wake-up latency limit (µs) until :meth:`close`.

    Args:
        latency_us: the limit, µs (``0``: idle CPUs poll); None holds nothing.
        path: the PM QoS device (tests point it elsewhere).

    Attributes:
        held: True while the limit is in force.
        error: why it could not be set (None when it was, or when nothing was asked).
    """

    def __init__(self, latency_us: int | None, path: str = CPU_DMA_LATENCY) -> None:
        self.latency_us = parse_latency_us(latency_us)
        self.path = path
        self.error: str | None = None
        self._fd: int | None = None
        if self.latency_us is None:
            return
        try:
            fd = os.open(path, os.O_WRONLY)
        except OSError as exc:
            self.error = f"cannot open {path}: {exc.strerror or exc}"
        else:
            try:
                os.write(fd, struct.pack("i", self.latency_us))
            except OSError as exc:
                os.close(fd)
                self.error = f"cannot write {path}: {exc.strerror or exc}"
            else:
                self._fd = fd
        if self.error is not None:
            log.warning("CPU wake-up latency limit of %d µs not set (%s); running untuned. "
                        "It needs root or write access to %s.", self.latency_us, self.error,
                        path)
        else:
            log.info("holding CPU wake-up latency at %d µs (%s) while running",
                     self.latency_us, path)

    @property
    def held(self) -> bool:
        """True while the limit is in force."""
        return self._fd is not None

    def close(self) -> None:
        """Release the limit (idempotent)."""
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)


def current_limit_us(path: str = CPU_DMA_LATENCY) -> int | None:
    """The limit in force now, µs, read from the device (None when it cannot be read)."""
    try:
        with open(path, "rb") as fh:
            data = fh.read(4)
    except OSError:
        return None
    if len(data) == 4:
        return int(struct.unpack("i", data)[0])
    try:  # some kernels answer in text
        return int(data.decode().strip())
    except ValueError:
        return None


_latency_arg = from_parser(parse_latency_us, "give a number of µs, e.g. 0")


def add_latency_arg(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add ``--cpu-dma-latency US`` (default: ``$HEXFAULT_CPU_DMA_LATENCY_US``, else none)."""
    parser.add_argument(
        "--cpu-dma-latency", type=_latency_arg, metavar="US", default=None,
        help="while running, hold the CPUs' wake-up latency at US microseconds through "
        f"{CPU_DMA_LATENCY} (0: idle CPUs poll; lowest message latency, more power; needs "
        f"root, else a warning). Default ${ENV_CPU_DMA_LATENCY}, else not held",
    )
    return parser


def latency_from_args(args: argparse.Namespace) -> int | None:
    """``--cpu-dma-latency`` (a ``--config`` file may give it too), else the environment's."""
    value = getattr(args, "cpu_dma_latency", None)
    if value is not None:
        try:
            return parse_latency_us(value)
        except ValueError as exc:
            raise ConfigError(f"--cpu-dma-latency: {exc}") from None
    try:
        return _default_latency_us()
    except ValueError as exc:
        raise ConfigError(f"${ENV_CPU_DMA_LATENCY}: {exc}") from None


def parse_cpus(text: str | list[int] | None) -> frozenset[int] | None:
    """``"1"``, ``"0,2-3"`` or a list of ints -> a set of CPU numbers; empty/None -> None."""
    if text is None:
        return None
    if isinstance(text, list):
        items = [str(x) for x in text]
    else:
        items = [x.strip() for x in str(text).split(",") if x.strip()]
    if not items:
        return None
    cpus: set[int] = set()
    for item in items:
        lo, sep, hi = item.partition("-")
        try:
            a = int(lo)
            b = int(hi) if sep else a
        except ValueError:
            raise ValueError(f"CPU list must look like 1 or 0,2-3, got {text!r}") from None
        if a < 0 or b < a:
            raise ValueError(f"bad CPU range {item!r} in {text!r}")
        cpus.update(range(a, b + 1))
    return frozenset(cpus)


def pin_process(cpus: frozenset[int] | None) -> bool:
    """Move every thread of this process (Zenoh's included) onto ``cpus``; True when done.

    Threads started later inherit the affinity of the thread that starts them. A CPU this
    machine lacks is a :class:`ConfigError`; a refusal by the kernel is logged, not raised.
    """
    if not cpus:
        return False
    missing = sorted(set(cpus) - set(range(os.cpu_count() or 1)))
    if missing:
        raise ConfigError(f"--cpu-affinity: no CPU {missing} on this machine "
                          f"(it has 0..{(os.cpu_count() or 1) - 1})")
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    try:
        for tid in tids:
            with contextlib.suppress(ProcessLookupError):  # a thread that just ended
                os.sched_setaffinity(tid, cpus)
    except OSError as exc:
        log.warning("could not pin to CPUs %s (allowed %s): %s", sorted(cpus),
                    sorted(os.sched_getaffinity(0)), exc)
        return False
    log.info("pinned %d thread(s) to CPU(s) %s", len(tids), ",".join(map(str, sorted(cpus))))
    return True


_cpus_arg = from_parser(parse_cpus, "give CPU numbers, e.g. 1 or 0,2-3")


def _add_affinity_arg(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add ``--cpu-affinity CPUS``."""
    parser.add_argument(
        "--cpu-affinity", type=_cpus_arg, metavar="CPUS", default=None,
        help="run this service's threads on these CPUs only, e.g. 1 or 0,2-3 (default: any)",
    )
    return parser


def add_realtime_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add ``--cpu-dma-latency`` and ``--cpu-affinity`` (every long-running service has both)."""
    return _add_affinity_arg(add_latency_arg(parser))


def affinity_from_args(args: argparse.Namespace) -> frozenset[int] | None:
    """``--cpu-affinity`` (or the ``cpu_affinity`` key of a ``--config`` file)."""
    value = getattr(args, "cpu_affinity", None)
    if value is None or isinstance(value, frozenset):
        return value
    try:
        return parse_cpus(value)
    except ValueError as exc:
        raise ConfigError(f"--cpu-affinity: {exc}") from None
