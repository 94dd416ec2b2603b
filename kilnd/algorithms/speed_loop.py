"""The sampled speed loop with the encoder tracking loop inside it: its open-loop transfer
function, phase and gain margins, and the low-pass on the speed feedback.

Why: the speed PI (pi.py) is designed for the plant kt/(J s) alone (kp = J wc/kt, integral corner
wc/4: ~76 deg of phase at wc).  But the PI never sees the speed; it sees the tracking loop's
estimate (speed_estimator.py), and that loop's speed state w follows the true speed through
wn^2/(s + wn)^2, which costs 2 atan(wc/wn) of phase: 53 deg at wc = wn/2.  The lab config's
5 Hz crossover on a 10 Hz tracking loop then keeps ~25 deg of margin and an unramped speed step
overshoots ~70 %.

The fix used by the drive task (`drive.speed_feedback = "rate"`): feed the PI the rate of the
tracking loop's *angle* estimate, (theta_hat[k] - theta_hat[k-1])/dt, which includes the loop's
proportional path: (2 zeta wn s + wn^2)/(s + wn)^2, whose phase at wn/2 is -8 deg instead of
-53 deg.  It carries the count quantisation through kp = 2 zeta wn, so it is low-passed
(`SpeedFilter`, default corner five times the tracking loop's bandwidth: ~6 deg at wc).

Open loop, discrete at the task period dt (what `open_loop` evaluates on z = exp(j w dt)):

    L(z) = C(z) P(z) Y(z) F(z) I(w) z^-d
    C(z) = kp + ki dt/(z - 1)                                     PI (rectangle integral)
    P(z) = kt dt^2 (z + 1) / (2 J (z - 1)^2)                      current -> angle, held over dt
    D(z) = z^2 - (2 - A - B dt) z + (1 - A),  A = 2 zeta wn h,  B = wn^2 h,  h = min(dt, 0.4/wn)
    Y(z) = (z - 1)(A (z - 1) + B dt) / (dt D(z))                  "rate": angle-estimate rate
         = B z (z - 1) / D(z)                                     "omega": the speed state w
    F(z) = (1 - a) z / (z - a),  a = exp(-2 pi f_f dt)            the feedback low-pass (or 1)
    I(w) = 1 / (1 + j w / w_i)                                    the closed current loop
    d    = samples of I/O delay (1: the command reaches the drive one period late)

(the angle is in rad; Y includes the count -> rad scale).  The transfer functions were checked
against EncoderSpeedEstimator and the PI on a simulated drive (tests/test_speed_loop.py).  The
margins: crossover = the highest frequency where |L| falls through 1; phase margin = 180 deg +
the unwrapped phase there (the loop starts at -180 deg: two integrators); gain margin = 1/|L| at
the first phase crossing of -180 deg above it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

__all__ = [
    "MIN_PHASE_MARGIN_DEG",
    "LoopMargins",
    "SpeedFilter",
    "SpeedLoop",
    "default_speed_filter_hz",
]

TWO_PI = 2.0 * math.pi
MIN_PHASE_MARGIN_DEG = 45.0  # what a config must keep (kilnd.config.checks)
FILTER_RATIO = 5.0  # default feedback low-pass: this many times the tracking loop's bandwidth

Feedback = Literal["rate", "omega"]


def default_speed_filter_hz(encoder_bandwidth_hz: float) -> float:
    """The feedback low-pass corner used when the config gives none."""
    return FILTER_RATIO * encoder_bandwidth_hz


class SpeedFilter:
    """First-order low-pass y += (1 - exp(-2 pi f dt)) (x - y): the exact pole for any dt, so an
    overrun's long dt neither destabilises nor skips it.  Pure float (it runs at 1 kHz)."""

    def __init__(self, cutoff_hz: float) -> None:
        if not (cutoff_hz > 0.0 and math.isfinite(cutoff_hz)):
            raise ValueError("cutoff_hz must be finite and > 0")
        self._w = TWO_PI * float(cutoff_hz)
        self._dt = -1.0
        self._alpha = 1.0
        self.y = 0.0

    def reset(self, value: float) -> None:
        self.y = float(value)

    def step(self, x: float, dt: float) -> float:
        if dt != self._dt:  # the period is usually the same: exp only when it changes
            self._dt = dt
            self._alpha = 1.0 - math.exp(-self._w * dt) if dt > 0.0 else 0.0
        self.y += self._alpha * (x - self.y)
        return self.y


@dataclass(frozen=True)
class LoopMargins:
    phase_margin_deg: float  # nan: |L| never falls through 1
    crossover_hz: float
    gain_margin_db: float  # inf: the phase never crosses -180 deg above the crossover


@dataclass(frozen=True)
class SpeedLoop:
    """The speed loop of the drive task as the margins see it (see the module docstring)."""

    j_eq: float  # kg m2 at the motor shaft
    k_t: float  # N m/A
    kp: float  # A/(rad/s)
    ki: float  # A/rad
    dt: float  # task period, s
    encoder_bandwidth_hz: float
    damping: float = 1.0  # the tracking loop's zeta (EncoderSpeedEstimator's default)
    feedback: Feedback = "rate"
    filter_hz: float | None = None  # None: no low-pass on the feedback
    current_crossover_hz: float | None = None  # None: an ideal current loop
    delay_samples: int = 1

    def __post_init__(self) -> None:
        if self.feedback not in ("rate", "omega"):
            raise ValueError("feedback must be 'rate' or 'omega'")
        if not (self.j_eq > 0 and self.k_t > 0 and self.dt > 0 and self.encoder_bandwidth_hz > 0):
            raise ValueError("need j_eq, k_t, dt, encoder_bandwidth_hz > 0")

    # --- transfer functions on z = exp(j w dt) --------------------------------------------
    def _z(self, w) -> np.ndarray:
        return np.exp(1j * np.asarray(w, dtype=float) * self.dt)

    def feedback_response(self, w) -> np.ndarray:
        """Y(z) F(z): true shaft angle (rad) -> the speed the PI is fed (rad/s)."""
        z, dt = self._z(w), self.dt
        wn = TWO_PI * self.encoder_bandwidth_hz
        h = min(dt, 0.4 / wn)
        a_, b_ = 2.0 * self.damping * wn * h, wn * wn * h
        d = z * z - (2.0 - a_ - b_ * dt) * z + (1.0 - a_)
        if self.feedback == "rate":
            y = (z - 1.0) * (a_ * (z - 1.0) + b_ * dt) / (dt * d)
        else:
            y = b_ * z * (z - 1.0) / d
        if self.filter_hz is not None:
            al = math.exp(-TWO_PI * self.filter_hz * dt)
            y = y * (1.0 - al) * z / (z - al)
        return y

    def speed_estimate_response(self, w) -> np.ndarray:
        """Speed state w of the tracking loop per unit true speed (the speed the torque observer
        is fed): B z (z - 1)/D(z) divided by the angle -> speed integration (z - 1)/(dt z)."""
        z, dt = self._z(w), self.dt
        wn = TWO_PI * self.encoder_bandwidth_hz
        h = min(dt, 0.4 / wn)
        a_, b_ = 2.0 * self.damping * wn * h, wn * wn * h
        d = z * z - (2.0 - a_ - b_ * dt) * z + (1.0 - a_)
        return b_ * dt * z * z / d

    def plant_response(self, w) -> np.ndarray:
        """P(z) I(w): current reference (A) -> shaft angle (rad), held over the period."""
        z, dt = self._z(w), self.dt
        p: np.ndarray = self.k_t * dt * dt * (z + 1.0) / (2.0 * self.j_eq * (z - 1.0) ** 2)
        return p * self.current_loop_response(w)

    def current_loop_response(self, w) -> np.ndarray:
        """I(w): the closed current loop, first order at current_crossover_hz (or 1)."""
        w = np.asarray(w, dtype=float)
        if self.current_crossover_hz is None:
            return np.ones(w.shape, dtype=complex)
        return 1.0 / (1.0 + 1j * w / (TWO_PI * self.current_crossover_hz))

    def controller_response(self, w) -> np.ndarray:
        z = self._z(w)
        return (self.kp + self.ki * self.dt / (z - 1.0)) * z ** (-float(self.delay_samples))

    def open_loop(self, w) -> np.ndarray:
        """L at the angular frequencies w (rad/s, 0 < w < pi/dt)."""
        return self.controller_response(w) * self.plant_response(w) * self.feedback_response(w)

    def sensitivity(self, w) -> np.ndarray:
        """1/(1 + L): how much of a load disturbance's speed effect is left with the loop closed."""
        return 1.0 / (1.0 + self.open_loop(w))

    # --- margins ----------------------------------------------------------------------------
    def margins(self, points: int = 800) -> LoopMargins:
        nyq = math.pi / self.dt
        ws = nyq * np.logspace(-5.0, 0.0, points) * 0.9999
        loop = self.open_loop(ws)
        mag = np.abs(loop)
        phase = np.unwrap(np.angle(loop))
        phase += TWO_PI * round((-math.pi - phase[0]) / TWO_PI)  # the low-frequency asymptote
        down = np.nonzero((mag[:-1] >= 1.0) & (mag[1:] < 1.0))[0]
        if down.size == 0:
            return LoopMargins(math.nan, math.nan, math.nan)
        i = int(down[-1])
        lo, hi = float(ws[i]), float(ws[i + 1])
        for _ in range(50):  # bisection on log w for |L| = 1
            mid = math.sqrt(lo * hi)
            if abs(complex(self.open_loop(np.array([mid]))[0])) >= 1.0:
                lo = mid
            else:
                hi = mid
        wc = math.sqrt(lo * hi)
        pc = float(np.angle(self.open_loop(np.array([wc]))[0]))
        pc += TWO_PI * round((phase[i] - pc) / TWO_PI)  # onto the unwrapped branch
        pm = 180.0 + math.degrees(pc)
        gm = math.inf
        below = np.nonzero((phase[i:-1] > -math.pi) & (phase[i + 1 :] <= -math.pi))[0]
        if below.size:
            j = i + int(below[0])
            gm = -20.0 * math.log10(float(mag[j]))
        return LoopMargins(pm, wc / TWO_PI, gm)
