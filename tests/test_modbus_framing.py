"""Modbus TCP framing, tested with bytes; the blocking client against a scripted socket peer."""

from __future__ import annotations

import socket
import struct
import threading
import time
from collections.abc import Callable

import pytest

from drivers.modbus import framing
from drivers.modbus.client import ModbusClient, ModbusConnectionError, ModbusTimeout
from drivers.modbus.framing import (
    Frame,
    FrameDecoder,
    FrameError,
    ModbusExceptionResponse,
    ReadHoldingRequest,
    TransactionIdMismatch,
    TruncatedFrame,
    WriteMultipleRequest,
)


def adu(tid: int, pdu: bytes, unit: int = 1, proto: int = 0, length: int | None = None) -> bytes:
    return struct.pack(">HHHB", tid, proto, len(pdu) + 1 if length is None else length, unit) + pdu


# ------------------------------------------------------------------------------ encoding
def test_read_request_bytes():
    assert framing.read_holding_request(7096, 112) == bytes.fromhex("03 1bb8 0070")
    assert framing.encode_frame(0x1234, 1, framing.read_holding_request(0, 2)) == bytes.fromhex(
        "1234 0000 0006 01 03 0000 0002"
    )


def test_write_request_bytes():
    pdu = framing.write_multiple_request(1000, bytes.fromhex("40a00000"))
    assert pdu == bytes.fromhex("10 03e8 0002 04 40a00000")


def test_responses_bytes():
    assert framing.read_holding_response(b"\x00\x07") == bytes.fromhex("03 02 0007")
    assert framing.write_multiple_response(1000, 2) == bytes.fromhex("10 03e8 0002")
    assert framing.exception_response(3, 2) == bytes.fromhex("83 02")


@pytest.mark.parametrize("address,count", [(0, 0), (0, 126), (65535, 2), (-1, 1)])
def test_read_request_limits(address, count):
    with pytest.raises(ValueError):
        framing.read_holding_request(address, count)


def test_write_request_limits():
    with pytest.raises(ValueError):
        framing.write_multiple_request(0, b"\x00")  # odd byte count
    with pytest.raises(ValueError):
        framing.write_multiple_request(0, b"\x00\x00" * 124)
    with pytest.raises(ValueError):
        framing.write_multiple_request(0, b"")


def test_encode_frame_rejects_oversized_pdu():
    with pytest.raises(ValueError):
        framing.encode_frame(1, 1, b"\x03" * 254)


# ---------------------------------------------------------------------------- round trips
@pytest.mark.parametrize("address,count", [(0, 1), (7096, 112), (65411, 125)])
def test_read_round_trip(address, count):
    req = framing.decode_request(framing.read_holding_request(address, count))
    assert req == ReadHoldingRequest(address, count)
    data = bytes(range(256))[: 2 * count] if count <= 128 else b"\x01" * (2 * count)
    assert framing.decode_read_response(framing.read_holding_response(data), count) == data


def test_write_round_trip():
    data = bytes.fromhex("0000 0016 0000 001e")
    req = framing.decode_request(framing.write_multiple_request(9096, data))
    assert req == WriteMultipleRequest(9096, data) and req.count == 4
    framing.decode_write_response(framing.write_multiple_response(9096, 4), 9096, 4)


def test_frame_round_trip_through_decoder():
    raw = framing.encode_frame(65535, 7, framing.read_holding_request(3000, 2))
    assert FrameDecoder().feed(raw) == [Frame(65535, 7, raw[7:])]


# ------------------------------------------------------------------------ stream decoder
def test_decoder_byte_by_byte():
    raw = adu(9, framing.read_holding_response(b"\xc6\x1c\x3c\x00"))
    dec = FrameDecoder()
    for b in raw[:-1]:
        assert dec.feed(bytes([b])) == []
    assert dec.pending == len(raw) - 1
    assert dec.feed(raw[-1:]) == [Frame(9, 1, raw[7:])]
    assert dec.pending == 0


def test_decoder_two_frames_and_a_half_in_one_chunk():
    a, b, c = (adu(t, framing.write_multiple_response(t, 1)) for t in (1, 2, 3))
    dec = FrameDecoder()
    frames = dec.feed(a + b + c[:5])
    assert [f.tid for f in frames] == [1, 2]
    assert dec.pending == 5
    assert [f.tid for f in dec.feed(c[5:])] == [3]


def test_decoder_accepts_memoryview():
    raw = adu(4, b"\x83\x02")
    assert FrameDecoder().feed(memoryview(bytearray(raw))) == [Frame(4, 1, b"\x83\x02")]


def test_decoder_rejects_wrong_protocol_id_as_soon_as_the_header_is_in():
    with pytest.raises(FrameError, match="protocol id"):
        FrameDecoder().feed(adu(1, b"\x03\x02\x00\x00", proto=1)[:7])


@pytest.mark.parametrize("length", [0, 1, 255, 65535])
def test_decoder_rejects_impossible_length(length):
    with pytest.raises(FrameError, match="length"):
        FrameDecoder().feed(adu(1, b"\x03", length=length))


def test_decoder_eof_inside_a_frame_is_truncation():
    dec = FrameDecoder()
    dec.feed(adu(1, framing.read_holding_response(b"\x00\x01\x00\x02"))[:10])
    with pytest.raises(TruncatedFrame):
        dec.eof()
    dec.eof()  # nothing held back any more: a clean end


# -------------------------------------------------------------------- malformed responses
def test_exception_reply_raises_with_code():
    with pytest.raises(ModbusExceptionResponse) as err:
        framing.decode_read_response(b"\x83\x02", 2)
    assert err.value.code == 2 and err.value.function == 3
    assert "illegal data address" in str(err.value)
    with pytest.raises(ModbusExceptionResponse) as err:
        framing.decode_write_response(b"\x90\x04", 1000, 2)
    assert err.value.code == 4


@pytest.mark.parametrize(
    "pdu,error",
    [
        (b"", FrameError),  # empty
        (b"\x04\x02\x00\x00", FrameError),  # reply to another function
        (b"\x03", TruncatedFrame),  # no byte count
        (b"\x03\x04\x00\x00", TruncatedFrame),  # fewer data bytes than announced
        (b"\x03\x02\x00\x00", FrameError),  # byte count does not fit the request
        (b"\x03\x04\x00\x00\x00\x00\x00", FrameError),  # bytes after the data
        (b"\x83", TruncatedFrame),  # exception without its code
        (b"\x83\x02\x00", FrameError),  # exception with extra bytes
    ],
)
def test_malformed_read_responses(pdu, error):
    with pytest.raises(error):
        framing.decode_read_response(pdu, 2)


@pytest.mark.parametrize(
    "pdu,error",
    [
        (b"\x10\x03\xe8", TruncatedFrame),
        (b"\x10\x03\xe8\x00\x02\x00", FrameError),
        (b"\x10\x03\xea\x00\x02", FrameError),  # echoes another address
        (b"\x10\x03\xe8\x00\x01", FrameError),  # echoes another count
        (b"\x03\x03\xe8\x00\x02", FrameError),
    ],
)
def test_malformed_write_responses(pdu, error):
    with pytest.raises(error):
        framing.decode_write_response(pdu, 1000, 2)


@pytest.mark.parametrize(
    "pdu,error",
    [
        (b"", FrameError),
        (b"\x03\x00\x00\x00", TruncatedFrame),
        (b"\x03\x00\x00\x00\x02\x00", FrameError),
        (b"\x10\x00\x00\x00", TruncatedFrame),
        (b"\x10\x00\x00\x00\x02\x03\x00\x00\x00", FrameError),  # byte count 3 for 2 registers
        (b"\x10\x00\x00\x00\x02\x04\x00\x00", TruncatedFrame),
        (b"\x10\x00\x00\x00\x01\x02\x00\x00\x00", FrameError),
    ],
)
def test_malformed_requests(pdu, error):
    with pytest.raises(error):
        framing.decode_request(pdu)


def test_unsupported_request_function_is_exception_1():
    with pytest.raises(ModbusExceptionResponse) as err:
        framing.decode_request(b"\x06\x00\x00\x00\x01")
    assert err.value.code == 1 and err.value.function == 6


def test_check_reply():
    framing.check_reply(Frame(5, 1, b""), 5, 1)
    with pytest.raises(TransactionIdMismatch) as err:
        framing.check_reply(Frame(4, 1, b""), 5, 1)
    assert (err.value.expected, err.value.got) == (5, 4)
    with pytest.raises(FrameError, match="unit"):
        framing.check_reply(Frame(5, 2, b""), 5, 1)


# ------------------------------------------------------------------------------ data types
def test_float32_is_big_endian_high_word_first():
    assert framing.encode_float32(-9999.0) == (0xC61C, 0x3C00)
    assert framing.decode_float32(0x40E0, 0x0000) == 7.0
    assert framing.encode_value("FLOAT32", 0.1) == struct.pack(">f", 0.1)


def test_integer_types():
    assert framing.encode_uint32(470012345) == (0x1C03, 0xD1B9)
    assert framing.decode_uint32(0xFFFF, 0xFFFF) == 2**32 - 1
    assert framing.encode_int32(-1) == (0xFFFF, 0xFFFF)
    assert framing.decode_int32(0xFFFF, 0xFFFE) == -2
    assert framing.to_registers("UINT16", 199) == (199,)
    assert framing.from_registers("UINT16", (65535,)) == 65535


@pytest.mark.parametrize(
    "dtype,value", [("UINT16", 65536), ("UINT16", -1), ("UINT32", -1), ("INT32", 2**31), ("FLOAT32", 1e39)]
)
def test_out_of_range_values(dtype, value):
    with pytest.raises((ValueError, OverflowError)):
        framing.encode_value(dtype, value)


def test_from_registers_checks_width_and_type():
    with pytest.raises(ValueError):
        framing.from_registers("FLOAT32", (1,))
    with pytest.raises(ValueError):
        framing.width("FLOAT64")
    assert framing.bytes_to_registers(b"\x01\x02\x03\x04") == (0x0102, 0x0304)
    with pytest.raises(ValueError):
        framing.registers_to_bytes([70000])


# ------------------------------------------------------------------------ client over TCP
Script = Callable[[Frame], list[tuple[bytes, float]]]  # request -> (bytes, delay before) pieces


class ScriptedPeer:
    """A one-connection TCP peer that answers each request frame with scripted bytes."""

    def __init__(self, script: Script) -> None:
        self.script = script
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.requests: list[Frame] = []
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        conn, _ = self.listener.accept()
        dec = FrameDecoder()
        with conn:
            while True:
                try:
                    data = conn.recv(512)
                except OSError:
                    return
                if not data:
                    return
                for frame in dec.feed(data):
                    self.requests.append(frame)
                    for piece, delay in self.script(frame):
                        time.sleep(delay)
                        if piece == b"CLOSE":
                            return
                        try:
                            conn.sendall(piece)
                        except OSError:  # the client gave up and closed: fine
                            return

    def close(self) -> None:
        self.listener.close()
        self.thread.join(2.0)


@pytest.fixture
def peer_factory():
    made: list[tuple[ScriptedPeer, ModbusClient]] = []

    def make(script: Script) -> tuple[ScriptedPeer, ModbusClient]:
        peer = ScriptedPeer(script)
        client = ModbusClient("127.0.0.1", peer.port, timeout_s=0.2)
        made.append((peer, client))
        client.connect()
        return peer, client

    yield make
    for peer, client in made:
        client.close()
        peer.close()


def good_read_reply(frame: Frame) -> bytes:
    req = framing.decode_request(frame.pdu)
    data = b"".join(struct.pack(">H", (req.address + i) & 0xFFFF) for i in range(req.count))
    return framing.encode_frame(frame.tid, frame.unit, framing.read_holding_response(data))


def test_client_reads_reply_delivered_in_pieces(peer_factory):
    def script(frame):
        raw = good_read_reply(frame)
        return [(raw[:3], 0.0), (raw[3:8], 0.01), (raw[8:], 0.01)]

    peer, client = peer_factory(script)
    assert client.read_registers(100, 3) == (100, 101, 102)
    assert client.read_registers(200, 1) == (200,)
    tids = [f.tid for f in peer.requests]
    assert tids[1] == tids[0] + 1 and client.connected


def test_client_write_multiple(peer_factory):
    def script(frame):
        req = framing.decode_request(frame.pdu)
        pdu = framing.write_multiple_response(req.address, req.count)
        return [(framing.encode_frame(frame.tid, 1, pdu), 0)]

    peer, client = peer_factory(script)
    client.write_multiple(1000, [0x40A0, 0])
    client.write_multiple(1002, bytes.fromhex("3f800000"))
    first = framing.decode_request(peer.requests[0].pdu)
    assert first == WriteMultipleRequest(1000, bytes.fromhex("40a00000"))


def test_client_exception_reply_keeps_connection(peer_factory):
    calls = []

    def script(frame):
        calls.append(frame)
        if len(calls) == 1:
            return [(framing.encode_frame(frame.tid, 1, framing.exception_response(3, 2)), 0)]
        return [(good_read_reply(frame), 0)]

    _, client = peer_factory(script)
    with pytest.raises(ModbusExceptionResponse) as err:
        client.read_holding(5000, 2)
    assert err.value.code == 2 and client.connected
    assert client.read_registers(7, 1) == (7,)


def test_client_wrong_transaction_id(peer_factory):
    _, client = peer_factory(lambda f: [(good_read_reply(Frame(f.tid + 1, f.unit, f.pdu)), 0)])
    with pytest.raises(TransactionIdMismatch):
        client.read_holding(0, 1)
    assert not client.connected  # the stream is out of step: the caller must reopen


def test_client_silence_times_out_within_timeout(peer_factory):
    _, client = peer_factory(lambda f: [])
    t0 = time.monotonic()
    with pytest.raises(ModbusTimeout):
        client.read_holding(0, 1)
    elapsed = time.monotonic() - t0
    assert 0.19 <= elapsed < 0.3
    assert not client.connected


def test_client_slow_reply_counts_against_one_deadline(peer_factory):
    # Each piece comes within the timeout, but the whole reply does not: still a timeout.
    def script(frame):
        raw = good_read_reply(frame)
        return [(raw[i : i + 1], 0.05) for i in range(len(raw))]

    _, client = peer_factory(script)
    t0 = time.monotonic()
    with pytest.raises(TruncatedFrame):
        client.read_holding(0, 2)
    assert time.monotonic() - t0 < 0.3


def test_client_truncated_reply(peer_factory):
    _, client = peer_factory(lambda f: [(good_read_reply(f)[:9], 0)])
    with pytest.raises(TruncatedFrame, match="truncated"):
        client.read_holding(0, 2)


def test_client_peer_closes_mid_frame(peer_factory):
    _, client = peer_factory(lambda f: [(good_read_reply(f)[:9], 0), (b"CLOSE", 0)])
    t0 = time.monotonic()
    with pytest.raises(TruncatedFrame):
        client.read_holding(0, 2)
    assert time.monotonic() - t0 < 0.15  # seen at once, not at the timeout


def test_client_peer_closes_between_frames(peer_factory):
    _, client = peer_factory(lambda f: [(b"CLOSE", 0)])
    with pytest.raises(ModbusConnectionError):
        client.read_holding(0, 1)
    with pytest.raises(ModbusConnectionError, match="not connected"):
        client.read_holding(0, 1)


def test_client_garbage_reply(peer_factory):
    _, client = peer_factory(lambda f: [(b"\xde\xad\xbe\xef\x00\x05\x01\x03\x02\x00\x00", 0)])
    with pytest.raises(FrameError, match="protocol id"):
        client.read_holding(0, 1)


def test_client_extra_bytes_after_reply(peer_factory):
    _, client = peer_factory(lambda f: [(good_read_reply(f) + b"\x00", 0)])
    with pytest.raises(FrameError, match="after the reply"):
        client.read_holding(0, 1)


@pytest.mark.integration
def test_client_connect_refused():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # bound, not listening: connections are refused
        client = ModbusClient("127.0.0.1", port, timeout_s=0.2)
        with pytest.raises(ModbusConnectionError, match="cannot connect"):
            client.connect()
