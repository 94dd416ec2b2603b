"""The shell scanner on the bench: one revolution source for every scanner device of a config,
served over OPC UA (``scanner-opcua``) and as 4-20 mA sector outputs on the analog inputs the
config wires them to (``scanner-sectors``), the way one real scanner offers both.

The source is the production kiln's own scanner model (sim_hardware/plant/scanner.py through
:class:`~sim_hardware.production_kiln.KilnScannerSource`) for a config with ``[sections]``; for
a lab kiln with a scanner (config/scanner-bench.toml) it is
:class:`~sim_hardware.scanner_source.StandInScanner`, a 70 m shell on its own revolution clock.

A sector output is the scanner's mean, min or max of the visible points of its sector for the
last revolution, as a loop current (NE 43: 3.8-20.5 mA saturating, 3.5 mA when the sector has no
visible point), read through the wiring's sensor-fault table like every other loop.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from kilnd.config.root import KilndConfig
from kilnd.config.scanner import ScannerOpcua, ScannerSectors, sector_refs
from kilnd.io import scaling
from kilnd.signals.names import sector_key
from kilnd.signals.points import Point
from sim_hardware.scanner_source import Revolution, ScannerSource, StandInScanner, sector_stats
from sim_hardware.wiring import Source, WallClockKiln, Wiring

__all__ = ["FAILURE_MA", "scanner_source", "sector_loops", "wire_sectors"]

FAILURE_MA = 3.5  # what the scanner's output drives for a sector it cannot see (NE 43 low)
_STAT = {"mean": 0, "min": 1, "max": 2}


def scanner_source(cfg: KilndConfig, kiln: WallClockKiln) -> ScannerSource | None:
    """The bench's revolution source when the config has a scanner, else None: the production
    kiln's scanner, advanced with the rest of ``kiln`` (one clock, one lock), or the stand-in."""
    scanners = [d for d in cfg.devices.values() if isinstance(d, (ScannerOpcua, ScannerSectors))]
    if not scanners:
        return None
    production = getattr(kiln.wiring, "kiln", None)  # sim_hardware.production.ProductionWiring
    if production is not None:
        from sim_hardware.production_kiln import KilnScannerSource

        return KilnScannerSource(production, now=kiln.t0, advance=_throttled(kiln), lock=kiln.lock)
    points = min([d.capacity for d in scanners if isinstance(d, ScannerOpcua)] + [1000])
    return StandInScanner(n_points=points)


def _throttled(kiln: WallClockKiln, every_s: float = 0.2) -> Callable[[float], None]:
    """Advance the kiln's thermal part for a server that asks every few milliseconds (a step of
    the fine wall costs about half a millisecond): at most every ``every_s``. A revolution's
    image keeps its exact time (the scanner's trigger interpolates), it only arrives that late."""
    last = [-math.inf]

    def advance(now: float) -> None:
        if now - last[0] >= every_s:
            last[0] = now
            kiln.sync(now, ("thermal",))

    return advance


class _SectorOutputs:
    """The sector statistics of the source's latest revolution, computed once per revolution."""

    def __init__(self, source: ScannerSource, dev: ScannerSectors) -> None:
        self.source = source
        self.edges = [(s.start_m, s.end_m) for s in dev.sectors]
        self._counter: int | None = None
        self._stats = np.full((len(self.edges), 3), np.nan)

    def value(self, k: int, stat: str) -> float:
        rev: Revolution | None = self.source.revolution(time.monotonic())
        if rev is None:
            return math.nan
        if rev.counter != self._counter:
            self._counter = rev.counter
            self._stats = sector_stats(rev, self.edges)
        return float(self._stats[k - 1, _STAT[stat]])


def _loop_ma(value: float, low: float, high: float) -> float:
    if not math.isfinite(value):
        return FAILURE_MA
    ma = scaling.value_to_current(value, low, high)
    return min(max(ma, scaling.NE43_RANGE_LOW), scaling.NE43_RANGE_HIGH)


def sector_loops(cfg: KilndConfig, source: ScannerSource) -> dict[tuple[str, str], Callable[[], float]]:
    """(device, channel) -> the loop current (mA) of every sector scanner output the config
    wires, from ``source``'s latest revolution."""
    out = {}
    for dev in cfg.devices.values():
        if not isinstance(dev, ScannerSectors):
            continue
        outputs = _SectorOutputs(source, dev)
        for k, stat, ref in sector_refs(dev):

            def read(k=k, stat=stat, low=ref.span.low, high=ref.span.high, outputs=outputs) -> float:
                return _loop_ma(outputs.value(k, stat), low, high)

            out[(ref.device, ref.channel)] = read
    return out


def wire_sectors(wiring: Wiring, source: ScannerSource) -> list[tuple[str, str]]:
    """Put every sector scanner's loops on the wiring (before the analog emulators are made, as
    they check their wiring then); the (device, channel) pairs wired."""
    out = []
    thermal_clock = lambda: wiring.thermal.t  # the loops belong to the thermal part's faults
    loops = sector_loops(wiring.cfg, source)
    for dev in wiring.cfg.devices.values():
        if not isinstance(dev, ScannerSectors):
            continue
        for k, stat, ref in sector_refs(dev):
            signal = sector_key(k, stat)
            params = {"low": ref.span.low, "high": ref.span.high, "shunt_ohm": ref.shunt_ohm}
            point = Point(signal, "current_4_20", ref.device, ref.channel, ref.span.unit, params)
            read = loops[(ref.device, ref.channel)]
            faulty = wiring.faults.wrap(ref.device, ref.channel, signal, "current", read, thermal_clock)
            wiring.sources[(ref.device, ref.channel)] = Source(point, "current", faulty, "thermal")
            out.append((ref.device, ref.channel))
    return out
