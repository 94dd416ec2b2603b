"""Optional compiled kernels (numba, the `jit` extra).

A kernel is written once, as plain Python over numpy arrays and floats that numba's nopython mode
compiles; `@kernel` registers it and leaves it as it is. `compile_kernels()` (the thermal task's
start, when its kernels are chosen: `choose`) imports numba and puts the compiled version of
every registered kernel in its module's place, so a caller that looks it up there
(`slice_kernels.ls_update(...)`) runs it compiled, and a kernel calling another calls the
compiled one. Until then, or without numba, or with the environment variable KILND_JIT="0", a
kernel runs as the Python function it is (the tests' reference of the compiled code). numba is
imported only then: a process that does not use the kernels does not pay its import (~0.2-0.4 s).

A `@row_kernel` takes its arrays' rows as separate 1-D arrays that never overlap; it is compiled
with numba's noalias flag too, so that LLVM vectorises its loop over the slices (the same IEEE
arithmetic per lane: the same bits).

Compiled with nogil (a thermal step on thousands of slices leaves the drive thread the
interpreter), error_model "numpy" (a division by zero gives inf or NaN as numpy's arrays do, no
exception) and no fastmath (the same IEEE arithmetic, in the order written: no reassociation, no
contraction to FMA). The compiled code is cached on disk beside the module, or in numba's per-user
cache directory when that is not writable (NUMBA_CACHE_DIR chooses another; the systemd units
set one); where no location is writable at all a kernel compiles at every start instead.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

INSTALLED = importlib.util.find_spec("numba") is not None
ENABLED = INSTALLED and os.environ.get("KILND_JIT", "1") != "0"
# "auto" compiles from this many slices on: below it the numpy step is a small part of a 1 s
# thermal cycle and numba's import and cache load (docs/benchmarks.md) would not pay off.
CROSSOVER_SLICES = 1000
MODES = ("auto", "numpy", "compiled")

_python: dict[tuple[str, str], Callable[..., Any]] = {}  # (module, name) -> the Python kernel
_compiled: dict[tuple[str, str], Callable[..., Any]] = {}
_rows: set[tuple[str, str]] = set()  # the row kernels (compiled with noalias)


def kernel(fn: F) -> F:
    """Register fn as a kernel of its module; fn itself is returned (Python until compiled)."""
    _python[(fn.__module__, fn.__name__)] = fn
    return fn


def row_kernel(fn: F) -> F:
    """Register fn as a kernel whose array arguments never overlap one another where it writes
    (an array's rows handed over as a tuple of 1-D arrays, say): compiled with numba's noalias
    flag, LLVM then vectorises its loops (four doubles to an AVX2 instruction) where it would
    otherwise check at run time whether the rows overlap, and, with dozens of rows, give up."""
    _rows.add((fn.__module__, fn.__name__))
    return kernel(fn)


def _noalias_option() -> bool:
    """Whether njit takes noalias=True: numba keeps that flag to itself (its parallel gufuncs set
    it), so it is registered here as a CPU target option, once. False where this numba has no
    such flag: the row kernels then compile without it (the same results, unvectorised)."""
    try:
        from numba.core import compiler, cpu, options

        if "noalias" not in compiler.Flags.options:
            return False
        if not hasattr(cpu.CPUTargetOptions, "noalias"):
            cpu.CPUTargetOptions.noalias = options.TargetOptions.Mapping("noalias")
        return True
    except (ImportError, AttributeError):
        return False


def off_reason() -> str:
    """Why the kernels cannot be compiled here ('' if they can)."""
    if not INSTALLED:
        return "numba not installed: pip install 'kilnd[jit]'"
    if not ENABLED:
        return "KILND_JIT=0"
    return ""


def compile_kernels(*modules: str) -> None:
    """Every registered kernel (of the named modules, if given) compiled, in its module's place
    (idempotent). Compiling proper happens at a kernel's first call (its warm-up), or loads it
    from the cache."""
    if not ENABLED:
        raise RuntimeError(f"compiled kernels are off ({off_reason()})")
    import numba

    for (module, name), fn in _python.items():
        if modules and module not in modules:
            continue
        if (module, name) not in _compiled:
            # Without numba's reference counting (_nrt): a kernel allocates nothing, and counting
            # the references of the arrays it hands a helper is an atomic operation per call and
            # slice (2-3x the whole step). A helper (a private name) is inlined in numba's IR.
            opts: dict[str, Any] = {"nogil": True, "error_model": "numpy", "_nrt": False}
            opts["inline"] = "always" if name.startswith("_") else "never"
            if (module, name) in _rows and _noalias_option():
                opts["noalias"] = True
            try:
                _compiled[(module, name)] = numba.njit(fn, cache=True, **opts)
            except RuntimeError:  # "cannot cache ...: no locator available": compile without a cache
                _compiled[(module, name)] = numba.njit(fn, **opts)
        setattr(sys.modules[module], name, _compiled[(module, name)])


def python_kernels(*modules: str) -> None:
    """Every kernel (of the named modules, if given) back to its Python function (the tests'
    switch)."""
    for (module, name), fn in _python.items():
        if not modules or module in modules:
            setattr(sys.modules[module], name, fn)


def compiled() -> bool:
    """Whether the kernels run compiled now."""
    return any(getattr(sys.modules[m], n) is not fn for (m, n), fn in _python.items())


def choose(mode: str, n: int) -> tuple[bool, str]:
    """(whether to run the compiled kernels, one line saying which run and why) for the config's
    thermal.kernels and n slices. "compiled" without numba raises ValueError (config validation
    says so first)."""
    if mode not in MODES:
        raise ValueError(f"kernels must be one of {', '.join(MODES)}, not {mode!r}")
    if mode == "numpy":
        return False, "thermal kernels: numpy (thermal.kernels = 'numpy')"
    if mode == "compiled":
        if not ENABLED:
            raise ValueError(f"thermal.kernels = 'compiled' but compiled kernels are off ({off_reason()})")
        return True, f"thermal kernels: compiled (numba {_numba_version()}; thermal.kernels = 'compiled')"
    if not ENABLED:
        return False, f"thermal kernels: numpy (compiled kernels off: {off_reason()})"
    if n < CROSSOVER_SLICES:
        return False, f"thermal kernels: numpy ({n} slices, below the {CROSSOVER_SLICES} from which 'auto' compiles)"
    return True, f"thermal kernels: compiled (numba {_numba_version()}; {n} slices, 'auto' from {CROSSOVER_SLICES})"


def describe() -> str:
    """One line: whether compiled kernels are available and running."""
    if not ENABLED:
        return f"compiled kernels: off ({off_reason()})"
    return f"compiled kernels: numba {_numba_version()}, {'compiled' if compiled() else 'not in use'}"


def _numba_version() -> str:
    from importlib.metadata import version

    return version("numba")
