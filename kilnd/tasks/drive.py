"""The drive task: encoder and armature current in, speed PI (and optionally the current PI) and
the load-torque observer (RISE or Kalman), drive command out.

Which loop runs where: the thesis puts the current loop's crossover at 1 kHz, which a loop
sampled at 1 kHz cannot carry. With `current_loop = "drive"` (the default) the drive's own
amplifier closes the current loop and this task commands a current reference through the analog
output; the speed loop (default crossover 5 Hz) runs here at the drive task's rate. With
`current_loop = "daemon"` this task also closes the current loop and commands armature voltage;
config validation only allows that when the task rate is at least 10x the current crossover.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

from kilnd.algorithms.drive_kalman import DriveKalman
from kilnd.algorithms.pi import PI, CascadeSpeedController, current_pi_gains, speed_pi_gains
from kilnd.algorithms.profile import Profile
from kilnd.algorithms.speed_estimator import EncoderSpeedEstimator
from kilnd.algorithms.speed_loop import SpeedFilter
from kilnd.algorithms.torque_observer import LoadTorqueObserver
from kilnd.config.parts import DrivePart
from kilnd.io import scaling
from kilnd.io.hardware import Hardware, TruthSignal
from kilnd.io.image import IOImage
from kilnd.io.validity import InputValidator
from kilnd.operator.alarm_sets import AlarmOutput, drive_alarms
from kilnd.operator.alarms import AlarmBoard
from kilnd.operator.commands import AlarmAck, CommandLog, CommandQueue, ModeCommand, SpeedCommand, TuneCommand
from kilnd.signals.names import COMMAND_STATUS, DRIVE_COMMAND, DRIVE_CURRENT, DRIVE_ENCODER, DRIVE_SIGNALS, DRIVE_STATUS
from kilnd.signals.names import truth as truth_key
from kilnd.signals.publisher import Publisher
from kilnd.signals.quality import LABELS, Quality
from kilnd.tasks.drive_modes import AUTO, CREEP, MANUAL, DriveModes

if TYPE_CHECKING:
    import numpy as np

log = logging.getLogger(__name__)
GOOD, UNCERTAIN, BAD = int(Quality.GOOD), int(Quality.UNCERTAIN), int(Quality.BAD)
RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
# A Kalman torque estimate is good once what is left of a gap is at most half its normal error
# (as the thermal task's, tasks/slice_observers.py): std <= sqrt(1.25) x the steady-state std.
TORQUE_STD_GOOD = math.sqrt(1.25)


class HottestTemperature(Protocol):
    """What the drive's safe state reads of the kiln: its hottest temperature, degC, NaN while
    none is known (the thermal task's or the section task's, which set it each of their cycles)."""

    hottest_c: float


class UnknownTemperature:
    """No thermal task wired (a drive task on its own): the temperature is unknown."""

    __slots__ = ("hottest_c",)

    def __init__(self) -> None:
        self.hottest_c = math.nan


class DriveTask:
    name = "drive"

    def __init__(
        self,
        part: DrivePart,
        hardware: Hardware,
        publisher: Publisher,
        commands: CommandQueue | None = None,
        command_log: CommandLog | None = None,
    ) -> None:
        d = part.drive
        rate = part.rate
        self.period = 1.0 / rate.rate_hz
        self.publish_every = rate.publish_every
        self.hw = hardware
        self.publish_truth = part.publish_truth
        self.pub = publisher
        inputs, outputs = part.inputs, part.outputs
        self.image = IOImage(inputs, outputs)
        self.validator = InputValidator(self.image, part.signals, self.period, frozen_s=part.signals.drive_frozen_s)
        self._i_count = self.image.index(DRIVE_ENCODER)
        self._i_current = self.image.index(DRIVE_CURRENT)
        self._o_command = self.image.out_index(DRIVE_COMMAND)
        self.gear = d.gear_ratio
        self.kt = d.motor.k_t
        self.out_scale = (d.command.full_scale, d.command.full_scale_v, d.command.zero_v)
        self.ramp = d.speed_ramp_rpm_per_s / RPM_PER_RAD_S * d.gear_ratio  # motor rad/s^2
        self.speed_target = d.speed_ref_rpm / RPM_PER_RAD_S * d.gear_ratio  # motor rad/s
        self.speed_ref = 0.0
        self.program_rpm = d.speed_ref_rpm  # auto mode without a profile
        self.setpoint_rpm = d.speed_ref_rpm  # manual mode: the operator's
        self.modes = DriveModes(d.safe_state)
        # A gap in the encoder this short is ridden through (the estimator takes the count
        # across it); a longer one, after which the safe state has taken over, re-locks.
        self.encoder_gap_s = d.safe_state.stale_s
        self.overspeed = 1.25 * d.speed_max_rpm / RPM_PER_RAD_S * d.gear_ratio  # motor rad/s
        self.rad_per_count = 2.0 * math.pi / d.encoder.counts_per_rev
        self.rated_torque = d.rated_torque_nm
        self.b_visc = d.motor.b
        self.j_eq = d.j_eq
        # The kiln's hottest temperature: the thermal task's `hottest_c`, which the daemon wires
        # here (read as an attribute each cycle, not through a call); until then unknown, which
        # counts as hot.
        self.kiln: HottestTemperature = UnknownTemperature()
        # The cycles in a row that ended past their next deadline: kept by the task's runner.
        self.consecutive_overruns = 0
        self._t_enc: float | None = None  # when the speed estimator last took a count
        self._enc_gap_since: float | None = None
        self._on_time: float | None = None  # the last cycle that was not an overrun
        self._safe_logged: str | None = None
        self.coasting = False  # blind safe state: no current
        self.alarms = AlarmBoard(drive_alarms(part.alarms, inputs), part.alarms.republish_s)
        self._overload = self.alarms.alarms.get("drive_overload")
        self._sensor_alarms = [
            (self.alarms.alarms[f"sensor/{p.signal}"], i)
            for i, p in enumerate(inputs)
            if f"sensor/{p.signal}" in self.alarms.alarms
        ]
        # Some sensor alarm is active or its on-delay is running (Alarm.watching; only its update
        # changes that): with none such and no input BAD, updating them would change nothing.
        self._sensors_watching = True
        self.speed_profile = Profile(d.speed_ref_profile) if d.speed_ref_profile else None
        self._target_held = (math.inf, -math.inf)  # the profile's value holds over this
        self._target_rpm = math.nan
        self._t0: float | None = None
        i_max = d.current_limit_a
        kp, ki = speed_pi_gains(d.j_eq, d.motor.k_t, d.speed_crossover_hz)
        speed_pi = PI(kp, ki, -i_max, i_max)
        current_pi = None
        if d.current_loop == "daemon":
            kp_i, ki_i = current_pi_gains(d.motor.l_a, d.motor.r_a, d.current_crossover_hz)
            current_pi = PI(kp_i, ki_i, -d.voltage_limit_v, d.voltage_limit_v)
        self.ctrl = CascadeSpeedController(
            speed_pi, current_pi, d.motor.k_t, d.motor.k_e, setpoint_weight=d.speed_setpoint_weight
        )
        self.daemon_current_loop = current_pi is not None
        self.speed_est = EncoderSpeedEstimator(d.encoder.counts_per_rev, d.encoder_bandwidth_hz)
        # The speed PI is fed the tracking loop's angle rate through a low-pass ("rate"), or its
        # speed state ("omega"); see kilnd.algorithms.speed_loop for the margins of each.
        f_hz = d.feedback_filter_hz
        self.speed_filter = None if f_hz is None else SpeedFilter(f_hz)
        self.torque_obs: DriveKalman | LoadTorqueObserver
        if d.torque_method == "kalman":
            k = d.torque_kalman
            self.torque_obs = DriveKalman(d.j_eq, d.motor.b, self.period, k.sigma_omega, k.q_torque)
        else:
            g = d.torque_gains(rate.rate_hz)
            self.torque_obs = LoadTorqueObserver(d.j_eq, g.k1, g.k2, g.tau_s, b_visc=d.motor.b)
        self._kalman = isinstance(self.torque_obs, DriveKalman)  # else RISE; fixed by the config
        self._torque_std_ss = self.torque_obs.torque_std if isinstance(self.torque_obs, DriveKalman) else 0.0
        self._t_torque: float | None = None  # when the torque observer last stepped
        self._current_lost = False  # the armature current (or the speed) was lost since that step
        self._torque_good_from = -math.inf  # RISE: uncertain until then (a restart, a lost current)
        # Written at shutdown: no armature current (the kiln coasts). In daemon current-loop mode
        # that is the back-EMF voltage, set at stop(); 0 V would brake the motor.
        self.safe_command = 0.0
        # Bumpless start: watch the encoder this long (3 time constants of its tracking loop, at
        # least 50 ms) before the loops take over from the held current.
        self.lock_s = max(0.05, 3.0 / (2.0 * math.pi * d.encoder_bandwidth_hz))
        self._lock_from = (0.0, 0)
        self._lock_until: float | None = None
        # Outputs of the last cycle, published every publish_every-th cycle.
        self.omega = 0.0
        self.i_meas = 0.0
        self.i_ref = 0.0
        self.command = 0.0
        self.torque_hat = 0.0
        self.q_speed = BAD
        self.q_current = BAD
        self.q_torque = BAD
        self._started = False
        self._t_last = 0.0
        self._cycle = 0
        self._handles: list[int] = []
        self._truth: list[tuple[int, Callable[[], float]]] = []
        # Operator commands (kilnd.bus.intake), drained at the start of compute.
        self.commands = commands
        self.command_log = command_log  # what was applied or refused, for status/commands
        self._cmd_handle: int | None = None
        self._cmd_published = 0

    # -- lifecycle ------------------------------------------------------------------------
    def start(self, t: float) -> None:
        self._handles = [self.pub.declare(s, u) for s, u in DRIVE_SIGNALS]
        truth: list[TruthSignal] = self.hw.truth if self.publish_truth else []
        self._truth = [(self.pub.declare(truth_key(ts.signal), ts.unit), ts.read) for ts in truth]
        # What _publish puts in one put_many: DRIVE_SIGNALS, then the truth signals (all "good")
        self._publish_handles = self._handles + [handle for handle, _ in self._truth]
        self._truth_good = ["good"] * len(self._truth)
        # A sim backend gives every truth value at once, in the order of hw.truth.
        self._truth_values = getattr(self.hw, "truth_values", None) if truth else None
        if self.commands is not None:
            self._cmd_handle = self.pub.declare(COMMAND_STATUS, "")
        self._drive_status = self.pub.declare(DRIVE_STATUS, "")
        self._alarm_out = AlarmOutput(self.alarms, self.pub)
        self.hw.open()

    def stop(self) -> None:
        if self.daemon_current_loop:
            self.safe_command = self.ctrl.ke * self.omega
        self.image.out[self._o_command] = self.command = self.safe_command
        try:
            self.hw.write(self._t_last, 0.0, self.image)
        finally:
            self.hw.close()

    # -- cycle ----------------------------------------------------------------------------
    def read(self, t: float, dt: float) -> None:
        self.hw.read(t, dt, self.image)
        self.validator.apply(t)

    def compute(self, t: float, dt: float) -> None:
        commands = self.commands
        if commands is not None and commands.pending:
            for cmd in commands.drain(8):
                self._apply(cmd)
        img = self.image
        quality, value = img.quality, img.value
        q_enc = quality[self._i_count]
        self.q_current = q_cur = quality[self._i_current]
        count = value[self._i_count]
        if q_cur != BAD:
            self.i_meas = value[self._i_current]
        if self._t0 is None:
            self._t0 = t
        modes = self.modes
        if self._on_time is None or self.consecutive_overruns == 0:
            self._on_time = t
        started = self._started
        omega, limit = self.omega, self.overspeed
        overspeed = started and (omega > limit or omega < -limit)  # |omega| > limit, without a call
        modes.observe(t, q_enc == BAD, q_cur == BAD, t - self._on_time, self.kiln.hottest_c, overspeed)
        if modes.safe_reason is not self._safe_logged:
            self._safe_logged = modes.safe_reason  # a rare event: the log queue takes it
            if modes.safe_reason is not None:
                log.warning(
                    "drive: safe state (%s): %s, kiln %s", modes.safe_reason, modes.mode, "hot" if modes.hot else "cold"
                )
            else:
                log.info("drive: safe state left, mode %s", modes.mode)
        # The speed target of the mode (inline: a call a cycle is a measurable share of it).
        mode = modes.mode
        if mode == AUTO:
            profile, t0 = self.speed_profile, self._t0
            if profile is not None and t0 is not None:
                # the profile's value is looked up only where it may have changed
                lo, hi = self._target_held
                if not lo <= t - t0 < hi:
                    self._target_rpm = profile.value(t - t0)
                    self._target_held = profile.held_over(t - t0)
                rpm = self._target_rpm
            else:
                rpm = self.program_rpm
        elif mode == MANUAL:
            rpm = self.setpoint_rpm
        elif mode == CREEP:
            rpm = modes.creep_rpm
        else:
            rpm = 0.0
        self.speed_target = rpm / RPM_PER_RAD_S * self.gear
        self.q_speed = q_enc
        self.q_torque = q_torque = q_enc if q_enc > q_cur else q_cur
        # The overload and sensor alarms (inline: a call a cycle is a measurable share of it).
        ov = self._overload
        if ov is not None and started and q_torque != BAD:
            v = abs(self.torque_hat) / self.rated_torque
            if ov.watching or not v <= ov.limit:  # type: ignore[operator]
                ov.update_value(v, t)
            else:
                ov.value = v  # at or below the limit, idle: nothing else would change
        if self._sensors_watching or BAD in quality:
            self._update_sensor_alarms(t, quality)
        if q_enc == BAD:
            # Without speed feedback: hold the last command; once the safe state takes over
            # (after safe_state.stale_s), coast.
            if self._enc_gap_since is None:
                self._enc_gap_since = t
            if started:
                self._torque_without_inputs(t, dt, q_cur)
            if modes.safe_reason is not None and started:
                self._blind(dt, q_cur)
            return
        t_enc = self._t_enc
        dt_enc = dt if t_enc is None else t - t_enc
        if self._enc_gap_since is not None:
            # Back after a long gap, or with a count that cannot have come from turning (a
            # reopened device restarts its counter), or after coasting: lock onto it anew. A
            # short gap with a plausible count is ridden through.
            jump = abs(self.speed_est.counts_since_last(int(count))) * self.rad_per_count
            if (
                t - self._enc_gap_since >= self.encoder_gap_s
                or self.coasting
                or jump > 2.0 * self.overspeed * dt_enc + 0.01
            ):
                self._lock_until = None
            self._enc_gap_since = None
        self.coasting = False
        self._t_enc = t
        # count stays the image's float: the estimator takes its int itself (int() is a slow call)
        if not (started and self._lock_until is not None) and not self._locked(t, count, dt_enc):
            self.q_torque = max(self.q_torque, UNCERTAIN)  # the observer has not started yet
            return
        est = self.speed_est
        self.omega = omega = est.step(count, dt_enc)
        filt = self.speed_filter
        feedback = omega if filt is None else filt.step(est.rate, dt_enc)
        # Ramp-limit the reference so a setpoint step does not ask for start-up torque.
        step = self.ramp * dt
        ref = self.speed_ref
        err = self.speed_target - ref
        self.speed_ref = ref = ref + (step if err > step else (-step if err < -step else err))
        self.i_ref = i_ref = self.ctrl.step_speed(ref, feedback, dt)
        if not self.daemon_current_loop:
            self.command = i_ref
        elif q_cur != BAD:
            self.command = self.ctrl.step_current(i_ref, self.i_meas, omega, dt)
        else:
            # Without a current measurement the current PI would wind up: command the back-EMF,
            # i.e. zero armature current, until the sensor is back.
            self.command = self.ctrl.ke * omega
        if q_cur == BAD:
            self._torque_without_inputs(t, dt, q_cur)
            return
        # The load-torque observer, with the armature current (the motor torque) as its input
        # (inline, the usual cycle's; _torque_without_inputs says what happens without them).
        # Once both are back the RISE observer steps over the time since its last step (or
        # restarts, see LoadTorqueObserver) and the estimate is uncertain for its convergence
        # time; the Kalman filter's is uncertain until its std is back near the steady state.
        obs = self.torque_obs
        t_last, self._t_torque = self._t_torque, t
        self.torque_hat = obs.step(omega, self.kt * self.i_meas, dt if t_last is None else t - t_last)
        if self._kalman:
            settled = obs.torque_std <= TORQUE_STD_GOOD * self._torque_std_ss  # type: ignore[union-attr]
        else:
            if self._current_lost or obs.restarted:  # type: ignore[union-attr]
                self._torque_good_from = t + obs.convergence_s  # type: ignore[union-attr]
            settled = t >= self._torque_good_from
        self._current_lost = False
        if not settled and self.q_torque < UNCERTAIN:
            self.q_torque = UNCERTAIN

    def _torque_without_inputs(self, t: float, dt: float, q_cur: int) -> None:
        """The load-torque observer without the armature current (BAD) or without the speed: the
        RISE observer is frozen and the Kalman filter predicts only (its std grows), since a held
        current would be read as a change of load. q_torque is BAD."""
        self._current_lost = True
        if self._kalman:  # one prediction per cycle, over the cycle's dt
            torque = self.kt * self.i_meas if q_cur != BAD else math.nan
            self.torque_hat = self.torque_obs.step(math.nan, torque, dt)
            self._t_torque = t

    def _coast_command(self) -> float:
        return self.ctrl.ke * self.omega if self.daemon_current_loop else 0.0

    def _blind(self, dt: float, q_cur: int) -> None:
        """Safe state without an encoder: no current, the kiln coasts to rest (DriveModes says
        why creep is not possible blind). The speed value published meanwhile is the drive-train
        model's, J dw/dt = k_t i - T_load - b w (thesis eq 48), for information only: BAD, it is
        no measurement."""
        self.coasting = True
        self.command = self._coast_command()
        i = self.i_meas if q_cur != BAD else 0.0
        w = self.omega
        w_next = w + dt * (self.kt * i - self.torque_hat - self.b_visc * w) / self.j_eq
        self.omega = 0.0 if w_next * w <= 0.0 else w_next  # friction stops it, it does not reverse it
        self.speed_ref = 0.0

    def _update_sensor_alarms(self, t: float, q: list[int] | np.ndarray) -> None:
        """``q``: the input qualities (the image's); only while an input is BAD or an alarm is
        watching (see compute)."""
        watching = False
        for alarm, i in self._sensor_alarms:
            bad = q[i] == BAD
            if bad or alarm.watching:
                alarm.update_condition(bad, t)
                watching = watching or alarm.watching
        self._sensors_watching = watching

    def _locked(self, t: float, count: float, dt: float) -> bool:
        """Bumpless start: the kiln may already be turning (a restart). For the first `lock_s`
        the command holds the measured current (zero current with the daemon's current loop)
        while the encoder is watched; the mean speed over that window seeds the speed estimator,
        and the speed reference, the PIs and the torque observer start from the measured state
        instead of from zero."""
        est = self.speed_est
        if self._lock_until is None:
            self._started = False
            est.reset(count)
            self._lock_from = (t, est.position_counts)
            self._lock_until = t + self.lock_s
            if not self.daemon_current_loop:
                self.command = self.i_meas
            return False
        if t < self._lock_until:
            est.step(count, dt)  # tracks the unwrapped position exactly
            return False
        if not self._started:
            est.step(count, dt)
            t0, p0 = self._lock_from
            w = (est.position_counts - p0) * 2.0 * math.pi / est.counts_per_rev / (t - t0)
            est.reset(count, omega=w)
            if self.speed_filter is not None:
                self.speed_filter.reset(w)
            self.speed_ref = self.omega = w
            if self.daemon_current_loop:
                self.command = self.ctrl.ke * w
            self.ctrl.reset(i_ref=self.i_meas, v_cmd=self.command, omega=w)
            self.torque_obs.reset(w, self.kt * self.i_meas)
            self._t_torque = None  # its first step is this cycle's
            if isinstance(self.torque_obs, LoadTorqueObserver):
                self._torque_good_from = t + self.torque_obs.convergence_s
            self._started = True
        return True

    def write(self, t: float, dt: float) -> None:
        self._t_last = t
        self.image.out[self._o_command] = self.command
        self.hw.write(t, dt, self.image)

    def cycle(self, t: float, dt: float, wall: float) -> None:
        """read, compute, write and publish in one call, for a runner that times no phase (on a
        clock that stands still within a cycle: TaskRunner.run_virtual)."""
        hw, image = self.hw, self.image
        hw.read(t, dt, image)
        self.validator.apply(t)
        self.compute(t, dt)
        self._t_last = t
        image.out[self._o_command] = self.command
        hw.write(t, dt, image)
        self._cycle = c = self._cycle + 1
        if not c % self.publish_every:
            self._publish(t, wall)

    def publish(self, t: float, wall: float) -> None:
        self._cycle += 1
        if self._cycle % self.publish_every:
            return
        self._publish(t, wall)

    def _publish(self, t: float, wall: float) -> None:
        gear = self.gear
        q_speed, q_torque = LABELS[self.q_speed], LABELS[self.q_torque]
        rpm = RPM_PER_RAD_S / gear
        omega, torque = self.omega, self.torque_hat
        volts = scaling.analog_out(self.command, *self.out_scale)
        q_command = LABELS[self.image.out_quality[self._o_command]]
        # DRIVE_SIGNALS in its order, then the truth signals: one put_many
        values = [omega * rpm, self.speed_ref * rpm, omega, self.i_meas, self.i_ref, volts, torque, torque * gear]
        qualities = [q_speed, "good", q_speed, LABELS[self.q_current], q_speed, q_command, q_torque, q_torque]
        truth = self._truth
        if truth:
            values += self._truth_values() if self._truth_values is not None else [read() for _, read in truth]
            qualities += self._truth_good
        extras: dict[str, list] | None = None
        why = self.validator.fault[self._i_current]
        if why is not None or self._kalman:
            none = [None] * len(values)
            extras = {}
            if why is not None:  # the armature current's
                extras["fault"] = none[:3] + [why] + none[4:]
            if self._kalman:  # the torque's
                std = self.torque_obs.torque_std  # type: ignore[union-attr]
                extras["std"] = none[:6] + [std, std * gear] + none[8:]
        self.pub.put_many(self._publish_handles, values, qualities, wall, extras)
        self._alarm_out.publish(t, wall)
        if self.modes.changed:
            self.publish_drive_status(wall)
        if self.command_log is not None and self._cmd_published != self.command_log.count:
            self.publish_command_status(wall)

    # -- operator interface ----------------------------------------------------------------
    def _apply(self, cmd: object) -> None:
        """Apply one validated command at this cycle boundary and log the outcome (the intake
        has checked it against the mode too; the mode may have changed since)."""
        modes = self.modes
        why = None
        if isinstance(cmd, SpeedCommand):
            why = modes.refuse_speed()
            if why is None:
                # The operator takes over from the configured program.
                self.setpoint_rpm = cmd.speed_rpm
                if modes.mode == AUTO:
                    modes.set_mode(MANUAL)
        elif isinstance(cmd, ModeCommand):
            was = modes.mode
            why = modes.set_mode(cmd.mode)
            if why is None and cmd.mode == MANUAL and was != MANUAL:
                # Bumpless: manual starts from the reference the drive is following now.
                self.setpoint_rpm = max(0.0, self.speed_ref * RPM_PER_RAD_S / self.gear)
        elif isinstance(cmd, AlarmAck):
            self.alarms.ack(cmd.alarm)  # the intake sends "all" to the thermal task too
        elif isinstance(cmd, TuneCommand):
            why = self._tune(cmd.name, cmd.value)
        else:
            return
        if self.command_log is not None:
            self.command_log.record(cmd, why)

    def _tune(self, name: str, value: float) -> str | None:
        if name == "drive.speed_ramp_rpm_per_s":
            self.ramp = value / RPM_PER_RAD_S * self.gear
        elif name == "drive.safe_state.creep_rpm":
            self.modes.creep_rpm = value
        elif name == "alarms.drive_overload.limit" and self._overload is not None:
            self._overload.limit = value
        elif name == "drive.torque_observer.k1" and hasattr(self.torque_obs, "set_gains"):
            self.torque_obs.set_gains(k1=value)
        elif name == "drive.torque_observer.k2" and hasattr(self.torque_obs, "set_gains"):
            self.torque_obs.set_gains(k2=value)
        else:
            return f"{name} is not a drive tunable"
        return None

    def drive_status(self, wall: float) -> dict:
        m = self.modes
        return {
            "mode": m.mode,
            "safe_state": m.safe_reason,
            "operator_choice": m.operator_choice,
            "hot": m.hot,
            "coasting": self.coasting,
            "speed_target_rpm": self.speed_target * RPM_PER_RAD_S / self.gear,
            "setpoint_rpm": self.setpoint_rpm,
            "ts": wall,
        }

    def publish_drive_status(self, wall: float) -> None:
        """status/drive: on change and at the stats interval."""
        self.modes.changed = False
        self.pub.put_json(self._drive_status, self.drive_status(wall))

    def publish_command_status(self, wall: float) -> None:
        """status/commands: from the drive thread, on change (publish) and at the stats interval."""
        if self._cmd_handle is not None and self.command_log is not None:
            self._cmd_published = self.command_log.count
            self.pub.put_json(self._cmd_handle, self.command_log.status(wall))

    def status_objects(self, wall: float) -> list[tuple[int, dict]]:
        """(handle, object) of status/commands and status/drive as of now, for a publisher
        other than the task's own (the daemon's outbox, at the stats interval)."""
        out = []
        if self._cmd_handle is not None and self.command_log is not None:
            self._cmd_published = self.command_log.count
            out.append((self._cmd_handle, self.command_log.status(wall)))
        self.modes.changed = False
        out.append((self._drive_status, self.drive_status(wall)))
        return out
