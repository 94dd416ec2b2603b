"""A thin blocking Modbus TCP client on the sans-I/O framing.

One request in flight, a deadline of `timeout_s` per transaction (send and receive together),
and no reconnection: any error raises, and any error that leaves the byte stream in doubt
(timeout, malformed or truncated reply, wrong transaction id, socket error) also closes the
socket, so a late reply to a timed-out request is never taken for the answer to the next one.
A Modbus exception reply is a complete, well-formed answer: it raises and leaves the connection
open. The caller reopens after an error either way.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Sequence

from drivers.modbus import framing
from drivers.modbus.framing import FrameDecoder, ModbusError, TruncatedFrame

_RECV_SIZE = framing.MBAP_SIZE + framing.MAX_PDU + 16  # one ADU, plus room to see extra bytes


class ModbusTimeout(ModbusError):
    """No (complete) reply within the transaction's deadline."""


class ModbusConnectionError(ModbusError):
    """Could not connect, or the connection failed or was closed by the peer."""


class ModbusClient:
    def __init__(self, host: str, port: int = 502, timeout_s: float = 0.1, unit_id: int = 1) -> None:
        if not timeout_s > 0:
            raise ValueError("timeout_s must be > 0")
        self.host = host
        self.port = port
        self.timeout_s = float(timeout_s)
        self.unit_id = unit_id
        self._sock: socket.socket | None = None
        self._tid = 0
        self._decoder = FrameDecoder()
        self._rbuf = bytearray(_RECV_SIZE)
        self._rview = memoryview(self._rbuf)

    @property
    def connected(self) -> bool:
        return self._sock is not None

    @property
    def endpoint(self) -> str:
        return f"{self.host}:{self.port}"

    def connect(self) -> None:
        self.close()
        try:
            sock = socket.create_connection((self.host, self.port), timeout=self.timeout_s)
        except OSError as exc:
            raise ModbusConnectionError(f"cannot connect to {self.endpoint}: {exc}") from exc
        # Small request/response frames: don't let Nagle hold a request back for an ACK.
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock = sock
        self._decoder.reset()

    def close(self) -> None:
        sock, self._sock = self._sock, None
        if sock is not None:
            try:
                sock.close()
            except OSError:
                pass

    def __enter__(self) -> ModbusClient:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------------- transactions
    def read_holding(self, address: int, count: int) -> bytes:
        """FC3: the register data, 2 * count bytes, big-endian."""
        pdu = self._transact(framing.read_holding_request(address, count))
        try:
            return framing.decode_read_response(pdu, count)
        except framing.ModbusExceptionResponse:
            raise  # the stream is still in step: the connection stays usable
        except ModbusError:
            self.close()
            raise

    def read_registers(self, address: int, count: int) -> tuple[int, ...]:
        return framing.bytes_to_registers(self.read_holding(address, count))

    def write_multiple(self, address: int, registers: Sequence[int] | bytes | bytearray) -> None:
        """FC16: registers as ints (0..65535) or as their big-endian bytes."""
        if isinstance(registers, (bytes, bytearray, memoryview)):
            data = bytes(registers)
        else:
            data = framing.registers_to_bytes(list(registers))
        pdu = self._transact(framing.write_multiple_request(address, data))
        try:
            framing.decode_write_response(pdu, address, len(data) // 2)
        except framing.ModbusExceptionResponse:
            raise  # the stream is still in step: the connection stays usable
        except ModbusError:
            self.close()
            raise

    def _transact(self, pdu: bytes) -> bytes:
        sock = self._sock
        if sock is None:
            raise ModbusConnectionError(f"not connected to {self.endpoint}")
        self._tid = tid = (self._tid + 1) & 0xFFFF
        deadline = time.monotonic() + self.timeout_s
        try:
            sock.settimeout(self.timeout_s)
            sock.sendall(framing.encode_frame(tid, self.unit_id, pdu))
            frame = self._receive(sock, deadline)
            framing.check_reply(frame, tid, self.unit_id)
        except ModbusError:
            self.close()
            raise
        except OSError as exc:  # reset, broken pipe, ... (socket.timeout is handled in _receive)
            self.close()
            raise ModbusConnectionError(f"{self.endpoint}: {exc}") from exc
        return frame.pdu

    def _receive(self, sock: socket.socket, deadline: float) -> framing.Frame:
        decoder, view = self._decoder, self._rview
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise self._timed_out()
            sock.settimeout(remaining)
            try:
                n = sock.recv_into(self._rbuf)
            except TimeoutError:
                raise self._timed_out() from None
            if n == 0:
                decoder.eof()  # raises TruncatedFrame if a frame was cut off
                raise ModbusConnectionError(f"{self.endpoint} closed the connection")
            frames = decoder.feed(view[:n])
            if frames:
                if len(frames) > 1 or decoder.pending:
                    raise framing.FrameError("unexpected bytes after the reply")
                return frames[0]

    def _timed_out(self) -> ModbusError:
        held = self._decoder.pending
        self._decoder.reset()
        if held:
            return TruncatedFrame(
                f"{self.endpoint}: only {held} bytes of a reply within {self.timeout_s:g} s (truncated reply)"
            )
        return ModbusTimeout(f"{self.endpoint}: no reply within {self.timeout_s:g} s")
