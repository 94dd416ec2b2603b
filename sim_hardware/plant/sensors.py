"""Sensor models with ground truth: thermocouples, pyrometers (4-20 mA with dust dropouts),
4-20 mA loops for mass flows, and the LEM armature current sensor.

Every random number comes from the `numpy.random.Generator` handed in, so a seeded run is
reproducible. Scalar reads (the 1 kHz current sensor) draw normals from a block buffer: one
numpy call per 1024 samples instead of one per read.

Loop currents follow NAMUR NE 43 (design.md §3): a transmitter saturates its *measurement* at
3.8 mA (under range) and 20.5 mA (over range); a failure signal is <= 3.6 mA or >= 21 mA; and no
loop current leaves the physical limits of a loop-powered transmitter (3.6 .. 21.5 mA by default:
below ~3.6 mA it cannot power itself, above ~21.5 mA its output stage limits). Pass
``ne43_saturation=False`` to get a transmitter that only hits the physical limits.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "Thermocouple",
    "Pyrometer",
    "CurrentLoop4_20",
    "CurrentSensor",
    "NE43_MEAS_MIN_MA",
    "NE43_MEAS_MAX_MA",
    "LOOP_MIN_MA",
    "LOOP_MAX_MA",
]

NE43_MEAS_MIN_MA = 3.8
NE43_MEAS_MAX_MA = 20.5
LOOP_MIN_MA = 3.6
LOOP_MAX_MA = 21.5


class _NormalBuffer:
    """Standard normal samples from `rng`, fetched in blocks: cheap scalar draws (`()`) and
    vector draws (`take(k)`) from one stream, so k scalar draws and one take(k) give the same
    numbers."""

    __slots__ = ("_rng", "_buf", "_arr", "_i", "_block")

    def __init__(self, rng: np.random.Generator, block: int = 1024) -> None:
        self._rng = rng
        self._block = block
        self._arr = np.zeros(0)
        self._buf: list[float] = []
        self._i = 0

    def _refill(self) -> None:
        self._arr = self._rng.standard_normal(self._block)
        self._buf = self._arr.tolist()
        self._i = 0

    def __call__(self) -> float:
        i = self._i
        if i >= len(self._buf):
            self._refill()
            i = 0
        self._i = i + 1
        return self._buf[i]

    def take(self, k: int) -> np.ndarray:
        """The next k samples as an array (the ones k scalar draws would give)."""
        i = self._i
        if i + k <= len(self._buf):
            self._i = i + k
            return self._arr[i : i + k]
        parts = []
        while k > 0:
            if self._i >= len(self._buf):
                self._refill()
            j = min(len(self._buf), self._i + k)
            parts.append(self._arr[self._i : j])
            k -= j - self._i
            self._i = j
        return np.concatenate(parts) if len(parts) != 1 else parts[0]


def _check_rng(rng: object) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator (seeded, for reproducible runs)")
    return rng


class Thermocouple:
    """A thermocouple channel: true temperature + offset + white noise (°C).

    `read` takes a scalar (returns a float) or an array (returns an array of the same shape,
    independent noise per element). Set ``open_circuit`` (a bool, or a boolean mask over an array
    read) to model a broken junction: those reads return NaN (the T7 backend reports -9999).
    """

    def __init__(self, noise_std_c: float, rng: np.random.Generator, offset_c: float = 0.0) -> None:
        if not noise_std_c >= 0.0:
            raise ValueError("noise_std_c must be >= 0")
        self.noise_std_c = float(noise_std_c)
        self.rng = _check_rng(rng)
        self.offset_c = offset_c
        self.open_circuit: bool | np.ndarray = False
        self._gauss = _NormalBuffer(rng)

    def read(self, true_c: float | np.ndarray) -> float | np.ndarray:
        if np.ndim(true_c) == 0:
            if self.open_circuit is True:
                return math.nan
            return float(true_c) + float(self.offset_c) + self.noise_std_c * self._gauss()
        t = np.asarray(true_c, dtype=float)
        out = t + self.offset_c + self.noise_std_c * self.rng.standard_normal(t.shape)
        if np.any(self.open_circuit):
            out = np.where(np.broadcast_to(self.open_circuit, t.shape), np.nan, out)
        return out

    def read_each(self, true_c: np.ndarray) -> np.ndarray:
        """What one scalar `read` per element, in order, returns, as one array: the same noise
        stream (the block buffer), so it can replace a loop of scalar reads bit for bit."""
        out = np.asarray(true_c, dtype=float) + float(self.offset_c)
        out += self.noise_std_c * self._gauss.take(out.shape[0])
        if self.open_circuit is True:
            out[:] = math.nan
        return out


def _span(span: tuple[float, float], name: str) -> tuple[float, float]:
    lo, hi = float(span[0]), float(span[1])
    if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
        raise ValueError(f"{name} must be (low, high) with high > low, got {span!r}")
    return lo, hi


class _LoopOutput:
    """Shared clamping of a 4-20 mA transmitter's output."""

    def __init__(
        self,
        ne43_saturation: bool,
        loop_limits_ma: tuple[float, float],
    ) -> None:
        self.loop_min_ma, self.loop_max_ma = float(loop_limits_ma[0]), float(loop_limits_ma[1])
        if not self.loop_max_ma > self.loop_min_ma:
            raise ValueError("loop_limits_ma must be (low, high)")
        if ne43_saturation:
            self.meas_min_ma = max(NE43_MEAS_MIN_MA, self.loop_min_ma)
            self.meas_max_ma = min(NE43_MEAS_MAX_MA, self.loop_max_ma)
        else:
            self.meas_min_ma, self.meas_max_ma = self.loop_min_ma, self.loop_max_ma

    def _clamp_meas(self, ma: float) -> float:
        return min(max(ma, self.meas_min_ma), self.meas_max_ma)

    def _clamp_loop(self, ma: float) -> float:
        return min(max(ma, self.loop_min_ma), self.loop_max_ma)


class Pyrometer(_LoopOutput):
    """IR pyrometer with a 4-20 mA output over `span_c` and dust dropouts.

    Dropouts: events arrive as a Poisson process at `dropout_rate_per_h`; each one blinds the
    pyrometer for `dropout_duration_s` from its arrival (overlapping events merge), and while
    blind the loop current is `dropout_ma` (e.g. 3.8-4.0 mA: dust reads as cold / under range).
    In steady state the blind fraction of time is 1 - exp(-rate * duration) and the number of
    separate episodes per hour is rate * exp(-rate * duration).

    ``step(t, dt)`` advances the dropout state from t to t + dt; ``current_ma(true_c)`` is the
    output at the end of the last step. ``failed = True`` forces `failure_ma` (NE 43 downscale
    failure, default 3.6 mA). Ground truth: ``in_dropout``, ``dropout_events``,
    ``dropout_episodes``.
    """

    def __init__(
        self,
        span_c: tuple[float, float],
        noise_std_c: float,
        rng: np.random.Generator,
        dropout_rate_per_h: float = 0.0,
        dropout_duration_s: float = 0.0,
        dropout_ma: float = 3.9,
        *,
        ne43_saturation: bool = True,
        loop_limits_ma: tuple[float, float] = (LOOP_MIN_MA, LOOP_MAX_MA),
        failure_ma: float = LOOP_MIN_MA,
    ) -> None:
        super().__init__(ne43_saturation, loop_limits_ma)
        self.span_c = _span(span_c, "span_c")
        if not noise_std_c >= 0.0:
            raise ValueError("noise_std_c must be >= 0")
        if not dropout_rate_per_h >= 0.0 or not dropout_duration_s >= 0.0:
            raise ValueError("dropout rate and duration must be >= 0")
        self.noise_std_c = float(noise_std_c)
        self.rng = _check_rng(rng)
        self.dropout_rate_per_s = float(dropout_rate_per_h) / 3600.0
        self.dropout_duration_s = float(dropout_duration_s)
        self.dropout_ma = self._clamp_loop(float(dropout_ma))
        self.failure_ma = self._clamp_loop(float(failure_ma))
        self.failed = False
        self.time_s = 0.0
        self.in_dropout = False
        self.dropout_events = 0
        self.dropout_episodes = 0
        self._blind_until = -math.inf
        self._gauss = _NormalBuffer(rng)

    def step(self, t: float, dt: float) -> None:
        if not dt >= 0.0:
            raise ValueError(f"dt must be >= 0, got {dt}")
        end = t + dt
        lam = self.dropout_rate_per_s * dt
        if lam > 0.0:
            k = int(self.rng.poisson(lam))
            if k:
                arrivals = t + dt * self.rng.random(k)
                arrivals.sort()
                for a in arrivals.tolist():
                    if a >= self._blind_until:
                        self.dropout_episodes += 1
                    self._blind_until = max(self._blind_until, a + self.dropout_duration_s)
                self.dropout_events += k
        self.time_s = end
        self.in_dropout = end < self._blind_until

    def ma_from_temperature(self, temp_c: float) -> float:
        """Ideal (noise-free, unclamped) loop current for a temperature."""
        lo, hi = self.span_c
        return 4.0 + 16.0 * (temp_c - lo) / (hi - lo)

    def current_ma(self, true_c: float) -> float:
        if self.failed:
            return self.failure_ma
        if self.in_dropout:
            return self.dropout_ma
        t = float(true_c) + self.noise_std_c * self._gauss()
        return self._clamp_meas(self.ma_from_temperature(t))


class CurrentLoop4_20(_LoopOutput):
    """4-20 mA analogue output of a value over `span` (e.g. an MFC's flow over 0..full scale),
    with white noise in mA and NE 43 saturation. ``failed = True`` gives `failure_ma`."""

    def __init__(
        self,
        span: tuple[float, float],
        noise_ma: float,
        rng: np.random.Generator,
        *,
        ne43_saturation: bool = True,
        loop_limits_ma: tuple[float, float] = (LOOP_MIN_MA, LOOP_MAX_MA),
        failure_ma: float = LOOP_MIN_MA,
    ) -> None:
        super().__init__(ne43_saturation, loop_limits_ma)
        self.span = _span(span, "span")
        if not noise_ma >= 0.0:
            raise ValueError("noise_ma must be >= 0")
        self.noise_ma = float(noise_ma)
        self.rng = _check_rng(rng)
        self.failure_ma = self._clamp_loop(float(failure_ma))
        self.failed = False
        self._gauss = _NormalBuffer(rng)

    def current_ma(self, value: float) -> float:
        if self.failed:
            return self.failure_ma
        lo, hi = self.span
        ma = 4.0 + 16.0 * (float(value) - lo) / (hi - lo) + self.noise_ma * self._gauss()
        return self._clamp_meas(ma)

    def value_from_ma(self, ma: float) -> float:
        """Inverse of the ideal mapping (what a receiving card's scaling does)."""
        lo, hi = self.span
        return lo + (ma - 4.0) * (hi - lo) / 16.0


class CurrentSensor:
    """Hall-effect armature current sensor (LEM): gain * i + offset + white noise, in A,
    saturating at +-range_a when a range is given."""

    def __init__(
        self,
        noise_std_a: float,
        rng: np.random.Generator,
        *,
        offset_a: float = 0.0,
        gain: float = 1.0,
        range_a: float | None = None,
    ) -> None:
        if not noise_std_a >= 0.0:
            raise ValueError("noise_std_a must be >= 0")
        if range_a is not None and not range_a > 0.0:
            raise ValueError("range_a must be > 0")
        self.noise_std_a = float(noise_std_a)
        self.rng = _check_rng(rng)
        self.offset_a = float(offset_a)
        self.gain = float(gain)
        self.range_a = range_a
        self._gauss = _NormalBuffer(rng)

    def read(self, true_a: float) -> float:
        v = self.gain * true_a + self.offset_a + self.noise_std_a * self._gauss()
        r = self.range_a
        if r is not None:
            v = min(max(v, -r), r)
        return v
