"""An Alicat-style mass-flow controller on a pseudo-terminal, backed by the simulated kiln's MFC.

`start()` opens a pty and returns the slave's path (or `link`, a stable symlink to it, so a
driver configured with one path finds the emulator again after a restart); pyserial opens it as
it would /dev/ttyUSB0. A server thread answers like a unit in polling mode on a multidrop line:
requests for other unit ids are ignored, malformed or unsupported commands addressed to it get
``?`` (the primer's reply to a command it cannot carry out).

The emulator holds the slave end open itself, so the master never sees a hang-up while no
driver is attached (which would make select() spin); bytes written meanwhile wait in the pty,
which is why a driver flushes its input on open.
"""

from __future__ import annotations

import os
import select
import threading
import time
import tty
from typing import Literal

import numpy as np

from drivers.mfc.alicat_framing import (
    GASES,
    REJECT,
    FrameError,
    LineSplitter,
    Reply,
    Request,
    decode_request,
    encode_reply,
)
from sim_hardware.emulators.faults import Faults
from sim_hardware.plant.burner import MassFlowController
from sim_hardware.wiring import WallClockKiln

__all__ = ["MfcSerialEmulator"]

_MAX_REQUEST = 64  # longer request lines are noise: answered '?' if they start with our id
_STD_T_K = 298.15  # Alicat's default standard conditions: 25 degC, 14.696 psia
_STD_P_PSIA = 14.696


class MfcSerialEmulator:
    def __init__(
        self,
        kiln: WallClockKiln,
        mfc_name: Literal["fuel", "air"] = "fuel",
        unit_id: str = "A",
        gas_index: int = 2,
        faults: Faults | None = None,
        *,
        link: str | None = None,
        pressure_psia: float = 14.70,
        temperature_c: float = 25.0,
        seed: int = 0,
    ) -> None:
        if mfc_name not in ("fuel", "air"):
            raise ValueError(f"mfc_name must be 'fuel' or 'air', got {mfc_name!r}")
        if len(unit_id) != 1 or not "A" <= unit_id <= "Z":
            raise ValueError(f"unit id must be one letter A-Z, got {unit_id!r}")
        if gas_index not in GASES:
            raise ValueError(f"unknown gas number {gas_index!r}")
        self.kiln = kiln
        self.mfc: MassFlowController = getattr(kiln.wiring.thermal.burner, mfc_name)
        self.unit_id = unit_id
        self.gas_index = gas_index
        self.faults = faults
        self.link = link
        self.pressure_psia = pressure_psia
        self.temperature_c = temperature_c
        self.status_words: tuple[str, ...] = ()  # added to every frame (e.g. ("MOV",) in tests)
        self.served = 0  # requests for this unit that were answered
        self.ignored = 0  # lines for other units (or none) that were not
        self._rng = np.random.default_rng(seed)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._fds: list[int] = []
        self._master = -1
        self._wake_w = -1
        self._endpoint: str | None = None

    @property
    def endpoint(self) -> str | None:
        """The path a client opens (the last one start() returned)."""
        return self._endpoint

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # -- lifecycle --------------------------------------------------------------------------
    def start(self) -> str:
        if self.running:
            raise RuntimeError("emulator already running")
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no CR -> NL translation: bytes pass as sent
        os.set_blocking(master, False)
        wake_r, wake_w = os.pipe()
        self._fds = [master, slave, wake_r, wake_w]
        self._master, self._wake_w = master, wake_w
        path = os.ttyname(slave)
        if self.link is not None:
            if os.path.islink(self.link):
                os.unlink(self.link)
            os.symlink(path, self.link)
            path = self.link
        self._endpoint = path
        self._stop.clear()
        self._thread = threading.Thread(
            target=self._serve, args=(master, wake_r), name=f"mfc-emulator-{self.unit_id}", daemon=True
        )
        self._thread.start()
        return path

    def stop(self) -> None:
        """Stop serving and close the pty: an attached driver sees the device vanish."""
        if self._thread is None:
            return
        self._stop.set()
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass
        self._thread.join(timeout=2.0)
        self._thread = None
        for fd in self._fds:
            try:
                os.close(fd)
            except OSError:
                pass
        self._fds = []
        if self.link is not None and os.path.islink(self.link):
            os.unlink(self.link)

    def __enter__(self) -> MfcSerialEmulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- server -----------------------------------------------------------------------------
    def _serve(self, master: int, wake_r: int) -> None:
        split = LineSplitter(_MAX_REQUEST)
        while not self._stop.is_set():
            ready, _, _ = select.select([master, wake_r], [], [])
            if wake_r in ready:
                return
            try:
                data = os.read(master, 4096)
            except BlockingIOError:
                continue
            except OSError:
                return  # the pty is gone
            for line in split.feed(data):
                reply = self._handle(line)
                if reply is not None:
                    self._send(master, reply)

    def _handle(self, line: bytes) -> bytes | None:
        text = line.strip()
        if not text or chr(text[0]).upper() != self.unit_id:
            self.ignored += 1  # another unit's request on the shared line, or noise
            return None
        f = self.faults
        mode = f.mode if f is not None else "ok"
        if mode == "silent":
            return None
        if mode == "error":
            reply = REJECT  # the unit refuses: the command is not carried out
        elif len(line) > _MAX_REQUEST:
            reply = REJECT
        else:
            try:
                reply = self._execute(decode_request(line))
            except FrameError:
                reply = REJECT
        if f is not None and f.latency_s > 0.0:
            self._stop.wait(f.latency_s)
        if mode == "garbage":
            reply = self._garbage()
        elif mode == "truncated":
            reply = reply[: max(1, len(reply) // 2)]  # the tail (and its CR) is lost
        self.served += 1
        return reply

    def _execute(self, req: Request) -> bytes:
        kiln, mfc = self.kiln, self.mfc
        kiln.sync(time.monotonic(), ("thermal",))  # the plant runs up to now with the old set point
        with kiln.lock:
            if req.kind == "setpoint":
                # A unidirectional controller limits the set point to its range.
                mfc.command(min(max(req.value, 0.0), mfc.full_scale))
            elif req.kind == "gas":
                if req.value not in GASES:
                    return REJECT
                self.gas_index = req.value
            flow = mfc.flow
            sp = mfc.setpoint_at(kiln.wiring.thermal.t)
        p = self.pressure_psia + self._rng.normal(0.0, 0.005)
        t = self.temperature_c + self._rng.normal(0.0, 0.02)
        vol = flow * (t + 273.15) / _STD_T_K * _STD_P_PSIA / p  # actual litres from standard
        return encode_reply(
            Reply(self.unit_id, p, t, vol, flow, sp, GASES[self.gas_index], frozenset(self.status_words))
        )

    def _garbage(self) -> bytes:
        g = self._rng.integers(0, 256, size=24, dtype=np.uint8)
        g[g == 13] = 0  # one line of noise, terminated below
        g[self._rng.integers(0, g.size)] |= 0x80  # line noise is rarely clean ASCII
        return g.tobytes() + b"\r"

    def _send(self, master: int, reply: bytes) -> None:
        try:
            os.write(master, reply)
        except BlockingIOError:
            pass  # nobody reads the slave and its buffer is full: the reply is lost, as on a wire
        except OSError:
            pass
