"""Network namespaces as separate hosts on one machine: each a namespace with its own loopback
and one veth pair to the root namespace (10.<net>.<k>.2 inside, 10.<net>.<k>.1 outside). Traffic
stays on the machine. Needs CAP_NET_ADMIN (root); :func:`netns_unavailable` says why not."""

from __future__ import annotations

import os
import shutil
import subprocess

__all__ = ["Hosts", "netns_unavailable"]


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True)


def netns_unavailable() -> str | None:
    """Why namespaces cannot be made here (None: they can)."""
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    probe = f"kiltest_probe_{os.getpid()}"
    r = _ip("netns", "add", probe)
    if r.returncode != 0:
        return f"`ip netns add` is not permitted here: {r.stderr.strip()}"
    _ip("netns", "del", probe)
    return None


class Hosts:
    """``n`` namespaces; ``prefix(k)`` runs a command inside host k, ``outside(k)`` is the root
    namespace's address as host k sees it. ``close()`` removes everything."""

    def __init__(self, n: int) -> None:
        tag = os.getpid() % 10000
        self.net = 100 + os.getpid() % 100
        self.names = [f"kt{tag}h{k}" for k in range(1, n + 1)]
        self._links = [f"kt{tag}v{k}" for k in range(1, n + 1)]
        try:
            for k, (ns, link) in enumerate(zip(self.names, self._links), start=1):
                self._run("netns", "add", ns)
                self._run("link", "add", link, "type", "veth", "peer", "name", f"{link}i")
                self._run("link", "set", f"{link}i", "netns", ns)
                self._run("addr", "add", f"10.{self.net}.{k}.1/24", "dev", link)
                self._run("link", "set", link, "up")
                self._run("-n", ns, "addr", "add", f"10.{self.net}.{k}.2/24", "dev", f"{link}i")
                self._run("-n", ns, "link", "set", f"{link}i", "up")
                self._run("-n", ns, "link", "set", "lo", "up")
        except Exception:
            self.close()
            raise

    @staticmethod
    def _run(*args: str) -> None:
        r = _ip(*args)
        if r.returncode != 0:
            raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")

    def prefix(self, k: int) -> list[str]:
        return ["ip", "netns", "exec", self.names[k - 1]]

    def outside(self, k: int) -> str:
        return f"10.{self.net}.{k}.1"

    def inside(self, k: int) -> str:
        return f"10.{self.net}.{k}.2"

    def close(self) -> None:
        for link in self._links:
            _ip("link", "del", link)
        for ns in self.names:
            _ip("netns", "del", ns)
