"""The burning zone and the coating of the simulated production kiln (z from the inlet).

Effective driving temperature (gas, flame and bed together, what heats the wall):

    T_drv(z) = T_in + (T_out - T_in) z/L + A f exp(-((z - z_f)/w)^2),   f = fuel / nominal fuel

The peak z_f follows its target with a first-order lag tau:
    z_f* = L - [d0 + s_fuel (f - 1) - s_speed (n/n0 - 1)]
more fuel makes a longer flame (the zone moves up the kiln, away from the burner); a faster
kiln carries the material faster (the zone moves towards the burner).

Coating (m): its equilibrium thickness follows the zone, delta_eq(z) = d_max exp(-((z - z_f -
2 m)/w_c)^2) (none below 5 mm), and the thickness approaches it with tau_build when growing and
tau_erode when eroding: a slow change of the wall's inner resistance. A coating loss makes it
a fraction of itself over a stretch at once (then it builds up again). A gas model with an
energy balance could replace T_drv; for the observers only the heat into the lining matters,
and they do not know it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["BurningZone", "ZoneParams"]


@dataclass(frozen=True)
class ZoneParams:
    length_m: float
    t_inlet_c: float = 1000.0
    t_outlet_c: float = 1250.0
    peak_c: float = 520.0
    peak_width_m: float = 9.0
    distance_m: float = 14.0
    fuel_shift_m: float = 30.0
    speed_shift_m: float = 20.0
    tau_s: float = 1200.0
    coating_max_m: float = 0.2
    coating_width_m: float = 10.0
    coating_build_s: float = 4 * 3600.0
    coating_erode_s: float = 1.5 * 3600.0


class BurningZone:
    def __init__(self, p: ZoneParams, z: np.ndarray) -> None:
        self.p = p
        self.z = np.asarray(z, dtype=float)
        self.z_f = self.target(1.0, 1.0)

    def target(self, fuel_ratio: float, speed_ratio: float) -> float:
        p = self.p
        d = p.distance_m + p.fuel_shift_m * (fuel_ratio - 1.0) - p.speed_shift_m * (speed_ratio - 1.0)
        return float(min(max(p.length_m - d, 0.0), p.length_m))

    def settle(self, fuel_ratio: float, speed_ratio: float) -> None:
        """Put the zone at its target at once (a steady start)."""
        self.z_f = self.target(fuel_ratio, speed_ratio)

    def advance(self, dt: float, fuel_ratio: float, speed_ratio: float) -> None:
        zt = self.target(fuel_ratio, speed_ratio)
        self.z_f += (zt - self.z_f) * -math.expm1(-dt / self.p.tau_s)

    def t_drv(self, fuel_ratio: float) -> np.ndarray:
        p = self.p
        base = p.t_inlet_c + (p.t_outlet_c - p.t_inlet_c) * self.z / p.length_m
        return base + p.peak_c * fuel_ratio * np.exp(-(((self.z - self.z_f) / p.peak_width_m) ** 2))

    def coating_equilibrium(self) -> np.ndarray:
        p = self.p
        d = p.coating_max_m * np.exp(-(((self.z - self.z_f - 2.0) / p.coating_width_m) ** 2))
        return np.where(d > 0.005, d, 0.0)

    def coat(self, delta: np.ndarray, dt: float) -> np.ndarray:
        """The coating thickness dt later."""
        de = self.coating_equilibrium()
        tau = np.where(de > delta, self.p.coating_build_s, self.p.coating_erode_s)
        return de + (delta - de) * np.exp(-dt / tau)
