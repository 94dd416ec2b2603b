"""Shared fixtures, and the test tiers.

Tiers (pytest markers, registered in pyproject.toml): ``unit`` (one process, no socket, no
subprocess), ``integration`` (a real Zenoh session, a socket, a subprocess), ``hil`` (the
protocol emulators: Modbus TCP, the DAQmx gRPC server, a serial pseudo-terminal), ``browser``
(a real Chromium), and ``slow`` on top of any of them. A test is put in its tier by the fixtures
it uses (FIXTURE_TIERS, directly or through other fixtures) or by a marker on the test or its
module; a test with none of them is a unit test, and a guard makes a unit test that opens a
socket or a process fail, so the fast tier (``scripts/test.sh --fast``) stays honest.

Zenoh tests must not hear each other (nor anything else on the network): each gets its own key
prefix, multicast scouting is off, and sessions connect explicitly over loopback TCP on a free port.
"""

from __future__ import annotations

import socket
import subprocess
import time
import uuid
from collections.abc import Callable, Iterator

import pytest

from sim_hardware.bench import free_port as _free_port

TIERS = ("unit", "integration", "hil", "browser")  # in order: a test is in the last that applies
FIXTURE_TIERS = {
    "free_tcp_port": "integration",
    "zenoh_endpoint": "integration",
    "zenoh_pair": "integration",
    "daemon": "integration",
    "peer_factory": "integration",  # test_modbus_framing: a Modbus TCP peer on a real socket
    # Module-scoped fixtures are set up before the guard below: name those that start processes.
    "live_recording": "integration",  # test_plot: a daemon and a recorder
    "helps": "integration",  # test_docs: `kilnd <sub> --help` of each command the docs show
    "secured_scanner": "integration",  # test_scanner_security: an OPC UA server on loopback
}


@pytest.hookimpl(tryfirst=True)  # before -m deselects by marker
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        tiers = {m.name for m in item.iter_markers() if m.name in TIERS}
        tiers |= {FIXTURE_TIERS[f] for f in getattr(item, "fixturenames", ()) if f in FIXTURE_TIERS}
        tier = max(tiers, key=TIERS.index) if tiers else "unit"
        for other in tiers - {tier}:  # one tier per test: the most demanding
            item.own_markers[:] = [m for m in item.own_markers if m.name != other]
        if tier not in {m.name for m in item.iter_markers()}:
            item.add_marker(tier)


def _refuse(what: str) -> Callable[..., None]:
    def refuse(*args: object, **kwargs: object) -> None:
        raise RuntimeError(f"a unit test may not {what}: mark it integration (or use a fixture that does)")

    return refuse


@pytest.fixture(autouse=True)
def _unit_guard(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> None:
    """Hold unit tests to their tier: no network, no subprocess, no zenoh session."""
    if request.node.get_closest_marker("unit") is None:
        return
    monkeypatch.setattr(socket.socket, "connect", _refuse("connect a socket"))
    monkeypatch.setattr(socket.socket, "connect_ex", _refuse("connect a socket"))
    monkeypatch.setattr(socket.socket, "bind", _refuse("bind a socket"))
    monkeypatch.setattr(subprocess.Popen, "__init__", _refuse("start a process"))
    try:
        import zenoh
    except ImportError:
        return
    monkeypatch.setattr(zenoh, "open", _refuse("open a zenoh session"))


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
