"""Shared pieces of the config models: strict base model and channel references."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


class Strict(BaseModel):
    """Unknown keys are errors: a misspelt key must not silently fall back to a default."""

    model_config = ConfigDict(extra="forbid", frozen=True)


TcType = Literal["B", "C", "E", "J", "K", "N", "R", "S", "T"]


class ThermocoupleInput(Strict):
    device: str
    channel: str
    tc: TcType = "K"


class Span(Strict):
    """Linear scaling of a 4-20 mA loop: 4 mA -> low, 20 mA -> high, in `unit`."""

    low: Finite
    high: Finite
    unit: str

    @model_validator(mode="after")
    def _ordered(self) -> Span:
        if not self.high > self.low:
            raise ValueError(f"high ({self.high}) must be greater than low ({self.low})")
        return self


class CurrentLoopInput(Strict):
    device: str
    channel: str
    span: Span
    # Where the loop is read as a voltage across a shunt (a LabJack T7 AIN): its resistance.
    shunt_ohm: PositiveFloat | None = None


class AnalogInput(Strict):
    """A voltage input scaled linearly: value = (volts - offset_v) * scale."""

    device: str
    channel: str
    scale: Finite = 1.0
    offset_v: Finite = 0.0


class EncoderInput(Strict):
    device: str
    channel: str
    counts_per_rev: Annotated[int, Field(gt=0)] = 8192


class AnalogOutput(Strict):
    """An analog output: volts = zero_v + value / full_scale * full_scale_v, clamped to
    zero_v +- full_scale_v. A LabJack T7 DAC gives 0-5 V, so a bipolar command there is
    zero_v = 2.5, full_scale_v = 2.5; the drive's command input must be scaled to match."""

    device: str
    channel: str
    full_scale: PositiveFloat
    full_scale_v: PositiveFloat = 10.0
    zero_v: Finite = 0.0


class Device(Strict):
    """One device and how to reach it. `transport` is used by the 'hardware' backend; the 'sim'
    backend simulates every device in-process and ignores it."""

    # ni-daqmx: any other DAQmx module, e.g. an NI 9263 (ao0-3, the drive command) and the cDAQ
    # chassis counters through an NI 9401 (ctr0-3, a quadrature encoder).
    # A shell scanner is a device too, of its own models (kilnd.config.scanner).
    model: Literal["labjack-t7", "ni-9203", "ni-daqmx", "mfc-serial"]
    description: str = ""
    transport: Literal["modbus-tcp", "ljm", "nidaqmx", "serial"] | None = None
    host: str | None = None  # modbus-tcp: the T7's address
    port: Annotated[int, Field(ge=1, le=65535)] = 502  # modbus-tcp
    identifier: str = "ANY"  # ljm: serial number, IP address or name
    connection: Literal["ANY", "USB", "ETHERNET", "WIFI"] = "ANY"  # ljm
    module: str = "cDAQ1Mod1"  # nidaqmx: the module's device name (channels module/aiN, aoN, ctrN)
    grpc_address: str | None = None  # nidaqmx over NI gRPC Device Server, "host:port"
    serial_port: str | None = None  # serial: /dev/ttyUSB0
    baudrate: Annotated[int, Field(gt=0)] = 19200  # serial
    unit_id: Annotated[str, Field(pattern=r"^[A-Z]$")] = "A"  # serial MFC address letter
    timeout_s: Annotated[float, Field(gt=0, le=10)] = 0.1  # per transaction
    # After a failure the driver is reopened in the background after backoff_s, doubling up to
    # backoff_max_s while it keeps failing.
    backoff_s: Annotated[float, Field(gt=0)] = 0.5
    backoff_max_s: Annotated[float, Field(gt=0)] = 30.0
    # labjack-t7: the T7's own watchdog, set up at open by the driver that writes the T7's DACs
    # (the drive task's). When no qualifying communication arrives for this many whole seconds
    # (the register is UINT32 seconds), the T7 itself sets every DAC that carries a kilnd output
    # to that output's zero_v, the zero command (zero armature current: the kiln coasts), and
    # holds it there until written again. 0 (or None from Python) turns it off, and the driver
    # then disables a watchdog it finds on. The settings live in the T7's flash: the driver
    # rewrites them only when they differ. watchdog_strict: only the driver's key write (every
    # timeout/4) clears the timer, not any communication, so another connection (the thermal
    # task's reads) cannot keep the outputs alive while the drive task is stuck.
    watchdog_timeout_s: Annotated[int, Field(ge=0, le=3600)] | None = 2
    watchdog_strict: bool = True

    @model_validator(mode="after")
    def _transport_fits(self) -> Device:
        fits = {
            "labjack-t7": {"modbus-tcp", "ljm"},
            "ni-9203": {"nidaqmx"},
            "ni-daqmx": {"nidaqmx"},
            "mfc-serial": {"serial"},
        }
        if self.transport is not None and self.transport not in fits[self.model]:
            raise ValueError(
                f"transport '{self.transport}' does not fit a {self.model} "
                f"(use one of: {', '.join(sorted(fits[self.model]))})"
            )
        if self.transport == "modbus-tcp" and not self.host:
            raise ValueError("transport 'modbus-tcp' needs 'host'")
        if self.transport == "serial" and not self.serial_port:
            raise ValueError("transport 'serial' needs 'serial_port'")
        # Written, and not the default: a dumped-and-reparsed config (replay) carries defaults.
        wd = {
            f
            for f in ("watchdog_timeout_s", "watchdog_strict")
            if f in self.model_fields_set and getattr(self, f) != type(self).model_fields[f].default
        }
        if self.model != "labjack-t7" and wd:
            raise ValueError(f"{', '.join(sorted(wd))}: a LabJack T7 setting; a {self.model} has no such watchdog")
        return self

    @property
    def watchdog_s(self) -> int:
        """The T7 watchdog timeout in seconds, 0 when off."""
        return self.watchdog_timeout_s or 0
