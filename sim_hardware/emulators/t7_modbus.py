"""A LabJack T7 on Modbus TCP, on the simulated kiln: pymodbus's server with the new
SimDevice/SimData register model (pymodbus >= 3.10; the `datastore` classes go away in 4.0).

The register map is kilnd's (drivers.labjack.registers), laid out as SimData blocks: pymodbus
itself answers exception 2 for unknown addresses and for writes to read-only registers. A
SimDevice action runs for every other FC3/FC16 request and is where the T7 comes alive:

  reads    advance the plant to now (`kiln.sync`, only the parts the request touches), then fill
           the live registers the request covers:
             AIN#            volts: voltage sources as is, loops mA * shunt_ohm / 1000, thermo-
                             couples (T - T_cjc) * a mean Seebeck coefficient of their type
             AIN#_EF_READ_A  the wired thermocouple's temperature when the channel's EF_INDEX is
                             a thermocouple type, in EF_CONFIG_A units (0 K, 1 degC, 2 degF);
                             -9999 with no thermocouple, no EF, or an open junction. A type that
                             differs from the wired one reads wrong, as it would on a real T7
             AIN#_EF_READ_B/C thermocouple volts / CJC temperature
             DIO#_EF_READ_A  the encoder count since quadrature was enabled on both phases
  writes   AIN#_EF_INDEX resets the channel's EF_CONFIG_A/B (0 = K, 60052) like a T7 does;
           DAC# drive the wired sink, clamped to the T7 DAC's 0-5 V; DIO#_EF_ENABLE/INDEX
           arm the quadrature counter.

Faults: latency_s delays the action (so requests rejected by the address check are answered at
once); mode "error" answers exception 4; "silent", "garbage" and "truncated" rewrite the reply
bytes in pymodbus's trace_packet hook (silent also fails the request first, so nothing a silent
request asked for takes effect). Garbage always has a non-zero protocol id, so it can never
happen to parse as a reply; truncated keeps the first half of the reply.

start() rebuilds the register map (a restarted emulator is a rebooted T7: configuration lost,
except the watchdog settings, which a T7 keeps in flash) and rebinds the port of the previous
start.

The T7's watchdog (sim_hardware.emulators.t7_watchdog): when enabled and no qualifying request
arrives for its timeout, the DACs it is set up for take their watchdog voltages and the wiring's
sink sees them at once (the drive amplifier gets the zero command); they stay there until
written again. The timer keeps running while the emulator is stopped (an unplugged cable does
not stop a T7), so a stopped emulator's DACs go safe at the deadline too. `writes` logs the
accepted writes as (address, registers), for tests of what a driver writes in what order.

While serving, a ticker advances the plant every `tick_s` as well. Catching the plant up costs
CPU time in proportion to the time it has to cover: without the ticker the first request after
a pause of a few seconds (daemon start-up, a reconnect backoff) would block this server past any
client's timeout. The same catch-up is done at start().
"""

from __future__ import annotations

import asyncio
import math
import os
import struct
import threading
import time
from collections import deque
from collections.abc import Callable

from pymodbus.constants import ExcCodes
from pymodbus.server import ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice

from drivers.labjack import registers as regmap
from sim_hardware.emulators.faults import Faults
from sim_hardware.emulators.t7_watchdog import T7Watchdog
from sim_hardware.wiring import Sink, Source, WallClockKiln

_F32 = struct.Struct(">f")
_U32 = struct.Struct(">I")
_HH = struct.Struct(">HH")
_DTYPES = {"FLOAT32": DataType.FLOAT32, "UINT32": DataType.UINT32, "UINT16": DataType.UINT16}
INVALID = regmap.INVALID_READING
DAC_RANGE_V = (0.0, 5.0)
AIN_RAIL_V = 10.5  # what an input driven past its range (or left floating) reads
# Mean Seebeck coefficients over each type's usual range, uV/degC: enough for plausible AIN
# volts and for a wrongly configured type to read visibly wrong.
SEEBECK_UV = {"B": 6.0, "C": 16.0, "E": 76.0, "J": 55.0, "K": 41.0, "N": 36.0, "R": 11.0, "S": 10.0, "T": 52.0}

_DEFAULTS = {  # power-up values of the families that are not zero
    ("AIN", "_EF_READ_A"): INVALID,
    ("AIN", "_NEGATIVE_CH"): regmap.NEGATIVE_CH_GND,
    ("AIN", "_RANGE"): 10.0,
}

Live = Callable[[list, int], None]  # (block registers, block start address) -> fills them


def _put_f32(regs: list, i: int, value: float) -> None:
    regs[i], regs[i + 1] = _HH.unpack(_F32.pack(value))


def _put_u32(regs: list, i: int, value: int) -> None:
    regs[i], regs[i + 1] = _HH.unpack(_U32.pack(value & 0xFFFFFFFF))


def _u32(regs: list, i: int) -> int:
    return (regs[i] << 16) | regs[i + 1]


def _f32(regs: list, i: int) -> float:
    return _F32.unpack(_HH.pack(regs[i], regs[i + 1]))[0]


def _addr(name: str) -> int:
    return regmap.lookup(name).address


def _units(t_c: float, units: int) -> float:
    if units == 1:
        return t_c
    if units == 0:
        return t_c + 273.15
    if units == 2:
        return t_c * 1.8 + 32.0
    return INVALID


class T7ModbusEmulator:
    def __init__(
        self,
        kiln: WallClockKiln,
        device: str,
        host: str = "127.0.0.1",
        port: int = 0,
        serial_number: int = 470012345,
        faults: Faults | None = None,
        tick_s: float | None = 0.05,
    ) -> None:
        self.kiln = kiln
        self.device = device
        self.host = host
        self.serial_number = serial_number
        self.faults = faults if faults is not None else Faults()
        self.tick_s = tick_s
        self._port = port
        self._cjc_c = float(kiln.wiring.cfg.thermal.ambient_c)  # the T7's own temperature
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._server: ModbusTcpServer | None = None
        self._live: dict[int, tuple[str, Live]] = {}  # register address -> (plant part, filler)
        self._sinks: dict[int, Sink] = {}  # DAC register address -> sink
        self._encoders: dict[int, tuple[int, Source]] = {}  # phase A DIO -> (phase B, source)
        self.watchdog = T7Watchdog()
        self.writes: deque[tuple[int, tuple[int, ...]]] = deque(maxlen=4096)
        self._wd_lock = threading.RLock()  # the watchdog from the server, ticker and offline timer
        self._offline: threading.Timer | None = None
        self._regs: list | None = None  # the register map of this boot, once a request showed it
        self._regs_start = 0
        self._pending_dacs: dict[int, float] = {}  # DAC address -> volts set before _regs was known
        self._wire()
        parts = {part for part, _ in self._live.values()} | ({"drive"} if self._sinks else set())
        self._parts = tuple(sorted(parts))  # what this device's wiring touches
        self._reset_state()

    # ----------------------------------------------------------------------- lifecycle
    @property
    def endpoint(self) -> str:
        return f"{self.host}:{self._port}"

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> str:
        if self.running:
            return self.endpoint
        self._end_offline()
        self._reset_state()
        loop = asyncio.new_event_loop()
        thread = threading.Thread(target=loop.run_forever, name=f"t7-modbus-{self.device}", daemon=True)
        thread.start()
        try:
            self._server, self._port = asyncio.run_coroutine_threadsafe(self._serve(), loop).result(5.0)
        except BaseException:
            loop.call_soon_threadsafe(loop.stop)
            thread.join(5.0)
            loop.close()
            raise
        self._loop, self._thread = loop, thread
        return self.endpoint

    def stop(self) -> None:
        loop, thread = self._loop, self._thread
        if loop is None or thread is None:
            return
        try:
            asyncio.run_coroutine_threadsafe(self._shutdown(), loop).result(5.0)
        finally:
            loop.call_soon_threadsafe(loop.stop)
            thread.join(5.0)
            loop.close()
            self._loop = self._thread = self._server = None
            self._start_offline()

    def __enter__(self) -> T7ModbusEmulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    async def _serve(self) -> tuple[ModbusTcpServer, int]:
        self._sync()  # catch up on the time this emulator was stopped
        with self._wd_lock:
            self.watchdog.boot(time.monotonic())
        server = ModbusTcpServer(self._build_device(), address=(self.host, self._port), trace_packet=self._trace_packet)
        await server.serve_forever(background=True)
        if self.tick_s:
            asyncio.get_running_loop().create_task(self._tick(self.tick_s))
        return server, server.transport.sockets[0].getsockname()[1]

    def _sync(self) -> None:
        if self._parts:
            with self.kiln.lock:
                self.kiln.sync(time.monotonic(), self._parts)

    async def _tick(self, period: float) -> None:
        while True:
            await asyncio.sleep(period)
            self._poll_watchdog(time.monotonic())
            self._sync()

    # ------------------------------------------------------------------------ watchdog
    def _poll_watchdog(self, now: float) -> None:
        """Run the watchdog's actions if its timer ran out by `now`."""
        with self._wd_lock:
            at = self.watchdog.expired(now)
            if at is None:
                return
            actions = self.watchdog.fire(at)
            while (again := self.watchdog.expired(now)) is not None:  # a long gap: more expiries
                self.watchdog.fire(again)  # set the same DACs again
            with self.kiln.lock:
                if self._sinks:
                    self.kiln.sync(at, ("drive",))  # the plant had the old command up to `at`
                for n, volts in actions:
                    self._set_dac(regmap.lookup(f"DAC{n}").address, volts)

    def _set_dac(self, address: int, volts: float) -> None:
        if self._regs is not None:
            _put_f32(self._regs, address - self._regs_start, volts)
        else:
            self._pending_dacs[address] = volts
        sink = self._sinks.get(address)
        if sink is not None:
            lo, hi = DAC_RANGE_V
            sink.write(min(hi, max(lo, volts)))

    def _start_offline(self) -> None:
        """Stopped: keep the watchdog's timer running until its next expiry."""
        with self._wd_lock:
            d = self.watchdog.deadline if self.watchdog.enabled else None
            if d is None:
                return
            self._offline = threading.Timer(max(0.0, d - time.monotonic()), self._offline_expiry)
            self._offline.daemon = True
            self._offline.start()

    def _offline_expiry(self) -> None:
        with self._wd_lock:
            if self._offline is not None and not self.running:
                self._regs = None  # this boot's registers are gone; only the sinks matter now
                self._poll_watchdog(time.monotonic())

    def _end_offline(self) -> None:
        with self._wd_lock:
            timer, self._offline = self._offline, None
            if timer is not None:
                timer.cancel()
            self._regs = None
            self._poll_watchdog(time.monotonic())  # a deadline that passed while stopped
            self._pending_dacs.clear()  # a reboot starts with a fresh register map

    async def _shutdown(self) -> None:
        if self._server is not None:
            await self._server.shutdown()  # closes the listener and every client connection
        pending = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
        for t in pending:
            t.cancel()
        await asyncio.gather(*pending, return_exceptions=True)

    # --------------------------------------------------------------------- register map
    def _build_device(self) -> SimDevice:
        blocks = []
        for fam in regmap.FAMILIES:
            value = _DEFAULTS.get((fam.prefix, fam.suffix), 0.0 if fam.dtype == "FLOAT32" else 0)
            blocks.append(
                SimData(
                    address=fam.base,
                    count=len(fam.channels),
                    values=value,
                    datatype=_DTYPES[fam.dtype],
                    readonly=not fam.writable,
                )
            )
        singles = {
            "TEST_FLOAT32": regmap.TEST_FLOAT32_VALUE,
            "PRODUCT_ID": regmap.PRODUCT_ID_T7,
            "SERIAL_NUMBER": self.serial_number,
        }
        for reg in regmap.WATCHDOG_REGISTERS:  # from "flash": they survive a reboot
            v = self.watchdog.flash[reg.name]
            singles[reg.name] = float(v) if reg.dtype == "FLOAT32" else int(v)
        for name, value in singles.items():
            reg = regmap.lookup(name)
            blocks.append(
                SimData(address=reg.address, values=value, datatype=_DTYPES[reg.dtype], readonly=not reg.writable)
            )
        # id 0: answer any unit id, as a T7 does.
        return SimDevice(id=0, simdata=blocks, action=self._action)

    def _reset_state(self) -> None:
        self._read_plans: dict[tuple[int, int], tuple[tuple[str, ...], list[Live]]] = {}
        self._write_plans: dict[tuple[int, int], list[tuple[str, int, int]]] = {}
        self._quad_zero: dict[int, int] = {}  # phase A DIO -> count when quadrature was armed

    def _wire(self) -> None:
        w = self.kiln.wiring
        for channel in w.channels(self.device):
            src, sink = w.source(self.device, channel), w.sink(self.device, channel)
            if channel.startswith("AIN") and src is not None:
                self._wire_ain(regmap.channel_number(channel, "AIN"), src)
            elif channel.startswith("DIO") and src is not None and src.kind == "counter":
                a = regmap.channel_number(channel, "DIO")
                b = regmap.QUADRATURE_PAIRS.get(a)
                if b is None:
                    raise ValueError(f"{self.device}:{channel} cannot be a quadrature phase A")
                self._encoders[a] = (b, src)
                self._live[_addr(f"DIO{a}_EF_READ_A")] = (src.part, self._quad_filler(a, b, src))
            elif channel.startswith("DAC") and sink is not None:
                self._sinks[_addr(channel)] = sink

    def _wire_ain(self, ch: int, src: Source) -> None:
        self._live[_addr(f"AIN{ch}")] = (src.part, self._volts_filler(ch, src))
        if ch < 150:
            for suffix in ("_EF_READ_A", "_EF_READ_B", "_EF_READ_C"):
                self._live[_addr(f"AIN{ch}{suffix}")] = (src.part, self._ef_filler(ch, suffix, src))

    # ----------------------------------------------------------------------- live values
    def _tc_volts(self, src: Source, t_c: float) -> float:
        return (t_c - self._cjc_c) * SEEBECK_UV[src.point.params.get("tc", "K")] * 1e-6

    def _volts_filler(self, ch: int, src: Source) -> Live:
        a = _addr(f"AIN{ch}")
        kind = src.kind
        shunt = src.point.params.get("shunt_ohm")

        def fill(regs: list, start: int) -> None:
            raw = src.read()
            if kind == "voltage":
                v = raw
            elif kind == "current":
                # No shunt: the loop drives the high-impedance input to the rail.
                v = raw * shunt / 1000.0 if shunt else AIN_RAIL_V
            elif kind == "thermocouple":
                v = self._tc_volts(src, raw) if math.isfinite(raw) else AIN_RAIL_V
            else:
                v = 0.0
            _put_f32(regs, a - start, v if math.isfinite(v) else AIN_RAIL_V)

        return fill

    def _ef_filler(self, ch: int, suffix: str, src: Source) -> Live:
        a = _addr(f"AIN{ch}{suffix}")
        i_index, i_units = _addr(f"AIN{ch}_EF_INDEX"), _addr(f"AIN{ch}_EF_CONFIG_A")
        is_tc = src.kind == "thermocouple"
        wired_s = SEEBECK_UV[src.point.params.get("tc", "K")] if is_tc else 0.0
        cjc = self._cjc_c

        def fill(regs: list, start: int) -> None:
            configured = regmap.EF_INDEX_TC.get(_u32(regs, i_index - start))
            v = INVALID
            if is_tc and configured is not None:
                units = _u32(regs, i_units - start)
                if suffix == "_EF_READ_C":
                    v = _units(cjc, units)
                else:
                    t = src.read()
                    if math.isfinite(t):
                        if suffix == "_EF_READ_B":
                            v = (t - cjc) * wired_s * 1e-6
                        else:  # the T7 linearises the volts with the type it was told
                            v = _units(cjc + (t - cjc) * wired_s / SEEBECK_UV[configured], units)
            _put_f32(regs, a - start, v)

        return fill

    def _quad_armed(self, regs: list, start: int, a: int, b: int) -> bool:
        return all(
            _u32(regs, _addr(f"DIO{d}_EF_INDEX") - start) == regmap.EF_QUADRATURE
            and _u32(regs, _addr(f"DIO{d}_EF_ENABLE") - start) == 1
            for d in (a, b)
        )

    def _quad_filler(self, a: int, b: int, src: Source) -> Live:
        addr = _addr(f"DIO{a}_EF_READ_A")

        def fill(regs: list, start: int) -> None:
            zero = self._quad_zero.get(a)
            _put_u32(regs, addr - start, 0 if zero is None else int(src.read()) - zero)

        return fill

    # -------------------------------------------------------------------------- requests
    async def _action(
        self, function_code: int, start: int, address: int, count: int, regs: list, values: list | None
    ) -> ExcCodes | None:
        f = self.faults
        if f.latency_s > 0.0:
            await asyncio.sleep(f.latency_s)
        if f.mode in ("error", "silent"):  # silent: the reply is dropped in _trace_packet
            return ExcCodes.DEVICE_FAILURE
        if self._regs is None:
            self._adopt(regs, start)
        wd = self.watchdog
        if values is not None and wd.touches(address, len(values)) and not wd.allows(address, values):
            return ExcCodes.DEVICE_FAILURE  # a T7: SWDT_ENABLED, disable the watchdog first
        now = time.monotonic()
        if values is None:
            self._on_read(now, start, address, count, regs)
        else:
            self._on_write(now, start, address, values, regs)
        return None

    def _on_read(self, now: float, start: int, address: int, count: int, regs: list) -> None:
        plan = self._read_plans.get((address, count))
        if plan is None:
            plan = self._read_plans[(address, count)] = self._plan_read(address, count)
        parts, fills = plan
        if not fills:
            return
        with self.kiln.lock:
            self.kiln.sync(now, parts)
            for fill in fills:
                fill(regs, start)

    def _plan_read(self, address: int, count: int) -> tuple[tuple[str, ...], list[Live]]:
        if len(self._read_plans) > 1024:  # bounded: a client could ask for any span
            self._read_plans.clear()
        parts: set[str] = set()
        fills: list[Live] = []
        seen: set[int] = set()
        for a in range(address, address + count):
            reg = regmap.covering(a)
            if reg is None or reg.address in seen or reg.address not in self._live:
                continue
            seen.add(reg.address)
            part, fill = self._live[reg.address]
            parts.add(part)
            fills.append(fill)
        return tuple(sorted(parts)), fills

    def _adopt(self, regs: list, start: int) -> None:
        """The register map of this boot, seen for the first time: DACs the watchdog set before."""
        with self._wd_lock:
            self._regs, self._regs_start = regs, start
            for a, volts in self._pending_dacs.items():
                _put_f32(regs, a - start, volts)
            self._pending_dacs.clear()

    def _on_write(self, now: float, start: int, address: int, values: list, regs: list) -> None:
        # Store first so the effects below see the new values (pymodbus stores them again).
        regs[address - start : address - start + len(values)] = values
        self.writes.append((address, tuple(values)))
        if self.watchdog.touches(address, len(values)):

            def read(name: str) -> float:
                reg = regmap.lookup(name)
                i = reg.address - start
                return _f32(regs, i) if reg.dtype == "FLOAT32" else _u32(regs, i)

            with self._wd_lock:
                self.watchdog.written(now, address, len(values), read)
        key = (address, len(values))
        plan = self._write_plans.get(key)
        if plan is None:
            plan = self._write_plans[key] = self._plan_write(address, len(values))
        if not plan:
            return
        with self.kiln.lock:
            for what, a, b in plan:
                if what == "ef_index":  # a, b: the channel's EF_CONFIG_A and _B
                    _put_u32(regs, a - start, 0)
                    _put_u32(regs, b - start, regmap.CJC_TEMPERATURE_DEVICE_K)
                elif what == "dac":
                    self.kiln.sync(now, ("drive",))  # the plant integrates the old command to now
                    lo, hi = DAC_RANGE_V
                    v = _f32(regs, a - start)
                    self._sinks[a].write(min(hi, max(lo, v)) if math.isfinite(v) else lo)
                elif what == "dio":
                    self._rearm(now, regs, start)

    def _plan_write(self, address: int, n: int) -> list[tuple[str, int, int]]:
        if len(self._write_plans) > 1024:
            self._write_plans.clear()
        plan: list[tuple[str, int, int]] = []
        dio = False
        for a in range(address, address + n):
            reg = regmap.register_at(a)
            if reg is None:
                continue
            if reg.name.startswith("AIN") and reg.name.endswith("_EF_INDEX"):
                ain = reg.name[: -len("_EF_INDEX")]
                plan.append(("ef_index", _addr(f"{ain}_EF_CONFIG_A"), _addr(f"{ain}_EF_CONFIG_B")))
            elif a in self._sinks:
                plan.append(("dac", a, 0))
            elif reg.name.startswith("DIO") and not dio:
                dio = True  # one re-check of every encoder covers the whole write
                plan.append(("dio", a, 0))
        return plan

    def _rearm(self, now: float, regs: list, start: int) -> None:
        """Quadrature counts from zero when both phases become armed; disarming stops it."""
        for a, (b, src) in self._encoders.items():
            armed = self._quad_armed(regs, start, a, b)
            if armed and a not in self._quad_zero:
                self.kiln.sync(now, (src.part,))
                self._quad_zero[a] = int(src.read())
            elif not armed:
                self._quad_zero.pop(a, None)

    def _trace_packet(self, sending: bool, data: bytes) -> bytes:
        if not sending:
            # A request arrived: a timer that ran out before it acts first, then (normal mode)
            # the request clears it.
            now = time.monotonic()
            self._poll_watchdog(now)
            with self._wd_lock:
                self.watchdog.received(now)
            return data
        mode = self.faults.mode
        if mode == "silent":
            return b""
        if mode == "garbage":
            junk = bytearray(os.urandom(len(data)))
            junk[2] |= 0x80  # protocol id != 0: random, yet never a valid Modbus TCP frame
            return bytes(junk)
        if mode == "truncated":
            return data[: max(1, len(data) // 2)]
        return data
