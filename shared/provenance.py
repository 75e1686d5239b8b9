"""Where a result came from: the machine it was measured on and the bytes it was made of.

Every benchmark and report stores :func:`machine_info` next to its numbers (they depend on the
machine), and bundles and data sets are identified by :func:`sha256_file`.
"""

from __future__ import annotations

import hashlib
import os
import platform
from collections.abc import Iterable
from importlib import metadata
from pathlib import Path
from typing import Any

DEFAULT_PACKAGES: tuple[str, ...] = ("numpy", "scikit-learn", "numba")
"""Distributions whose versions :func:`machine_info` records unless told otherwise."""


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine_info(packages: Iterable[str] = DEFAULT_PACKAGES) -> dict[str, Any]:
    """CPU model and count, OS, Python, load average and package versions (None: absent).

    ``cpu_count`` and ``cores`` are the same number, ``platform`` and ``os`` the same string,
    and ``scikit_learn`` repeats ``scikit-learn``: the method's reports have always written the
    first of each, the inference benchmark the second, and readers of either keep working.
    """
    info: dict[str, Any] = {
        "cpu": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "cores": os.cpu_count(),
        "arch": platform.machine(),
        "processor": platform.processor() or platform.machine(),
        "platform": platform.platform(),
        "os": platform.platform(),
        "python": platform.python_version(),
    }
    info["loadavg"] = load_average()
    for name in packages:
        try:
            info[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            info[name] = None
    if "scikit-learn" in info:
        info["scikit_learn"] = info["scikit-learn"]
    return info


def load_average() -> list[float] | None:
    """The 1, 5 and 15 minute load averages, rounded to 0.01 (None where the OS has none)."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None


def sha256_file(path: str | os.PathLike[str]) -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(Path(path), "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
