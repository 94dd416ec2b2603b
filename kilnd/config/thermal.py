"""Thermal part of the config: materials, slice geometry (eqs 1-2) or direct R/C, observers."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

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


class RiseGains(Strict):
    # (k1 + 1) is the observer's proportional gain; -1 < k1 < 0 is allowed because a physical
    # slice (R1*C2 of hours) needs (k1 + 1) << 1 to keep thermocouple noise out of T1 hat.
    k1: Annotated[float, Field(gt=-1, allow_inf_nan=False)]
    k2: Annotated[float, Field(ge=0, allow_inf_nan=False)]
    tau_s: PositiveFloat = 1.0


class SliceKalmanSettings(Strict):
    """The steady-state Kalman filter per slice (kilnd.algorithms.slice_kalman.SliceKalman).

    model heat_random_walk: q_w is a random walk and T1 follows eq 3 (the default: the best
    q hat); random_walk: T1 is a random walk; integrated_random_walk: T1 and dT1/dt. The noise
    density of the chosen model's random walk is required: q_heat W^2/s (about (change in W)^2
    per second, e.g. 3 for ~100 W per hour), q_t1 K^2/s, q_rate K^2/s^3."""

    model: Literal["heat_random_walk", "random_walk", "integrated_random_walk"] = "heat_random_walk"
    sigma_tc_c: PositiveFloat = 0.5  # thermocouple noise std
    q_heat: PositiveFloat | None = None
    q_t1: PositiveFloat | None = None
    q_rate: PositiveFloat | None = None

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
    # Defaults: critically damped at 0.5 rad/s, stable up to a 1.5 s sample time; they suit a
    # fast slice like the thesis's (R1*C2 ~ 3 s). A physical slice (R1*C2 of hours) needs
    # (k1 + 1) << 1 to keep noise out (see config/lab-kiln.toml).
    t1_observer: RiseGains = RiseGains(k1=0.0, k2=0.0, tau_s=4.0)
    q_observer: RiseGains = RiseGains(k1=0.0, k2=0.0, tau_s=4.0)
    # "rise": the thesis's RISE observers (t1_observer, q_observer); "kalman": one Kalman filter
    # per slice gives T1 hat and q hat with their standard deviations (and also uses T4).
    method: Literal["rise", "kalman"] = "rise"
    kalman: SliceKalmanSettings | None = None
    estimator: Estimator = Estimator()

    @model_validator(mode="after")
    def _kalman_settings(self) -> Thermal:
        if self.method == "kalman" and self.kalman is None:
            raise ValueError("method 'kalman' needs a [thermal.kalman] table (at least q_heat)")
        return self

    # The lab kiln's slices; a production kiln has none and a [sections] table instead.
    slices: list[Slice] = []
