"""Drive part of the config: PMDC motor (thesis Table 2), gear, kiln inertia, loops, observer."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from kilnd.config.base import AnalogInput, AnalogOutput, EncoderInput, PositiveFloat, Strict
from kilnd.config.safety import SafeState
from kilnd.config.thermal import RiseGains


class Motor(Strict):
    j_m: PositiveFloat = 0.1590  # kg m2
    b: Annotated[float, Field(ge=0)] = 3.9323e-4  # N m s/rad
    l_a: PositiveFloat = 3.5e-3  # H
    r_a: PositiveFloat = 1.65  # ohm
    k_e: PositiveFloat = 3.0291  # V/(rad/s)
    k_t: PositiveFloat = 3.0291  # N m/A


class TorqueKalman(Strict):
    """kilnd.algorithms.drive_kalman.DriveKalman: sigma_omega is the std of the speed estimate it
    is fed (rad/s); q_torque the load's random-walk density ((N m)^2/s: about (change in N m)^2
    per second)."""

    sigma_omega: PositiveFloat = 0.02
    q_torque: PositiveFloat = 0.05


class Drive(Strict):
    gear_ratio: PositiveFloat = 112 / 12  # motor turns per kiln turn
    j_kiln: Annotated[float, Field(ge=0)]  # kg m2 at the kiln axis
    motor: Motor = Motor()
    rated_torque_nm: PositiveFloat  # full-load torque at the motor shaft
    startup_torque_ratio: Annotated[float, Field(ge=1)] = 2.5  # thesis ch. 1: start-up up to 2.5x
    encoder: EncoderInput
    armature_current: AnalogInput
    command: AnalogOutput
    # Which loop runs where: "drive" = the drive's amplifier closes the current loop and the
    # daemon commands a current reference; "daemon" = the daemon closes it and commands voltage.
    current_loop: Literal["drive", "daemon"] = "drive"
    current_crossover_hz: PositiveFloat = 1000.0
    speed_crossover_hz: PositiveFloat = 5.0
    voltage_limit_v: PositiveFloat = 90.0
    speed_ref_rpm: Annotated[float, Field(ge=0, le=10)] = 1.9  # kiln rpm
    # A test profile [[t_s, rpm], ...] (t from the daemon's start, steps) instead of the fixed
    # speed_ref_rpm: for bench tests and scenario runs.
    speed_ref_profile: list[tuple[Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0, le=10)]]] | None = None
    speed_ramp_rpm_per_s: PositiveFloat = 0.5
    # Upper bound of a speed command over the bus ({prefix}/cmd/drive/speed), kiln rpm.
    speed_max_rpm: Annotated[float, Field(gt=0, le=10)] = 5.0
    encoder_bandwidth_hz: PositiveFloat = 10.0  # speed estimate from encoder counts (PLL)
    torque_observer: RiseGains = RiseGains(k1=39.0, k2=0.0, tau_s=0.1)
    # "rise": the RISE observer (torque_observer); "kalman": speed and load torque by a
    # steady-state Kalman filter (torque_kalman), which also publishes the torque's std.
    torque_method: Literal["rise", "kalman"] = "rise"
    torque_kalman: TorqueKalman = TorqueKalman()
    safe_state: SafeState = SafeState()

    @property
    def j_eq(self) -> float:
        """Inertia at the motor shaft, J_m + J_o/n^2 (eq 49, erratum 6)."""
        return self.motor.j_m + self.j_kiln / self.gear_ratio**2

    @property
    def current_limit_a(self) -> float:
        return self.startup_torque_ratio * self.rated_torque_nm / self.motor.k_t

    @model_validator(mode="after")
    def _command_scale(self) -> Drive:
        if self.current_loop == "drive" and self.command.full_scale < self.current_limit_a:
            raise ValueError(
                f"command.full_scale ({self.command.full_scale} A) is below the current limit "
                f"({self.current_limit_a:.2f} A = startup_torque_ratio*rated_torque_nm/k_t)"
            )
        return self
