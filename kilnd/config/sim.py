"""Settings of the simulated kiln (used only by the 'sim' backend)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from kilnd.config.base import Finite, PositiveFloat, Strict
from kilnd.config.sim_kiln import SimKiln

Points = list[tuple[Annotated[float, Field(ge=0)], Finite]]


class SimBurden(Strict):
    radius_m: PositiveFloat
    burden_mass_kg: Annotated[float, Field(ge=0)]
    mu_c: Annotated[float, Field(ge=0)] = 0.4
    burden_angle_deg: Finite = 35.0
    kiln_weight_n: Annotated[float, Field(ge=0)]
    mu_brg: Annotated[float, Field(ge=0)] = 0.001
    bearing_arm_l_m: Annotated[float, Field(ge=0)] = 0.05
    bearing_arm_k_m: Annotated[float, Field(ge=0)] = 0.05
    burden_profile: Points | None = None  # [[t_s, kg], ...] steps of the burden mass
    # Load effects eqs 48-51 leave out: an eccentric kiln (m*e, kg m) gives a torque ripple at the
    # kiln's rotation frequency; burden 'avalanches' as a first-order random torque (motor side).
    unbalance_kg_m: Annotated[float, Field(ge=0)] = 0.0
    load_noise_std_nm: Annotated[float, Field(ge=0)] = 0.0
    load_noise_tau_s: PositiveFloat = 1.0
    breakaway_ratio: Annotated[float, Field(ge=1)] = 1.0  # Coulomb torque at standstill / running


class SimSensorFault(Strict):
    """A fault of one simulated sensor (sim_hardware.sensor_faults: open, current, value, offset,
    freeze, clear) from at_s to until_s (or for good) in seconds of plant time: since the daemon's
    first cycle on the 'sim' backend, since the start of `kilnd sim-hardware`. The channel is
    `signal` (thermal/slice/3/t2) or `device` and `channel` (t7, AIN50). `value` is in the
    input's units: degC (thermocouple), mA (loop), V (analog input), counts (encoder)."""

    signal: str | None = None
    device: str | None = None
    channel: str | None = None
    mode: Literal["open", "current", "value", "offset", "freeze", "clear"]
    value: float | None = None
    at_s: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0
    until_s: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None

    @model_validator(mode="after")
    def _consistent(self) -> SimSensorFault:
        if self.signal is not None and (self.device is not None or self.channel is not None):
            raise ValueError("name the channel by signal or by device and channel, not both")
        if self.signal is None and (self.device is None or self.channel is None):
            raise ValueError("needs signal, or device and channel")
        if (self.value is None) == (self.mode in ("current", "value", "offset")):
            what = "needs a value" if self.value is None else "takes no value"
            raise ValueError(f"mode '{self.mode}' {what}")
        if self.until_s is not None and not self.until_s > self.at_s:
            raise ValueError(f"until_s ({self.until_s}) must be after at_s ({self.at_s})")
        return self


class Sim(Strict):
    seed: int = 1
    start: Literal["ambient", "steady"] = "steady"  # 'steady': start hot at the t=0 heat input
    tc_noise_c: Annotated[float, Field(ge=0)] = 0.5
    pyrometer_noise_c: Annotated[float, Field(ge=0)] = 2.0
    flow_noise_ma: Annotated[float, Field(ge=0)] = 0.005
    current_noise_a: Annotated[float, Field(ge=0)] = 0.01
    fuel_profile: Points = [(0.0, 12.0)]  # [[t_s, setpoint], ...] in the fuel span's unit
    air_profile: Points = [(0.0, 120.0)]
    mfc_time_constant_s: PositiveFloat = 2.0
    dropout_rate_per_h: Annotated[float, Field(ge=0)] = 6.0  # pyrometer dust dropouts (Fig. 13)
    dropout_duration_s: PositiveFloat = 20.0
    dropout_ma: Finite = 3.9
    burden: SimBurden
    drive_amplifier_v_max: PositiveFloat = 90.0
    faults: list[SimSensorFault] = []  # [[sim.faults]]: sensor faults for fault-injection runs
    kiln: SimKiln | None = None  # [sim.kiln]: the production kiln's plant and scanner ([sections])
