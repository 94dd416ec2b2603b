"""NI-DAQmx devices through `nidaqmx`, on this machine or over NI gRPC Device Server: NI 9203
current inputs (`Ni9203Driver`, model "ni-9203") and the drive's encoder, current and command on
counters, voltage inputs and analog outputs (`NiDaqmxDriver`, model "ni-daqmx").

NI 9203: one task holds every point's channel ("cDAQ1Mod1/ai0", ...) on the 0-20 mA range (the
module reads to about 21.5 mA on it, so NE 43 failure currents above 21 mA are still seen),
internal shunt, on-demand timing. A cycle is one `AnalogMultiChannelReader.read_one_sample` into a
preallocated buffer: with the array shape checked once at open() and the per-read check turned
off, that is one ReadAnalogF64 RPC for all channels (with the check on it is two: the check asks
the channel count each time).

Timeouts: nidaqmx sets no gRPC deadline on its calls, so over gRPC the channel is wrapped in an
interceptor that gives every call `timeout_s` as its deadline; a silent server then costs one
`timeout_s` per call (DEADLINE_EXCEEDED -> DeviceError). The read's own DAQmx timeout is
`timeout_s` too, which is the only bound on a local (non-gRPC) read. nidaqmx's first contact
asks the driver version and ignores a failure, then CreateTask fails, so open() against a silent
server fails after about 2 * timeout_s.

NI-DAQmx counters, voltage inputs and analog outputs ("ni-daqmx", e.g. an NI 9263, an NI 9215
and a 9401 on the cDAQ chassis counters): DAQmx keeps one channel type per task, so each encoder
gets a counter task, all voltage inputs share one AI task and all outputs one AO task, all
on-demand and started at open(). A voltage input ("{module}/ai0", the drive's current sensor) is
an AI voltage channel on the +-10 V range, read with `read_one_sample` into a preallocated buffer
(one ReadAnalogF64 RPC for all of them) and scaled as `scaling.analog`. An encoder is an angular
encoder channel ("{module}/ctr0") with X4 decoding in ticks, which is DAQmx's quadrature count:
4 ticks per line, so pulses_per_rev = counts_per_rev / 4. The count starts from 0 when the task
starts (every open()) and is read with `CounterReader.read_one_sample_uint32` (one
ReadCounterScalarU32 RPC); DAQmx returns it as a U32, the two's complement of a negative count,
so it is taken back to signed 32 bit. An output is an AO voltage channel ("{module}/ao0") on the
module's +-10 V range, written as `scaling.analog_out` volts in one RPC for all outputs
(WriteAnalogScalarF64 for one channel, WriteAnalogF64 for several). A channel may name its own
module ("cDAQ1Mod3/ctr0") where the counter's DIO module is not the AO module. A cycle is one RPC
per encoder and one for the voltage inputs in read(), one in write().
"""

from __future__ import annotations

import re
from collections import namedtuple

import grpc
import nidaqmx
import numpy as np
from nidaqmx.constants import AngleUnits, CurrentShuntResistorLocation, CurrentUnits, EncoderType, VoltageUnits
from nidaqmx.stream_readers import AnalogMultiChannelReader, CounterReader
from nidaqmx.stream_writers import AnalogMultiChannelWriter, AnalogSingleChannelWriter

from drivers.base import DeviceError
from kilnd.config.base import Device
from kilnd.io import scaling
from kilnd.signals.points import Point

RANGE_A = (0.0, 0.020)  # 4-20 mA loops need no more (and no negative side)
_CHANNEL = re.compile(r"^ai[0-7]$")  # the 9203 has ai0..ai7
AO_RANGE_V = (-10.0, 10.0)  # the NI 9263's one range
_AO = re.compile(r"^(?:[^/\s]+/)?ao\d+$")
_AI = re.compile(r"^(?:[^/\s]+/)?ai\d+$")
AI_RANGE_V = (-10.0, 10.0)  # the NI 9215's one range
_CTR = re.compile(r"^(?:[^/\s]+/)?ctr\d+$")
_TWO_31, _TWO_32 = 1 << 31, 1 << 32

_CallDetails = namedtuple(
    "_CallDetails", ("method", "timeout", "metadata", "credentials", "wait_for_ready", "compression")
)


class _Deadline(grpc.UnaryUnaryClientInterceptor, grpc.UnaryStreamClientInterceptor):
    """Give every call without a deadline one of `timeout_s` (nidaqmx sets none)."""

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s

    def _details(self, d) -> _CallDetails:
        return _CallDetails(
            d.method,
            d.timeout if d.timeout is not None else self.timeout_s,
            d.metadata,
            d.credentials,
            getattr(d, "wait_for_ready", None),
            getattr(d, "compression", None),
        )

    def intercept_unary_unary(self, continuation, client_call_details, request):
        return continuation(self._details(client_call_details), request)

    def intercept_unary_stream(self, continuation, client_call_details, request):
        return continuation(self._details(client_call_details), request)


def _describe(exc: BaseException) -> str:
    """The DAQmx code and first line of its message, or the gRPC status."""
    code = getattr(exc, "error_code", None)
    if code is not None:
        return f"DAQmx error {code}: {str(exc).splitlines()[0] if str(exc) else ''}"
    rpc = getattr(exc, "rpc_code", None)
    if rpc is not None:  # nidaqmx.errors.RpcError: transport, deadline, undecodable reply
        return f"gRPC {getattr(rpc, 'name', rpc)}: {getattr(exc, 'description', exc)}"
    if isinstance(exc, grpc.RpcError) and hasattr(exc, "code"):
        return f"gRPC {exc.code().name}: {exc.details()}"
    return f"{type(exc).__name__}: {exc}"


def _grpc_channel(s: Device) -> grpc.Channel | None:
    """The channel to NI gRPC Device Server with the deadline interceptor; None when local."""
    if not s.grpc_address:
        return None
    return grpc.intercept_channel(grpc.insecure_channel(s.grpc_address), _Deadline(s.timeout_s))


def _new_task(channel: grpc.Channel | None) -> nidaqmx.Task:
    if channel is None:
        return nidaqmx.Task()
    return nidaqmx.Task(grpc_options=nidaqmx.GrpcSessionOptions(channel, ""))


def _where(s: Device) -> str:
    return f"{s.module}{' at ' + s.grpc_address if s.grpc_address else ''}"


def _release(tasks: list, channel: grpc.Channel | None) -> None:
    """Clear the tasks (ClearTask, bounded by the deadline over gRPC) and close the channel.
    Never raises: the device may already be gone."""
    for task in tasks:
        try:
            task.close()
        except Exception:
            pass
    if channel is not None:
        try:
            channel.close()
        except Exception:
            pass


# What a failing nidaqmx call can raise: DaqError (DAQmx status), nidaqmx RpcError (gRPC status),
# DaqNotFoundError (no native library), and a raw grpc.RpcError from paths nidaqmx does not wrap.
_FAILURES = (nidaqmx.errors.Error, grpc.RpcError, OSError)


class Ni9203Driver:
    def __init__(self, name: str, settings: Device, inputs: list[Point], outputs: list[Point]) -> None:
        if outputs:
            raise ValueError(f"device '{name}': an NI 9203 has no outputs ({', '.join(p.signal for p in outputs)})")
        for p in inputs:
            if p.kind != "current_4_20" or not _CHANNEL.match(p.channel):
                raise ValueError(
                    f"device '{name}': '{p.signal}' is a {p.kind} on '{p.channel}'; "
                    f"an NI 9203 reads 4-20 mA loops on ai0..ai7"
                )
            if p.params.get("shunt_ohm") is not None:
                raise ValueError(
                    f"device '{name}': '{p.signal}' sets shunt_ohm, but the NI 9203 uses its internal shunt"
                )
        self.name = name
        self.settings = settings
        self.inputs = inputs
        self.outputs = outputs
        self._spans = [(float(p.params["low"]), float(p.params["high"])) for p in inputs]
        self._buf = np.zeros(len(inputs), dtype=np.float64)
        self._channel: grpc.Channel | None = None
        self._task = None
        self._reader: AnalogMultiChannelReader | None = None

    # -- DeviceDriver -----------------------------------------------------------------------------
    def open(self) -> None:
        self.close()
        s = self.settings
        try:
            self._channel = _grpc_channel(s)
            task = self._task = _new_task(self._channel)
            for p in self.inputs:
                task.ai_channels.add_ai_current_chan(
                    f"{s.module}/{p.channel}",
                    min_val=RANGE_A[0],
                    max_val=RANGE_A[1],
                    units=CurrentUnits.AMPS,
                    shunt_resistor_loc=CurrentShuntResistorLocation.INTERNAL,
                )
            reader = AnalogMultiChannelReader(task.in_stream)
            n = task.in_stream.num_chans
            if n != len(self.inputs):
                raise DeviceError(f"{self.name}: the task has {n} channels, expected {len(self.inputs)}")
            reader.verify_array_shape = False  # checked just now; saves one RPC per read
            task.start()
            self._reader = reader
        except _FAILURES as exc:
            self.close()
            raise DeviceError(f"{self.name}: open {_where(s)}: {_describe(exc)}") from exc
        except DeviceError:
            self.close()
            raise

    def read(self, values: list[float], quality: list[int]) -> None:
        if self._reader is None:
            raise DeviceError(f"{self.name}: not open")
        buf = self._buf
        try:
            self._reader.read_one_sample(buf, timeout=self.settings.timeout_s)
        except _FAILURES as exc:
            raise DeviceError(f"{self.name}: read: {_describe(exc)}") from exc
        for k, (low, high) in enumerate(self._spans):
            values[k], quality[k] = scaling.current_to_value(float(buf[k]) * 1000.0, low, high)

    def write(self, values: list[float]) -> None:
        if values:
            raise DeviceError(f"{self.name}: an NI 9203 has no outputs")

    def close(self) -> None:
        task, channel = self._task, self._channel
        self._task = self._reader = self._channel = None
        _release([task] if task is not None else [], channel)


class NiDaqmxDriver:
    """Quadrature encoders on counters, voltage inputs and voltage outputs of an NI-DAQmx device
    ("ni-daqmx")."""

    def __init__(self, name: str, settings: Device, inputs: list[Point], outputs: list[Point]) -> None:
        for p in inputs:
            if not ((p.kind == "encoder" and _CTR.match(p.channel)) or (p.kind == "analog" and _AI.match(p.channel))):
                raise ValueError(
                    f"device '{name}': '{p.signal}' is a {p.kind} on '{p.channel}'; "
                    f"an ni-daqmx device reads encoders on counters (ctr0, ...) and voltages on ai0, ..."
                )
            if p.kind == "encoder" and int(p.params["counts_per_rev"]) % 4:
                raise ValueError(
                    f"device '{name}': '{p.signal}' has counts_per_rev "
                    f"{p.params['counts_per_rev']}; X4 decoding counts 4 per encoder line"
                )
        lo, hi = AO_RANGE_V
        for p in outputs:
            if p.kind != "analog_out" or not _AO.match(p.channel):
                raise ValueError(
                    f"device '{name}': '{p.signal}' is a {p.kind} on '{p.channel}'; "
                    f"an ni-daqmx device writes analog outputs (ao0, ...)"
                )
            zero, fs_v = float(p.params["zero_v"]), float(p.params["full_scale_v"])
            if zero - fs_v < lo or zero + fs_v > hi:
                raise ValueError(
                    f"device '{name}': '{p.signal}' spans {zero - fs_v:g} to {zero + fs_v:g} V; "
                    f"the analog output gives {lo:g} to {hi:g} V"
                )
        self.name = name
        self.settings = settings
        self.inputs = inputs
        self.outputs = outputs
        self._scales = [
            (float(p.params["full_scale"]), float(p.params["full_scale_v"]), float(p.params["zero_v"])) for p in outputs
        ]
        self._volts = np.zeros(len(outputs), dtype=np.float64)
        self._enc = [k for k, p in enumerate(inputs) if p.kind == "encoder"]
        self._ai = [k for k, p in enumerate(inputs) if p.kind == "analog"]
        self._ai_scales = [(float(inputs[k].params["scale"]), float(inputs[k].params["offset_v"])) for k in self._ai]
        self._ai_buf = np.zeros(len(self._ai), dtype=np.float64)
        self._channel: grpc.Channel | None = None
        self._tasks: list = []
        self._counters: list[CounterReader] = []
        self._ai_reader: AnalogMultiChannelReader | None = None
        self._writer: AnalogSingleChannelWriter | AnalogMultiChannelWriter | None = None
        self._open = False

    def _physical(self, channel: str) -> str:
        return channel if "/" in channel else f"{self.settings.module}/{channel}"

    # -- DeviceDriver -----------------------------------------------------------------------------
    def open(self) -> None:
        self.close()
        s = self.settings
        try:
            self._channel = _grpc_channel(s)
            for p in (self.inputs[k] for k in self._enc):
                task = _new_task(self._channel)
                self._tasks.append(task)
                task.ci_channels.add_ci_ang_encoder_chan(
                    self._physical(p.channel),
                    decoding_type=EncoderType.X_4,
                    zidx_enable=False,
                    units=AngleUnits.TICKS,
                    pulses_per_rev=int(p.params["counts_per_rev"]) // 4,
                    initial_angle=0.0,
                )
                task.start()  # the count starts from 0 here
                self._counters.append(CounterReader(task.in_stream))
            if self._ai:
                task = _new_task(self._channel)
                self._tasks.append(task)
                for k in self._ai:
                    task.ai_channels.add_ai_voltage_chan(
                        self._physical(self.inputs[k].channel),
                        min_val=AI_RANGE_V[0],
                        max_val=AI_RANGE_V[1],
                        units=VoltageUnits.VOLTS,
                    )
                reader = AnalogMultiChannelReader(task.in_stream)
                n = task.in_stream.num_chans
                if n != len(self._ai):
                    raise DeviceError(f"{self.name}: the AI task has {n} channels, expected {len(self._ai)}")
                reader.verify_array_shape = False  # checked just now; saves one RPC per read
                task.start()
                self._ai_reader = reader
            if self.outputs:
                task = _new_task(self._channel)
                self._tasks.append(task)
                for p in self.outputs:
                    task.ao_channels.add_ao_voltage_chan(
                        self._physical(p.channel),
                        min_val=AO_RANGE_V[0],
                        max_val=AO_RANGE_V[1],
                        units=VoltageUnits.VOLTS,
                    )
                task.start()
                if len(self.outputs) == 1:
                    self._writer = AnalogSingleChannelWriter(task.out_stream, auto_start=False)
                else:
                    self._writer = AnalogMultiChannelWriter(task.out_stream, auto_start=False)
                    self._writer.verify_array_shape = False  # one channel per output, made just now
            self._open = True
        except _FAILURES as exc:
            self.close()
            raise DeviceError(f"{self.name}: open {_where(s)}: {_describe(exc)}") from exc
        except DeviceError:
            self.close()
            raise

    def read(self, values: list[float], quality: list[int]) -> None:
        if not self._open:
            raise DeviceError(f"{self.name}: not open")
        timeout = self.settings.timeout_s
        try:
            for k, reader in zip(self._enc, self._counters):
                raw = reader.read_one_sample_uint32(timeout=timeout)
                values[k] = float(raw - _TWO_32 if raw >= _TWO_31 else raw)
                quality[k] = scaling.GOOD
            if self._ai_reader is not None:
                buf = self._ai_buf
                self._ai_reader.read_one_sample(buf, timeout=timeout)
                for j, (k, (scale, offset)) in enumerate(zip(self._ai, self._ai_scales)):
                    values[k], quality[k] = scaling.analog(float(buf[j]), scale, offset)
        except _FAILURES as exc:
            raise DeviceError(f"{self.name}: read: {_describe(exc)}") from exc

    def write(self, values: list[float]) -> None:
        if not self._open:
            raise DeviceError(f"{self.name}: not open")
        if self._writer is None:
            return
        volts = self._volts
        for k, (fs, fs_v, zero) in enumerate(self._scales):
            volts[k] = scaling.analog_out(values[k], fs, fs_v, zero)
        try:
            if isinstance(self._writer, AnalogSingleChannelWriter):
                self._writer.write_one_sample(float(volts[0]), timeout=self.settings.timeout_s)
            else:
                self._writer.write_one_sample(volts, timeout=self.settings.timeout_s)
        except _FAILURES as exc:
            raise DeviceError(f"{self.name}: write: {_describe(exc)}") from exc

    def close(self) -> None:
        tasks, channel = self._tasks, self._channel
        self._tasks, self._counters, self._writer, self._channel, self._open = [], [], None, None, False
        self._ai_reader = None
        _release(tasks, channel)
