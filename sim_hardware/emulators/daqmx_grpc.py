"""A stand-in for NI gRPC Device Server: the `nidaqmx_grpc.NiDAQmx` service for one configured
NI-DAQmx device in a cDAQ chassis, on the simulated kiln. The real `nidaqmx` client talks to it
unmodified over gRPC. What the device is follows its config model:

  ni-9203   an NI 9203: 8 current inputs ai0-7, 0-20 mA or +-20 mA, 16 bit, internal shunt
  ni-daqmx  an NI 9263 (4 voltage outputs ao0-3, +-10 V, 16 bit), an NI 9215 (4 voltage inputs
            ai0-3, +-10 V, 16 bit) and the chassis counters ctr0-3 through an NI 9401, as angular
            encoder channels (quadrature X1/X2/X4)

A wired channel may name its own module ("cDAQ1Mod3/ctr0"); a bare one is on `module`.

Implemented: the RPCs `nidaqmx` makes to create and clear a task (GetSystemInfoAttributeUInt32
for the driver version, CreateTask, GetTaskAttributeString/UInt32, ClearTask), add current
channels (CreateAICurrentChan), start and stop (StartTask, StopTask, TaskControl), read on demand
(GetReadAttributeUInt32/String, ReadAnalogF64, ReadAnalogScalarF64), the channel attribute
getters `task.read()` walks (GetChanAttributeInt32/Double/String) and GetErrorString; for
ni-daqmx voltage inputs instead of current ones (CreateAIVoltageChan), voltage outputs
(CreateAOVoltageChan, WriteAnalogScalarF64, WriteAnalogF64) and encoders (CreateCIAngEncoderChan,
ReadCounterScalarU32, ReadCounterScalarF64, ReadCounterF64Ex, GetChanAttributeUInt32/Bool). Any
other RPC answers UNIMPLEMENTED, which `nidaqmx` reports as "not supported by the NI gRPC Device
Server". nidaqmx makes no SessionUtilities calls, so that service is not served.

DAQmx errors are sent as the real server sends them: gRPC status UNKNOWN with the description,
and the status code in the `ni-error` trailing metadata; nidaqmx raises DaqError(code).

Faults (`Faults`, read per request):
  latency_s   sleep before every reply
  silent      every RPC is left unanswered until the client gives up (deadline or cancel)
  error       device RPCs (create channel, start, read) fail with -201003, device not available
  garbage     the reply's bytes are replaced by bytes that are not a protobuf message
  truncated   the reply's bytes are cut off inside a field
gRPC frames every message itself, so garbage and truncated are done one level up, in the
protobuf payload: the client fails to decode the reply (grpc StatusCode.INTERNAL).

Outputs: a write is quantised to the 9263's 16-bit DAC over +-10 V and goes to the wiring's sink
(the drive's command input) at once, as on-demand timing does; a value beyond the channel's
min/max is refused with -200561 and nothing is written. Clearing the task leaves the output at
its last value, as the module does.
Encoders: the wiring's counter source is the X4 count of the motor shaft; a channel counts from
its initial count when its task starts (reading a stopped task starts it for the read, so it
reads the initial count). ReadCounterScalarU32 returns the count modulo 2^32 (a negative count
as its two's complement, as DAQmx does); the F64 reads return ticks the same way, or the signed
angle in degrees or radians. No Z index is wired, so an enabled Z index never fires.
"""

from __future__ import annotations

import os
import threading
import time
from collections import Counter
from concurrent import futures
from dataclasses import dataclass, field

import grpc
import numpy as np
from nidaqmx._stubs import nidaqmx_pb2 as pb
from nidaqmx.errors import DaqError
from nidaqmx.utils import flatten_channel_string, unflatten_channel_string

from sim_hardware.emulators.faults import Faults
from sim_hardware.wiring import Sink, Source, WallClockKiln

SERVICE = "nidaqmx_grpc.NiDAQmx"
DRIVER_VERSION = (24, 8, 0)  # answered to the client's first contact (major, minor, update)

# DAQmx status codes (nidaqmx.error_codes.DAQmxErrors) and the driver's descriptions.
INVALID_ATTRIBUTE_VALUE = -200077
MIN_NOT_LESS_THAN_MAX = -200082
INVALID_TASK = -200088
INVALID_NUMBER_SAMPLES_TO_READ = -200096
ATTRIBUTE_INCONSISTENT_ACROSS_CHANNELS = -200106
PHYSICAL_CHAN_DOES_NOT_EXIST = -200170
ATTR_NOT_SUPPORTED = -200197
INVALID_DEVICE_ID = -200220
READ_BUFFER_TOO_SMALL = -200229
ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT = -200452
CAN_NOT_PERFORM_OP_WHEN_NO_CHANS_IN_TASK = -200478
CHAN_NOT_IN_TASK = -200486
CHAN_ALREADY_IN_TASK = -200489
INVALID_RANGE_SYNTAX = -200498
READ_CHAN_TYPE_MISMATCH = -200525
WRITE_CHAN_TYPE_MISMATCH = -200526
MULTI_CHAN_TYPES_IN_TASK = -200559
INVALID_AO_DATA_WRITE = -200561
DEV_CANNOT_BE_ACCESSED = -201003

MESSAGES = {
    INVALID_ATTRIBUTE_VALUE: "Requested value is not a supported value for this property.",
    MIN_NOT_LESS_THAN_MAX: "Minimum is not less than maximum.",
    INVALID_TASK: "Task specified is invalid or does not exist.",
    INVALID_NUMBER_SAMPLES_TO_READ: "Number of samples to read must be -1 or greater.",
    ATTRIBUTE_INCONSISTENT_ACROSS_CHANNELS: "Property value differs among the channels specified.",
    PHYSICAL_CHAN_DOES_NOT_EXIST: "Physical channel specified does not exist on this device.",
    ATTR_NOT_SUPPORTED: "Specified property is not supported by the device or is not applicable to the task.",
    INVALID_DEVICE_ID: "Device identifier is invalid.",
    READ_BUFFER_TOO_SMALL: "Buffer is too small to fit read data.",
    ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT: "Specified property is not supported, because it "
    "is not applicable to the task's configuration.",
    CAN_NOT_PERFORM_OP_WHEN_NO_CHANS_IN_TASK: "Specified operation cannot be performed when "
    "there are no channels in the task.",
    CHAN_NOT_IN_TASK: "Specified channel is not in the task.",
    CHAN_ALREADY_IN_TASK: "Specified channel cannot be added to the task, because a channel "
    "with the same name is already in the task.",
    INVALID_RANGE_SYNTAX: "Syntax for a range of objects in the input string is invalid.",
    READ_CHAN_TYPE_MISMATCH: "Read cannot be performed, because the type of read does not match "
    "the type of the channels in the task.",
    WRITE_CHAN_TYPE_MISMATCH: "Write cannot be performed, because the type of write does not "
    "match the type of the channels in the task.",
    MULTI_CHAN_TYPES_IN_TASK: "Channel cannot be added to the task, because the task contains "
    "channels of a different type.",
    INVALID_AO_DATA_WRITE: "Attempted writing analog data that is too large or too small.",
    DEV_CANNOT_BE_ACCESSED: "Device cannot be accessed. Possible causes: Device is no longer "
    "present in the system. Device is not powered.",
}

# DAQmx constant values (nidaqmx.constants) the service answers with or accepts.
CHAN_TYPE_AI, CHAN_TYPE_AO, CHAN_TYPE_CI = 10100, 10102, 10131
MEAS_TYPE_CURRENT, OUTPUT_TYPE_VOLTAGE, CI_MEAS_ANGULAR_ENCODER = 10134, 10322, 10360
MEAS_TYPE_VOLTAGE = 10322
UNITS_AMPS, UNITS_VOLTS = 10342, 10348
DECODING_X1, DECODING_X2, DECODING_X4 = 10090, 10091, 10092
ANGLE_DEGREES, ANGLE_RADIANS, ANGLE_TICKS = 10146, 10273, 10304
SHUNT_INTERNAL, SHUNT_DEFAULT = 10200, -1
RESOLUTION_BITS = 10109
# Task, read and channel attribute ids (the hex numbers in nidaqmx/task/*.py).
TASK_NAME, TASK_CHANNELS, TASK_NUM_CHANS, TASK_DEVICES, TASK_NUM_DEVICES = (0x1276, 0x1273, 0x2181, 0x230E, 0x29BA)
READ_CHANNELS_TO_READ, READ_NUM_CHANS = 0x1823, 0x217B
CHAN_TYPE, AI_MEAS_TYPE, AI_CURRENT_UNITS, AI_SHUNT_LOC, AI_RES_UNITS = (0x187F, 0x0695, 0x0701, 0x17F2, 0x1764)
AI_MAX, AI_MIN, AI_RNG_HIGH, AI_RNG_LOW, AI_RESOLUTION, AI_SHUNT_R = (0x17DD, 0x17DE, 0x1815, 0x1816, 0x1765, 0x17F3)
PHYSICAL_CHAN_NAME, AI_VOLTAGE_UNITS = 0x18F5, 0x1094
AO_MAX, AO_MIN, AO_OUTPUT_TYPE, AO_VOLTAGE_UNITS, AO_DAC_RNG_HIGH, AO_DAC_RNG_LOW = (
    0x1186,
    0x1187,
    0x1108,
    0x1184,
    0x182E,
    0x182D,
)
AO_RESOLUTION, AO_RES_UNITS = 0x182C, 0x182B
CI_MEAS_TYPE, CI_DECODING, CI_ANG_UNITS, CI_PULSES_PER_REV, CI_INITIAL_ANGLE, CI_COUNT, CI_ZIDX_ENABLE = (
    0x18A0,
    0x21E6,
    0x18A6,
    0x0875,
    0x0881,
    0x0148,
    0x0890,
)
SYS_MAJOR, SYS_MINOR, SYS_UPDATE = 0x1272, 0x1923, 0x2F22
TASK_START, TASK_STOP, TASK_ABORT = 0, 1, 6


class DaqmxStatus(Exception):
    """A negative DAQmx status for the current request."""

    def __init__(self, code: int, detail: str = "") -> None:
        self.code = code
        text = MESSAGES.get(code, "")
        super().__init__(f"{text}\n{detail}".strip() if detail else text)


class Ni9203:
    """The module's inputs: range selection and what its 16-bit ADC returns."""

    N_CHANNELS = 8
    NOMINAL_A = 0.020
    # The inputs read beyond the nominal range (datasheet: about 21.5 mA), which is what lets an
    # NE 43 failure current above 21 mA be seen on the 0-20 mA range.
    FULL_SCALE_A = 0.0215
    CODES = 1 << 16

    @classmethod
    def select_range(cls, min_a: float, max_a: float) -> tuple[float, float]:
        """The range DAQmx picks for [min_a, max_a] (0-20 mA or +-20 mA), or a DAQmx error."""
        if not min_a < max_a:
            raise DaqmxStatus(MIN_NOT_LESS_THAN_MAX, f"Minimum: {min_a}\nMaximum: {max_a}")
        tol = 1e-9
        if min_a < -cls.NOMINAL_A - tol or max_a > cls.NOMINAL_A + tol:
            raise DaqmxStatus(
                INVALID_ATTRIBUTE_VALUE,
                f"Property: DAQmx_AI_Max/DAQmx_AI_Min\nRequested Value: [{min_a}, {max_a}] A\n"
                f"Valid ranges: 0 to 0.02 A, -0.02 to 0.02 A\nDevice: NI 9203",
            )
        return (0.0, cls.NOMINAL_A) if min_a >= 0.0 else (-cls.NOMINAL_A, cls.NOMINAL_A)

    @classmethod
    def convert(cls, amps: float, rng: tuple[float, float]) -> float:
        """Clip to the range's measuring span and quantise to one of 2^16 codes over it."""
        lo = 0.0 if rng[0] >= 0.0 else -cls.FULL_SCALE_A
        hi = cls.FULL_SCALE_A
        lsb = (hi - lo) / cls.CODES
        code = min(max(round((amps - lo) / lsb), 0), cls.CODES - 1)
        return lo + code * lsb


class Ni9215:
    """The voltage inputs (the drive's current sensor): one +-10 V range, read to +-10.4 V, 16 bit."""

    N_CHANNELS = 4
    RANGE_V = (-10.0, 10.0)
    FULL_SCALE_V = 10.4
    CODES = 1 << 16

    @classmethod
    def check_range(cls, min_v: float, max_v: float) -> None:
        if not min_v < max_v:
            raise DaqmxStatus(MIN_NOT_LESS_THAN_MAX, f"Minimum: {min_v}\nMaximum: {max_v}")
        lo, hi = cls.RANGE_V
        if min_v < lo - 1e-9 or max_v > hi + 1e-9:
            raise DaqmxStatus(
                INVALID_ATTRIBUTE_VALUE,
                f"Property: DAQmx_AI_Max/DAQmx_AI_Min\nRequested Value: [{min_v}, {max_v}] V\n"
                f"Valid range: -10 to 10 V\nDevice: NI 9215",
            )

    @classmethod
    def convert(cls, volts: float) -> float:
        """Clip to the measuring span and quantise to one of 2^16 codes over it."""
        lo, hi = -cls.FULL_SCALE_V, cls.FULL_SCALE_V
        lsb = (hi - lo) / cls.CODES
        code = min(max(round((volts - lo) / lsb), 0), cls.CODES - 1)
        return lo + code * lsb


class Ni9263:
    """The voltage outputs: one +-10 V range and a 16-bit DAC."""

    N_CHANNELS = 4
    RANGE_V = (-10.0, 10.0)
    CODES = 1 << 16

    @classmethod
    def check_range(cls, min_v: float, max_v: float) -> None:
        if not min_v < max_v:
            raise DaqmxStatus(MIN_NOT_LESS_THAN_MAX, f"Minimum: {min_v}\nMaximum: {max_v}")
        lo, hi = cls.RANGE_V
        for prop, v in (("DAQmx_AO_Min", min_v), ("DAQmx_AO_Max", max_v)):
            if not lo - 1e-9 <= v <= hi + 1e-9:
                raise DaqmxStatus(
                    INVALID_ATTRIBUTE_VALUE,
                    f"Property: {prop}\nRequested Value: {v}\nMaximum Value: {hi:f}\n"
                    f"Minimum Value: {lo:f}\nDevice: NI 9263",
                )

    @classmethod
    def convert(cls, volts: float) -> float:
        """What the DAC puts out for `volts`: one of 2^16 codes over the range."""
        lo, hi = cls.RANGE_V
        lsb = (hi - lo) / cls.CODES
        code = min(max(round((volts - lo) / lsb), 0), cls.CODES - 1)
        return lo + code * lsb


N_COUNTERS = 4  # a cDAQ chassis's counters, reached through a 9401's terminals
TERMS = {
    "ni-9203": {"ai": Ni9203.N_CHANNELS},
    "ni-daqmx": {"ai": Ni9215.N_CHANNELS, "ao": Ni9263.N_CHANNELS, "ctr": N_COUNTERS},
}
AI_SOURCE = {"ni-9203": "current", "ni-daqmx": "voltage"}  # what an ai channel of the model reads
TICKS_PER_LINE = {DECODING_X1: 1, DECODING_X2: 2, DECODING_X4: 4}
_TWO_32 = 1 << 32


@dataclass
class _Chan:
    name: str  # the virtual channel name (the physical name unless one was assigned)
    physical: str  # "cDAQ1Mod1/ai0"
    kind: str  # "ai" input (a 9203's current, a 9215's voltage), "ao" voltage output, "ctr" angular encoder
    min_val: float
    max_val: float
    rng: tuple[float, float]
    wired: Source | Sink | None  # what the wiring puts on the channel
    cfg: dict = field(default_factory=dict)  # ctr: decoding, units, pulses_per_rev, initial, zidx; ai: volts
    zero: int | None = None  # ctr: the source's count when the task started


@dataclass
class _Task:
    name: str
    chans: list[_Chan] = field(default_factory=list)
    running: bool = False

    def find(self, spec: str) -> list[_Chan]:
        """Channels named by a (flattened) channel string; "" means every channel."""
        if not spec:
            return list(self.chans)
        by_name = {c.name.lower(): c for c in self.chans}
        out = []
        for n in _unflatten(spec):
            c = by_name.get(n.lower())
            if c is None:
                raise DaqmxStatus(CHAN_NOT_IN_TASK, f"Channel Name: {n}\nTask Name: {self.name}")
            out.append(c)
        return out


def _unflatten(spec: str) -> list[str]:
    try:
        return unflatten_channel_string(spec)
    except DaqError:
        raise DaqmxStatus(INVALID_RANGE_SYNTAX, f"Input String: {spec}") from None


def _enum(req, name: str) -> int:
    """A request's enum field given as the enum or as `<name>_raw` (the client sends _raw)."""
    which = req.WhichOneof(f"{name}_enum")
    if which is None:
        raise _RpcAbort(grpc.StatusCode.INVALID_ARGUMENT, f"The value for {name} was not specified")
    return int(getattr(req, which))


class _RpcAbort(Exception):
    """A gRPC-level failure (not a DAQmx status), e.g. a malformed request."""

    def __init__(self, code: grpc.StatusCode, details: str) -> None:
        self.code, self.details = code, details
        super().__init__(details)


class DaqmxGrpcEmulator:
    """Serve the NiDAQmx service for one device of the config (`device`, its module `module`):
    its channels carry what the wiring puts on `device`. `model` defaults to the config's.
    `start()` returns the bound "host:port"."""

    DEVICE_RPCS = frozenset(
        {
            "CreateAICurrentChan",
            "CreateAIVoltageChan",
            "CreateAOVoltageChan",
            "CreateCIAngEncoderChan",
            "StartTask",
            "TaskControl",
            "ReadAnalogF64",
            "ReadAnalogScalarF64",
            "WriteAnalogF64",
            "WriteAnalogScalarF64",
            "ReadCounterScalarU32",
            "ReadCounterScalarF64",
            "ReadCounterF64Ex",
        }
    )

    def __init__(
        self,
        kiln: WallClockKiln,
        device: str,
        module: str = "cDAQ1Mod1",
        host: str = "127.0.0.1",
        port: int = 0,
        faults: Faults | None = None,
        model: str | None = None,
    ) -> None:
        self.kiln = kiln
        self.device = device
        self.module = module
        dev = kiln.wiring.cfg.devices.get(device)
        self.model = model or (dev.model if dev is not None else "ni-9203")
        if self.model not in TERMS:
            raise ValueError(f"'{device}' is a {self.model}, not an NI-DAQmx device this emulator models")
        self.host = host
        self.port = port
        self.faults = faults if faults is not None else Faults()
        # module (lower case) -> the channel kinds on it; physical name (lower) -> what is wired
        # An ni-daqmx's voltage inputs are an NI 9215 of their own: only a module the wiring puts
        # a voltage input on has them.
        kinds = set(TERMS[self.model]) - ({"ai"} if self.model == "ni-daqmx" else set())
        self.modules: dict[str, set[str]] = {module.lower(): kinds}
        self.wired = self._check_wiring()
        self.calls: Counter[str] = Counter()  # RPCs served, by name (for tests and benchmarks)
        self._lock = threading.Lock()  # guards tasks and calls (handlers run on a thread pool)
        self._tasks: dict[str, _Task] = {}
        self._next_task = 0
        self._server: grpc.Server | None = None
        self._stopping = threading.Event()

    # -- lifecycle ----------------------------------------------------------------------------
    @property
    def endpoint(self) -> str:
        return f"{self.host}:{self.port}"

    @property
    def running(self) -> bool:
        return self._server is not None

    def start(self) -> str:
        """Serve on background threads. After stop(), start() binds the same port again."""
        if self._server is not None:
            return self.endpoint
        self._stopping.clear()
        # so_reuseport off: a second server on a port in use must fail, not share it.
        server = grpc.server(
            futures.ThreadPoolExecutor(max_workers=8, thread_name_prefix="daqmx-emu"),
            options=[("grpc.so_reuseport", 0)],
        )
        server.add_generic_rpc_handlers([grpc.method_handlers_generic_handler(SERVICE, self._handlers())])
        port = server.add_insecure_port(f"{self.host}:{self.port}")
        if port == 0:
            raise OSError(f"cannot bind {self.host}:{self.port}")
        server.start()
        self.port, self._server = port, server
        return self.endpoint

    def stop(self) -> None:
        """Stop serving (in-flight RPCs are cancelled) and forget every task, as a restarted
        device server would."""
        server, self._server = self._server, None
        if server is None:
            return
        self._stopping.set()
        server.stop(grace=None).wait(5.0)
        with self._lock:
            self._tasks.clear()

    def __enter__(self) -> DaqmxGrpcEmulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- wiring and sampling ------------------------------------------------------------------
    def _check_wiring(self) -> dict[str, Source | Sink]:
        w = self.kiln.wiring
        ai = AI_SOURCE[self.model]
        wants = {"ai": f"a {ai} source", "ao": "a voltage sink", "ctr": "a counter source"}
        out: dict[str, Source | Sink] = {}
        for ch in w.channels(self.device):
            src, sink = w.source(self.device, ch), w.sink(self.device, ch)
            mod, sep, term = ch.rpartition("/")
            kind = _term(term, TERMS[self.model])
            fits = {
                "ai": src is not None and src.kind == ai,
                "ao": sink is not None,
                "ctr": src is not None and src.kind == "counter",
            }
            if kind is None or not fits[kind[0]]:
                have = ", ".join(f"{k}0-{k}{n - 1} ({wants[k]})" for k, n in TERMS[self.model].items())
                raise ValueError(
                    f"the wiring puts a {src.kind if src else 'voltage sink'} on "
                    f"{self.device}/{ch}: a {self.model} has {have}"
                )
            mod = mod if sep else self.module
            self.modules.setdefault(mod.lower(), set()).add(kind[0])
            out[f"{mod}/{term}".lower()] = src if src is not None else sink
        return out

    def _sample(self, chans: list[_Chan]) -> list[float]:
        """One on-demand conversion of `chans`, in A (a 9203) or V (a 9215). An unwired input
        reads an open loop (0 A) or 0 V. The plant is advanced for the parts the inputs belong to."""
        parts = tuple({c.wired.part for c in chans if isinstance(c.wired, Source)}) or ("thermal",)
        with self.kiln.lock:
            self.kiln.sync(time.monotonic(), parts)
            raw = [c.wired.read() if c.wired is not None else 0.0 for c in chans]
        if AI_SOURCE[self.model] == "voltage":
            return [Ni9215.convert(v) for v in raw]
        return [Ni9203.convert(m / 1000.0, c.rng) for m, c in zip(raw, chans)]

    def _counts(self, chans: list[_Chan], running: bool) -> list[int]:
        """The ticks each encoder channel has counted since its task started (plus its initial
        count), unwrapped. A stopped task reads its initial count."""
        with self.kiln.lock:
            self.kiln.sync(time.monotonic(), ("drive",))
            now = [int(c.wired.read()) if c.wired is not None else 0 for c in chans]
        out = []
        for c, x4 in zip(chans, now):
            per = 4 // TICKS_PER_LINE[c.cfg["decoding"]]  # X4 counts per tick of this decoding
            moved = x4 // per - c.zero // per if running and c.zero is not None else 0
            out.append(c.cfg["initial_ticks"] + moved)
        return out

    # -- gRPC plumbing ------------------------------------------------------------------------
    def _handlers(self) -> dict[str, grpc.RpcMethodHandler]:
        svc = pb.DESCRIPTOR.services_by_name["NiDAQmx"]
        handlers = {}
        for m in svc.methods:
            impl = getattr(self, f"_rpc_{m.name}", None)
            if impl is None:
                continue  # not served: the client gets UNIMPLEMENTED
            req_t, resp_t = getattr(pb, m.input_type.name), getattr(pb, m.output_type.name)
            handlers[m.name] = grpc.unary_unary_rpc_method_handler(
                self._wrap(m.name, impl, resp_t),
                request_deserializer=req_t.FromString,
                response_serializer=self._serialize,
            )
        return handlers

    def _wrap(self, name: str, impl, resp_t):
        def handler(request, context: grpc.ServicerContext):
            with self._lock:
                self.calls[name] += 1
            f = self.faults
            if f.mode == "silent":
                # Never answer; the handler ends when the client's deadline passes or it hangs up.
                while context.is_active() and not self._stopping.wait(0.02):
                    pass
                context.abort(grpc.StatusCode.CANCELLED, "silent")
            if f.latency_s > 0.0:
                time.sleep(f.latency_s)
            try:
                if f.mode == "error" and name in self.DEVICE_RPCS:
                    raise DaqmxStatus(DEV_CANNOT_BE_ACCESSED, f"Device Identifier: {self.module}")
                response = resp_t()
                impl(request, response)
                return response
            except DaqmxStatus as exc:
                # What NI gRPC Device Server does (ApiErrorAndDescriptionToStatus).
                context.set_trailing_metadata((("ni-error", str(exc.code)),))
                context.abort(grpc.StatusCode.UNKNOWN, str(exc))
            except _RpcAbort as exc:
                context.abort(exc.code, exc.details)

        return handler

    def _serialize(self, response) -> bytes:
        data = response.SerializeToString()
        mode = self.faults.mode
        if mode == "garbage":
            # Tag 0x0f is field 1 with wire type 7, which does not exist: never a valid message.
            return b"\x0f" + os.urandom(max(len(data), 8))
        if mode == "truncated":
            # Half the reply, then a length-delimited field announcing 127 bytes that never come.
            return data[: len(data) // 2] + b"\x12\x7f"
        return data

    def _task(self, session) -> _Task:
        with self._lock:
            task = self._tasks.get(session.name)
        if task is None:
            raise DaqmxStatus(INVALID_TASK, f"Task Name: {session.name}")
        return task

    # -- RPCs: system and task ----------------------------------------------------------------
    def _rpc_GetSystemInfoAttributeUInt32(self, req, resp) -> None:
        versions = dict(zip((SYS_MAJOR, SYS_MINOR, SYS_UPDATE), DRIVER_VERSION))
        attr = _enum(req, "attribute")
        if attr not in versions:
            raise DaqmxStatus(ATTR_NOT_SUPPORTED, f"Property: 0x{attr:X} (not modelled)")
        resp.value = versions[attr]

    def _rpc_CreateTask(self, req, resp) -> None:
        behaviour = req.initialization_behavior  # 0 auto, 1 initialize new, 2 attach
        with self._lock:
            name = req.session_name
            if name and name in self._tasks:
                if behaviour == 1:
                    raise _RpcAbort(grpc.StatusCode.ALREADY_EXISTS, f"session '{name}' exists")
                resp.task.name, resp.new_session_initialized = name, False
                return
            if behaviour == 2:
                raise _RpcAbort(grpc.StatusCode.FAILED_PRECONDITION, f"no session '{name}'")
            if not name:
                name = f"_unnamedTask<{self._next_task}>"  # what DAQmx names an unnamed task
                self._next_task += 1
            self._tasks[name] = _Task(name)
        resp.task.name, resp.new_session_initialized = name, True

    def _rpc_ClearTask(self, req, resp) -> None:
        with self._lock:
            if self._tasks.pop(req.task.name, None) is None:
                raise DaqmxStatus(INVALID_TASK, f"Task Name: {req.task.name}")

    def _rpc_StartTask(self, req, resp) -> None:
        task = self._task(req.task)
        if not task.chans:
            raise DaqmxStatus(CAN_NOT_PERFORM_OP_WHEN_NO_CHANS_IN_TASK, f"Task Name: {task.name}")
        if not task.running:
            ctrs = [c for c in task.chans if c.kind == "ctr"]
            if ctrs:  # a counter counts from its initial count when its task starts
                with self.kiln.lock:
                    self.kiln.sync(time.monotonic(), ("drive",))
                    for c in ctrs:
                        c.zero = int(c.wired.read()) if c.wired is not None else 0
        task.running = True

    def _rpc_StopTask(self, req, resp) -> None:
        task = self._task(req.task)
        task.running = False
        for c in task.chans:
            c.zero = None

    def _rpc_TaskControl(self, req, resp) -> None:
        action = _enum(req, "action")
        if action == TASK_START:
            self._rpc_StartTask(req, resp)
        elif action in (TASK_STOP, TASK_ABORT):
            self._rpc_StopTask(req, resp)
        else:
            self._task(req.task)  # verify, commit, reserve, unreserve: nothing to do on demand

    def _rpc_GetTaskAttributeString(self, req, resp) -> None:
        task, attr = self._task(req.task), _enum(req, "attribute")
        values = {
            TASK_NAME: task.name,
            TASK_CHANNELS: flatten_channel_string([c.name for c in task.chans]),
            TASK_DEVICES: flatten_channel_string(_devices(task)),
        }
        resp.value = _attr(values, attr)

    def _rpc_GetTaskAttributeUInt32(self, req, resp) -> None:
        task, attr = self._task(req.task), _enum(req, "attribute")
        resp.value = _attr({TASK_NUM_CHANS: len(task.chans), TASK_NUM_DEVICES: len(_devices(task))}, attr)

    # -- RPCs: channels -----------------------------------------------------------------------
    def _measures(self, what: str) -> None:
        """A 9203 measures current, a 9215 voltage: the other channel type is refused."""
        if AI_SOURCE[self.model] != what:
            module = "NI 9203" if self.model == "ni-9203" else "NI 9215"
            raise DaqmxStatus(
                INVALID_ATTRIBUTE_VALUE, f"Property: DAQmx_AI_MeasType\nRequested Value: {what}\nDevice: {module}"
            )

    def _rpc_CreateAIVoltageChan(self, req, resp) -> None:
        task = self._task(req.task)
        physical = [self._physical(p) for p in _unflatten(req.physical_channel)]
        self._measures("voltage")
        units = _enum(req, "units")
        if units != UNITS_VOLTS:  # custom scales are not modelled
            raise DaqmxStatus(
                INVALID_ATTRIBUTE_VALUE,
                f"Property: DAQmx_AI_Voltage_Units\nRequested Value: {units}\nValid: {UNITS_VOLTS}",
            )
        Ni9215.check_range(req.min_val, req.max_val)
        rng = (-Ni9215.FULL_SCALE_V, Ni9215.FULL_SCALE_V)
        self._add(task, "ai", physical, req.name_to_assign_to_channel, req.min_val, req.max_val, rng, {"volts": True})

    def _rpc_CreateAICurrentChan(self, req, resp) -> None:
        task = self._task(req.task)
        physical = [self._physical(p) for p in _unflatten(req.physical_channel)]
        if not physical:
            raise DaqmxStatus(PHYSICAL_CHAN_DOES_NOT_EXIST, "Physical Channel Name: ''")
        self._measures("current")
        units = _enum(req, "units")
        if units != UNITS_AMPS:  # from-custom-scale needs scales, which are not modelled
            raise DaqmxStatus(
                INVALID_ATTRIBUTE_VALUE,
                f"Property: DAQmx_AI_Current_Units\nRequested Value: {units}\nValid: {UNITS_AMPS}",
            )
        shunt = _enum(req, "shunt_resistor_loc")
        if shunt not in (SHUNT_INTERNAL, SHUNT_DEFAULT):  # the 9203's shunt is internal only
            raise DaqmxStatus(
                INVALID_ATTRIBUTE_VALUE,
                f"Property: DAQmx_AI_CurrentShunt_Loc\nRequested Value: {shunt}\nValid: {SHUNT_INTERNAL}",
            )
        rng = Ni9203.select_range(req.min_val, req.max_val)
        self._add(task, "ai", physical, req.name_to_assign_to_channel, req.min_val, req.max_val, rng)

    def _rpc_CreateAOVoltageChan(self, req, resp) -> None:
        task = self._task(req.task)
        physical = [self._physical(p, "ao") for p in _unflatten(req.physical_channel)]
        units = _enum(req, "units")
        if units != UNITS_VOLTS:  # custom scales are not modelled
            raise DaqmxStatus(
                INVALID_ATTRIBUTE_VALUE,
                f"Property: DAQmx_AO_Voltage_Units\nRequested Value: {units}\nValid: {UNITS_VOLTS}",
            )
        Ni9263.check_range(req.min_val, req.max_val)
        self._add(task, "ao", physical, req.name_to_assign_to_channel, req.min_val, req.max_val, Ni9263.RANGE_V)

    def _rpc_CreateCIAngEncoderChan(self, req, resp) -> None:
        task = self._task(req.task)
        physical = [self._physical(p, "ctr") for p in _unflatten(req.counter)]
        decoding, units = _enum(req, "decoding_type"), _enum(req, "units")
        if decoding not in TICKS_PER_LINE:  # two-pulse counting on quadrature signals: not modelled
            raise DaqmxStatus(
                INVALID_ATTRIBUTE_VALUE,
                f"Property: DAQmx_CI_Encoder_DecodingType\nRequested Value: {decoding}\nValid: X1, X2, X4",
            )
        if units not in (ANGLE_TICKS, ANGLE_DEGREES, ANGLE_RADIANS):
            raise DaqmxStatus(INVALID_ATTRIBUTE_VALUE, f"Property: DAQmx_CI_AngEncoder_Units\nRequested Value: {units}")
        if req.pulses_per_rev < 1:
            raise DaqmxStatus(
                INVALID_ATTRIBUTE_VALUE,
                f"Property: DAQmx_CI_AngEncoder_PulsesPerRev\nRequested Value: {req.pulses_per_rev}",
            )
        ticks_per_rev = req.pulses_per_rev * TICKS_PER_LINE[decoding]
        per_tick = {ANGLE_TICKS: 1.0, ANGLE_DEGREES: 360.0 / ticks_per_rev, ANGLE_RADIANS: 2.0 * np.pi / ticks_per_rev}[
            units
        ]
        cfg = {
            "decoding": decoding,
            "units": units,
            "pulses_per_rev": req.pulses_per_rev,
            "initial": req.initial_angle,
            "initial_ticks": round(req.initial_angle / per_tick),
            "per_tick": per_tick,
            "zidx": bool(req.zidx_enable),
        }
        self._add(task, "ctr", physical, req.name_to_assign_to_channel, 0.0, 0.0, (0.0, 0.0), cfg)

    def _add(
        self,
        task: _Task,
        kind: str,
        physical: list[str],
        base: str,
        min_val: float,
        max_val: float,
        rng: tuple[float, float],
        cfg: dict | None = None,
    ) -> None:
        if not physical:
            raise DaqmxStatus(PHYSICAL_CHAN_DOES_NOT_EXIST, "Physical Channel Name: ''")
        names = [p if not base else (base if len(physical) == 1 else f"{base}{i}") for i, p in enumerate(physical)]
        with self._lock:
            if any(c.kind != kind for c in task.chans):
                raise DaqmxStatus(MULTI_CHAN_TYPES_IN_TASK, f"Task Name: {task.name}")
            taken = {c.name.lower() for c in task.chans}
            for n in names:
                if n.lower() in taken:
                    raise DaqmxStatus(CHAN_ALREADY_IN_TASK, f"Channel Name: {n}")
                taken.add(n.lower())
            for n, p in zip(names, physical):
                task.chans.append(_Chan(n, p, kind, min_val, max_val, rng, self.wired.get(p.lower()), dict(cfg or {})))

    def _physical(self, name: str, kind: str = "ai") -> str:
        dev, sep, term = name.strip().partition("/")
        kinds = self.modules.get(dev.lower()) if sep else None
        if kinds is None:
            raise DaqmxStatus(INVALID_DEVICE_ID, f"Device Specified: {dev}\nSuggested: {self.module}")
        t = _term(term, TERMS[self.model])
        if t is None or t[0] != kind or kind not in kinds:
            have = ", ".join(f"{dev}/{k}0:{TERMS[self.model][k] - 1}" for k in sorted(kinds))
            raise DaqmxStatus(
                PHYSICAL_CHAN_DOES_NOT_EXIST, f"Device: {dev}\nPhysical Channel Name: {term}\nAvailable: {have}"
            )
        return f"{dev}/{kind}{t[1]}"

    def _chan_attr(self, req) -> list:
        """The attribute's value on each channel named in the request."""
        task, attr = self._task(req.task), _enum(req, "attribute")
        chans = task.find(req.channel)
        if attr == AI_SHUNT_R and any(c.kind == "ai" for c in chans):  # no external shunt (9203), no shunt (9215)
            raise DaqmxStatus(ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT, "Property: DAQmx_AI_CurrentShunt_Resistance")
        if attr == CI_COUNT:  # the live count register
            return [_U32(n % _TWO_32) for n in self._counts(chans, task.running)]
        return [_attr(_chan_attributes(c), attr) for c in chans]

    def _one(self, values: list):
        if not values:
            raise DaqmxStatus(CAN_NOT_PERFORM_OP_WHEN_NO_CHANS_IN_TASK)
        if any(v != values[0] for v in values):
            raise DaqmxStatus(ATTRIBUTE_INCONSISTENT_ACROSS_CHANNELS, f"Values: {values}")
        return values[0]

    def _rpc_GetChanAttributeInt32(self, req, resp) -> None:
        v = self._one(self._chan_attr(req))
        if not isinstance(v, int) or isinstance(v, (bool, _U32)):
            raise DaqmxStatus(ATTR_NOT_SUPPORTED, "Property type is not int32")
        resp.value_raw = v

    def _rpc_GetChanAttributeUInt32(self, req, resp) -> None:
        v = self._one(self._chan_attr(req))
        if not isinstance(v, _U32):
            raise DaqmxStatus(ATTR_NOT_SUPPORTED, "Property type is not uInt32")
        resp.value = v

    def _rpc_GetChanAttributeBool(self, req, resp) -> None:
        v = self._one(self._chan_attr(req))
        if not isinstance(v, bool):
            raise DaqmxStatus(ATTR_NOT_SUPPORTED, "Property type is not bool32")
        resp.value = v

    def _rpc_GetChanAttributeDouble(self, req, resp) -> None:
        v = self._one(self._chan_attr(req))
        if not isinstance(v, float):
            raise DaqmxStatus(ATTR_NOT_SUPPORTED, "Property type is not float64")
        resp.value = v

    def _rpc_GetChanAttributeString(self, req, resp) -> None:
        v = self._chan_attr(req)
        if not all(isinstance(x, str) for x in v):
            raise DaqmxStatus(ATTR_NOT_SUPPORTED, "Property type is not a string")
        resp.value = flatten_channel_string(v)  # DAQmx lists a string property per channel

    # -- RPCs: reading ------------------------------------------------------------------------
    def _rpc_GetReadAttributeUInt32(self, req, resp) -> None:
        task = self._task(req.task)
        resp.value = _attr({READ_NUM_CHANS: len(task.chans)}, _enum(req, "attribute"))

    def _rpc_GetReadAttributeString(self, req, resp) -> None:
        task = self._task(req.task)
        names = flatten_channel_string([c.name for c in task.chans])
        resp.value = _attr({READ_CHANNELS_TO_READ: names}, _enum(req, "attribute"))

    def _readable(self, task: _Task, kind: str) -> None:
        if not task.chans:
            raise DaqmxStatus(CAN_NOT_PERFORM_OP_WHEN_NO_CHANS_IN_TASK, f"Task Name: {task.name}")
        if task.chans[0].kind != kind:
            raise DaqmxStatus(READ_CHAN_TYPE_MISMATCH, f"Task Name: {task.name}")

    def _read(self, task: _Task, n: int, kind: str = "ai") -> np.ndarray:
        """n on-demand scans, shape (n, channels). Reading a stopped task starts it for the
        read and stops it again (DAQmx's implicit start)."""
        self._readable(task, kind)
        if kind == "ctr":
            return np.array([self._angles(task) for _ in range(n)], dtype=float)
        return np.array([self._sample(task.chans) for _ in range(n)], dtype=float)

    def _angles(self, task: _Task) -> list[float]:
        """The F64 reading of each encoder: ticks modulo 2^32 (unsigned, like the U32 read), or
        the signed angle in degrees or radians."""
        out = []
        for c, n in zip(task.chans, self._counts(task.chans, task.running)):
            if c.cfg["units"] == ANGLE_TICKS:
                out.append(float(n % _TWO_32))
            else:
                out.append(c.cfg["initial"] + (n - c.cfg["initial_ticks"]) * c.cfg["per_tick"])
        return out

    def _scalar_task(self, req) -> _Task:
        task = self._task(req.task)
        if len(task.chans) > 1:
            raise DaqmxStatus(ATTR_NOT_SUPPORTED, "A scalar read or write needs a task with one channel.")
        return task

    def _rpc_ReadCounterScalarU32(self, req, resp) -> None:
        task = self._scalar_task(req)
        self._readable(task, "ctr")
        resp.value = self._counts(task.chans, task.running)[0] % _TWO_32

    def _rpc_ReadCounterScalarF64(self, req, resp) -> None:
        resp.value = float(self._read(self._scalar_task(req), 1, "ctr")[0, 0])

    def _rpc_ReadCounterF64Ex(self, req, resp) -> None:
        self._read_f64(req, resp, "ctr")

    # -- RPCs: writing ------------------------------------------------------------------------
    def _write(self, task: _Task, volts: list[float]) -> None:
        """Put one sample per channel out, all or none (on-demand: at once, started or not)."""
        if not task.chans:
            raise DaqmxStatus(CAN_NOT_PERFORM_OP_WHEN_NO_CHANS_IN_TASK, f"Task Name: {task.name}")
        if task.chans[0].kind != "ao":
            raise DaqmxStatus(WRITE_CHAN_TYPE_MISMATCH, f"Task Name: {task.name}")
        for c, v in zip(task.chans, volts):
            if not (c.min_val <= v <= c.max_val):  # also refuses NaN
                raise DaqmxStatus(
                    INVALID_AO_DATA_WRITE,
                    f"Channel Name: {c.name}\nValue Passed: {v}\nMaximum: {c.max_val}\nMinimum: {c.min_val}",
                )
        with self.kiln.lock:
            self.kiln.sync(time.monotonic(), ("drive",))  # the plant integrates the old command to now
            for c, v in zip(task.chans, volts):
                if c.wired is not None:
                    c.wired.write(Ni9263.convert(v))

    def _rpc_WriteAnalogScalarF64(self, req, resp) -> None:
        self._write(self._scalar_task(req), [req.value])

    def _rpc_WriteAnalogF64(self, req, resp) -> None:
        task = self._task(req.task)
        n, k = req.num_samps_per_chan, len(task.chans)
        data = np.asarray(req.write_array, dtype=float)
        if n < 0 or data.size < n * k:  # the server's own check of the request
            raise _RpcAbort(
                grpc.StatusCode.INVALID_ARGUMENT, f"write_array has {data.size} values for {n} samples of {k} channels"
            )
        if k == 0:
            raise DaqmxStatus(CAN_NOT_PERFORM_OP_WHEN_NO_CHANS_IN_TASK, f"Task Name: {task.name}")
        by_channel = _enum(req, "data_layout") == 0  # 0: group by channel, 1: by scan number
        scans = data[: n * k].reshape((k, n)).T if by_channel else data[: n * k].reshape((n, k))
        for scan in scans:  # on demand, each sample in turn; the last one stays
            self._write(task, scan.tolist())
        resp.samps_per_chan_written = n

    def _read_f64(self, req, resp, kind: str) -> None:
        task = self._task(req.task)
        n = req.num_samps_per_chan
        if n < -1:
            raise DaqmxStatus(INVALID_NUMBER_SAMPLES_TO_READ, f"Requested: {n}")
        n = 1 if n in (-1, 0) else n  # on demand, "all available" is one scan
        need = n * len(task.chans)
        size = req.array_size_in_samps or need
        if size < need:
            raise DaqmxStatus(READ_BUFFER_TOO_SMALL, f"Required Buffer Size: {need}\nBuffer Size: {size}")
        data = self._read(task, n, kind)
        by_channel = _enum(req, "fill_mode") == 0  # 0: group by channel, 1: by scan number
        resp.read_array.extend((data.T if by_channel else data).ravel().tolist())
        resp.samps_per_chan_read = n

    def _rpc_ReadAnalogF64(self, req, resp) -> None:
        self._read_f64(req, resp, "ai")

    def _rpc_ReadAnalogScalarF64(self, req, resp) -> None:
        task = self._task(req.task)
        if len(task.chans) != 1:
            raise DaqmxStatus(ATTR_NOT_SUPPORTED, "A scalar read needs a task with one channel.")
        resp.value = float(self._read(task, 1)[0, 0])

    def _rpc_GetErrorString(self, req, resp) -> None:
        resp.error_string = MESSAGES.get(req.error_code, "")


def _devices(task: _Task) -> list[str]:
    return list(dict.fromkeys(c.physical.partition("/")[0] for c in task.chans))


class _U32(int):
    """An attribute value of type uInt32 (the Int32 getter refuses it)."""


def _term(term: str, terms: dict[str, int]) -> tuple[str, int] | None:
    """("ai", 3) for "ai3" where the module has that channel."""
    t = term.strip().lower()
    for kind, n in terms.items():
        if t.startswith(kind) and t[len(kind) :].isdigit() and int(t[len(kind) :]) < n:
            return kind, int(t[len(kind) :])
    return None


def _attr(values: dict, attr: int):
    if attr not in values:
        raise DaqmxStatus(ATTR_NOT_SUPPORTED, f"Property: 0x{attr:X} (not modelled by the emulator)")
    return values[attr]


def _chan_attributes(c: _Chan) -> dict:
    lo, hi = c.rng
    if c.kind == "ao":
        return {
            CHAN_TYPE: CHAN_TYPE_AO,
            AO_OUTPUT_TYPE: OUTPUT_TYPE_VOLTAGE,
            AO_VOLTAGE_UNITS: UNITS_VOLTS,
            AO_MAX: c.max_val,
            AO_MIN: c.min_val,
            AO_DAC_RNG_HIGH: hi,
            AO_DAC_RNG_LOW: lo,
            AO_RESOLUTION: 16.0,
            AO_RES_UNITS: RESOLUTION_BITS,
            PHYSICAL_CHAN_NAME: c.physical,
        }
    if c.kind == "ctr":
        k = c.cfg
        return {
            CHAN_TYPE: CHAN_TYPE_CI,
            CI_MEAS_TYPE: CI_MEAS_ANGULAR_ENCODER,
            CI_DECODING: k["decoding"],
            CI_ANG_UNITS: k["units"],
            CI_PULSES_PER_REV: _U32(k["pulses_per_rev"]),
            CI_INITIAL_ANGLE: float(k["initial"]),
            CI_ZIDX_ENABLE: k["zidx"],
            PHYSICAL_CHAN_NAME: c.physical,
        }
    if c.cfg.get("volts"):  # a 9215's voltage input
        return {
            CHAN_TYPE: CHAN_TYPE_AI,
            AI_MEAS_TYPE: MEAS_TYPE_VOLTAGE,
            AI_VOLTAGE_UNITS: UNITS_VOLTS,
            AI_RES_UNITS: RESOLUTION_BITS,
            AI_MAX: c.max_val,
            AI_MIN: c.min_val,
            AI_RNG_HIGH: hi,
            AI_RNG_LOW: lo,
            AI_RESOLUTION: 16.0,
            PHYSICAL_CHAN_NAME: c.physical,
        }
    return {
        CHAN_TYPE: CHAN_TYPE_AI,
        AI_MEAS_TYPE: MEAS_TYPE_CURRENT,
        AI_CURRENT_UNITS: UNITS_AMPS,
        AI_SHUNT_LOC: SHUNT_INTERNAL,
        AI_RES_UNITS: RESOLUTION_BITS,
        AI_MAX: c.max_val,
        AI_MIN: c.min_val,
        AI_RNG_HIGH: hi,
        AI_RNG_LOW: lo,
        AI_RESOLUTION: 16.0,
        PHYSICAL_CHAN_NAME: c.physical,
    }


__all__ = ["DaqmxGrpcEmulator", "Ni9203", "Ni9215", "Ni9263", "DaqmxStatus"]
