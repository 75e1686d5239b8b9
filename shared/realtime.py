"""Low-latency host tuning a service can hold while it runs: a CPU wake-up latency limit.

Linux lets a process cap how deep idle CPUs may sleep by writing a 32-bit limit in µs to
``/dev/cpu_dma_latency`` and keeping the file open (the PM QoS interface; ``cyclictest`` and
tuned's ``latency-performance`` profile do the same). With ``0`` an idle CPU polls instead of
halting, so a message that arrives wakes its process at once instead of after a deep-idle
exit. Measured on this project's 2-core VM (``docs/pipeline.md``): a Zenoh round trip through
the router between two processes, pings 2 ms apart, fell from 0.61-0.66 ms to 0.26-0.28 ms.
The cost is power: idle cores spin. The limit ends when the file is closed, at the latest
when the process exits, so a crash cannot leave the machine tuned.

Writing the file needs root (or write permission on the device). Without it a service logs one
warning and runs untuned; it never fails to start for this.
"""

from __future__ import annotations

import argparse
import logging
import os
import struct

from hexfault.closing import Closing
from hexfault.errors import ConfigError

log = logging.getLogger("hexfault.realtime")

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


def default_latency_us() -> int | None:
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


def _latency_arg(text: str) -> int:
    try:
        value = parse_latency_us(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if value is None:
        raise argparse.ArgumentTypeError("give a number of µs, e.g. 0")
    return value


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
        return default_latency_us()
    except ValueError as exc:
        raise ConfigError(f"${ENV_CPU_DMA_LATENCY}: {exc}") from None
