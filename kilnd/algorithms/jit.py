"""Optional compiled kernels (numba, the `jit` extra).

A kernel is written once, as plain Python over numpy arrays and floats that numba's nopython mode
compiles. With numba installed and the environment variable KILND_JIT not "0" it runs compiled
(nogil: a thermal step on thousands of slices leaves the drive thread the interpreter; error_model
"numpy": a division by zero gives inf or NaN as numpy's arrays do, no exception; no fastmath: the
same IEEE arithmetic, in the order written), else as the Python function it is.

Compiled code is cached on disk beside the module, or in numba's per-user cache directory when that
is not writable (NUMBA_CACHE_DIR chooses another); where no location is writable at all the kernel
compiles at every start instead.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, TypeVar

try:
    import numba
except ImportError:  # the extra is not installed: every kernel runs as Python
    numba = None  # type: ignore[assignment]

F = TypeVar("F", bound=Callable[..., Any])

ENABLED = numba is not None and os.environ.get("KILND_JIT", "1") != "0"


def kernel(fn: F) -> F:
    """fn compiled by numba when ENABLED, else fn itself."""
    if not ENABLED:
        return fn
    try:
        compiled = numba.njit(fn, cache=True, nogil=True, error_model="numpy")
    except RuntimeError:  # "cannot cache ...: no locator available": compile without a cache
        compiled = numba.njit(fn, nogil=True, error_model="numpy")
    return compiled  # type: ignore[return-value]


def describe() -> str:
    """One line for the start-up log and check-config."""
    if ENABLED:
        return f"compiled kernels: numba {numba.__version__}"
    if numba is None:
        return "compiled kernels: off (numba not installed: pip install 'kilnd[jit]')"
    return "compiled kernels: off (KILND_JIT=0)"
