"""The part of the LabJack T7 Modbus map kilnd uses, and a planner that batches reads.

Names are LJM's ("AIN50_EF_READ_A"), so the Modbus and LJM transports share one vocabulary.
Addresses and types follow the T-series Modbus map: 32-bit values take two registers, high
word first. The quadrature count in DIO#_EF_READ_A is documented as UINT32 and holds a two's
complement count: the driver reinterprets it as signed.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from drivers.modbus import framing

# Thermocouple type letter -> AIN#_EF_INDEX (the T7's thermocouple extended features).
TC_EF_INDEX = {"E": 20, "J": 21, "K": 22, "R": 23, "T": 24, "S": 25, "N": 27, "B": 28, "C": 30}
EF_INDEX_TC = {v: k for k, v in TC_EF_INDEX.items()}
TC_UNITS = {0: "K", 1: "C", 2: "F"}  # AIN#_EF_CONFIG_A
TC_UNITS_C = 1
CJC_TEMPERATURE_DEVICE_K = 60052  # AIN#_EF_CONFIG_B default: the T7's own temperature sensor
EF_QUADRATURE = 10  # DIO#_EF_INDEX
QUADRATURE_PAIRS = {0: 1, 2: 3, 6: 7}  # phase A DIO -> phase B DIO (the T7's capable pairs)
NEGATIVE_CH_GND = 199  # AIN#_NEGATIVE_CH: single-ended
AIN_RANGES = (0.01, 0.1, 1.0, 10.0)  # the T7's bipolar input ranges, volts
TC_RANGE_V = 0.1
PRODUCT_ID_T7 = 7.0
TEST_FLOAT32_VALUE = -9999.0  # TEST_FLOAT32 reads this when the word order is right
INVALID_READING = -9999.0  # what a T7 extended feature returns for no valid reading
MUX80_CHANNELS = range(48, 128)


@dataclass(frozen=True, slots=True)
class Register:
    name: str
    address: int
    dtype: str  # "FLOAT32" | "UINT32" | "INT32" | "UINT16"
    writable: bool

    @property
    def width(self) -> int:
        return framing.WIDTHS[self.dtype]


@dataclass(frozen=True, slots=True)
class Family:
    """Registers `prefix{n}{suffix}` for n in `channels`, at base + n * width."""

    prefix: str
    suffix: str
    base: int
    channels: range
    dtype: str
    writable: bool
    # Reading it costs nothing beyond the bytes (no ADC conversion): safe to read in a gap.
    gap_safe: bool = True

    @property
    def width(self) -> int:
        return framing.WIDTHS[self.dtype]

    @property
    def end(self) -> int:
        """One past the last register address."""
        return self.base + len(self.channels) * self.width

    def register(self, n: int) -> Register:
        return Register(f"{self.prefix}{n}{self.suffix}", self.base + n * self.width, self.dtype, self.writable)


_AIN = range(0, 250)
_AIN_EF = range(0, 150)
_DIO = range(0, 23)

FAMILIES: tuple[Family, ...] = (
    # Every AIN# read is an ADC conversion (up to ms at high resolution): never read one in a gap.
    Family("AIN", "", 0, _AIN, "FLOAT32", False, gap_safe=False),
    Family("DAC", "", 1000, range(0, 2), "FLOAT32", True),
    Family("DIO", "_EF_READ_A", 3000, _DIO, "UINT32", False),
    # Reading EF_READ_A of a channel without an extended feature returns -9999 at once (what the
    # kilnd emulator models); a channel with one configured would take a measurement.
    Family("AIN", "_EF_READ_A", 7000, _AIN_EF, "FLOAT32", False),
    Family("AIN", "_EF_READ_B", 7300, _AIN_EF, "FLOAT32", True),
    Family("AIN", "_EF_READ_C", 7600, _AIN_EF, "FLOAT32", True),
    Family("AIN", "_EF_INDEX", 9000, _AIN_EF, "UINT32", True),
    Family("AIN", "_EF_CONFIG_A", 9300, _AIN_EF, "UINT32", True),
    Family("AIN", "_EF_CONFIG_B", 9600, _AIN_EF, "UINT32", True),
    Family("AIN", "_RANGE", 40000, _AIN, "FLOAT32", True),
    Family("AIN", "_NEGATIVE_CH", 41000, _AIN, "UINT16", True),
    Family("AIN", "_RESOLUTION_INDEX", 41500, _AIN, "UINT16", True),
    Family("DIO", "_EF_ENABLE", 44000, _DIO, "UINT32", True),
    Family("DIO", "_EF_INDEX", 44100, _DIO, "UINT32", True),
)

# The T7's watchdog (T-series datasheet section 23; LJM's ljm_constants.json, firmware 1.0016+).
# All are UINT32 except the DAC voltages. The *_DEFAULT registers are kept in flash: they
# survive a power cycle, and every write costs a flash erase/write cycle. The watchdog must be
# disabled (WATCHDOG_ENABLE_DEFAULT = 0) before any other of them is written, except
# WATCHDOG_STRICT_CLEAR; the device refuses the write otherwise (error 2671, SWDT_ENABLED).
# Normal mode: any communication (Modbus over USB, Ethernet or WiFi) clears the timer. Strict
# mode: only writing WATCHDOG_STRICT_KEY_DEFAULT's value to WATCHDOG_STRICT_CLEAR does. When
# the timer reaches WATCHDOG_TIMEOUT_S_DEFAULT the enabled actions run (reset the device, set
# DIO, set DAC0/DAC1 to WATCHDOG_DACn_DEFAULT volts); without a reset the timer starts over and
# the actions repeat at every further timeout. WATCHDOG_STARTUP_DELAY_S_DEFAULT is the first
# timeout after boot. A DAC set by the watchdog stays there until written again.
WATCHDOG_REGISTERS: tuple[Register, ...] = (
    Register("WATCHDOG_ENABLE_DEFAULT", 61600, "UINT32", True),
    Register("WATCHDOG_ADVANCED_DEFAULT", 61602, "UINT32", True),  # bit0/1: IO_CONFIG on timeout
    Register("WATCHDOG_TIMEOUT_S_DEFAULT", 61604, "UINT32", True),
    Register("WATCHDOG_STARTUP_DELAY_S_DEFAULT", 61606, "UINT32", True),
    Register("WATCHDOG_STRICT_ENABLE_DEFAULT", 61610, "UINT32", True),
    Register("WATCHDOG_STRICT_KEY_DEFAULT", 61612, "UINT32", True),
    Register("WATCHDOG_STRICT_CLEAR", 61614, "UINT32", True),  # write-only on a T7
    Register("WATCHDOG_RESET_ENABLE_DEFAULT", 61620, "UINT32", True),
    Register("WATCHDOG_DIO_ENABLE_DEFAULT", 61630, "UINT32", True),
    Register("WATCHDOG_DIO_STATE_DEFAULT", 61632, "UINT32", True),
    Register("WATCHDOG_DIO_DIRECTION_DEFAULT", 61634, "UINT32", True),
    Register("WATCHDOG_DIO_INHIBIT_DEFAULT", 61636, "UINT32", True),
    Register("WATCHDOG_DAC0_ENABLE_DEFAULT", 61640, "UINT32", True),
    Register("WATCHDOG_DAC0_DEFAULT", 61642, "FLOAT32", True),
    Register("WATCHDOG_DAC1_ENABLE_DEFAULT", 61650, "UINT32", True),
    Register("WATCHDOG_DAC1_DEFAULT", 61652, "FLOAT32", True),
)
WATCHDOG_ENABLE = "WATCHDOG_ENABLE_DEFAULT"
WATCHDOG_CLEAR = "WATCHDOG_STRICT_CLEAR"
SWDT_ENABLED = 2671  # the device's error for a watchdog setting written while it is enabled

SINGLES: dict[str, Register] = {
    r.name: r
    for r in (
        Register("TEST_FLOAT32", 55124, "FLOAT32", False),
        Register("PRODUCT_ID", 60000, "FLOAT32", False),
        Register("SERIAL_NUMBER", 60028, "UINT32", False),
        *WATCHDOG_REGISTERS,
    )
}

_FAMILY_BY_KEY = {(f.prefix, f.suffix): f for f in FAMILIES}
_NAME = re.compile(r"^(AIN|DAC|DIO)(\d{1,3})(_[A-Z_]+)?$")


class UnknownRegister(ValueError):
    pass


def lookup(name: str) -> Register:
    """The register called `name` (LJM spelling); UnknownRegister if kilnd's map lacks it."""
    reg = SINGLES.get(name)
    if reg is not None:
        return reg
    m = _NAME.match(name)
    if m:
        fam = _FAMILY_BY_KEY.get((m[1], m[3] or ""))
        n = int(m[2])
        if fam is not None and n in fam.channels and str(n) == m[2]:
            return fam.register(n)
    raise UnknownRegister(f"no T7 register {name!r} in kilnd's register map")


def address_of(name: str) -> tuple[int, str]:
    """(Modbus address, data type) of a register name."""
    reg = lookup(name)
    return reg.address, reg.dtype


def _locate(address: int) -> tuple[Family | None, Register | None]:
    for reg in SINGLES.values():
        if reg.address <= address < reg.address + reg.width:
            return None, reg
    for fam in FAMILIES:
        if fam.base <= address < fam.end:
            return fam, fam.register((address - fam.base) // fam.width)
    return None, None


def covering(address: int) -> Register | None:
    """The register that `address` belongs to (its first or a later word), or None."""
    return _locate(address)[1]


def register_at(address: int) -> Register | None:
    """The register that starts at `address`, or None."""
    reg = covering(address)
    return reg if reg is not None and reg.address == address else None


def gap_readable(address: int) -> bool:
    """Whether a batched read may pass over `address` without asking for it: it exists (else
    the device answers the whole read with an exception) and reading it has no side effect."""
    fam, reg = _locate(address)
    return reg is not None and (fam is None or fam.gap_safe)


def channel_number(channel: str, prefix: str) -> int:
    """'AIN50' -> 50 for prefix 'AIN'; ValueError for anything else."""
    m = re.fullmatch(prefix + r"(\d{1,3})", channel)
    if not m:
        raise ValueError(f"{channel!r} is not a {prefix} channel")
    return int(m[1])


def mux80_negative(channel: int) -> int:
    """The negative channel of a Mux80 differential pair whose positive channel is `channel`:
    positive channels are AIN48-55, 64-71, 80-87, 96-103, 112-119; negative = positive + 8."""
    if channel not in MUX80_CHANNELS or (channel - 16) // 8 % 2:
        raise ValueError(
            f"AIN{channel} cannot be the positive channel of a Mux80 differential pair "
            "(positive channels are AIN48-55, 64-71, 80-87, 96-103, 112-119)"
        )
    return channel + 8


def mux80_host(channel: int) -> int:
    """The built-in AIN an extended channel is multiplexed onto; that AIN is then unavailable."""
    if not 16 <= channel <= 127:
        raise ValueError(f"AIN{channel} is not an extended channel")
    return (channel - 16) // 8


def range_for(volts: float) -> float:
    """The smallest T7 input range that holds +-volts."""
    for r in AIN_RANGES:
        if abs(volts) <= r:
            return r
    raise ValueError(f"{volts} V exceeds the T7's largest input range (+-10 V)")


# ---------------------------------------------------------------------------- read planner
@dataclass(frozen=True, slots=True)
class ReadSpan:
    """One FC3 read: `count` registers from `address`, holding `registers` (address order)."""

    address: int
    count: int
    registers: tuple[Register, ...]

    def offset(self, reg: Register) -> int:
        return reg.address - self.address


def plan_reads(
    registers: Iterable[Register],
    *,
    max_count: int = framing.MAX_READ_COUNT,
    max_gap: int = 32,
    gap_ok: Callable[[int], bool] = gap_readable,
) -> list[ReadSpan]:
    """Group registers into as few FC3 reads as possible.

    Each read spans at most `max_count` registers. Two neighbours share a read when the gap
    between them is at most `max_gap` registers and every gap address passes `gap_ok`: a
    transaction costs a round trip (~1 ms on Ethernet, ~6.5 ms on WiFi), a gap register costs
    2 bytes. Greedy extension from the lowest address is optimal here: the constraints only
    ever forbid joining two neighbours, so no later choice can do better than the longest
    feasible first read.
    """
    regs = sorted({r.address: r for r in registers}.values(), key=lambda r: r.address)
    spans: list[ReadSpan] = []
    group: list[Register] = []
    start = end = 0
    for reg in regs:
        if reg.width > max_count:
            raise ValueError(f"{reg.name} is wider than {max_count} registers")
        if group:
            gap = reg.address - end
            fits = reg.address + reg.width - start <= max_count
            if gap < 0:
                raise ValueError(f"{reg.name} overlaps {group[-1].name}")
            if fits and gap <= max_gap and all(gap_ok(a) for a in range(end, reg.address)):
                group.append(reg)
                end = reg.address + reg.width
                continue
            spans.append(ReadSpan(start, end - start, tuple(group)))
        group = [reg]
        start, end = reg.address, reg.address + reg.width
    if group:
        spans.append(ReadSpan(start, end - start, tuple(group)))
    return spans


def plan_writes(registers: Iterable[Register], *, max_count: int = framing.MAX_WRITE_COUNT) -> list[ReadSpan]:
    """Group registers into FC16 writes: only exactly contiguous ones (a write cannot skip)."""
    regs = list(registers)
    names = [r.name for r in regs]
    if len(set(names)) != len(names):
        raise ValueError("a write batch names a register twice")
    for r in regs:
        if not r.writable:
            raise ValueError(f"{r.name} is read-only")
    return plan_reads(regs, max_count=max_count, max_gap=0)
