"""Alicat ASCII serial protocol, sans I/O: requests and replies to and from bytes.

Wire format (Alicat Serial Primer; cross-checked against numat/alicat and alicatlib):

* Every message ends in CR (``\\r``). A request starts with the unit id letter (A-Z; the
  device in polling mode answers only its own letter, so several share an RS-485 line):
  ``A\\r`` polls, ``AS18.5\\r`` sets the set point (legacy ``S``: accepted by every firmware;
  9v00+ also has ``LS``), ``AG8\\r`` selects gas 8 (legacy ``G``; 10v05+ also has ``GS``).
  Devices take commands in either case (the manual's examples are lower case, ``ag8``).
* A poll, ``S`` or ``G`` is answered with a data frame: whitespace-separated
  ``<id> <pressure> <temperature> <volumetric flow> <mass flow> <set point> <gas> [status...]``,
  numbers as signed fixed-point (``+014.70``), the gas by its short name right-aligned in six
  columns, then zero or more three-letter status words.
* A command the device does not accept is answered ``?`` (the primer's form; real devices also
  send ``A ?``, alicatlib), so both decode to `Rejected`.

Frames with a totalizer column or without a set point (meters) are other layouts; they are
refused with a FrameError rather than guessed at.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Literal

__all__ = [
    "CR",
    "GASES",
    "GAS_INDEX",
    "MAX_LINE",
    "OVER_RANGE",
    "REJECT",
    "STATUS_CODES",
    "FrameError",
    "LineSplitter",
    "Rejected",
    "Reply",
    "ReplyDecoder",
    "Request",
    "decode_reply",
    "decode_request",
    "encode_gas",
    "encode_poll",
    "encode_reply",
    "encode_setpoint",
    "format_number",
]

CR = b"\r"
REJECT = b"?\r"
# A full data frame is ~60 bytes and ~110 with every status word set; beyond this it is noise.
MAX_LINE = 160

# Gas numbers of the primer's numerical gas list (alicatlib's registry, checked against the
# primer). numat/alicat's list disagrees at 13, 16 ('n-C4H10', 'i-C2H10' - a typo) and 25/26
# ('A-75', 'A-25'); we follow alicatlib, whose names are what the data frame's gas field shows.
GASES: dict[int, str] = {
    0: "Air",
    1: "Ar",
    2: "CH4",
    3: "CO",
    4: "CO2",
    5: "C2H6",
    6: "H2",
    7: "He",
    8: "N2",
    9: "N2O",
    10: "Ne",
    11: "O2",
    12: "C3H8",
    13: "nC4H10",
    14: "C2H2",
    15: "C2H4",
    16: "iC4H10",
    17: "Kr",
    18: "Xe",
    19: "SF6",
    20: "C-25",
    21: "C-10",
    22: "C-8",
    23: "C-2",
    24: "C-75",
    25: "He-25",
    26: "He-75",
    27: "A1025",
    28: "Star29",
    29: "P-5",
    30: "NO",
    31: "NF3",
    32: "NH3",
    33: "Cl2",
    34: "H2S",
    35: "SO2",
    36: "C3H6",
}
GAS_INDEX: dict[str, int] = {name: n for n, name in GASES.items()}

# Status words (primer, via alicatlib's StatusCode; P2O, COM, GTA from a 10v20 ??D* table
# captured by K-Dense-AI/lab-instrument-mcps). TMF is "flow overflow during totalize"
# (Alicat EtherNet/IP manual, status bit 12).
STATUS_CODES = frozenset(
    {
        "ADC",  # internal analog-to-digital error: readings are not valid
        "COM",
        "GTA",
        "EXH",  # exhaust valve override
        "HLD",  # valve drive on hold: the set point is not being followed
        "LCK",  # front panel locked
        "MOV",
        "VOV",
        "POV",
        "P2O",
        "TOV",  # mass / volumetric flow, pressure(s), temperature over range
        "OPL",  # over-pressure limit throttling the valve
        "OVR",  # totalizer rolled over
        "TMF",  # flow over range while totalizing
    }
)
OVER_RANGE = frozenset({"MOV", "VOV", "POV", "TOV", "TMF"})

_UNIT = re.compile(r"^[A-Z]$")
_NUMBER = re.compile(r"^[+-]?(?:\d+(?:\.\d*)?|\.\d+)$")  # no exponents, 'nan', or '1_0'
_FIELDS = ("pressure", "temperature", "volumetric_flow", "mass_flow", "setpoint")
_N_FIXED = 1 + len(_FIELDS) + 1  # id, five numbers, gas


class FrameError(ValueError):
    """Bytes that are not a well-formed message of this protocol."""


@dataclass(frozen=True, slots=True)
class Reply:
    """One data frame. Units are the device's own (as ordered: e.g. PSIA, deg C, LPM, SLPM)."""

    unit_id: str
    pressure: float
    temperature: float
    volumetric_flow: float
    mass_flow: float
    setpoint: float
    gas: str
    status: frozenset[str] = frozenset()
    # Weight of the set point field's last digit (0.01 for "+018.50"): what an echoed set
    # point can be compared to.
    setpoint_step: float = 0.01


@dataclass(frozen=True, slots=True)
class Rejected:
    """The device's ``?``: it did not accept the command. unit_id is None for the bare form."""

    unit_id: str | None = None


@dataclass(frozen=True, slots=True)
class Request:
    unit_id: str
    kind: Literal["poll", "setpoint", "gas"]
    value: float | int | None = None


# -- requests --------------------------------------------------------------------------------


def _unit(unit_id: str) -> bytes:
    if not isinstance(unit_id, str) or not _UNIT.match(unit_id):
        raise ValueError(f"unit id must be one letter A-Z, got {unit_id!r}")
    return unit_id.encode("ascii")


def encode_poll(unit_id: str) -> bytes:
    return _unit(unit_id) + CR


def format_number(value: float) -> str:
    """Plain decimal, at most 3 places, no exponent: what the device's parser accepts."""
    if not math.isfinite(value) or abs(value) >= 1e6:
        raise ValueError(f"not a set point the device can take: {value!r}")
    s = f"{value:.3f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def encode_setpoint(unit_id: str, value: float) -> bytes:
    return _unit(unit_id) + b"S" + format_number(float(value)).encode("ascii") + CR


def encode_gas(unit_id: str, index: int) -> bytes:
    if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index <= 255:
        raise ValueError(f"gas number must be an integer 0-255, got {index!r}")
    return _unit(unit_id) + b"G" + str(index).encode("ascii") + CR


def decode_request(line: bytes) -> Request:
    """One request line (without CR), as a device reads it: case-insensitive, spaces allowed
    between the command and its argument. Raises FrameError for anything else."""
    text = _ascii(line).strip().upper()
    if not text or not _UNIT.match(text[0]):
        raise FrameError(f"request does not start with a unit id: {text!r}")
    unit, body = text[0], text[1:].strip()
    if body == "":
        return Request(unit, "poll")
    cmd, arg = body[0], body[1:].strip()
    if cmd == "S" and _NUMBER.match(arg):
        return Request(unit, "setpoint", float(arg))
    if cmd == "G" and arg.isdigit() and int(arg) <= 255:
        return Request(unit, "gas", int(arg))
    raise FrameError(f"unsupported or malformed command {text!r}")


# -- replies ---------------------------------------------------------------------------------


def _field(value: float, decimals: int) -> str:
    # Alicat's fixed-point fields: sign, zero-padded to seven characters ("+014.70").
    return f"{value:+0{7 if decimals else 6}.{decimals}f}"


def encode_reply(reply: Reply, decimals: int = 2) -> bytes:
    """A data frame as a device sends it (for the emulator and for tests)."""
    nums = " ".join(_field(getattr(reply, f), decimals) for f in _FIELDS)
    status = "".join(" " + s for s in sorted(reply.status))
    return f"{reply.unit_id} {nums} {reply.gas:>6}{status}".encode("ascii") + CR


def _ascii(line: bytes) -> str:
    try:
        text = line.decode("ascii")
    except UnicodeDecodeError as exc:
        raise FrameError(f"non-ASCII byte 0x{line[exc.start]:02x} at {exc.start}: {bytes(line)!r}") from None
    for i, ch in enumerate(text):
        if (ch < " " and ch != "\t") or ch == "\x7f":
            raise FrameError(f"control character 0x{ord(ch):02x} at {i}: {bytes(line)!r}")
    return text


def _step(token: str) -> float:
    _, dot, frac = token.partition(".")
    return 10.0 ** -len(frac) if dot else 1.0


def decode_reply(line: bytes, unit_id: str) -> Reply | Rejected:
    """One reply line (without CR) expected from `unit_id`. Raises FrameError."""
    tokens = _ascii(line).split()
    if tokens == ["?"]:
        return Rejected(None)
    if not tokens:
        raise FrameError("empty reply")
    uid = tokens[0]
    if not _UNIT.match(uid):
        raise FrameError(f"reply does not start with a unit id: {tokens[0]!r}")
    if uid != unit_id:
        raise FrameError(f"reply from unit {uid!r}, expected {unit_id!r}")
    if tokens[1:] == ["?"]:
        return Rejected(uid)
    if len(tokens) < _N_FIXED:
        raise FrameError(
            f"wrong field count: {len(tokens)}, expected {_N_FIXED} (id, pressure, "
            "temperature, volumetric flow, mass flow, set point, gas) + status words"
        )
    nums = []
    for name, tok in zip(_FIELDS, tokens[1:6]):
        if not _NUMBER.match(tok):
            raise FrameError(f"non-numeric {name} field {tok!r}")
        nums.append(float(tok))
    gas = tokens[6]
    if _NUMBER.match(gas):
        raise FrameError(
            f"wrong field count: numeric {gas!r} where the gas name belongs "
            "(a totalizer column? only the default layout is supported)"
        )
    status = tokens[7:]
    for s in status:
        if s not in STATUS_CODES:
            raise FrameError(f"unknown status word {s!r}")
    return Reply(uid, *nums, gas, frozenset(status), _step(tokens[5]))


# -- streams ---------------------------------------------------------------------------------


class LineSplitter:
    """CR-terminated lines out of arbitrarily split input (a leading LF, from adapters that send
    CR LF, is dropped). Memory is bounded: of a line longer than max_len only its first
    max_len + 1 bytes are kept, so an over-long line comes out longer than max_len and the
    consumer can tell; the stream resynchronises at its CR."""

    def __init__(self, max_len: int = MAX_LINE) -> None:
        self.max_len = max_len
        self._buf = bytearray()

    @property
    def pending(self) -> int:
        """Bytes held of an unfinished line (at most max_len + 1)."""
        return len(self._buf)

    def reset(self) -> None:
        self._buf.clear()

    def feed(self, data: bytes) -> list[bytes]:
        lines: list[bytes] = []
        buf, cap = self._buf, self.max_len + 1
        start, n = 0, len(data)
        while start < n:
            end = data.find(CR, start)
            stop = n if end < 0 else end
            if buf or end < 0:
                if len(buf) < cap:
                    buf += data[start : min(stop, start + cap - len(buf))]
                if end < 0:
                    break
                line = bytes(buf)
                buf.clear()
            else:
                line = data[start : min(stop, start + cap)]  # the common case: no copy into buf
            lines.append(line[1:] if line[:1] == b"\n" else line)
            start = end + 1
        return lines


class ReplyDecoder:
    """Replies from one unit out of arbitrarily split input: ``feed(bytes) -> [Reply|Rejected]``.

    A bad line raises FrameError; nothing else is lost: replies decoded before it and lines
    after it are returned by the next feed (``feed(b"")`` collects them). An over-long line is
    reported as soon as it passes max_len, once, and dropped when its CR arrives.
    """

    def __init__(self, unit_id: str, max_len: int = MAX_LINE) -> None:
        _unit(unit_id)
        self.unit_id = unit_id
        self._split = LineSplitter(max_len)
        self._lines: list[bytes] = []
        self._ready: list[Reply | Rejected] = []
        self._overflow_reported = False

    @property
    def pending(self) -> int:
        """Bytes not yet returned as a message (a partial line or queued lines)."""
        return self._split.pending + sum(len(x) + 1 for x in self._lines)

    def reset(self) -> None:
        self._split.reset()
        self._lines.clear()
        self._ready.clear()
        self._overflow_reported = False

    def feed(self, data: bytes = b"") -> list[Reply | Rejected]:
        max_len = self._split.max_len
        lines = self._lines
        lines.extend(self._split.feed(data))
        ready = self._ready
        while lines:
            line = lines.pop(0)
            if len(line) > max_len:
                if self._overflow_reported:  # already raised while it was arriving
                    self._overflow_reported = False
                    continue
                raise FrameError(f"line longer than {max_len} bytes: {line[:24]!r}...")
            if not line.strip():
                continue  # a stray CR between messages carries nothing
            ready.append(decode_reply(line, self.unit_id))
        if self._split.pending > max_len and not self._overflow_reported:
            self._overflow_reported = True
            raise FrameError(f"line longer than {max_len} bytes without a CR")
        self._ready = []
        return ready
