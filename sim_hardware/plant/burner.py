"""Gas train of the simulated kiln: two mass-flow controllers (fuel, air) and a burner that
turns the fuel flow into wall heat per slice for `ThermalPlant`.

Units: flows in SLPM (standard litres per minute). Methane's lower heating value is
35.8 MJ/m3 at standard conditions, i.e. 35.8e6 J / 1000 L / 60 s = 596.7 W per SLPM.
"""

from __future__ import annotations

import math

import numpy as np

from kilnd.algorithms.profile import Profile

__all__ = ["METHANE_LHV_W_PER_SLPM", "METHANE_STOICH_AIR_FUEL", "MassFlowController", "Burner"]

METHANE_LHV_W_PER_SLPM = 35.8e6 / 1000.0 / 60.0  # 596.67 W per SLPM
METHANE_STOICH_AIR_FUEL = 9.52  # volumes of air per volume of methane (2 O2 / 0.21)


class MassFlowController:
    """Flow follows its set point through a first-order lag, clipped to [0, full_scale].

    The set point comes from `profile` unless a command is written with `command(value)` (what
    the serial or analogue MFC emulators do when the daemon sends a set point); `command(None)`
    goes back to the profile. ``step(t, dt)`` advances from t to t + dt with the set point held at
    its value at t; the lag is integrated exactly (flow += (sp - flow)(1 - exp(-dt/tau))), so any
    dt is stable and tau = 0 follows the set point at once.
    """

    def __init__(
        self,
        profile: Profile | None,
        time_constant_s: float,
        full_scale: float,
        *,
        initial_flow: float = 0.0,
    ) -> None:
        if not time_constant_s >= 0.0:
            raise ValueError("time_constant_s must be >= 0")
        if not full_scale > 0.0:
            raise ValueError("full_scale must be > 0")
        self.profile = profile
        self.time_constant_s = float(time_constant_s)
        self.full_scale = float(full_scale)
        self.flow = min(max(float(initial_flow), 0.0), self.full_scale)
        self._command: float | None = None
        self.setpoint = self.flow
        self._last_dt = -1.0
        self._alpha = 1.0

    def command(self, setpoint: float | None) -> None:
        """Override the profile with a set point (flow units), or None to follow the profile."""
        self._command = None if setpoint is None else float(setpoint)

    @property
    def commanded(self) -> float | None:
        return self._command

    def setpoint_at(self, t: float) -> float:
        if self._command is not None:
            sp = self._command
        elif self.profile is not None:
            sp = self.profile.value(t)
        else:
            sp = 0.0
        return min(max(sp, 0.0), self.full_scale)

    def step(self, t: float, dt: float) -> None:
        if not dt >= 0.0:
            raise ValueError(f"dt must be >= 0, got {dt}")
        self.setpoint = sp = self.setpoint_at(t)
        if dt != self._last_dt:
            self._last_dt = dt
            tau = self.time_constant_s
            self._alpha = 1.0 if tau == 0.0 else -math.expm1(-dt / tau)
        f = self.flow + (sp - self.flow) * self._alpha
        self.flow = min(max(f, 0.0), self.full_scale)


class Burner:
    """Heat into each slice's wall: q_i = wall_fraction * LHV * fuel_flow * share_i (W).

    `shares` (N,) are normalised to sum 1 (the axial distribution of the flame's wall heat).
    With ``stoich_air_fuel`` set (e.g. METHANE_STOICH_AIR_FUEL), combustion is oxygen-limited:
    the burnt fuel is min(fuel, air / stoich_air_fuel), so an air failure starves the kiln as it
    would; left at None (default) the air flow does not enter the heat.
    """

    def __init__(
        self,
        fuel: MassFlowController,
        air: MassFlowController,
        heating_value_w_per_unit: float,
        wall_fraction: float,
        shares: np.ndarray,
        *,
        stoich_air_fuel: float | None = None,
    ) -> None:
        s = np.asarray(shares, dtype=float).ravel()
        if s.size == 0 or np.any(s < 0.0) or not np.all(np.isfinite(s)) or s.sum() <= 0.0:
            raise ValueError("shares must be finite, >= 0 and not all zero")
        if not 0.0 <= wall_fraction <= 1.0:
            raise ValueError("wall_fraction must be in [0, 1]")
        if not heating_value_w_per_unit > 0.0:
            raise ValueError("heating_value_w_per_unit must be > 0")
        if stoich_air_fuel is not None and not stoich_air_fuel > 0.0:
            raise ValueError("stoich_air_fuel must be > 0")
        self.fuel = fuel
        self.air = air
        self.heating_value_w_per_unit = float(heating_value_w_per_unit)
        self.wall_fraction = float(wall_fraction)
        self.shares = s / s.sum()
        self.stoich_air_fuel = stoich_air_fuel

    def step(self, t: float, dt: float) -> None:
        self.fuel.step(t, dt)
        self.air.step(t, dt)

    @property
    def burnt_fuel_flow(self) -> float:
        f = self.fuel.flow
        if self.stoich_air_fuel is not None:
            f = min(f, self.air.flow / self.stoich_air_fuel)
        return f

    @property
    def heat_release_w(self) -> float:
        """Total heat released by the flame, W."""
        return self.heating_value_w_per_unit * self.burnt_fuel_flow

    def heat_to_slices(self) -> np.ndarray:
        """(N,) W into each slice's wall (node T1)."""
        return (self.wall_fraction * self.heat_release_w) * self.shares
