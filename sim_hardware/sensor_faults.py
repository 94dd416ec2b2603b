"""Per-channel faults of the simulated sensors, for fault-injection tests.

One table per simulated kiln (owned by its `Wiring`, so there is no module-level state): every
source the wiring builds reads through it, so the in-process 'sim' backend and every protocol
emulator on that kiln see the same faults. A channel is addressed by device and channel as in
the config (`t7`, `AIN50`; `ni`, `ai0`) or by the kilnd signal it carries
(`thermal/slice/3/t2`).

Modes act on what the device's input sees, in its units: deg C for a thermocouple (what a T7's
extended feature returns), mA for a 4-20 mA loop, V at an analog input, counts of an encoder.

    open          thermocouple: no reading (NaN at the source; a T7 returns -9999, the driver's
                  open-junction path); loop: 0 mA (a broken wire); analog input: floating, at
                  the rail a T7 reads (FLOATING_INPUT_V); encoder: the count stops
    current MA    loops only: the loop carries MA mA (2 for an NE 43 downscale failure, 22 upscale)
    value X       the input reads X (device units; a thermocouple also takes "nan")
    offset X      the true reading plus X (device units)
    freeze        the input holds the value it had when the fault began, bit for bit
    clear         no fault

A fault is set now (`set`) or over a window of plant time (`schedule`, in seconds since the
plant's start: the daemon's first read for the 'sim' backend, the bench's start for the
emulators). When several entries of one channel are active the last one added wins, so a
scheduled `clear` ends an earlier fault. The sensor's noise is drawn as without the fault, so
the other channels read exactly what they would have.

Thread safety: readers take one snapshot of the table per read (a dict swapped whole under a
lock on every change), so `set` from a test or the bench's control thread never races a task.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

MODES = ("open", "current", "value", "offset", "freeze", "clear")
NEEDS_VALUE = ("current", "value", "offset")
FLOATING_INPUT_V = 10.5  # an unconnected T7 input driven to the rail
MAX_LOOP_MA = 30.0

Key = tuple[str, str]  # (device, channel)


class SensorFaultError(ValueError):
    """A fault that cannot be set: unknown channel, mode or value; named precisely."""


@dataclass(eq=False)
class Fault:
    mode: str
    value: float | None = None
    start_s: float = -math.inf
    end_s: float = math.inf
    held: float | None = field(default=None, repr=False)  # freeze: the value being held

    def describe(self) -> str:
        text = self.mode if self.value is None else f"{self.mode} {self.value:g}"
        if math.isfinite(self.start_s) or math.isfinite(self.end_s):
            end = f"{self.end_s:g}" if math.isfinite(self.end_s) else ""
            text += f" @{self.start_s:g}..{end}s"
        return text


@dataclass(frozen=True)
class Channel:
    device: str
    channel: str
    signal: str
    kind: str  # "thermocouple" | "current" | "voltage" | "counter" | "profile" (a shell scanner)


class SensorFaults:
    def __init__(self) -> None:
        self._channels: dict[Key, Channel] = {}
        self._by_signal: dict[str, Key] = {}
        self._faults: dict[Key, tuple[Fault, ...]] = {}  # replaced whole on every change
        self.none_set = True  # no fault set or scheduled: a reader may skip the table
        self._excluded: dict[str, str] = {}  # device -> why its channels take no sensor fault
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ wiring side
    def wrap(
        self, device: str, channel: str, signal: str, kind: str, read: Callable[[], float], clock: Callable[[], float]
    ) -> Callable[[], float]:
        """The source read of one channel, through this table. `clock` gives the plant time of
        the part that channel belongs to (each part is advanced by one task's thread)."""
        key = (device, channel)
        self._channels[key] = Channel(device, channel, signal, kind)
        self._by_signal[signal] = key
        table = self

        def faulty_read() -> float:
            raw = read()  # always drawn: the noise streams stay those of a run without faults
            entries = table._faults.get(key)
            if not entries:
                return raw
            fault = _active(entries, clock)
            return raw if fault is None else _apply(fault, kind, raw)

        return faulty_read

    # --------------------------------------------------------------------- user side
    def set(self, device: str, channel: str, mode: str, value: float | None = None) -> Fault | None:
        """From now on, until cleared: replaces every fault (set or scheduled) of the channel.
        `clear` removes them. Returns the fault (None for clear)."""
        key = self._key(device, channel)
        if mode == "clear":
            self._replace(key, ())
            return None
        fault = self._fault(key, mode, value)
        self._replace(key, (fault,))
        return fault

    def set_signal(self, signal: str, mode: str, value: float | None = None) -> Fault | None:
        """`set` by the kilnd signal the channel carries, e.g. 'thermal/slice/3/t2'."""
        return self.set(*self.resolve(signal), mode, value)

    def schedule(
        self,
        device: str,
        channel: str,
        mode: str,
        value: float | None = None,
        *,
        at_s: float = 0.0,
        until_s: float | None = None,
    ) -> Fault:
        """From plant time at_s to until_s (or for good): added after the channel's others."""
        key = self._key(device, channel)
        end = math.inf if until_s is None else float(until_s)
        if not (math.isfinite(at_s) and end > at_s):
            raise SensorFaultError(f"{device} {channel}: the window {at_s:g}..{until_s} s is empty")
        fault = self._fault(key, mode, value, float(at_s), end)
        with self._lock:
            self._faults = {**self._faults, key: self._faults.get(key, ()) + (fault,)}
            self.none_set = False
        return fault

    def schedule_config(self, entries) -> None:
        """Schedule a config's [[sim.faults]] (kilnd.config.sim.SimSensorFault) entries; a
        SensorFaultError names the entry."""
        for i, f in enumerate(entries):
            try:
                device, channel = self.resolve(f.signal) if f.signal else (f.device, f.channel)
                self.schedule(device, channel, f.mode, f.value, at_s=f.at_s, until_s=f.until_s)
            except SensorFaultError as exc:
                raise SensorFaultError(f"sim.faults[{i}]: {exc}") from None

    def exclude(self, device: str, why: str) -> None:
        """Refuse faults on `device`'s channels: whatever serves it does not read the sources
        (the serial MFC emulator answers from the plant's flow itself)."""
        self._excluded[device] = why

    def fault_at(self, device: str, channel: str, t: float) -> Fault | None:
        """The fault acting on a channel at plant time t (None: none), for a source that is
        not a single reading (a shell scanner's profile: 'freeze' makes it stuck, 'open' stops
        it)."""
        entries = self._faults.get((device, channel))
        return None if not entries else _active(entries, lambda: t)

    def any_set(self) -> bool:
        """Whether any fault is set or scheduled: a reader may skip the table while there is none."""
        return not self.none_set

    def clear_all(self) -> None:
        with self._lock:
            self._faults = {}
            self.none_set = True

    def active(self) -> dict[Key, tuple[Fault, ...]]:
        """Every channel with a fault set or scheduled (snapshot)."""
        return dict(self._faults)

    def channel(self, device: str, channel: str) -> Channel:
        return self._channels[self._key(device, channel)]

    def resolve(self, signal: str) -> Key:
        key = self._by_signal.get(signal)
        if key is None:
            raise SensorFaultError(
                f"no simulated sensor carries '{signal}' (signals: {_sample(sorted(self._by_signal))})"
            )
        return key

    def describe(self) -> str:
        rows = [
            f"{d} {c} ({self._channels[(d, c)].signal}): {', '.join(f.describe() for f in fs)}"
            for (d, c), fs in sorted(self._faults.items())
            if fs
        ]
        return "; ".join(rows) if rows else "no sensor faults"

    # ----------------------------------------------------------------------- helpers
    def _key(self, device: str, channel: str) -> Key:
        key = (device, channel)
        if device in self._excluded:
            raise SensorFaultError(f"{device} {channel}: no sensor faults here: {self._excluded[device]}")
        if key not in self._channels:
            devices = sorted({d for d, _ in self._channels})
            if device not in devices:
                raise SensorFaultError(f"no simulated device '{device}' with sensors (devices: {', '.join(devices)})")
            chans = sorted((c for d, c in self._channels if d == device), key=_natural)
            raise SensorFaultError(f"{device} has no simulated sensor on '{channel}' (channels: {_sample(chans)})")
        return key

    def _fault(
        self, key: Key, mode: str, value: float | None, start: float = -math.inf, end: float = math.inf
    ) -> Fault:
        ch = self._channels[key]
        where = f"{ch.device} {ch.channel} ({ch.signal}, a {ch.kind} input)"
        if mode not in MODES:
            raise SensorFaultError(f"{where}: unknown mode '{mode}' (modes: {', '.join(MODES)})")
        if mode in NEEDS_VALUE:
            if value is None:
                raise SensorFaultError(f"{where}: mode '{mode}' needs a value")
            value = float(value)
            if not math.isfinite(value) and not (mode == "value" and ch.kind == "thermocouple"):
                raise SensorFaultError(
                    f"{where}: {mode} needs a finite value, got {value} "
                    "(NaN only as a thermocouple's value: no reading)"
                )
        elif value is not None:
            raise SensorFaultError(f"{where}: mode '{mode}' takes no value")
        if ch.kind == "profile" and mode not in ("open", "freeze", "clear"):
            raise SensorFaultError(f"{where}: a scanner takes 'freeze' (stuck) or 'open' (stopped), not '{mode}'")
        if mode == "current":
            if ch.kind != "current":
                raise SensorFaultError(f"{where}: 'current' is for 4-20 mA loops; use 'value'")
            if not 0.0 <= value <= MAX_LOOP_MA:
                raise SensorFaultError(f"{where}: a loop current of {value:g} mA is outside 0..{MAX_LOOP_MA:g} mA")
        return Fault(mode, value, start, end)

    def _replace(self, key: Key, faults: tuple[Fault, ...]) -> None:
        with self._lock:
            table = dict(self._faults)
            if faults:
                table[key] = faults
            else:
                table.pop(key, None)
            self._faults = table
            self.none_set = not table


def _active(entries: tuple[Fault, ...], clock: Callable[[], float]) -> Fault | None:
    t: float | None = None
    for f in reversed(entries):  # the last one added wins
        if f.start_s == -math.inf and f.end_s == math.inf:
            return None if f.mode == "clear" else f
        if t is None:
            t = clock()
        if f.start_s <= t < f.end_s:
            return None if f.mode == "clear" else f
    return None


def _apply(f: Fault, kind: str, raw: float) -> float:
    mode = f.mode
    if mode == "open":
        if kind == "thermocouple":
            return math.nan
        if kind == "current":
            return 0.0
        if kind == "voltage":
            return FLOATING_INPUT_V
        mode = "freeze"  # an encoder without its A/B lines: the count stops
    if mode == "freeze":
        if f.held is None:
            f.held = raw  # one fault is read by one thread (or under the emulators' kiln lock)
        return f.held
    if mode == "offset":
        return raw + f.value
    return f.value  # current, value


def _natural(name: str) -> tuple:
    head = name.rstrip("0123456789")
    tail = name[len(head) :]
    return head, int(tail) if tail else -1


def _sample(names: list[str], n: int = 12) -> str:
    return ", ".join(names[:n]) + (f", ... ({len(names)} in all)" if len(names) > n else "")
