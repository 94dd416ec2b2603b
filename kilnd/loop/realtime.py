"""Real-time settings of a loop thread, and the process's locked memory, each checked after it
is applied and reported.

Nothing here fails the daemon: a setting that does not take (no CAP_SYS_NICE for SCHED_FIFO,
a CPU that does not exist, no CAP_IPC_LOCK for mlockall) is reported as degraded, so an
operator sees it on the bus.
"""

from __future__ import annotations

import ctypes
import gc
import logging
import os
import sys

log = logging.getLogger("kilnd.loop")

PR_SET_TIMERSLACK = 29
PR_GET_TIMERSLACK = 30

# The C library by its soname: ctypes.util.find_library would run ldconfig in a subprocess,
# which a loop thread must not wait for.
_libc = ctypes.CDLL("libc.so.6", use_errno=True)


def _prctl(option: int, arg: int) -> int:
    return _libc.prctl(option, ctypes.c_ulong(arg), 0, 0, 0)


def set_gil_switch_interval(seconds: float) -> float:
    """How long a thread may hold the GIL while another waits for it (CPython default 5 ms).

    A 1 kHz task that wakes while a slower task computes waits for the GIL up to this long, so
    the daemon lowers it; the cost is more frequent switching between busy threads.
    """
    sys.setswitchinterval(seconds)
    return sys.getswitchinterval()


def freeze_heap() -> None:
    """Move everything allocated at start-up out of the cyclic GC's reach (Python >= 3.7).

    Later collections then scan only what the running loop allocates, which is little.
    """
    gc.collect()
    gc.freeze()


MCL_CURRENT, MCL_FUTURE = 1, 2


def lock_memory() -> dict[str, object]:
    """mlockall(MCL_CURRENT | MCL_FUTURE) for the whole process, checked (VmLck in
    /proc/self/status): ``{"mlockall": True}``, or ``"failed: <why>"`` (degraded)."""
    if not sys.platform.startswith("linux"):
        return {"mlockall": "failed: not Linux"}
    if _libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        log.warning("mlockall failed: %s (needs CAP_IPC_LOCK or RLIMIT_MEMLOCK)", os.strerror(err))
        return {"mlockall": f"failed: {os.strerror(err)}"}
    locked = locked_kb()
    return {"mlockall": True if locked else "failed: nothing locked"}


def locked_kb() -> int:
    """The process's locked memory (VmLck), kB; 0 when unknown."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmLck:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return 0


def unlock_memory() -> None:
    if sys.platform.startswith("linux"):
        _libc.munlockall()


def is_degraded(report: dict[str, object]) -> bool:
    """Whether any setting in a report did not take (False, or a "failed: ..." text)."""
    return any(
        v is False or (isinstance(v, str) and v.startswith("failed")) for k, v in report.items() if k != "degraded"
    )


def apply_thread_settings(name: str, fifo_priority: int | None, cpu: int | None) -> dict[str, object]:
    """Apply to the calling thread: 1 ns timer slack, optional SCHED_FIFO, optional CPU pin."""
    report: dict[str, object] = {}
    if sys.platform.startswith("linux"):
        try:
            ok = _prctl(PR_SET_TIMERSLACK, 1) == 0 and _prctl(PR_GET_TIMERSLACK, 0) == 1
        except OSError:
            ok = False
        report["timer_slack_1ns"] = ok
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            report["cpu"] = cpu if os.sched_getaffinity(0) == {cpu} else "failed"
        except OSError as exc:
            report["cpu"] = f"failed: {exc.strerror}"
    if fifo_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo_priority))
            ok = os.sched_getscheduler(0) == os.SCHED_FIFO
            report["sched_fifo"] = fifo_priority if ok else "failed"
        except (OSError, AttributeError) as exc:
            report["sched_fifo"] = f"failed: {getattr(exc, 'strerror', exc)}"
    degraded = [k for k, v in report.items() if is_degraded({k: v})]
    report["degraded"] = bool(degraded)
    if degraded:
        log.warning("%s: real-time settings not in effect: %s", name, ", ".join(degraded))
    return report
