"""Shared fixtures.

Zenoh tests must not hear each other (nor anything else on the network): each gets its own key
prefix, multicast scouting is off, and sessions connect explicitly over loopback TCP on a free port.
"""

from __future__ import annotations

import socket
import time
import uuid
from typing import Callable, Iterator

import pytest


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    return _free_port()


@pytest.fixture
def key_prefix() -> str:
    """A zenoh key prefix unique to this test, e.g. ``kilntest/3f2a9c1b0d4e``."""
    return f"kilntest/{uuid.uuid4().hex[:12]}"


@pytest.fixture
def zenoh_endpoint(free_tcp_port: int) -> str:
    return f"tcp/127.0.0.1:{free_tcp_port}"


def wait_until(predicate: Callable[[], object], timeout: float = 5.0, poll: float = 0.005) -> bool:
    """Poll ``predicate`` until it is truthy or ``timeout`` s pass; return its last truthiness."""
    deadline = time.monotonic() + timeout
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(poll)


@pytest.fixture
def wait_for() -> Callable[..., bool]:
    """``wait_for(predicate, timeout=5.0)``: poll instead of sleeping blindly."""
    return wait_until


@pytest.fixture
def zenoh_pair(zenoh_endpoint: str) -> Iterator[tuple[object, object, str]]:
    """(publisher-side session listening on a free port, subscriber-side session connected to
    it, the endpoint), both peers with multicast scouting off; closed after the test."""
    from kilnd.bus.session import open_session
    from kilnd.config.zenoh import ZenohSettings

    server = open_session(ZenohSettings(listen=[zenoh_endpoint], multicast_scouting=False))
    client = open_session(ZenohSettings(connect=[zenoh_endpoint], multicast_scouting=False))
    try:
        assert wait_until(lambda: client.info.peers_zid(), 5.0), "sessions did not connect"
        yield server, client, zenoh_endpoint
    finally:
        client.close()
        server.close()


@pytest.fixture
def daemon(tmp_path, key_prefix, zenoh_endpoint):
    """(process, prefix, endpoint) of `kilnd run` on the lab kiln, isolated; killed after."""
    from daemon_process import daemon_config, start_daemon, stop_daemon

    proc = start_daemon(daemon_config(tmp_path, key_prefix, zenoh_endpoint), 60)
    yield proc, key_prefix, zenoh_endpoint
    stop_daemon(proc)


