"""Discrete PI with clamp and back-calculation anti-windup; the PMDC speed cascade (thesis ch 5).

PI:  v = kp e + I + ff,  u = clamp(v, out_min, out_max),  I += ki e dt + min(1, k_aw dt) (u - v).
The back-calculation term bleeds the integrator back towards the value that just reaches the limit
while the output is clamped (Astrom & Hagglund, tracking time Tt = 1/k_aw).  Default k_aw = ki/kp
= 1/Ti: the integrator unwinds at the rate it winds up, so it leaves saturation about one integral
time after the error turns, and the choice scales with the tuning instead of with units.
min(1, k_aw dt) keeps one step from correcting past the limit at coarse dt.

Cascade (PMDC, Table 2): the speed PI gives an armature-current reference (clamped by its limits =
the current limit), the current PI gives the armature voltage with back-EMF feedforward ke*w:
    La di/dt = v - Ra i - ke w,    J dw/dt = kt i - B w - T_load
Gains:
    current loop: kp = La wc, ki = Ra wc: the PI zero cancels the armature pole Ra/La, so the
                  open loop is wc/s (first order, no overshoot; the feedforward removes the EMF).
    speed loop:   kp = J wc / kt puts the crossover of kp kt/(J s) at wc; the integral corner
                  wi = ki/kp = wc/4 costs atan(1/4) = 14 deg of phase at wc while still rejecting
                  load steps within a few 1/wc.
Sampled at fs, the hold and one-sample compute delay cost ~1.5 wc/fs rad of phase: keep the current
crossover <= fs/20 and the speed crossover 5-10 times lower.  The thesis's 1 kHz / 100 Hz crossovers
need a ~20 kHz current loop (a drive's own hardware), not a 1 kHz soft-PLC.  The speed the PI is fed
comes from the encoder's tracking loop, whose lag is inside the speed loop: speed_loop.py computes
the margin of the whole sampled loop, which the config check holds to >= 45 deg.

Setpoint weight b (2-DOF PI): the proportional term acts on b*ref - speed, the integral on the whole
error: u = kp (b r - y) + I.  b < 1 removes the overshoot of a reference step that comes from the
PI's zero, and leaves the loop itself (margins, load rejection) unchanged.
"""

from __future__ import annotations

import math


class PI:
    """u = clamp(kp e + ki int e + feedforward) with back-calculation anti-windup."""

    def __init__(self, kp: float, ki: float, out_min: float, out_max: float, k_aw: float | None = None) -> None:
        if not (kp >= 0.0 and ki >= 0.0 and out_min < out_max):
            raise ValueError("need kp >= 0, ki >= 0, out_min < out_max")
        if k_aw is None:
            k_aw = ki / kp if kp > 0.0 else math.inf  # pure I: the integrator is the output
        if not k_aw >= 0.0:
            raise ValueError("k_aw must be >= 0")
        self.kp, self.ki, self.k_aw = float(kp), float(ki), float(k_aw)
        self.out_min, self.out_max = float(out_min), float(out_max)
        self.reset()

    def reset(self, output: float = 0.0, feedforward: float = 0.0) -> None:
        """Bumpless start: with zero error and this feedforward the next output is ``output``."""
        self.output = min(max(float(output), self.out_min), self.out_max)
        self.integral = self.output - feedforward
        self.saturated = False

    def step(self, error: float, dt: float, feedforward: float = 0.0) -> float:
        integral = self.integral
        v = self.kp * error + integral + feedforward
        hi = self.out_max
        if v > hi:
            u = hi
        else:
            lo = self.out_min
            u = lo if v < lo else v
        self.saturated = u != v
        aw = self.k_aw * dt
        self.integral = integral + (self.ki * error * dt + (aw if aw < 1.0 else 1.0) * (u - v))
        self.output = u
        return u


class CascadeSpeedController:
    """Speed PI -> armature current reference -> current PI -> armature voltage.

    current_pi None: the power drive closes the current loop itself (the usual case at a 1 kHz
    soft-PLC rate); send i_ref (or kt*i_ref) to it and do not call step_current.
    """

    def __init__(self, speed_pi: PI, current_pi: PI | None, kt: float, ke: float, setpoint_weight: float = 1.0) -> None:
        if not (kt > 0.0 and ke >= 0.0 and 0.0 <= setpoint_weight <= 1.0):
            raise ValueError("need kt > 0, ke >= 0, 0 <= setpoint_weight <= 1")
        self.speed_pi, self.current_pi = speed_pi, current_pi
        self.kt, self.ke = float(kt), float(ke)
        self._ref_ff = -speed_pi.kp * (1.0 - float(setpoint_weight))  # u = kp (b r - y) + I
        self.i_ref = 0.0
        self.v_cmd = 0.0

    @property
    def torque_ref(self) -> float:
        return self.kt * self.i_ref

    def reset(
        self,
        i_ref: float = 0.0,
        v_cmd: float = 0.0,
        omega: float = 0.0,
        load_torque_ff: float = 0.0,
        omega_ref: float | None = None,
    ) -> None:
        """Bumpless start from the present current reference, voltage and speed (and speed
        reference, default the speed)."""
        ref = omega if omega_ref is None else omega_ref
        self.speed_pi.reset(i_ref, load_torque_ff / self.kt + self._ref_ff * ref)
        self.i_ref = self.speed_pi.output
        if self.current_pi is not None:
            self.current_pi.reset(v_cmd, self.ke * omega)
            self.v_cmd = self.current_pi.output

    def step_speed(self, omega_ref: float, omega_meas: float, dt: float, load_torque_ff: float = 0.0) -> float:
        """Current reference (A), clamped by the speed PI's limits.  load_torque_ff (N m at the
        motor shaft, e.g. the load-torque observer's estimate) is fed forward as T/kt."""
        ff = load_torque_ff / self.kt + self._ref_ff * omega_ref
        self.i_ref = self.speed_pi.step(omega_ref - omega_meas, dt, ff)
        return self.i_ref

    def step_current(self, i_ref: float, i_meas: float, omega_meas: float, dt: float) -> float:
        """Armature voltage (V) with back-EMF feedforward ke*w, clamped by the current PI."""
        if self.current_pi is None:
            raise RuntimeError("no current PI configured: the drive closes the current loop")
        self.v_cmd = self.current_pi.step(i_ref - i_meas, dt, self.ke * omega_meas)
        return self.v_cmd


def current_pi_gains(l_a: float, r_a: float, crossover_hz: float) -> tuple[float, float]:
    """(kp V/A, ki V/(A s)) by pole-zero cancellation: kp = La wc, ki = Ra wc."""
    if not (l_a > 0.0 and r_a > 0.0 and crossover_hz > 0.0):
        raise ValueError("need l_a, r_a, crossover_hz > 0")
    wc = 2.0 * math.pi * crossover_hz
    return l_a * wc, r_a * wc


def speed_pi_gains(j_eq: float, kt: float, crossover_hz: float, corner_ratio: float = 4.0) -> tuple[float, float]:
    """(kp A/(rad/s), ki A/rad): kp = J wc/kt, integral corner ki/kp = wc/corner_ratio."""
    if not (j_eq > 0.0 and kt > 0.0 and crossover_hz > 0.0 and corner_ratio > 0.0):
        raise ValueError("need j_eq, kt, crossover_hz, corner_ratio > 0")
    wc = 2.0 * math.pi * crossover_hz
    kp = j_eq * wc / kt
    return kp, kp * wc / corner_ratio
