"""A task's Hardware made of device drivers: routes the task's points to the device each is on,
and keeps a failing device from touching the loop.

A driver that raises DeviceError (or fails to open) is taken out of the cycle: its points go BAD
at once and a background thread reopens it: at once the first time (a lost reply or a timed-out
transaction is usually over by then, and the drive's safe state must not trip on it), then with
exponential backoff. While it is out, read()
and write() skip it without waiting, so the task keeps its period and the other devices keep
their signals. When the reopen succeeds the driver rejoins at the next cycle.

A driver may also take the task's image (``bind_image(image)``, called before its first read
with it): a shell scanner fills the image's preallocated profile, a sector scanner reads the
loops other devices read. Such a *derived* driver (``derived = True``) is read after the others,
so it sees this cycle's values.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

from drivers.base import DeviceDriver, DeviceError
from kilnd.io.image import IOImage
from kilnd.signals.points import Point
from kilnd.signals.quality import Quality

log = logging.getLogger("kilnd.drivers")
BAD = int(Quality.BAD)

DriverFactory = Callable[[str, list[Point], list[Point]], DeviceDriver]


@dataclass
class _Slot:
    """One device as this task uses it: its driver, the image indices of its points, its state."""

    driver: DeviceDriver
    in_idx: list[int]
    out_idx: list[int]
    values: list[float] = field(default_factory=list)
    quality: list[int] = field(default_factory=list)
    out: list[float] = field(default_factory=list)
    up: bool = False
    status: str = "not opened"
    failures: int = 0
    reconnecting: bool = False
    cause: str = ""  # why it was taken out, kept in the status while it is being reopened


class DeviceHardware:
    def __init__(
        self,
        task: str,
        inputs: list[Point],
        outputs: list[Point],
        make: DriverFactory,
        backoff: Callable[[str], tuple[float, float]],
    ) -> None:
        self.task = task
        self.truth: list = []  # real devices have no ground truth to publish
        self._threads: list[threading.Thread] = []
        self._backoff = backoff
        self._stop = threading.Event()
        self._lock = threading.Lock()  # guards slot.up / status across the reconnect threads
        devices = list(dict.fromkeys([p.device for p in inputs] + [p.device for p in outputs]))
        self.slots: dict[str, _Slot] = {}
        for dev in devices:
            ins = [i for i, p in enumerate(inputs) if p.device == dev]
            outs = [i for i, p in enumerate(outputs) if p.device == dev]
            drv = make(dev, [inputs[i] for i in ins], [outputs[i] for i in outs])
            self.slots[dev] = _Slot(drv, ins, outs, [0.0] * len(ins), [BAD] * len(ins), [0.0] * len(outs))
        # derived drivers last (stable otherwise)
        self.slots = dict(sorted(self.slots.items(), key=lambda kv: bool(getattr(kv[1].driver, "derived", False))))
        self._bound: IOImage | None = None

    # -- lifecycle ------------------------------------------------------------------------
    def open(self) -> None:
        """Open every device once; a device that fails is retried in the background."""
        for name, slot in self.slots.items():
            try:
                slot.driver.open()
            except DeviceError as exc:
                self._fail(name, slot, f"open failed: {exc}")
            else:
                slot.up, slot.status = True, "ok"
                log.info("%s: %s open", self.task, name)

    def close(self) -> None:
        self._stop.set()
        for th in self._threads:
            th.join(timeout=2.0)  # a reopen in progress finishes within its device timeout
        for slot in self.slots.values():
            slot.driver.close()

    # -- cycle ----------------------------------------------------------------------------
    def read(self, t: float, dt: float, image: IOImage) -> None:
        if image is not self._bound:
            self._bind(image)
        value, quality, stamp = image.value, image.quality, image.stamp
        for name, slot in self.slots.items():
            if not slot.in_idx:
                continue
            if slot.up:
                try:
                    slot.driver.read(slot.values, slot.quality)
                except DeviceError as exc:
                    self._fail(name, slot, f"read failed: {exc}")
                else:
                    for k, i in enumerate(slot.in_idx):
                        value[i] = slot.values[k]
                        quality[i] = slot.quality[k]
                        stamp[i] = t
                    continue
            for i in slot.in_idx:  # device out: its points are BAD, values keep their last
                quality[i] = BAD

    def _bind(self, image: IOImage) -> None:
        self._bound = image
        for slot in self.slots.values():
            bind = getattr(slot.driver, "bind_image", None)
            if bind is not None:
                bind(image)

    def write(self, t: float, dt: float, image: IOImage) -> None:
        for name, slot in self.slots.items():
            if not slot.out_idx:
                continue
            ok = slot.up
            if ok:
                out = slot.out
                for k, i in enumerate(slot.out_idx):
                    out[k] = image.out[i]
                try:
                    slot.driver.write(out)
                except DeviceError as exc:
                    self._fail(name, slot, f"write failed: {exc}")
                    ok = False
            for i in slot.out_idx:
                image.out_quality[i] = 0 if ok else BAD

    def health(self) -> dict[str, str]:
        with self._lock:
            return {name: slot.status for name, slot in self.slots.items()}

    # -- failure and recovery ------------------------------------------------------------------
    def _fail(self, name: str, slot: _Slot, why: str) -> None:
        with self._lock:
            slot.up = False
            slot.status = slot.cause = why
            slot.failures += 1
            if slot.reconnecting or self._stop.is_set():
                return
            slot.reconnecting = True
        log.warning("%s: device %s: %s; reconnecting in the background", self.task, name, why)
        th = threading.Thread(target=self._reconnect, args=(name, slot), name=f"kilnd-reopen-{name}", daemon=True)
        self._threads = [x for x in self._threads if x.is_alive()] + [th]
        th.start()

    def _reconnect(self, name: str, slot: _Slot) -> None:
        backoff, delay_max = self._backoff(name)
        delay = 0.0  # the first reopen at once; then backoff, doubling up to delay_max
        while not self._stop.wait(delay):
            slot.driver.close()
            try:
                slot.driver.open()
            except DeviceError as exc:
                with self._lock:
                    slot.status = f"{slot.cause}; reconnect failed: {exc}"
                delay = backoff if delay == 0.0 else min(2.0 * delay, delay_max)
                continue
            with self._lock:
                slot.up, slot.status, slot.reconnecting = True, "ok", False
            log.info("%s: device %s is back", self.task, name)
            return
        with self._lock:
            slot.reconnecting = False
