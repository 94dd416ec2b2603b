"""The T7 watchdog as the Modbus TCP emulator runs it: settings, timer and DAC action.

Behaviour (drivers.labjack.registers.WATCHDOG_REGISTERS has the register notes):
- The *_DEFAULT settings are the device's flash: they survive an emulator restart (a reboot),
  unlike the rest of the register map. At boot an enabled watchdog starts with the startup
  delay (or the timeout when the delay is 0).
- A write of any watchdog register but WATCHDOG_ENABLE_DEFAULT and WATCHDOG_STRICT_CLEAR while
  the watchdog is on is refused (the emulator answers exception 4, a T7 reports SWDT_ENABLED),
  unless the same write first sets WATCHDOG_ENABLE_DEFAULT to 0. Enabling with a zero timeout is
  refused too.
- Normal mode: every Modbus frame received clears the timer. Strict mode: only writing the key
  to WATCHDOG_STRICT_CLEAR does.
- On expiry the enabled DAC actions run; the timer starts over and they repeat at each further
  expiry (the reset and DIO actions are not emulated). A DAC set this way stays until written.

Time is passed in (monotonic seconds); the emulator calls `expired(now)` before it handles a
frame and from its ticker, and applies what `fire(at)` returns.
"""

from __future__ import annotations

from collections.abc import Callable

from drivers.labjack import registers as regmap

ENABLE, CLEAR = regmap.WATCHDOG_ENABLE, regmap.WATCHDOG_CLEAR
REGISTERS = {r.address: r for r in regmap.WATCHDOG_REGISTERS}
FIRST = min(REGISTERS)
END = max(a + r.width for a, r in REGISTERS.items())
ENABLE_ADDRESS = regmap.lookup(ENABLE).address
CLEAR_ADDRESS = regmap.lookup(CLEAR).address

Reader = Callable[[str], float]  # register name -> its current value in the register map


class T7Watchdog:
    def __init__(self) -> None:
        self.flash: dict[str, float] = {r.name: 0.0 for r in regmap.WATCHDOG_REGISTERS}
        self.enabled = False
        self.deadline: float | None = None
        self.expiries = 0  # how many times the timer ran out (for status and tests)
        self._timeout = 0.0
        self._strict = False
        self._key = 0
        self._dacs: list[tuple[int, float]] = []

    # ----------------------------------------------------------------------- settings
    @staticmethod
    def touches(address: int, count: int) -> bool:
        return address < END and address + count > FIRST

    def boot(self, now: float) -> None:
        """Power-up: the watchdog runs from the settings in flash."""
        self.enabled = False
        self.deadline = None
        if self.flash[ENABLE]:
            self._arm(now, startup=True)

    def allows(self, address: int, values: list[int]) -> bool:
        """Whether the device accepts a write of `values` (registers) at `address`."""
        names = {REGISTERS[a].name for a in range(address, address + len(values)) if a in REGISTERS}
        settings = names - {ENABLE, CLEAR}
        if ENABLE in names:
            # The lowest watchdog register, so the first one a write reaches: disabling makes
            # the settings after it in the same write acceptable, enabling makes them refused.
            i = ENABLE_ADDRESS - address
            if i + 1 >= len(values):
                return False  # half of a 32-bit register
            if ((values[i] << 16) | values[i + 1]) == 0:
                return True
            return not settings and self.flash["WATCHDOG_TIMEOUT_S_DEFAULT"] > 0
        return not (settings and self.enabled)

    def written(self, now: float, address: int, count: int, read: Reader) -> None:
        """After an accepted write covering watchdog registers: take the new values."""
        for a in range(address, address + count):
            reg = REGISTERS.get(a)
            if reg is None:
                continue
            value = read(reg.name)
            if reg.name == CLEAR:
                if self.enabled and self._strict and int(value) == self._key:
                    self.deadline = now + self._timeout
                continue
            self.flash[reg.name] = value
            if reg.name == ENABLE:
                if value and not self.enabled:
                    self._arm(now, startup=False)
                elif not value:
                    self.enabled, self.deadline = False, None

    def _arm(self, now: float, startup: bool) -> None:
        f = self.flash
        self._timeout = float(f["WATCHDOG_TIMEOUT_S_DEFAULT"])
        if self._timeout <= 0.0:
            return  # a T7 refuses to enable without a timeout (allows() makes sure)
        self._strict = bool(f["WATCHDOG_STRICT_ENABLE_DEFAULT"])
        self._key = int(f["WATCHDOG_STRICT_KEY_DEFAULT"])
        self._dacs = [(n, float(f[f"WATCHDOG_DAC{n}_DEFAULT"])) for n in (0, 1) if f[f"WATCHDOG_DAC{n}_ENABLE_DEFAULT"]]
        delay = float(f["WATCHDOG_STARTUP_DELAY_S_DEFAULT"]) if startup else 0.0
        self.enabled = True
        self.deadline = now + (delay or self._timeout)

    def describe(self) -> str:
        if not self.enabled:
            return f"off, {self.expiries} expiries"
        dacs = ", ".join(f"DAC{n} -> {v:g} V" for n, v in self._dacs) or "no DAC action"
        mode = "strict" if self._strict else "normal"
        return f"on, timeout {self._timeout:g} s, {mode}, {self.expiries} expiries; {dacs}"

    # -------------------------------------------------------------------------- timer
    def received(self, now: float) -> None:
        """A frame arrived: in normal mode that clears the timer."""
        if self.enabled and not self._strict:
            self.deadline = now + self._timeout

    def expired(self, now: float) -> float | None:
        """The time the timer ran out at, if it has by `now` and has not been acted on."""
        d = self.deadline
        return d if self.enabled and d is not None and now >= d else None

    def fire(self, at: float) -> list[tuple[int, float]]:
        """Run out at `at`: restart the timer; the (DAC number, volts) to set."""
        self.expiries += 1
        self.deadline = at + self._timeout
        return list(self._dacs)
