"""The simulated drive's 1 kHz hot path as kernels (`kilnd.algorithms.jit`): compiled with numba
where it is installed, else the same functions run as Python.

`exact_step` is DrivePlant's exact (zero-order-hold) step, `step_and_sense` that step followed by
what the simulated drive I/O reads after it: the encoder's count and the LEM current sensor with
its noise. They work on the plant's vector (DrivePlant.x, the layout below: the state, the
parameters, the burden noise block, the sensors' region that SimDriveHardware fills and the table
of exact maps by step length), so a call passes one array and a few floats instead of twenty
attributes (numba's dispatcher costs ~30 ns per float argument and ~130 ns per array, its
compiled entry point, which SimDriveHardware calls, ~10 ns per array: measured, see
benchmarks/kernel_dispatch.py; hence the sensors' parameters in the plant's vector). A kernel
changes nothing and returns a negative code when Python has to act first (make a map, look the
burden profile up, refill a noise block), 0 where the step is not an exact one (the caller
substeps), 1 when it has stepped. The simulation is the only user: the daemon's control law stays
Python.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from kilnd.algorithms.jit import ENABLED, compile_kernels, kernel

# DrivePlant.x: the state, the parameters the exact step needs, the burden noise block, the
# sensors' region (below), then MAP_ROWS rows of MAP_SIZE: row k the exact map of a step of k grid
# steps.
I_A, INTEGRAL, OMEGA, THETA, LOAD_NOISE, V_A, TIME, CARRY = range(8)
TC, UNB, INV_N, PHASE, KP, KE, VMAX, IMAX, W_LIN = range(8, 17)
EXACT_ON, MAX_EXACT, BURDEN_FROM, BURDEN_UNTIL, NOISE_I, EXACT_STEPS, MAP_ROWS = range(17, 24)
NOISE0 = 24
NOISE_BLOCK = 1024
# The sensors' region, for step_and_sense (the plant leaves it alone): encoder counts per
# revolution, then the LEM sensor (gain, offset A, noise std A, range A or inf), the analog input's
# scaling (scale, offset V), and a copy of the LEM noise block now in use (its length, then the
# block: at most SENSOR_NOISE_MAX samples).
SENSORS0 = NOISE0 + NOISE_BLOCK
S_CPR, S_GAIN, S_OFFSET, S_STD, S_RANGE, S_SCALE, S_OFFSET_V, S_NOISE_N = range(SENSORS0, SENSORS0 + 8)
S_NOISE0 = SENSORS0 + 8
SENSOR_NOISE_MAX = 1024
MAPS0 = S_NOISE0 + SENSOR_NOISE_MAX

# A row of the exact maps: rows i, I, w, delta theta over columns i, I, w, i_ref, T_load (flat,
# 20), the burden noise's a and b, the step and its half, and 1.0 once the row is made.
MAP_NA, MAP_NB, MAP_H, MAP_HALF, MAP_MADE = 20, 21, 22, 23, 24
MAP_SIZE = 25
GRID_PER_S = 1_000_000  # exact maps are kept per step length on a 1 us grid

NEED_MAP, NEED_BURDEN, NEED_NOISE, NEED_SENSOR_NOISE = -1, -2, -3, -4
SUBSTEP, STEPPED = 0, 1

_TWO_PI = 2.0 * math.pi


def direct(fn: Callable[..., Any], *example: Any) -> Callable[..., Any]:
    """fn's compiled entry point for the argument types of `example` (compiled or loaded now),
    which takes only arguments of those types: numba's dispatcher works out the types of every
    call's arguments, ~150 ns of the ~450 ns a call of step_and_sense costs (measured). fn itself
    where it is not compiled, or where this numba keeps its compiled code otherwise (the
    dispatcher's `overloads` by argument types is not a documented interface)."""
    fn(*example)
    try:
        types = tuple(fn.typeof_pyval(a) for a in example)  # type: ignore[attr-defined]
        return fn.overloads[types].entry_point  # type: ignore[attr-defined, no-any-return]
    except (AttributeError, KeyError, TypeError):
        return fn


def use_compiled() -> None:
    """This module's kernels compiled in its place where numba is on (the simulation always
    compiles them: its 1 kHz step is the virtual run's cost); a no-op where it is off."""
    if ENABLED:
        compile_kernels(__name__)


def new_vector(n: int) -> list[float] | np.ndarray:
    """n zeros to hold a kernel's vector: an array for compiled kernels, a list of floats for
    Python ones (indexing a list is ~3x cheaper than an array's, and gives Python floats)."""
    return np.zeros(n) if ENABLED else [0.0] * n


@kernel
def exact_step(x: np.ndarray, command: float, dt: float) -> int:
    """One exact step of dt with the current reference `command` held, if the drive is in the
    linear regime (drive.py's docstring) at both ends: STEPPED; else SUBSTEP, or a NEED_* code,
    with x unchanged."""
    if x[EXACT_ON] == 0.0 or not 0.0 < dt <= x[MAX_EXACT]:
        return SUBSTEP
    w = x[OMEGA]
    wl = x[W_LIN]
    carry = x[CARRY] + dt
    k = round(carry * GRID_PER_S)
    if not ((w > wl or w < -wl) and 1 <= k < x[MAP_ROWS]):
        return SUBSTEP
    c = MAPS0 + k * MAP_SIZE  # row k
    if x[c + MAP_MADE] == 0.0:
        return NEED_MAP
    t = x[TIME]
    if not x[BURDEN_FROM] <= t < x[BURDEN_UNTIL]:
        return NEED_BURDEN
    imax = x[IMAX]
    iref = -imax if command < -imax else (imax if command > imax else command)
    tn = x[LOAD_NOISE]
    noise_i = x[NOISE_I]
    nb = x[c + MAP_NB]
    if nb != 0.0:  # burden avalanche noise: one draw per step
        if noise_i >= NOISE_BLOCK:
            return NEED_NOISE
        tn = x[c + MAP_NA] * tn + nb * x[NOISE0 + int(noise_i)]
        noise_i += 1.0
    # T_load held over the step: +-T_c, the noise, the eccentric term at mid-step.
    tl = (x[TC] if w > 0.0 else -x[TC]) + tn
    th = x[THETA]
    unb = x[UNB]
    if unb != 0.0:
        tl += unb * math.sin((th + x[c + MAP_HALF] * w) * x[INV_N] + x[PHASE])
    kp, ke, vmax = x[KP], x[KE], x[VMAX]
    i, ii = x[I_A], x[INTEGRAL]
    w1 = x[c + 10] * i + x[c + 11] * ii + x[c + 12] * w + x[c + 13] * iref + x[c + 14] * tl
    # the amplifier off its rails at both ends (so all through), and w1 still beyond the
    # friction's steep zone (not stopping, not reversing)
    if not -vmax < kp * (iref - i) + ii + ke * w < vmax:
        return SUBSTEP
    if not (w1 > wl if w > 0.0 else w1 < -wl):
        return SUBSTEP
    i1 = x[c + 0] * i + x[c + 1] * ii + x[c + 2] * w + x[c + 3] * iref + x[c + 4] * tl
    ii1 = x[c + 5] * i + x[c + 6] * ii + x[c + 7] * w + x[c + 8] * iref + x[c + 9] * tl
    v1 = kp * (iref - i1) + ii1 + ke * w1
    if not -vmax < v1 < vmax:
        return SUBSTEP
    x[THETA] = th + (x[c + 15] * i + x[c + 16] * ii + x[c + 17] * w + x[c + 18] * iref + x[c + 19] * tl)
    x[OMEGA] = w1
    x[I_A] = i1
    x[V_A] = v1
    x[INTEGRAL] = ii1  # (the amplifier PI's output and saturated flag are the substeps' business)
    x[LOAD_NOISE] = tn
    x[NOISE_I] = noise_i
    x[CARRY] = carry - x[c + MAP_H]
    x[TIME] = t + dt
    x[EXACT_STEPS] += 1.0
    return STEPPED


@kernel
def step_and_sense(x: np.ndarray, noise_i: int, command: float, dt: float) -> tuple[int, float, float]:
    """exact_step, then the encoder's count and the LEM sensor's reading in amperes (NaN: not
    finite, BAD) after it, as SimDriveHardware reads them (DrivePlant.encoder_count,
    CurrentSensor.read with the block's sample noise_i, kilnd.io.scaling.analog of its volts),
    with the sensors' parameters from x's sensors' region: (STEPPED, count, current); else
    (code, 0, 0) with nothing changed."""
    if noise_i >= x[S_NOISE_N]:
        return NEED_SENSOR_NOISE, 0.0, 0.0
    code = exact_step(x, command, dt)
    if code != STEPPED:
        return code, 0.0, 0.0
    c = math.floor(x[THETA] * x[S_CPR] / _TWO_PI)
    count = float(((c + 0x8000_0000) & 0xFFFF_FFFF) - 0x8000_0000)
    v = x[S_GAIN] * x[I_A] + x[S_OFFSET] + x[S_STD] * x[S_NOISE0 + noise_i]
    r = x[S_RANGE]
    if -r > v:  # min(max(v, -r), r), NaN kept
        v = -r
    if r < v:
        v = r
    a, b = x[S_SCALE], x[S_OFFSET_V]
    volts = v / a + b
    if volts - volts == 0.0:
        return STEPPED, count, (volts - b) * a
    return STEPPED, count, math.nan
