"""A kiln shell scanner, simulated: one axial image of the shell per kiln revolution.

A line scanner beside the kiln sweeps the shell many times a revolution; a proximity switch on
the kiln triggers the end of each revolution, and the scanner reduces the lines of that
revolution to an axial profile: per point along the kiln the mean over the circumference and
its min and max. This model produces those profiles from the plant's shell surface.

Interface (what a server of the scanner, in-process or over OPC UA, needs):

    scanner = ShellScanner(ScannerParams(...), rng)
    scanner.positions_m           # the points' kiln positions (m from the inlet; static), by the
                                  # scanner's own calibration from its coordinate (own_positions_m)
    image = scanner.trigger(kiln_turns, t, rpm, surface)   # after each plant step
        # kiln_turns: the kiln's revolutions since the start (a float, from the drive);
        # t: plant time (s); surface(z) -> the shell surface temperature at kiln positions z.
        # Returns the new ScanImage when a revolution ended and its image arrives, else None.
    scanner.latest                # the last ScanImage that arrived (None before the first)
    scanner.counter               # revolutions the scanner has counted (including missed)
    scanner.fault = "stuck" | "stopped" | None

ScanImage: counter (+1 per revolution; a missed image shows as a jump), time_s (the
revolution's end, plant time), lap_time_s, kiln_rpm, and arrays over the points: mean, minimum,
maximum (degC, NaN where invalid) and valid (False behind a tyre or the girth gear, or where a
dust cloud dims the view so much that the scanner flags it).

What the scanner gets wrong, as real ones do: a fixed pattern per point (emissivity patches),
white noise per point and revolution, dust clouds that read low (most of the cloud unflagged:
a scanner cannot tell dust from a cold shell), images that never arrive (a missed trigger or a
lost read), and the faults "stuck" (the same image again with a new counter) and "stopped" (no
more images).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["ScanImage", "ScannerParams", "ShellScanner"]


@dataclass(frozen=True)
class ScannerParams:
    points: int = 1000
    start_m: float = 0.0  # first and last point, scanner coordinate
    end_m: float = 70.0
    offset_m: float = 0.0  # its calibration: kiln z = offset_m + scale * scanner position
    scale: float = 1.0
    blocked: tuple[tuple[float, float], ...] = ()  # (centre, width) on the kiln: tyres, gear
    noise_c: float = 1.5
    pattern_c: float = 2.0
    spread_c: float = 15.0
    dust_per_revolution: float = 0.08
    dust_flagged_c: float = 50.0
    missed_per_revolution: float = 0.02


@dataclass
class ScanImage:
    counter: int
    time_s: float
    lap_time_s: float
    kiln_rpm: float
    mean: np.ndarray
    minimum: np.ndarray
    maximum: np.ndarray
    valid: np.ndarray


class ShellScanner:
    def __init__(self, params: ScannerParams, rng: np.random.Generator) -> None:
        p = params
        if p.points < 2 or p.end_m == p.start_m or p.scale == 0.0:
            raise ValueError("a scanner needs two points or more over a non-empty range and a non-zero scale")
        self.p = p
        self.rng = rng
        self.own_positions_m = np.linspace(p.start_m, p.end_m, p.points)
        self.positions_m = p.offset_m + p.scale * self.own_positions_m
        blocked = np.zeros(p.points, dtype=bool)
        for centre, width in p.blocked:
            blocked |= np.abs(self.positions_m - centre) <= width / 2
        self.blocked = blocked
        self.pattern = rng.normal(0.0, p.pattern_c, p.points) if p.pattern_c > 0 else np.zeros(p.points)
        self.counter = 0
        self.latest: ScanImage | None = None
        self.fault: str | None = None
        self.dust_clouds = 0
        self.missed = 0
        self._turns = math.nan  # revolutions completed at the last trigger
        self._t_lap = math.nan

    def trigger(
        self, kiln_turns: float, t: float, rpm: float, surface: Callable[[np.ndarray], np.ndarray]
    ) -> ScanImage | None:
        whole = math.floor(kiln_turns)
        if math.isnan(self._turns):  # the first call sets the phase
            self._turns, self._t_lap = whole, t
            return None
        if whole <= self._turns or self.fault == "stopped":
            if self.fault == "stopped":
                self._turns = max(self._turns, whole)
            return None
        self.counter += whole - int(self._turns)
        self._turns = whole
        if rpm > 0.0:  # the trigger passed a little before t: when exactly
            t = t - min((kiln_turns - whole) * 60.0 / rpm, max(t - self._t_lap, 0.0))
        lap, self._t_lap = t - self._t_lap, t
        if self.fault == "stuck" and self.latest is not None:
            old = self.latest
            self.latest = ScanImage(self.counter, t, lap, rpm, old.mean, old.minimum, old.maximum, old.valid)
            return self.latest
        image = self._image(t, lap, rpm, surface)
        if self.rng.random() < self.p.missed_per_revolution:
            self.missed += 1
            return None
        self.latest = image
        return image

    def _image(self, t: float, lap: float, rpm: float, surface: Callable[[np.ndarray], np.ndarray]) -> ScanImage:
        p, rng = self.p, self.rng
        n = p.points
        mean = np.asarray(surface(self.positions_m), dtype=float) + self.pattern
        if p.noise_c > 0:
            mean = mean + rng.normal(0.0, p.noise_c, n)
        valid = ~self.blocked
        if rng.random() < p.dust_per_revolution:
            self.dust_clouds += 1
            lo, hi = float(np.min(self.positions_m)), float(np.max(self.positions_m))
            centre, half, depth = rng.uniform(lo, hi), rng.uniform(1.5, 4.0), rng.uniform(20.0, 80.0)
            dim = depth * np.exp(-(((self.positions_m - centre) / half) ** 6))
            mean = mean - dim
            valid = valid & (dim <= p.dust_flagged_c)
        mean = np.where(valid, mean, np.nan)
        spread = p.spread_c * (1.0 + 0.1 * rng.standard_normal(n)) if p.spread_c > 0 else np.zeros(n)
        return ScanImage(self.counter, t, lap, rpm, mean, mean - spread, mean + spread, valid)
