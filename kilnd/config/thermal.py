"""Thermal part of the config: materials, slice geometry (eqs 1-2) or direct R/C, observers."""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field, model_validator

from kilnd.algorithms import jit
from kilnd.algorithms.gains import RiseDesign, default_q_gains, default_t1_gains
from kilnd.algorithms.rc_model import SliceRC
from kilnd.config.base import Finite, PositiveFloat, Strict, ThermocoupleInput


class Material(Strict):
    k: PositiveFloat  # W/m/K
    rho: PositiveFloat  # kg/m3
    cp: PositiveFloat  # J/kg/K


class ShellPart(Strict):
    material: str
    r_in: PositiveFloat  # m
    r_out: PositiveFloat  # m

    @model_validator(mode="after")
    def _radii(self) -> ShellPart:
        if not self.r_out > self.r_in:
            raise ValueError(f"r_out ({self.r_out}) must exceed r_in ({self.r_in})")
        return self


class Layer(Strict):
    parts: Annotated[list[ShellPart], Field(min_length=1)]


class Geometry(Strict):
    """Three radial layers (T1|T2, T2|T3, T3|T4) of concentric shells, and the outer air film."""

    length_m: PositiveFloat
    h_air: PositiveFloat = 15.0  # W/m2/K, shell to ambient
    layers: Annotated[list[Layer], Field(min_length=3, max_length=3)]

    @model_validator(mode="after")
    def _contiguous(self) -> Geometry:
        parts = [p for layer in self.layers for p in layer.parts]
        for a, b in zip(parts, parts[1:]):
            if abs(a.r_out - b.r_in) > 1e-9:
                raise ValueError(f"shells must be contiguous: r_out {a.r_out} then r_in {b.r_in}")
        return self


class RCValues(Strict):
    r1: PositiveFloat  # K/W
    r2: PositiveFloat
    r3: PositiveFloat
    c1: PositiveFloat  # J/K
    c2: PositiveFloat
    c3: PositiveFloat
    r_air: PositiveFloat  # K/W, shell surface to ambient


class Slice(Strict):
    geometry: str | None = None
    rc: RCValues | None = None
    t1: ThermocoupleInput | None = None  # validation thermocouple on the inner tube
    t2: ThermocoupleInput
    t3: ThermocoupleInput
    t4: ThermocoupleInput
    heat_share: PositiveFloat = 1.0  # share of the burner's wall heat (simulation)

    @model_validator(mode="after")
    def _one_source(self) -> Slice:
        if (self.geometry is None) == (self.rc is None):
            raise ValueError("give exactly one of 'geometry' (a [geometries] name) or 'rc' (R/C values)")
        return self


K1 = Annotated[float, Field(gt=-1, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]


class RiseGains(Strict):
    # (k1 + 1) is the observer's proportional gain; -1 < k1 < 0 is allowed because a physical
    # slice (R1*C2 of hours) needs (k1 + 1) << 1 to keep thermocouple noise out of T1 hat.
    k1: K1
    k2: NonNegative
    tau_s: PositiveFloat = 1.0


class SliceGains(Strict):
    """A thermal RISE observer's gains: one value for every slice, or a list of one per slice."""

    k1: K1 | list[K1]
    k2: NonNegative | list[NonNegative] = 0.0
    tau_s: PositiveFloat | list[PositiveFloat] = 1.0


class T1Gains(SliceGains):
    """The T1 observer's gains and our output filter's corner (rad/s; 0 = none, the thesis's
    observer as it is)."""

    filter_rad_s: NonNegative | list[NonNegative] = 0.0


class SliceKalmanSettings(Strict):
    """The steady-state Kalman filter per slice (kilnd.algorithms.slice_kalman.SliceKalman).

    model heat_random_walk: q_w is a random walk and T1 follows eq 3 (the default: the best
    q hat); random_walk: T1 is a random walk; integrated_random_walk: T1 and dT1/dt. The noise
    density of the chosen model's random walk is required: q_heat W^2/s (about (change in W)^2
    per second, e.g. 3 for ~100 W per hour), q_t1 K^2/s, q_rate K^2/s^3."""

    model: Literal["heat_random_walk", "random_walk", "integrated_random_walk"] = "heat_random_walk"
    # Each one value for every slice, or a list of one per slice (what `kilnd tune` writes).
    sigma_tc_c: PositiveFloat | list[PositiveFloat] = 0.5  # thermocouple noise std
    q_heat: PositiveFloat | list[PositiveFloat] | None = None
    q_t1: PositiveFloat | list[PositiveFloat] | None = None
    q_rate: PositiveFloat | list[PositiveFloat] | None = None

    @model_validator(mode="after")
    def _density_given(self) -> SliceKalmanSettings:
        need = {"heat_random_walk": "q_heat", "random_walk": "q_t1", "integrated_random_walk": "q_rate"}[self.model]
        if getattr(self, need) is None:
            raise ValueError(f"model '{self.model}' needs {need}")
        return self


class Estimator(Strict):
    """Online least squares of the slice parameters (eqs 6-21) for slices with a validation
    thermocouple T1. The heat rate comes from `q_source`: "burner" (fuel flow x heating value x
    wall_fraction, shared over the slices by heat_share) or "profile" (`q_profile`, the total wall
    heat in W over time from the start, shared the same way: a known test profile). A parameter
    is published only once the data identifies it to about `rel_err`."""

    enabled: bool = False
    q_source: Literal["burner", "profile"] = "burner"
    q_profile: list[tuple[Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)]]] | None = None
    beta: PositiveFloat = 0.05  # 1/s, derivative filter corner
    gamma: Annotated[float, Field(ge=0)] = 1.0
    k_ls: PositiveFloat = 1.0
    p0: PositiveFloat = 1.0
    sigma_tc_c: PositiveFloat = 0.5  # sets the identification threshold with rel_err
    rel_err: Annotated[float, Field(gt=0, lt=1)] = 0.01

    @model_validator(mode="after")
    def _profile_given(self) -> Estimator:
        if self.q_source == "profile" and not self.q_profile:
            raise ValueError("q_source 'profile' needs q_profile = [[t_s, W], ...]")
        return self


class Thermal(Strict):
    ambient_c: Finite = 25.0
    settle_s: Annotated[float, Field(ge=0)] = 300.0  # virtual signals 'uncertain' until then
    max_hold_s: Annotated[float, Field(gt=0)] = 60.0  # a bad input held longer: virtual signals bad
    # Left out: derived per slice from its R1*C2 and the thermal task's period
    # (kilnd.algorithms.gains: T1 hat noise ~4x the thermocouple noise, with our output filter
    # where the slice is slow). Given: as given, for every slice or per slice (lists).
    t1_observer: T1Gains | None = None
    q_observer: SliceGains | None = None
    # check-config refuses a T1 hat noise gain above gains.NOISE_GAIN_MAX unless this is true.
    accept_high_noise_gain: bool = False
    # "rise": the thesis's RISE observers (t1_observer, q_observer); "kalman": one Kalman filter
    # per slice gives T1 hat and q hat with their standard deviations (and also uses T4).
    method: Literal["rise", "kalman"] = "rise"
    kalman: SliceKalmanSettings | None = None
    estimator: Estimator = Estimator()
    # The per-slice step: "numpy" (whole-array operations), "compiled" (numba kernels, one pass
    # over the slices: the jit extra), "auto": compiled where numba is installed and the kiln has
    # jit.CROSSOVER_SLICES slices or more. Same results either way (docs/benchmarks.md).
    kernels: Literal["auto", "numpy", "compiled"] = "auto"

    @model_validator(mode="after")
    def _kernels_available(self) -> Thermal:
        if self.kernels == "compiled" and not jit.ENABLED:
            raise ValueError(
                f"kernels = 'compiled' needs the compiled kernels, which are off here ({jit.off_reason()})"
            )
        return self

    @model_validator(mode="after")
    def _kalman_settings(self) -> Thermal:
        if self.method == "kalman" and self.kalman is None:
            raise ValueError("method 'kalman' needs a [thermal.kalman] table (at least q_heat)")
        return self

    # The lab kiln's slices; a production kiln has none and a [sections] table instead.
    slices: list[Slice] = []

    @model_validator(mode="after")
    def _per_slice_lengths(self) -> Thermal:
        n = len(self.slices)
        tables = (("t1_observer", self.t1_observer), ("q_observer", self.q_observer), ("kalman", self.kalman))
        for name, table in tables:
            if table is None:
                continue
            for key, value in table.model_dump().items():
                if isinstance(value, list) and len(value) != n:
                    raise ValueError(f"{name}.{key}: {len(value)} values for {n} slices (give one, or one per slice)")
        return self

    def observer_gains(self, rc: SliceRC, dt: float) -> tuple[RiseDesign, RiseDesign]:
        """The T1 and heat-rate observers' gains per slice at the period dt: as configured, or
        derived (kilnd.algorithms.gains) where a table is left out."""
        t1 = default_t1_gains(rc.r1 * rc.c2, dt) if self.t1_observer is None else _design(self.t1_observer, rc.n)
        q = default_q_gains(t1, dt) if self.q_observer is None else _design(self.q_observer, rc.n)
        return t1, q


def per_slice(value: float | list[float], n: int) -> np.ndarray:
    """A config value given once or per slice, as an array of one per slice."""
    return np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy()


def _design(g: SliceGains, n: int) -> RiseDesign:
    wf = g.filter_rad_s if isinstance(g, T1Gains) else 0.0
    return RiseDesign(per_slice(g.k1, n), per_slice(g.k2, n), per_slice(g.tau_s, n), per_slice(wf, n))
