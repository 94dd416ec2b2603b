"""The LabJack T7's own watchdog, as kilnd sets it up: if the daemon stops talking to the T7,
the T7 itself puts kilnd's outputs to their zero command.

What the registers do is noted at drivers.labjack.registers.WATCHDOG_REGISTERS. kilnd's use:

- Only a driver that writes DACs on the T7 (the drive task's) manages the watchdog. A driver
  with inputs only (the thermal task's, on its own connection) never touches it.
- The timeout action sets every DAC that carries a kilnd output to that output's zero_v, its
  zero command: a zero current reference, so the drive's own current loop holds 0 A and the kiln
  coasts (with current_loop = "daemon", zero_v means 0 V of armature voltage, which brakes a
  turning motor: a fixed voltage cannot be the back-EMF). DACs kilnd does not write and the DIO
  action are left as found (a plant interlock may use them). The reset action and the IO_CONFIG
  actions (WATCHDOG_ADVANCED) are turned off: after either the DACs would come up at their
  power-up value instead of the safe one.
- open() reads the settings first and writes nothing when they already match: they live in
  flash, and a reconnect must not wear it. Otherwise three ordered batches, because the T7
  refuses watchdog settings while its watchdog is on: WATCHDOG_ENABLE_DEFAULT = 0; the settings
  (startup delay = timeout, so a T7 rebooting unattended goes safe after one timeout too);
  WATCHDOG_ENABLE_DEFAULT = 1.
- Strict mode (the default): the key is written to WATCHDOG_STRICT_CLEAR at open and then by
  write() once timeout/4 has passed since the last clear: one extra transaction every timeout/4,
  not every cycle. Without strict mode any communication clears the timer, including the thermal
  task's reads of the same T7, so a stuck drive task would not trip it.
- watchdog_timeout_s = 0: a watchdog found on is switched off; its settings are left alone.

While the daemon is not running the watchdog keeps expiring every timeout and re-applying the
DAC values, so another program writing those DACs sees them reset.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from drivers.base import DeviceError
from drivers.labjack import registers as regmap

ENABLE, CLEAR = regmap.WATCHDOG_ENABLE, regmap.WATCHDOG_CLEAR
STRICT_KEY = 0x4B494C4E  # "KILN"; any non-zero UINT32 would do


class _Transport(Protocol):
    def prepare_read(self, names: Sequence[str]) -> object: ...

    def read(self, batch: object, out: list[float]) -> None: ...

    def prepare_write(self, names: Sequence[str]) -> object: ...

    def write(self, batch: object, values: Sequence[float]) -> None: ...


def _same(have: float, want: float) -> bool:
    # DAC voltages come back through float32 (2.5 exactly, 1.1 as 1.10000002); the rest are ints.
    return abs(have - want) <= 1e-6 * max(1.0, abs(want))


class T7Watchdog:
    """The watchdog settings one T7 driver wants, and the key writes of strict mode.

    dacs: DAC number -> the voltage it must take on timeout (its output's zero_v).
    """

    def __init__(self, device: str, timeout_s: int, strict: bool, dacs: dict[int, float]) -> None:
        if timeout_s < 0:
            raise ValueError("the watchdog timeout cannot be negative")
        self.device = device
        self.timeout_s = int(timeout_s)
        self.strict = bool(strict) and self.timeout_s > 0
        self.dacs = dict(sorted(dacs.items()))
        self.settings = self._settings()
        self.clear_every_s = self.timeout_s / 4.0
        self.batches_written = 0  # setting batches the last configure() wrote (0: already right)
        self._clear_batch: object = None
        self._next_clear = 0.0

    def _settings(self) -> dict[str, float]:
        """Every register kilnd sets, except WATCHDOG_ENABLE_DEFAULT, in address order."""
        if not self.timeout_s:
            return {}
        t = self.timeout_s
        s: dict[str, float] = {
            "WATCHDOG_ADVANCED_DEFAULT": 0,
            "WATCHDOG_TIMEOUT_S_DEFAULT": t,
            "WATCHDOG_STARTUP_DELAY_S_DEFAULT": t,
            "WATCHDOG_STRICT_ENABLE_DEFAULT": int(self.strict),
            "WATCHDOG_STRICT_KEY_DEFAULT": STRICT_KEY if self.strict else 0,
            "WATCHDOG_RESET_ENABLE_DEFAULT": 0,
        }
        for n, volts in self.dacs.items():
            s[f"WATCHDOG_DAC{n}_ENABLE_DEFAULT"] = 1
            s[f"WATCHDOG_DAC{n}_DEFAULT"] = float(volts)
        return s

    def steps(self, current: dict[str, float]) -> list[dict[str, float]]:
        """The ordered write batches that take the device from `current` (the values of
        WATCHDOG_ENABLE_DEFAULT and of every key of `settings`) to what kilnd wants; [] when it
        is there already."""
        on = current[ENABLE] != 0
        if not self.timeout_s:
            return [{ENABLE: 0}] if on else []
        if on and all(_same(current[k], v) for k, v in self.settings.items()):
            return []
        return [{ENABLE: 0}, dict(self.settings), {ENABLE: 1}]

    def configure(self, t: _Transport, now: float) -> None:
        """At open: bring the device's watchdog to the wanted settings, then (strict) clear it."""
        names = [ENABLE, *self.settings]
        current = [0.0] * len(names)
        try:
            t.read(t.prepare_read(names), current)
            steps = self.steps(dict(zip(names, current)))
            for step in steps:
                t.write(t.prepare_write(list(step)), list(step.values()))
            self.batches_written = len(steps)
            self._clear_batch = t.prepare_write([CLEAR]) if self.strict else None
            if self._clear_batch is not None:
                self._clear(t, now)
        except DeviceError as exc:
            raise DeviceError(
                f"{self.device}: cannot set up the T7 watchdog (firmware 1.0016 or "
                f"later has one; watchdog_timeout_s = 0 leaves it alone): {exc}"
            ) from exc

    def feed(self, t: _Transport, now: float) -> None:
        """From every write(): in strict mode, write the key once timeout/4 has passed."""
        if self._clear_batch is not None and now >= self._next_clear:
            self._clear(t, now)

    def _clear(self, t: _Transport, now: float) -> None:
        t.write(self._clear_batch, [STRICT_KEY])
        self._next_clear = now + self.clear_every_s
