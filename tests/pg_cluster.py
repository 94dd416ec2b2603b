"""A throwaway PostgreSQL cluster for tests and benchmarks: Debian's own binaries, initdb into a
temporary directory, a server on a free loopback port, stopped and removed afterwards.

PostgreSQL refuses to run as root, so as root (CI on a fresh machine) initdb and the server run
as the ``postgres`` user (made by Debian's package; ``scripts/system-deps.sh`` installs it) through
``runuser``; as anyone else they run as that user. The cluster is made once per process and
copied for each use (a copy of an initialised data directory takes ~0.1 s, initdb ~2 s).
"""

from __future__ import annotations

import atexit
import glob
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

from sim_hardware.bench import free_port as _free_port

__all__ = ["PgCluster", "find_bin", "pg_unavailable"]

_TEMPLATE: Path | None = None


def find_bin() -> Path | None:
    """The newest ``/usr/lib/postgresql/<v>/bin`` with initdb (Debian), else initdb on PATH."""
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"), key=lambda p: int(Path(p).parts[-3]))
    if found:
        return Path(found[-1]).parent
    on_path = shutil.which("initdb")
    return Path(on_path).parent if on_path else None


def pg_unavailable() -> str | None:
    """Why a cluster cannot be made here (None: it can)."""
    if find_bin() is None:
        return "no PostgreSQL server binaries (initdb): run scripts/system-deps.sh (apt-get install postgresql)"
    if os.geteuid() == 0:
        try:
            import pwd

            pwd.getpwnam("postgres")
        except KeyError:
            return "running as root but there is no 'postgres' user to run the server as"
    return None


def _as_server_user() -> list[str]:
    return ["runuser", "-u", "postgres", "--"] if os.geteuid() == 0 else []


def _own(path: Path) -> None:
    if os.geteuid() == 0:
        for p in [path, *path.rglob("*")]:
            shutil.chown(p, "postgres", "postgres")


def _template() -> Path:
    global _TEMPLATE
    if _TEMPLATE is None or not _TEMPLATE.exists():
        root = Path(tempfile.mkdtemp(prefix="kilnd-pgtemplate-"))
        _own(root)
        root.chmod(0o700)
        subprocess.run(
            [
                *_as_server_user(),
                str(find_bin() / "initdb"),
                "-D",
                str(root / "data"),
                "-U",
                "postgres",
                "-A",
                "trust",
                "-E",
                "UTF8",
                "--locale=C.UTF-8",
                "--no-sync",
            ],
            check=True,
            capture_output=True,
        )
        _TEMPLATE = root
        atexit.register(shutil.rmtree, root, True)  # made once per process, removed with it
    return _TEMPLATE


class PgCluster:
    """A running cluster: ``url`` (TCP on 127.0.0.1), ``stop()``, ``start()``, ``close()``.
    Tests run it without fsync (fast, and a stop of the server loses nothing the OS holds);
    ``durable=True`` keeps PostgreSQL's defaults (fsync, full page writes), as a plant would."""

    def __init__(self, port: int | None = None, durable: bool = False) -> None:
        self.durable = durable
        self.root = Path(tempfile.mkdtemp(prefix="kilnd-pg-"))
        _own(self.root)
        self.root.chmod(0o700)
        self.data = self.root / "data"
        shutil.copytree(_template() / "data", self.data, symlinks=True)
        _own(self.data)
        self.data.chmod(0o700)
        self.port = port or _free_port()
        self.log = self.root / "server.log"
        self.url = f"postgresql://postgres@127.0.0.1:{self.port}/postgres"
        self.start()

    def _ctl(self, *args: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [*_as_server_user(), str(find_bin() / "pg_ctl"), "-D", str(self.data), *args],
            capture_output=True,
            text=True,
        )

    def start(self) -> None:
        opts = f"-p {self.port} -k {self.root} -c listen_addresses=127.0.0.1"
        if not self.durable:
            opts += " -c fsync=off -c synchronous_commit=off -c full_page_writes=off"
        r = self._ctl("-l", str(self.log), "-w", "-t", "30", "-o", opts, "start")
        if r.returncode != 0:
            raise RuntimeError(f"pg_ctl start failed: {r.stderr}{self.log.read_text() if self.log.exists() else ''}")

    def stop(self, mode: str = "fast") -> None:
        self._ctl("-w", "-m", mode, "stop")

    def running(self) -> bool:
        return self._ctl("status").returncode == 0

    def close(self) -> None:
        self.stop("immediate")
        for _ in range(50):
            if not self.running():
                break
            time.sleep(0.1)
        shutil.rmtree(self.root, ignore_errors=True)
