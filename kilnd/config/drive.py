"""Drive part of the config: PMDC motor (thesis Table 2), gear, kiln inertia, loops, observer."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from kilnd.algorithms.gains import default_torque_gains
from kilnd.algorithms.pi import speed_pi_gains
from kilnd.algorithms.speed_loop import SpeedLoop, default_speed_filter_hz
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
    # What the speed PI is fed (kilnd.algorithms.speed_loop): "rate" = the rate of the tracking
    # loop's angle estimate through a low-pass at speed_filter_hz (default 5 x
    # encoder_bandwidth_hz); "omega" = its smooth speed state, whose lag costs the loop ~50 deg of
    # phase at a crossover of half the tracking loop's bandwidth.
    speed_feedback: Literal["rate", "omega"] = "rate"
    speed_filter_hz: PositiveFloat | None = None
    # The speed PI acts on b*ref - speed proportionally (2-DOF): b < 1 takes the overshoot of a
    # reference step out and leaves the loop's margins and load rejection as they are.
    speed_setpoint_weight: Annotated[float, Field(ge=0, le=1)] = 1.0
    # Left out: critically damped at a bandwidth of 2 pi encoder_bandwidth_hz / 8 (within the
    # drive rate's sampling cap): faster, it reads the tracking loop's lag as torque.
    torque_observer: RiseGains | None = None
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
    def feedback_filter_hz(self) -> float | None:
        """The low-pass on the speed feedback ("rate"), or None ("omega" is fed as it is)."""
        if self.speed_feedback == "omega":
            return None
        return self.speed_filter_hz or default_speed_filter_hz(self.encoder_bandwidth_hz)

    def speed_loop(self, rate_hz: float, delay_samples: int = 1) -> SpeedLoop:
        """The speed loop as the drive task runs it at rate_hz, with delay_samples of I/O delay."""
        kp, ki = speed_pi_gains(self.j_eq, self.motor.k_t, self.speed_crossover_hz)
        return SpeedLoop(
            self.j_eq,
            self.motor.k_t,
            kp,
            ki,
            1.0 / rate_hz,
            self.encoder_bandwidth_hz,
            feedback=self.speed_feedback,
            filter_hz=self.feedback_filter_hz,
            current_crossover_hz=self.current_crossover_hz,
            delay_samples=delay_samples,
        )

    def torque_gains(self, rate_hz: float) -> RiseGains:
        """The RISE torque observer's gains: as configured, or the default for this drive."""
        if self.torque_observer is not None:
            return self.torque_observer
        k1, tau = default_torque_gains(1.0 / rate_hz, self.encoder_bandwidth_hz)
        return RiseGains(k1=k1, k2=0.0, tau_s=tau)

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
