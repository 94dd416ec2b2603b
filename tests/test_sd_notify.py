"""The daemon under a systemd-style notify listener: READY after the first healthy cycles,
WATCHDOG pings while the loop is healthy, and no more pings once a task hangs."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from kilnd.config import DEFAULT_CONFIG

pytestmark = pytest.mark.integration  # a daemon process and a notify socket

ROOT = Path(__file__).resolve().parents[1]


def test_ready_then_watchdog_pings_that_stop_when_the_loop_hangs(tmp_path):
    sock_path = str(tmp_path / "notify.sock")
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    listener.bind(sock_path)
    listener.settimeout(0.2)
    cfg = tmp_path / "kiln.toml"
    cfg.write_text(DEFAULT_CONFIG.read_text().replace('kind = "sim"', 'kind = "hanging_backend:create"'))
    hang = tmp_path / "hang"
    env = {
        **os.environ,
        "NOTIFY_SOCKET": sock_path,
        "WATCHDOG_USEC": "2000000",
        "KILND_TEST_HANG": str(hang),
        "PYTHONPATH": f"{ROOT / 'tests'}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "kilnd.cli", "run", str(cfg), "--no-bus", "--duration", "60"],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    messages: list[tuple[float, str]] = []

    def collect(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                messages.append((time.monotonic(), listener.recv(4096).decode()))
            except TimeoutError:
                pass

    try:
        collect(8.0)
        texts = [m for _, m in messages]
        assert any(m.startswith("READY=1") for m in texts), (texts, proc.stderr)
        first_ready = next(i for i, m in enumerate(texts) if m.startswith("READY=1"))
        pings = [t for t, m in messages[first_ready:] if m == "WATCHDOG=1"]
        assert len(pings) >= 5  # every WATCHDOG_USEC/4 = 0.5 s while healthy
        # Hang the thermal task's device read; after its allowance (3 periods + 1 s) no more pings.
        hang.touch()
        t_hang = time.monotonic()
        messages.clear()
        collect(8.0)
        late = [t for t, m in messages if m == "WATCHDOG=1" and t > t_hang + 4.5]
        assert late == [], f"watchdog still pinged {len(late)} times after the loop hung"
        assert proc.poll() is None  # the process itself is alive: only systemd's watchdog can tell
    finally:
        hang.unlink(missing_ok=True)
        proc.terminate()
        proc.wait(15)
        listener.close()
