"""What a task offers the scheduler (ros2_control style): the scheduler alone runs the cycle.

A cycle is read -> compute -> write -> publish. Each phase is handed the time of this cycle's
wake-up `t` (monotonic seconds) and the measured period `dt` since the previous wake-up. A task
may also offer ``cycle(t, dt, wall)``: the four phases in one call, which a runner that times no
phase uses (TaskRunner.run_virtual, on a clock that stands still within a cycle). A task with a
``consecutive_overruns`` attribute has it kept by its runner: the cycles in a row, up to the last
one, that ended past their next deadline (the grid's count, an int the task reads each cycle).
"""

from __future__ import annotations

from typing import Protocol


class CyclicTask(Protocol):
    name: str
    period: float

    def start(self, t: float) -> None:
        """Open devices and initialise state. Called once, in the task's own thread."""

    def read(self, t: float, dt: float) -> None: ...

    def compute(self, t: float, dt: float) -> None: ...

    def write(self, t: float, dt: float) -> None: ...

    def publish(self, t: float, wall: float) -> None: ...

    def stop(self) -> None:
        """Write the safe output and close devices. Called once, in the task's own thread."""
