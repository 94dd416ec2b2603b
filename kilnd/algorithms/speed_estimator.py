"""Shaft angle and speed from a quadrature-encoder count by a 2nd-order tracking loop (PLL).

Why: the motor turns at ~1.9 rad/s (kiln ~1.9 rpm through the 112/12 gear), so at 1 kHz one
sample spans about one count and a raw count difference is quantised to +-100 %.  The loop

    theta_p = theta + w dt,   e = count - theta_p,   theta = theta_p + kp dt e,   w += ki dt e

(kp = 2 zeta wn, ki = wn^2, wn = 2 pi bandwidth_hz) is type 2: no error at constant speed; under a
constant acceleration the angle lags by accel/wn^2 and the speed reads the true speed of 2 zeta/wn
seconds earlier (64 ms at 5 Hz); the count quantisation is filtered at ~bandwidth_hz.
Sampled with h = dt the characteristic polynomial is z^2 - (2 - kp h - ki h^2) z + (1 - kp h):
with zeta = 1 it is stable for wn h < 2(sqrt 2 - 1) = 0.83; keep bandwidth_hz <= fs/50 for margin.

The speed state w is smooth (it is what is published and what the torque observer takes), but as
the feedback of a speed loop it costs 2 atan(wc/wn) of phase at the loop's crossover wc.
`rate` is the rate of the angle estimate, (theta[k] - theta[k-1])/dt = w[k-1] + kp h e/dt, which
includes the proportional path: (2 zeta wn s + wn^2)/(s + wn)^2, nearly no lag well below wn, but
more quantisation noise (speed_loop.py has the loop and the filter the drive task puts on it).

Counter wrap: the T7's DIO0_EF_READ_A is a signed 32-bit count.  Each sample's increment is taken
modulo 2^32 into [-2^31, 2^31), so the wrap (and a signed/unsigned reading of the same register)
is invisible as long as the shaft moves less than 2^31 counts per sample.  The angle estimate is
kept as a small float offset from the last count (an exact Python int), so precision does not
decay as the position grows.  Pure-float code: it runs at up to 1 kHz.
"""

from __future__ import annotations

import math

_WRAP = 1 << 32
_HALF = 1 << 31
_TWO_PI = 2.0 * math.pi


class EncoderSpeedEstimator:
    """Speed (rad/s) and angle (rad) of the encoder shaft from its raw (wrapping) count."""

    def __init__(self, counts_per_rev: float, bandwidth_hz: float, damping: float = 1.0) -> None:
        if not (counts_per_rev > 0.0 and bandwidth_hz > 0.0 and damping > 0.0):
            raise ValueError("need counts_per_rev, bandwidth_hz, damping > 0")
        wn = _TWO_PI * bandwidth_hz
        self.counts_per_rev = counts_per_rev
        self._kp = 2.0 * damping * wn
        self._ki = wn * wn
        # The correction gains never use a step longer than 0.4/wn: an overrun hands the loop a
        # long dt once, and wn*dt above ~0.83 would make the tracking loop itself unstable.
        self._h_max = 0.4 / wn
        self._rad_per_count = _TWO_PI / counts_per_rev
        self.reset(0)

    def reset(self, count: float, omega: float = 0.0) -> None:
        """Lock onto ``count`` now, with an initial speed guess ``omega`` (rad/s)."""
        self._last = int(count)
        self._position = int(count)  # unwrapped count, exact
        self._offset = 0.0  # angle estimate minus the last count, counts
        self._w = float(omega) / self._rad_per_count  # counts/s
        self.error = 0.0
        self.rate = float(omega)  # rate of the angle estimate over the last step, rad/s

    def counts_since_last(self, count: float) -> int:
        """The wrapped difference of a raw count from the last one taken (nothing is changed)."""
        return (int(count) - self._last + _HALF) % _WRAP - _HALF

    def step(self, count: float, dt: float) -> float:
        """Take the new raw count (an integer, as an int or the float an I/O image holds) after dt
        seconds; returns the speed estimate in rad/s."""
        # int(count): math.trunc is the same for a float and a cheaper call (int() is ~140 ns)
        count = math.trunc(count) if count.__class__ is float else int(count)
        delta = count - self._last
        if not -_HALF <= delta < _HALF:  # the wrap (the usual small step is its own residue)
            delta = (delta + _HALF) % _WRAP - _HALF
        self._last = count
        self._position += delta
        if dt > 0.0:
            w = self._w
            off = self._offset - delta + w * dt  # predicted angle relative to the new count
            err = -off
            h = dt if dt < self._h_max else self._h_max
            kph = self._kp * h
            self._offset = off + kph * err
            # The angle estimate moved by w dt + kp h err counts over this step.
            self.rate = (w + kph * err / dt) * self._rad_per_count
            self._w = w = w + self._ki * h * err
            self.error = err
            return w * self._rad_per_count
        self._offset -= delta
        return self._w * self._rad_per_count

    @property
    def omega(self) -> float:
        """Speed estimate, rad/s."""
        return self._w * self._rad_per_count

    @property
    def position_counts(self) -> int:
        """Unwrapped count (exact integer), continuing from the count given at reset."""
        return self._position

    @property
    def angle(self) -> float:
        """Shaft angle estimate in [0, 2 pi) rad."""
        cpr = self.counts_per_rev
        return ((self._position % cpr) + self._offset) % cpr * self._rad_per_count
