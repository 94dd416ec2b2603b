"""Benchmark (not a test): what calling a compiled kernel (kilnd.algorithms.jit) costs from Python.

A kernel in a 1 kHz loop is worth it only where the Python it replaces costs more than the call:
numba's dispatcher works out the type of every argument at every call. Prints nanoseconds per
call (the best of 7 repeats) for kernels whose body does next to nothing, by argument kind, and
for the simulated drive's step_and_sense (sim_hardware/plant/drive_kernels.py) through its
dispatcher and through the compiled entry point `drive_kernels.direct` returns.

    python benchmarks/kernel_dispatch.py
"""

from __future__ import annotations

import sys
import timeit

import numpy as np

from kilnd.algorithms import jit


@jit.kernel
def nothing() -> int:
    return 0


@jit.kernel
def floats(a: float, b: float, c: float, d: float, e: float, f: float, g: float, h: float) -> float:
    return a * b + c * d + e * f + g * h


@jit.kernel
def floats_tuple(a: float, b: float, c: float, d: float, e: float, f: float, g: float, h: float):  # type: ignore[no-untyped-def]
    return a * b, c * d, e * f, g * h


@jit.kernel
def arrays(x: np.ndarray, m: np.ndarray, cmd: float, dt: float) -> int:
    x[0] = x[0] * m[0] + cmd * dt
    return 1


def _ns(fn, n: int = 200_000) -> float:
    return min(timeit.repeat(fn, number=n, repeat=7)) / n * 1e9


def main() -> int:
    if not jit.ENABLED:
        print(jit.describe())
        return 1
    from sim_hardware.plant import drive_kernels as dk

    jit.compile_kernels(__name__)  # this module's kernels, compiled in its place
    dk.use_compiled()
    here = sys.modules[__name__]
    nothing, floats, floats_tuple, arrays = here.nothing, here.floats, here.floats_tuple, here.arrays
    x, m = np.zeros(16), np.ones(32)
    nothing(), floats(*[1.0] * 8), floats_tuple(*[1.0] * 8), arrays(x, m, 1.0, 1e-3)
    # no sensor noise block in place (S_NOISE_N is 0): the kernel returns at once
    plant = np.zeros(dk.MAPS0 + 10 * dk.MAP_SIZE)
    direct = dk.direct(dk.step_and_sense, plant, 0, 0.0, 0.0)
    sas = dk.step_and_sense
    rows = [
        ("Python: a call of a lambda", _ns(lambda: None)),
        ("kernel, no arguments", _ns(nothing)),
        ("8 floats in, 1 out", _ns(lambda: floats(1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0))),
        ("8 floats in, a tuple of 4 out", _ns(lambda: floats_tuple(1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0))),
        ("2 arrays and 2 floats in, 1 out", _ns(lambda: arrays(x, m, 1.0, 1e-3))),
        ("step_and_sense, dispatcher (an array, int, 2 floats; 3-tuple)", _ns(lambda: sas(plant, 5, 0.0, 1e-3))),
        ("step_and_sense, compiled entry point", _ns(lambda: direct(plant, 5, 0.0, 1e-3))),
    ]  # fmt: skip
    print(jit.describe())
    for name, ns in rows:
        print(f"  {name:66s} {ns:6.0f} ns")
    return 0


if __name__ == "__main__":
    sys.exit(main())
