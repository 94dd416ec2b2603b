"""Settings of the simulated production kiln, ``[sim.kiln]`` (the 'sim' backend with a
``[sections]`` config): the finer plant, the burning zone, the coating, the shell scanner.
Defaults give the kiln of docs/production-kiln.md; every one is a model assumption, not data."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field, model_validator

from kilnd.config.base import PositiveFloat, Strict

NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Probability = Annotated[float, Field(ge=0, le=1)]


class SimCoatingLoss(Strict):
    """Coating falls off (a ring breaks, a slab drops): at at_s its thickness over
    from_m..to_m becomes `fraction` of what it was; then it builds up again."""

    at_s: NonNegative
    from_m: NonNegative
    to_m: PositiveFloat
    fraction: Annotated[float, Field(ge=0, le=1)] = 0.1

    @model_validator(mode="after")
    def _ordered(self) -> SimCoatingLoss:
        if not self.to_m > self.from_m:
            raise ValueError(f"to_m ({self.to_m}) must exceed from_m ({self.from_m})")
        return self


class SimScanner(Strict):
    """The simulated shell scanner (sim_hardware/plant/scanner.py). Its points lie between
    start_m and end_m of its own coordinate (end_m defaults to the kiln's length); its
    calibration puts a point at offset_m + scale x its position on the kiln, and its profile
    carries those kiln positions (as a scanner driver's does)."""

    points: Annotated[int, Field(ge=2, le=100_000)] = 1000
    start_m: float = 0.0
    end_m: float | None = None
    offset_m: float = 0.0
    scale: float = 1.0
    noise_c: NonNegative = 1.5  # per point and revolution
    pattern_c: NonNegative = 2.0  # fixed per point (emissivity patches), drawn once
    spread_c: NonNegative = 15.0  # min/max around the circumference: mean -/+ this
    dust_per_revolution: Probability = 0.08  # a dust cloud reads 20-80 K low over 3-8 m
    dust_flagged_c: PositiveFloat = 50.0  # points a cloud dims more than this are flagged invalid
    missed_per_revolution: Probability = 0.02  # a revolution's image that never arrives


class SimKiln(Strict):
    refine: Annotated[int, Field(ge=1, le=16)] = 4  # plant cells per observer section
    step_s: PositiveFloat = 10.0  # the plant's longest step
    h_factor: PositiveFloat = 1.0  # the plant's shell h over the model's (h_air)
    tyre_h_factor: PositiveFloat = 0.7  # the shell under a tyre loses heat less well
    h_gas: PositiveFloat = 150.0  # W/m2/K, gas, flame and bed to the coating (effective)
    coating_material: str = "coating"  # a [materials] name
    # The effective driving temperature along the kiln: from t_inlet_c at the feed end to
    # t_outlet_c at the burner end, plus the burning zone's peak (its height scales with fuel).
    t_inlet_c: float = 1000.0
    t_outlet_c: float = 1250.0
    peak_c: NonNegative = 520.0
    peak_width_m: PositiveFloat = 9.0
    # The peak lies distance_m from the outlet at the nominal fuel and speed; more fuel moves it
    # up the kiln (a longer flame), a faster kiln towards the burner; it follows in tau_s.
    distance_m: NonNegative = 14.0
    fuel_shift_m: NonNegative = 30.0  # per unit of fuel / nominal fuel
    speed_shift_m: NonNegative = 20.0  # per unit of speed / nominal speed
    tau_s: PositiveFloat = 1200.0
    coating_max_m: NonNegative = 0.2
    coating_width_m: PositiveFloat = 10.0
    coating_build_s: PositiveFloat = 4 * 3600.0
    coating_erode_s: PositiveFloat = 1.5 * 3600.0
    coating_loss: list[SimCoatingLoss] = []
    inlet_noise_c: NonNegative = 3.0
    outlet_noise_c: NonNegative = 5.0
    scanner: SimScanner = SimScanner()
