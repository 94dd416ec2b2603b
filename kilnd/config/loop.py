"""Loop rates and the loop threads' real-time options."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from kilnd.config.base import PositiveFloat, Strict


class TaskRate(Strict):
    rate_hz: Annotated[float, Field(gt=0, le=20000)]
    publish_hz: Annotated[float, Field(gt=0)] | None = None  # default: every cycle
    fifo_priority: Annotated[int, Field(ge=1, le=99)] | None = None  # SCHED_FIFO for this thread
    cpu: Annotated[int, Field(ge=0)] | None = None  # pin this task's thread to a CPU
    # Sleep until this long before each deadline, then busy-wait to it (real time only): the
    # wake-up's latency without the sleep's. It holds the GIL and a CPU while it spins.
    spin_us: Annotated[float, Field(ge=0, le=500)] = 0.0

    @model_validator(mode="after")
    def _publish_not_faster(self) -> TaskRate:
        if self.publish_hz is not None and self.publish_hz > self.rate_hz:
            raise ValueError(f"publish_hz ({self.publish_hz}) exceeds rate_hz ({self.rate_hz})")
        return self

    @property
    def publish_every(self) -> int:
        """Publish every n-th cycle."""
        if self.publish_hz is None:
            return 1
        return max(1, round(self.rate_hz / self.publish_hz))


class Loop(Strict):
    drive: TaskRate = TaskRate(rate_hz=1000.0, publish_hz=50.0)
    thermal: TaskRate = TaskRate(rate_hz=1.0)
    stats_interval_s: PositiveFloat = 1.0
    warn_interval_s: PositiveFloat = 10.0
    # Longest time one thread holds the GIL while another waits (CPython's default is 5 ms): a
    # drive cycle that wakes while the thermal task runs waits this long (docs/benchmarks.md).
    gil_switch_interval_s: Annotated[float, Field(ge=1e-5, le=0.1)] = 5e-5
    # Lock the process's memory (mlockall): no page fault in a loop from swapped or not yet
    # touched pages. Needs CAP_IPC_LOCK or a large enough RLIMIT_MEMLOCK; reported either way.
    mlockall: bool = False
    # "slack": the cyclic garbage collector runs only from the thermal task's thread, after its
    # cycle and just after a drive cycle (the heap is frozen at start-up, automatic collections
    # are off); "automatic": CPython's own thresholds, in whichever thread allocates.
    gc: Literal["slack", "automatic"] = "slack"
