"""Shared pytest fixtures: a real router subprocess and Zenoh client sessions.

``router`` starts ``python -m hexfault.router`` on a free loopback port; ``zsession`` opens
client sessions to it and closes them afterwards. Plain helpers live in ``support.py``.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

import pytest
from support import Router, start_router, stop_process


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under pytest-xdist (``make test`` runs 2 workers with ``--dist loadgroup``) the ``slow``
    end-to-end tests share one group, so one worker runs them one after another: two whole
    pipelines at once on 2 cores fall behind real time and make fewer decisions than a test
    run of fixed length expects. The other worker runs everything else beside them."""
    for item in items:
        if item.get_closest_marker("slow") is not None:
            item.add_marker(pytest.mark.xdist_group("slow-e2e"))


@pytest.fixture
def router() -> Iterator[Router]:
    """A real router process on a free loopback port, stopped (SIGTERM) after the test."""
    r = start_router()
    yield r
    stop_process(r.proc)


@pytest.fixture
def zsession() -> Iterator[Callable[..., object]]:
    """Factory ``zsession(endpoint, mode="client")`` of real Zenoh sessions, closed afterwards."""
    from hexfault.runtime import zconf

    stack = contextlib.ExitStack()

    def open_one(endpoint: str, mode: str = "client") -> object:
        cfg = zconf.make_config(mode=mode, connect=[endpoint])
        return stack.enter_context(zconf.open_session(cfg))

    with stack:
        yield open_one
