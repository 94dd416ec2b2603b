"""Sans-I/O Modbus TCP: bytes in, messages out, no sockets.

An ADU is the 7-byte MBAP header (transaction id, protocol id = 0, length of what follows, unit
id) and a PDU (function code + data). Only what kilnd needs is implemented: FC3 read holding
registers, FC16 write multiple registers and exception replies, in both directions (a client
encodes requests and decodes responses; a test server or an emulator front does the reverse).

Modbus TCP has no resynchronisation marker: after a malformed header the byte stream cannot be
trusted, so every FrameError means "close this connection".
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

FC_READ_HOLDING = 0x03
FC_WRITE_MULTIPLE = 0x10
EXCEPTION_BIT = 0x80

MBAP = struct.Struct(">HHHB")  # transaction id, protocol id, length (unit + PDU), unit id
MBAP_SIZE = MBAP.size  # 7
MAX_PDU = 253
MAX_READ_COUNT = 125  # registers per FC3 (the PDU limit: 1 + 1 + 2 * 125 = 252 bytes)
MAX_WRITE_COUNT = 123  # registers per FC16 (1 + 2 + 2 + 1 + 2 * 123 = 252 bytes)

_READ_REQ = struct.Struct(">BHH")  # function, address, count
_WRITE_REQ_HEAD = struct.Struct(">BHHB")  # function, address, count, byte count
_WRITE_RSP = struct.Struct(">BHH")  # function, address, count
_READ_RSP_HEAD = struct.Struct(">BB")  # function, byte count
_EXC = struct.Struct(">BB")  # function | 0x80, exception code

EXCEPTION_NAMES = {
    1: "illegal function",
    2: "illegal data address",
    3: "illegal data value",
    4: "server device failure",
    5: "acknowledge",
    6: "server device busy",
    8: "memory parity error",
    10: "gateway path unavailable",
    11: "gateway target device failed to respond",
}


# --------------------------------------------------------------------------------- errors
class ModbusError(Exception):
    """Anything that makes a Modbus transaction fail."""


class FrameError(ModbusError):
    """Bytes that are not a well-formed frame (or not the reply the request asked for)."""


class TruncatedFrame(FrameError):
    """A frame shorter than its header or byte count announces."""


class TransactionIdMismatch(ModbusError):
    def __init__(self, expected: int, got: int) -> None:
        super().__init__(f"reply has transaction id {got}, expected {expected}")
        self.expected = expected
        self.got = got


class ModbusExceptionResponse(ModbusError):
    """The server answered with a Modbus exception code."""

    def __init__(self, function: int, code: int) -> None:
        name = EXCEPTION_NAMES.get(code, "unknown exception")
        super().__init__(f"Modbus exception {code} ({name}) for function {function}")
        self.function = function
        self.code = code


# ------------------------------------------------------------------------------- messages
@dataclass(frozen=True, slots=True)
class Frame:
    tid: int
    unit: int
    pdu: bytes


@dataclass(frozen=True, slots=True)
class ReadHoldingRequest:
    address: int
    count: int


@dataclass(frozen=True, slots=True)
class WriteMultipleRequest:
    address: int
    data: bytes  # the register values, big-endian, 2 bytes each

    @property
    def count(self) -> int:
        return len(self.data) // 2


Request = ReadHoldingRequest | WriteMultipleRequest


def _check_span(address: int, count: int, limit: int) -> None:
    if not 1 <= count <= limit:
        raise ValueError(f"register count {count} is outside 1..{limit}")
    if not 0 <= address <= 0xFFFF or address + count > 0x10000:
        raise ValueError(f"registers {address}..{address + count - 1} are outside 0..65535")


# ------------------------------------------------------------------------------- encoding
def encode_frame(tid: int, unit: int, pdu: bytes) -> bytes:
    if not 1 <= len(pdu) <= MAX_PDU:
        raise ValueError(f"PDU of {len(pdu)} bytes is outside 1..{MAX_PDU}")
    return MBAP.pack(tid & 0xFFFF, 0, len(pdu) + 1, unit & 0xFF) + pdu


def read_holding_request(address: int, count: int) -> bytes:
    _check_span(address, count, MAX_READ_COUNT)
    return _READ_REQ.pack(FC_READ_HOLDING, address, count)


def write_multiple_request(address: int, data: bytes) -> bytes:
    if len(data) % 2:
        raise ValueError("register data must have an even number of bytes")
    count = len(data) // 2
    _check_span(address, count, MAX_WRITE_COUNT)
    return _WRITE_REQ_HEAD.pack(FC_WRITE_MULTIPLE, address, count, len(data)) + bytes(data)


def read_holding_response(data: bytes) -> bytes:
    if len(data) % 2 or not 2 <= len(data) <= 2 * MAX_READ_COUNT:
        raise ValueError(f"{len(data)} bytes of register data cannot be one FC3 reply")
    return _READ_RSP_HEAD.pack(FC_READ_HOLDING, len(data)) + bytes(data)


def write_multiple_response(address: int, count: int) -> bytes:
    return _WRITE_RSP.pack(FC_WRITE_MULTIPLE, address, count)


def exception_response(function: int, code: int) -> bytes:
    return _EXC.pack((function & 0x7F) | EXCEPTION_BIT, code)


# ------------------------------------------------------------------------------- decoding
def decode_request(pdu: bytes) -> Request:
    """A server's view of a request PDU. An unsupported function raises
    ModbusExceptionResponse(function, 1) so a server can answer it as such."""
    if not pdu:
        raise FrameError("empty PDU")
    fc = pdu[0]
    if fc == FC_READ_HOLDING:
        if len(pdu) < _READ_REQ.size:
            raise TruncatedFrame(f"FC3 request of {len(pdu)} bytes, expected {_READ_REQ.size}")
        if len(pdu) > _READ_REQ.size:
            raise FrameError(f"FC3 request of {len(pdu)} bytes, expected {_READ_REQ.size}")
        _, address, count = _READ_REQ.unpack(pdu)
        return ReadHoldingRequest(address, count)
    if fc == FC_WRITE_MULTIPLE:
        if len(pdu) < _WRITE_REQ_HEAD.size:
            raise TruncatedFrame(f"FC16 request of {len(pdu)} bytes is shorter than its header")
        _, address, count, nbytes = _WRITE_REQ_HEAD.unpack_from(pdu)
        if nbytes != 2 * count:
            raise FrameError(f"FC16 request: byte count {nbytes} does not match {count} registers")
        body = len(pdu) - _WRITE_REQ_HEAD.size
        if body < nbytes:
            raise TruncatedFrame(f"FC16 request carries {body} of {nbytes} data bytes")
        if body > nbytes:
            raise FrameError(f"FC16 request has {body - nbytes} bytes after its data")
        return WriteMultipleRequest(address, bytes(pdu[_WRITE_REQ_HEAD.size :]))
    raise ModbusExceptionResponse(fc, 1)


def _check_exception(pdu: bytes, function: int) -> None:
    """Raise for an empty PDU, an exception reply, or a reply to another function."""
    if not pdu:
        raise FrameError("empty PDU")
    fc = pdu[0]
    if fc == function | EXCEPTION_BIT:
        if len(pdu) < _EXC.size:
            raise TruncatedFrame("exception reply without its code")
        if len(pdu) > _EXC.size:
            raise FrameError(f"exception reply of {len(pdu)} bytes, expected {_EXC.size}")
        raise ModbusExceptionResponse(function, pdu[1])
    if fc != function:
        raise FrameError(f"reply has function code {fc}, expected {function}")


def decode_read_response(pdu: bytes, count: int) -> bytes:
    """The register data (2 * count bytes) of an FC3 reply to a request for `count` registers."""
    _check_exception(pdu, FC_READ_HOLDING)
    if len(pdu) < _READ_RSP_HEAD.size:
        raise TruncatedFrame("FC3 reply without its byte count")
    nbytes = pdu[1]
    if nbytes != 2 * count:
        raise FrameError(f"FC3 reply announces {nbytes} bytes, expected {2 * count}")
    body = len(pdu) - _READ_RSP_HEAD.size
    if body < nbytes:
        raise TruncatedFrame(f"FC3 reply carries {body} of {nbytes} data bytes")
    if body > nbytes:
        raise FrameError(f"FC3 reply has {body - nbytes} bytes after its data")
    return pdu[_READ_RSP_HEAD.size :]


def decode_write_response(pdu: bytes, address: int, count: int) -> None:
    """Check an FC16 reply echoes the request's address and count."""
    _check_exception(pdu, FC_WRITE_MULTIPLE)
    if len(pdu) < _WRITE_RSP.size:
        raise TruncatedFrame(f"FC16 reply of {len(pdu)} bytes, expected {_WRITE_RSP.size}")
    if len(pdu) > _WRITE_RSP.size:
        raise FrameError(f"FC16 reply of {len(pdu)} bytes, expected {_WRITE_RSP.size}")
    _, a, c = _WRITE_RSP.unpack(pdu)
    if (a, c) != (address, count):
        raise FrameError(f"FC16 reply echoes {c} registers at {a}, expected {count} at {address}")


def check_reply(frame: Frame, tid: int, unit: int) -> None:
    if frame.tid != tid:
        raise TransactionIdMismatch(tid, frame.tid)
    if frame.unit != unit:
        raise FrameError(f"reply from unit {frame.unit}, expected {unit}")


class FrameDecoder:
    """Reassembles ADUs from a TCP byte stream that arrives in arbitrary pieces.

    feed() returns the complete frames so far and keeps any partial one. The header is checked
    as soon as it is complete (protocol id 0, length within 2..254), so garbage is reported at
    once rather than after waiting for a length that will never come.
    """

    __slots__ = ("_buf",)

    def __init__(self) -> None:
        self._buf = bytearray()

    @property
    def pending(self) -> int:
        """Bytes of an incomplete frame held back."""
        return len(self._buf)

    def reset(self) -> None:
        self._buf.clear()

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        buf = self._buf
        buf += data
        frames: list[Frame] = []
        while len(buf) >= MBAP_SIZE:
            tid, proto, length, unit = MBAP.unpack_from(buf)
            if proto != 0:
                raise FrameError(f"protocol id {proto}, expected 0 (not Modbus TCP)")
            if not 2 <= length <= MAX_PDU + 1:
                raise FrameError(f"MBAP length {length} is outside 2..{MAX_PDU + 1}")
            end = MBAP_SIZE - 1 + length  # the length counts the unit id byte
            if len(buf) < end:
                break
            frames.append(Frame(tid, unit, bytes(buf[MBAP_SIZE:end])))
            del buf[:end]
        return frames

    def eof(self) -> None:
        """The stream ended: a partial frame held back is a truncated frame."""
        if self._buf:
            n = len(self._buf)
            self._buf.clear()
            raise TruncatedFrame(f"stream ended inside a frame ({n} bytes of it received)")


# --------------------------------------------------------------------- register data types
# Big-endian throughout; 32-bit values take two registers, high word first (the LabJack T7 and
# most devices; a device with swapped words shows up as a wrong TEST_FLOAT32).
CODES = {"UINT16": "H", "INT16": "h", "UINT32": "I", "INT32": "i", "FLOAT32": "f"}
WIDTHS = {"UINT16": 1, "INT16": 1, "UINT32": 2, "INT32": 2, "FLOAT32": 2}
_STRUCTS = {t: struct.Struct(">" + c) for t, c in CODES.items()}
_REGS = {1: struct.Struct(">H"), 2: struct.Struct(">HH")}


def width(dtype: str) -> int:
    """Registers a value of `dtype` takes."""
    try:
        return WIDTHS[dtype]
    except KeyError:
        raise ValueError(f"unknown data type {dtype!r}") from None


def encode_value(dtype: str, value: float | int) -> bytes:
    st = _STRUCTS[dtype]
    if dtype != "FLOAT32":
        value = int(value)
    try:
        return st.pack(value)
    except struct.error as exc:
        raise ValueError(f"{value!r} does not fit a {dtype}") from exc


def decode_value(dtype: str, data: bytes | bytearray | memoryview, offset: int = 0) -> float | int:
    return _STRUCTS[dtype].unpack_from(data, offset)[0]


def to_registers(dtype: str, value: float | int) -> tuple[int, ...]:
    return _REGS[WIDTHS[dtype]].unpack(encode_value(dtype, value))


def from_registers(dtype: str, registers: tuple[int, ...] | list[int]) -> float | int:
    w = width(dtype)
    if len(registers) != w:
        raise ValueError(f"a {dtype} takes {w} registers, got {len(registers)}")
    return decode_value(dtype, _REGS[w].pack(*registers))


def encode_float32(value: float) -> tuple[int, int]:
    return to_registers("FLOAT32", value)  # type: ignore[return-value]


def decode_float32(hi: int, lo: int) -> float:
    return from_registers("FLOAT32", (hi, lo))  # type: ignore[return-value]


def encode_uint32(value: int) -> tuple[int, int]:
    return to_registers("UINT32", value)  # type: ignore[return-value]


def decode_uint32(hi: int, lo: int) -> int:
    return from_registers("UINT32", (hi, lo))  # type: ignore[return-value]


def encode_int32(value: int) -> tuple[int, int]:
    return to_registers("INT32", value)  # type: ignore[return-value]


def decode_int32(hi: int, lo: int) -> int:
    return from_registers("INT32", (hi, lo))  # type: ignore[return-value]


def registers_to_bytes(registers: list[int] | tuple[int, ...]) -> bytes:
    try:
        return struct.pack(f">{len(registers)}H", *registers)
    except struct.error as exc:
        raise ValueError("register values must be within 0..65535") from exc


def bytes_to_registers(data: bytes | bytearray | memoryview) -> tuple[int, ...]:
    if len(data) % 2:
        raise ValueError("register data must have an even number of bytes")
    return struct.unpack(f">{len(data) // 2}H", data)
