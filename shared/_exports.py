"""Lazy re-exports for the subpackages' ``__init__`` (PEP 562).

A subpackage names its public API in ``__all__`` without importing every module on first use:
``from hexfault.runtime import keys`` in a stage-1 process must not load the MCAP reader, and
``import hexfault.method`` must not pay for plotting until a report is written.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any


def lazy(
    package: str, modules: dict[str, tuple[str, ...]]
) -> tuple[Callable[[str], Any], Callable[[], list[str]], list[str]]:
    """``(__getattr__, __dir__, __all__)`` for ``package``, whose submodule ``m`` exports the
    names ``modules[m]``; the submodules themselves are public too."""
    homes = {name: module for module, names in modules.items() for name in names}
    homes.update({module: module for module in modules})

    def __getattr__(name: str) -> Any:
        home = homes.get(name)
        if home is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        module = importlib.import_module(f"{package}.{home}")
        value = module if home == name else getattr(module, name)
        _globals_of(package)[name] = value  # the next lookup is a plain attribute
        return value

    def __dir__() -> list[str]:
        return sorted(set(_globals_of(package)) | set(homes))

    return __getattr__, __dir__, sorted(homes)


def _globals_of(package: str) -> dict[str, Any]:
    """The namespace of an imported package."""
    return vars(importlib.import_module(package))
