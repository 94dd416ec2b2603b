"""Alicat-style mass-flow controller on a serial port (RS-232/RS-485/USB), through pyserial.

One request in flight at a time: write, then read until one CR-terminated reply, within the
device's timeout_s. Inputs are channels of the data frame (mass_flow, volumetric_flow, pressure,
temperature, setpoint), all served by one poll per read(); an output on channel "setpoint" writes
the set point. `set_setpoint` and `select_gas` are the commands API.
"""

from __future__ import annotations

import math
import threading
import time

from drivers.base import DeviceError
from drivers.mfc.alicat_framing import (
    GASES,
    OVER_RANGE,
    FrameError,
    Rejected,
    Reply,
    ReplyDecoder,
    encode_gas,
    encode_poll,
    encode_setpoint,
)
from kilnd.config.base import Device
from kilnd.io.scaling import BAD, GOOD, UNCERTAIN
from kilnd.signals.points import Point

INPUT_CHANNELS = ("mass_flow", "volumetric_flow", "pressure", "temperature", "setpoint")
OUTPUT_CHANNELS = ("setpoint",)

# Which status words make a channel's value UNCERTAIN. Mass flow is computed from the
# volumetric flow with pressure and temperature, so any over-range taints both flows.
_TAINT: dict[str, frozenset[str]] = {
    "mass_flow": OVER_RANGE,
    "volumetric_flow": OVER_RANGE,
    "pressure": frozenset({"POV"}),
    "temperature": frozenset({"TOV"}),
    "setpoint": frozenset(),
}


class AlicatDriver:
    def __init__(self, name: str, settings: Device, inputs: list[Point], outputs: list[Point]) -> None:
        for p in inputs + outputs:
            if p.device != name:
                raise ValueError(f"point {p.signal} is on device '{p.device}', not '{name}'")
        for p in inputs:
            if p.channel not in INPUT_CHANNELS:
                raise ValueError(
                    f"{name}: input {p.signal}: no channel '{p.channel}' on an MFC "
                    f"(one of: {', '.join(INPUT_CHANNELS)})"
                )
        for p in outputs:
            if p.channel not in OUTPUT_CHANNELS:
                raise ValueError(
                    f"{name}: output {p.signal}: no output channel '{p.channel}' on "
                    f"an MFC (one of: {', '.join(OUTPUT_CHANNELS)})"
                )
        if len(outputs) > 1:
            raise ValueError(f"{name}: an MFC has one set point, got {len(outputs)} outputs")
        self.name = name
        self.settings = settings
        self.inputs = inputs
        self.outputs = outputs
        self.last_reply: Reply | None = None
        self._unit = settings.unit_id
        self._poll = encode_poll(self._unit)  # built once: read() sends the same bytes each time
        self._decoder = ReplyDecoder(self._unit)
        self._fields = [p.channel for p in inputs]
        self._taint = [_TAINT[c] for c in self._fields]
        self._sp_max = [float(p.params["full_scale"]) if "full_scale" in p.params else math.inf for p in outputs]
        self._sent_sp: float | None = None  # last set point the device confirmed
        self._ser = None
        self._io_errors: tuple[type[BaseException], ...] = (OSError,)
        self._dirty = False  # a failed transaction may have left bytes on the line
        self._lock = threading.Lock()  # the commands API may call from another thread

    # -- lifecycle --------------------------------------------------------------------------
    def open(self) -> None:
        import serial  # pyserial: only this driver needs it

        s = self.settings
        self.close()
        try:
            self._ser = serial.Serial(
                s.serial_port,
                baudrate=s.baudrate,
                bytesize=serial.EIGHTBITS,
                parity=serial.PARITY_NONE,
                stopbits=serial.STOPBITS_ONE,
                timeout=s.timeout_s,
                write_timeout=s.timeout_s,
                xonxoff=False,
                rtscts=False,
                exclusive=True,
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            self._ser = None
            raise DeviceError(f"{self.name}: cannot open {s.serial_port}: {exc}") from None
        self._io_errors = (serial.SerialException, OSError) + _termios_error()
        self._sent_sp = None
        self._dirty = True  # drop whatever the port held before we opened it
        try:
            self.last_reply = self._transact(self._poll)  # does the unit answer?
        except DeviceError as exc:
            self.close()
            raise DeviceError(
                f"{self.name}: unit {self._unit} on {s.serial_port} does not answer a poll: {exc}"
            ) from None

    def close(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except Exception:
                pass

    # -- cycle ------------------------------------------------------------------------------
    def read(self, values: list[float], quality: list[int]) -> None:
        r = self._transact(self._poll)
        self.last_reply = r
        status = r.status
        bad = "ADC" in status  # the device's own converter failed: no reading is valid
        for k, field in enumerate(self._fields):
            values[k] = getattr(r, field)
            if bad and field != "setpoint":
                quality[k] = BAD
            elif status and not status.isdisjoint(self._taint[k]):
                quality[k] = UNCERTAIN
            else:
                quality[k] = GOOD

    def write(self, values: list[float]) -> None:
        if not self.outputs:
            return
        v = values[0]
        # Like an analog output, a non-finite command gives 0 (the valve closes); the range is
        # the point's full_scale when it has one. Unchanged set points are not re-sent.
        v = min(max(v, 0.0), self._sp_max[0]) if math.isfinite(v) else 0.0
        if v != self._sent_sp:
            self.set_setpoint(v)

    # -- commands ---------------------------------------------------------------------------
    def set_setpoint(self, value: float) -> Reply:
        """Set the set point (device flow units); the echoed set point must match."""
        value = float(value)
        if not math.isfinite(value) or value < 0.0:
            raise ValueError(f"set point must be finite and >= 0, got {value!r}")
        r = self._transact(encode_setpoint(self._unit, value))
        self.last_reply = r
        # The reply shows the set point to the device's resolution; a unit that clamps an
        # out-of-range value (or ignores serial set points) shows something else.
        if abs(r.setpoint - value) > 0.51 * r.setpoint_step + 1e-9:
            self._sent_sp = None
            raise DeviceError(f"{self.name}: set point {value:g} not taken: the unit reports {r.setpoint:g}")
        self._sent_sp = value
        return r

    def select_gas(self, index: int) -> Reply:
        """Select a gas by its Alicat number (see alicat_framing.GASES)."""
        if isinstance(index, bool) or not isinstance(index, int) or index not in GASES:
            raise ValueError(f"unknown gas number {index!r} (known: 0-{max(GASES)})")
        r = self._transact(encode_gas(self._unit, index))
        self.last_reply = r
        if r.gas != GASES[index]:
            raise DeviceError(f"{self.name}: gas {index} ({GASES[index]}) not taken: the unit reports {r.gas!r}")
        return r

    # -- one transaction --------------------------------------------------------------------
    def _transact(self, request: bytes) -> Reply:
        with self._lock:
            ser = self._ser
            if ser is None:
                raise DeviceError(f"{self.name}: not open")
            try:
                return self._exchange(ser, request)
            except FrameError as exc:
                self._dirty = True
                raise DeviceError(f"{self.name}: bad reply to {request!r}: {exc}") from None
            except DeviceError:
                self._dirty = True
                raise
            except self._io_errors as exc:
                self._dirty = True
                raise DeviceError(f"{self.name}: serial I/O failed: {exc}") from None

    def _exchange(self, ser, request: bytes) -> Reply:
        dec = self._decoder
        if self._dirty or ser.in_waiting:
            # A late or partial reply from an earlier request would be taken for this one.
            ser.reset_input_buffer()
            dec.reset()
            self._dirty = False
        timeout = self.settings.timeout_s
        deadline = time.monotonic() + timeout
        ser.write(request)
        while True:
            n = ser.in_waiting
            if n:
                chunk = ser.read(n)
            else:
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    chunk = b""
                else:
                    # Bound the wait by the transaction's deadline, not a fresh timeout_s.
                    if abs(ser.timeout - remaining) > 1e-3:
                        ser.timeout = remaining
                    chunk = ser.read(1)
                if not chunk:
                    raise DeviceError(
                        f"{self.name}: no reply to {request!r} within {timeout:g} s"
                        + (f" ({dec.pending} bytes of a partial line)" if dec.pending else "")
                    )
            msgs = dec.feed(chunk)
            if msgs:
                if len(msgs) > 1 or dec.pending:
                    raise DeviceError(f"{self.name}: more than one reply to {request!r}")
                m = msgs[0]
                if isinstance(m, Rejected):
                    raise DeviceError(f"{self.name}: unit {self._unit} rejected {request!r} (?)")
                return m


def _termios_error() -> tuple[type[BaseException], ...]:
    # pyserial's flushes call termios directly; termios.error is not an OSError.
    try:
        import termios
    except ImportError:  # not POSIX
        return ()
    return (termios.error,)
