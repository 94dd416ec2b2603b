"""LabJack T7 driver: thermocouples (extended features), AIN volts, a quadrature encoder and DAC
outputs, over Modbus TCP or LJM behind one small transport interface.

A transport reads and writes batches of register names (LJM's vocabulary) as floats, the way
LJM's eReadNames/eWriteNames do; batches are prepared once at open, so a cycle is the
transactions plus a short loop of scalings:

    ModbusTransport  drivers.modbus.client; a read batch becomes the fewest FC3 reads (registers
                     planner), each decoded by one precompiled struct
    LjmTransport     labjack.ljm (imported only here, at open); one eReadNames per batch, which
                     LJM packs into as few packets as the connection allows

open() configures the device in three ordered steps, because writing AIN#_EF_INDEX resets the
channel's EF_CONFIG registers and a DIO's EF_INDEX may only change while its EF is disabled:
    1. AIN#_NEGATIVE_CH, AIN#_RANGE;  DIO#_EF_ENABLE = 0 (both phases)
    2. AIN#_EF_INDEX (thermocouple type);  DIO#_EF_INDEX = 10 (quadrature, both phases)
    3. AIN#_EF_CONFIG_A = 1 (deg C), AIN#_EF_CONFIG_B = 60052 (CJC: TEMPERATURE_DEVICE_K);
       DIO#_EF_ENABLE = 1 (both phases)
each step one batch (one eWriteNames, or FC16 writes of contiguous registers),
after checking TEST_FLOAT32 (word order) and PRODUCT_ID. A driver that writes DACs then sets up
the T7's own watchdog (drivers.labjack.watchdog: disabled, configured, enabled, each a batch, and
only when the device's settings differ), so the DACs go to their zero command by themselves if
the daemon stops talking; in strict mode write() also clears it every timeout/4. A quadrature
pair that is already counting (EF_INDEX 10 and enabled on both phases) is left alone: re-arming
zeroes the count, so a reconnect after a network dropout keeps the count continuous; after a T7
reboot it restarts.

A point the T7 cannot serve (a 4-20 mA loop without shunt_ohm, an AIN that is not a Mux80
positive channel, an unknown kind, ...) is the user's wiring, not a device fault: the driver
raises T7ConfigError, both a DeviceError and a ValueError, naming the point, when it is built,
so the daemon refuses to start instead of retrying the open forever.

Choices a reader should know:
- Thermocouples on Mux80 channels are read differentially (negative = positive + 8), on built-in
  channels single-ended (AIN#_NEGATIVE_CH = 199); other inputs single-ended.
- Batched reads pass over gaps of unconfigured EF_READ registers (cheap; -9999 on a T7) but
  never over AIN# registers, whose every read is an ADC conversion. `max_gap=0` turns gap
  merging off.
- The T7's DAC0/DAC1 output 0-5 V: a negative command comes out as 0 V.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

from drivers.base import DeviceError
from drivers.labjack import registers as regmap
from drivers.labjack.watchdog import T7Watchdog
from drivers.modbus import framing
from drivers.modbus.client import ModbusClient
from drivers.modbus.framing import ModbusError
from kilnd.config.base import Device
from kilnd.io import scaling
from kilnd.signals.points import Point

DAC_MAX_V = 5.0
LJM_TC_NO_READING = 2584  # LJM error for a frame without a valid thermocouple reading
_TWO_31, _TWO_32 = 2**31, 2**32


class T7ConfigError(DeviceError, ValueError):
    """A point or setting the T7 cannot serve: a configuration mistake, named precisely."""


# ------------------------------------------------------------------------------ transports
class Transport(Protocol):
    label: str

    def open(self) -> None: ...

    def close(self) -> None: ...

    def prepare_read(self, names: Sequence[str]) -> object: ...

    def read(self, batch: object, out: list[float]) -> None:
        """Fill out[i] with the value of names[i] of the prepared batch. Raises DeviceError."""

    def prepare_write(self, names: Sequence[str]) -> object: ...

    def write(self, batch: object, values: Sequence[float]) -> None:
        """Write values[i] to names[i] of the prepared batch. Raises DeviceError."""


def _lookup_all(names: Sequence[str]) -> list[regmap.Register]:
    try:
        return [regmap.lookup(n) for n in names]
    except regmap.UnknownRegister as exc:
        raise DeviceError(str(exc)) from None


@dataclass(frozen=True)
class _ModbusRead:
    # (address, count, decoder of the whole span, out index of each decoded value)
    spans: tuple[tuple[int, int, struct.Struct, tuple[int, ...]], ...]
    dups: tuple[tuple[int, int], ...]  # (source index, copy-to index) for names asked twice


@dataclass(frozen=True)
class _ModbusWrite:
    # (address, encoder of the span, value index per slot, whether each slot is an integer)
    spans: tuple[tuple[int, struct.Struct, tuple[int, ...], tuple[bool, ...]], ...]


class ModbusTransport:
    def __init__(self, host: str, port: int, timeout_s: float, label: str = "", max_gap: int = 32) -> None:
        self.host, self.port, self.timeout_s = host, port, timeout_s
        self.label = label or f"T7 {host}:{port}"
        self.max_gap = max_gap
        self._client: ModbusClient | None = None
        self.transactions = 0  # FC3/FC16 transactions so far (for measurement and tests)

    def open(self) -> None:
        self.close()
        client = ModbusClient(self.host, self.port, self.timeout_s)
        try:
            client.connect()
        except ModbusError as exc:
            raise DeviceError(f"{self.label}: {exc}") from exc
        self._client = client

    def close(self) -> None:
        client, self._client = self._client, None
        if client is not None:
            client.close()

    def prepare_read(self, names: Sequence[str]) -> _ModbusRead:
        regs = _lookup_all(names)
        first: dict[int, int] = {}
        dups = []
        for i, r in enumerate(regs):
            if r.address in first:
                dups.append((first[r.address], i))
            else:
                first[r.address] = i
        spans = []
        for span in regmap.plan_reads(regs, max_gap=self.max_gap):
            fmt, pos = [">"], span.address
            for r in span.registers:
                if r.address > pos:
                    fmt.append(f"{2 * (r.address - pos)}x")  # gap registers: skipped bytes
                fmt.append(framing.CODES[r.dtype])
                pos = r.address + r.width
            st = struct.Struct("".join(fmt))
            spans.append((span.address, span.count, st, tuple(first[r.address] for r in span.registers)))
        return _ModbusRead(tuple(spans), tuple(dups))

    def read(self, batch: _ModbusRead, out: list[float]) -> None:
        client = self._require()
        try:
            for address, count, st, idx in batch.spans:
                self.transactions += 1
                vals = st.unpack(client.read_holding(address, count))
                for j, v in zip(idx, vals):
                    out[j] = v
        except ModbusError as exc:
            raise DeviceError(f"{self.label}: {exc}") from exc
        for src, dst in batch.dups:
            out[dst] = out[src]

    def prepare_write(self, names: Sequence[str]) -> _ModbusWrite:
        regs = _lookup_all(names)
        try:
            planned = regmap.plan_writes(regs)
        except ValueError as exc:
            raise DeviceError(f"{self.label}: {exc}") from None
        index = {r.address: i for i, r in enumerate(regs)}
        spans = []
        for span in planned:
            st = struct.Struct(">" + "".join(framing.CODES[r.dtype] for r in span.registers))
            spans.append(
                (
                    span.address,
                    st,
                    tuple(index[r.address] for r in span.registers),
                    tuple(r.dtype != "FLOAT32" for r in span.registers),
                )
            )
        return _ModbusWrite(tuple(spans))

    def write(self, batch: _ModbusWrite, values: Sequence[float]) -> None:
        client = self._require()
        try:
            for address, st, idx, integer in batch.spans:
                args = [round(values[i]) if is_int else values[i] for i, is_int in zip(idx, integer)]
                self.transactions += 1
                client.write_multiple(address, st.pack(*args))
        except struct.error as exc:
            raise DeviceError(f"{self.label}: value out of range for its register: {exc}") from exc
        except ModbusError as exc:
            raise DeviceError(f"{self.label}: {exc}") from exc

    def _require(self) -> ModbusClient:
        if self._client is None or not self._client.connected:
            raise DeviceError(f"{self.label}: not connected")
        return self._client


@dataclass(frozen=True)
class _LjmBatch:
    names: list[str]
    frame_by_address: dict[int, int] = field(default_factory=dict)  # Modbus address -> frame
    tolerant: frozenset[int] = frozenset()  # frames where LJM error 2584 means "no reading"


class LjmTransport:
    """labjack.ljm, imported at open so kilnd runs where the native LJM library is absent."""

    def __init__(self, connection: str, identifier: str, timeout_s: float, label: str = "") -> None:
        self.connection, self.identifier, self.timeout_s = connection, identifier, timeout_s
        self.label = label or f"T7 {connection}:{identifier}"
        self._ljm = None
        self._handle: int | None = None

    def open(self) -> None:
        self.close()
        try:
            from labjack import ljm
        except ImportError as exc:
            raise DeviceError(
                f"{self.label}: transport 'ljm' needs the labjack-ljm package and "
                f"LabJack's native LJM library ({exc}); or use 'modbus-tcp'"
            ) from exc
        self._ljm = ljm
        try:
            # A library-wide setting (all LJM handles in this process share it). 0 would mean
            # "wait forever", which the timeout_s > 0 validation of the config rules out.
            ljm.writeLibraryConfigS("LJM_SEND_RECEIVE_TIMEOUT_MS", self.timeout_s * 1000.0)
            self._handle = ljm.openS("T7", self.connection, self.identifier)
        except ljm.LJMError as exc:
            raise DeviceError(f"{self.label}: cannot open: {exc}") from exc

    def close(self) -> None:
        handle, self._handle = self._handle, None
        if handle is not None and self._ljm is not None:
            try:
                self._ljm.close(handle)
            except Exception:  # close never raises, whatever state LJM is in
                pass

    def prepare_read(self, names: Sequence[str]) -> _LjmBatch:
        regs = _lookup_all(names)
        by_addr: dict[int, int] = {}
        for i, r in enumerate(regs):
            by_addr.setdefault(r.address, i)
        tolerant = frozenset(i for i, n in enumerate(names) if n.startswith("AIN") and n.endswith("_EF_READ_A"))
        return _LjmBatch(list(names), by_addr, tolerant)

    def read(self, batch: _LjmBatch, out: list[float]) -> None:
        ljm, handle = self._ljm, self._require()
        try:
            out[:] = ljm.eReadNames(handle, len(batch.names), batch.names)
        except ljm.LJMError as exc:
            if getattr(exc, "errorCode", None) != LJM_TC_NO_READING:
                raise DeviceError(f"{self.label}: {exc}") from exc
            self._read_around(batch, out, exc)

    def _read_around(self, batch: _LjmBatch, out: list[float], exc: Exception) -> None:
        """LJM stops a multi-frame read at the first frame in error. When that frame is a
        thermocouple without a valid reading, mark it -9999 and read the others again."""
        ljm, handle = self._ljm, self._require()
        skip: set[int] = set()
        while True:
            k = batch.frame_by_address.get(getattr(exc, "errorAddress", None))
            if k is None or k not in batch.tolerant or k in skip:
                raise DeviceError(f"{self.label}: {exc}") from exc
            skip.add(k)
            keep = [i for i in range(len(batch.names)) if i not in skip]
            try:
                vals = ljm.eReadNames(handle, len(keep), [batch.names[i] for i in keep]) if keep else []
            except ljm.LJMError as again:
                if getattr(again, "errorCode", None) != LJM_TC_NO_READING:
                    raise DeviceError(f"{self.label}: {again}") from again
                exc = again
                continue
            for i, v in zip(keep, vals):
                out[i] = v
            for i in skip:
                out[i] = regmap.INVALID_READING
            return

    def prepare_write(self, names: Sequence[str]) -> list[str]:
        for r in _lookup_all(names):
            if not r.writable:
                raise DeviceError(f"{self.label}: {r.name} is read-only")
        return list(names)

    def write(self, batch: list[str], values: Sequence[float]) -> None:
        ljm, handle = self._ljm, self._require()
        try:
            ljm.eWriteNames(handle, len(batch), batch, [float(v) for v in values])
        except ljm.LJMError as exc:
            raise DeviceError(f"{self.label}: {exc}") from exc

    def _require(self) -> int:
        if self._handle is None:
            raise DeviceError(f"{self.label}: not open")
        return self._handle


# ---------------------------------------------------------------------------------- driver
Converter = Callable[[float], tuple[float, int]]


def _tc(raw: float) -> tuple[float, int]:
    return scaling.thermocouple(raw)


def _encoder(raw: float) -> tuple[float, int]:
    if not math.isfinite(raw):
        return math.nan, scaling.BAD
    v = int(raw)
    if v >= _TWO_31:  # a two's complement count in a UINT32 register
        v -= _TWO_32
    return float(v), scaling.GOOD


@dataclass
class _Plan:
    read_names: list[str]
    converters: list[Converter]
    steps: list[dict[str, float]]  # ordered configuration writes
    quadrature: list[tuple[int, int]]  # (phase A, phase B) DIO pairs, armed at open if need be
    out_names: list[str]
    out_converters: list[Callable[[float], float]]


class T7Driver:
    def __init__(
        self, name: str, settings: Device, inputs: list[Point], outputs: list[Point], *, max_gap: int = 32
    ) -> None:
        self.name = name
        self.settings = settings
        self.inputs = list(inputs)
        self.outputs = list(outputs)
        self.max_gap = max_gap
        if settings.transport not in ("modbus-tcp", "ljm"):
            raise T7ConfigError(
                f"{name}: transport {settings.transport!r} cannot reach a LabJack T7 "
                "(set transport = 'modbus-tcp' or 'ljm')"
            )
        self.serial_number: int | None = None
        self.transport: Transport | None = None
        self._plan = self._compile()  # raises T7ConfigError
        self.watchdog = self._watchdog()
        self._read_batch: object = None
        self._write_batch: object = None
        self._raw = [0.0] * len(self.inputs)
        self._out_raw = [0.0] * len(self.outputs)

    # ---------------------------------------------------------------------------- open
    def open(self) -> None:
        self.close()
        plan = self._plan
        t = self._make_transport()
        try:
            t.open()
            self._identify(t)
            steps = [dict(s) for s in plan.steps]
            for a, b in self._unarmed(t, plan.quadrature):
                for d in (a, b):
                    steps[0][f"DIO{d}_EF_ENABLE"] = 0
                    steps[1][f"DIO{d}_EF_INDEX"] = regmap.EF_QUADRATURE
                    steps[2][f"DIO{d}_EF_ENABLE"] = 1
            for step in steps:
                if step:
                    t.write(t.prepare_write(list(step)), list(step.values()))
            if self.watchdog is not None:
                self.watchdog.configure(t, time.monotonic())
            self._read_batch = t.prepare_read(plan.read_names) if plan.read_names else None
            self._write_batch = t.prepare_write(plan.out_names) if plan.out_names else None
        except BaseException:
            t.close()
            raise
        self.transport = t

    def _watchdog(self) -> T7Watchdog | None:
        """The watchdog of a driver that writes DACs: each goes to its output's zero_v."""
        if not self.outputs:
            return None  # an input-only driver (the thermal task's) leaves the watchdog alone
        dacs = {regmap.channel_number(p.channel, "DAC"): float(p.params.get("zero_v", 0.0)) for p in self.outputs}
        return T7Watchdog(self.name, self.settings.watchdog_s, self.settings.watchdog_strict, dacs)

    def _make_transport(self) -> Transport:
        s = self.settings
        if s.transport == "modbus-tcp":
            return ModbusTransport(
                s.host or "", s.port, s.timeout_s, f"{self.name} (modbus-tcp {s.host}:{s.port})", self.max_gap
            )
        return LjmTransport(s.connection, s.identifier, s.timeout_s, f"{self.name} (ljm {s.connection} {s.identifier})")

    def _identify(self, t: Transport) -> None:
        out = [0.0, 0.0, 0.0]
        t.read(t.prepare_read(["TEST_FLOAT32", "PRODUCT_ID", "SERIAL_NUMBER"]), out)
        test, product, serial = out
        # Word order first: with swapped words PRODUCT_ID would be nonsense too.
        if test != regmap.TEST_FLOAT32_VALUE:
            raise DeviceError(
                f"{self.name}: TEST_FLOAT32 reads {test!r}, expected -9999.0: the "
                "32-bit word order is wrong (a T7 sends the high word first)"
            )
        if product != regmap.PRODUCT_ID_T7:
            raise DeviceError(f"{self.name}: PRODUCT_ID is {product:g}, expected 7: not a LabJack T7")
        self.serial_number = int(serial)

    @staticmethod
    def _unarmed(t: Transport, pairs: list[tuple[int, int]]) -> list[tuple[int, int]]:
        if not pairs:
            return []
        names = [f"DIO{d}_EF_{k}" for a, b in pairs for d in (a, b) for k in ("INDEX", "ENABLE")]
        out = [0.0] * len(names)
        t.read(t.prepare_read(names), out)
        state = dict(zip(names, out))

        def armed(d: int) -> bool:
            return state[f"DIO{d}_EF_INDEX"] == regmap.EF_QUADRATURE and state[f"DIO{d}_EF_ENABLE"] == 1

        return [(a, b) for a, b in pairs if not (armed(a) and armed(b))]

    # ------------------------------------------------------------------------- compile
    def _compile(self) -> _Plan:
        steps: list[dict[str, float]] = [{}, {}, {}]
        quadrature: list[tuple[int, int]] = []
        read_names: list[str] = []
        convs: list[Converter] = []

        def config(step: int, name: str, value: float, p: Point) -> None:
            old = steps[step].get(name)
            if old is not None and old != value:
                raise T7ConfigError(
                    f"{self.name}: point '{p.signal}' needs {name} = {value:g} but "
                    f"another point on the device needs {old:g}"
                )
            steps[step][name] = value

        for p in self.inputs:
            try:
                name, conv = self._input(p, config, quadrature)
            except T7ConfigError:
                raise
            except (ValueError, KeyError) as exc:
                raise T7ConfigError(f"{self.name}: point '{p.signal}' on {p.channel}: {exc}") from None
            read_names.append(name)
            convs.append(conv)
        out_names, out_convs = [], []
        for p in self.outputs:
            try:
                name, oconv = self._output(p)
            except (ValueError, KeyError) as exc:
                raise T7ConfigError(f"{self.name}: point '{p.signal}' on {p.channel}: {exc}") from None
            out_names.append(name)
            out_convs.append(oconv)
        if len(set(out_names)) != len(out_names):
            raise T7ConfigError(f"{self.name}: two outputs on one DAC")
        used = [d for pair in quadrature for d in pair]
        if len(set(used)) != len(used):
            raise T7ConfigError(f"{self.name}: two encoders share a DIO")
        return _Plan(read_names, convs, steps, quadrature, out_names, out_convs)

    def _input(
        self, p: Point, config: Callable[[int, str, float, Point], None], quadrature: list[tuple[int, int]]
    ) -> tuple[str, Converter]:
        kind = p.kind
        if kind == "thermocouple":
            ch = self._ain(p.channel)
            if ch not in range(150):
                raise ValueError("thermocouple extended features exist on AIN0-149 only")
            tc = p.params.get("tc", "K")
            if tc not in regmap.TC_EF_INDEX:
                raise ValueError(
                    f"thermocouple type {tc!r} is not one the T7 knows ({', '.join(sorted(regmap.TC_EF_INDEX))})"
                )
            neg = regmap.mux80_negative(ch) if ch in regmap.MUX80_CHANNELS else regmap.NEGATIVE_CH_GND
            a = f"AIN{ch}"
            config(0, f"{a}_NEGATIVE_CH", neg, p)
            config(0, f"{a}_RANGE", regmap.TC_RANGE_V, p)
            config(1, f"{a}_EF_INDEX", regmap.TC_EF_INDEX[tc], p)
            config(2, f"{a}_EF_CONFIG_A", regmap.TC_UNITS_C, p)
            config(2, f"{a}_EF_CONFIG_B", regmap.CJC_TEMPERATURE_DEVICE_K, p)
            return f"{a}_EF_READ_A", _tc
        if kind == "current_4_20":
            ch = self._ain(p.channel)
            shunt = p.params.get("shunt_ohm")
            if shunt is None:
                raise ValueError(
                    "a 4-20 mA loop on a T7 is read as the voltage across a shunt: set its shunt_ohm in the config"
                )
            low, high = float(p.params["low"]), float(p.params["high"])
            ma_per_v = 1000.0 / float(shunt)
            # Size the range for 24 mA: NE 43 failure currents must still read, not clip.
            config(0, f"AIN{ch}_RANGE", regmap.range_for(0.024 * float(shunt)), p)
            config(0, f"AIN{ch}_NEGATIVE_CH", regmap.NEGATIVE_CH_GND, p)
            return f"AIN{ch}", lambda v: scaling.current_to_value(v * ma_per_v, low, high)
        if kind == "analog":
            ch = self._ain(p.channel)
            scale, offset = float(p.params["scale"]), float(p.params["offset_v"])
            config(0, f"AIN{ch}_RANGE", 10.0, p)
            config(0, f"AIN{ch}_NEGATIVE_CH", regmap.NEGATIVE_CH_GND, p)
            return f"AIN{ch}", lambda v: scaling.analog(v, scale, offset)
        if kind == "encoder":
            a = regmap.channel_number(p.channel, "DIO")
            b = regmap.QUADRATURE_PAIRS.get(a)
            if b is None:
                raise ValueError("quadrature needs phase A on DIO0, DIO2 or DIO6 (B on the next DIO)")
            if (a, b) not in quadrature:  # the same encoder read twice is fine
                quadrature.append((a, b))
            return f"DIO{a}_EF_READ_A", _encoder
        raise ValueError(f"a T7 driver cannot read points of kind {kind!r}")

    @staticmethod
    def _ain(channel: str) -> int:
        ch = regmap.channel_number(channel, "AIN")
        if not (ch <= 13 or 16 <= ch <= 127):
            raise ValueError("a T7 has AIN0-13 and extended channels AIN16-127")
        return ch

    def _output(self, p: Point) -> tuple[str, Callable[[float], float]]:
        if p.kind != "analog_out":
            raise ValueError(f"a T7 driver cannot write points of kind {p.kind!r}")
        n = regmap.channel_number(p.channel, "DAC")
        if n not in (0, 1):
            raise ValueError("a T7 has DAC0 and DAC1")
        fs, fs_v = float(p.params["full_scale"]), float(p.params["full_scale_v"])
        zero = float(p.params.get("zero_v", 0.0))
        if zero - fs_v < 0.0 or zero + fs_v > DAC_MAX_V:
            raise ValueError(
                f"{p.signal}: zero_v {zero:g} V +- full_scale_v {fs_v:g} V leaves the T7 DAC's "
                f"0-{DAC_MAX_V:g} V (a bipolar command: zero_v = full_scale_v = {DAC_MAX_V / 2:g})"
            )
        return f"DAC{n}", lambda v: scaling.analog_out(v, fs, fs_v, zero)

    # ------------------------------------------------------------------------ cyclic
    def read(self, values: list[float], quality: list[int]) -> None:
        t = self.transport
        if t is None:
            raise DeviceError(f"{self.name}: not open")
        if self._read_batch is None:
            return
        raw = self._raw
        try:
            t.read(self._read_batch, raw)
        except DeviceError:
            self.close()
            raise
        convs = self._plan.converters  # type: ignore[union-attr]
        for i in range(len(convs)):
            values[i], quality[i] = convs[i](raw[i])

    def write(self, values: list[float]) -> None:
        t = self.transport
        if t is None:
            raise DeviceError(f"{self.name}: not open")
        if self._write_batch is None:
            return
        raw, convs = self._out_raw, self._plan.out_converters  # type: ignore[union-attr]
        for i in range(len(convs)):
            raw[i] = convs[i](values[i])
        try:
            t.write(self._write_batch, raw)
            if self.watchdog is not None:
                self.watchdog.feed(t, time.monotonic())
        except DeviceError:
            self.close()
            raise

    def close(self) -> None:
        t, self.transport = self.transport, None
        self._read_batch = self._write_batch = None
        if t is not None:
            try:
                t.close()
            except Exception:
                pass
