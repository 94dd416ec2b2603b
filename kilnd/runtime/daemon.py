"""Builds the daemon from a validated config and runs it: backend, tasks, bus, schedulers."""

from __future__ import annotations

import gc
import logging
import threading
import time
from typing import TYPE_CHECKING

from kilnd.config.parts import ThermalPart
from kilnd.config.root import KilndConfig
from kilnd.loop.clock import Clock, MonotonicClock, VirtualClock
from kilnd.loop.gc_policy import GcMonitor, SlackCollector
from kilnd.loop.notify import Notifier
from kilnd.loop.realtime import freeze_heap, is_degraded, lock_memory, set_gil_switch_interval, unlock_memory
from kilnd.loop.runner import TaskRunner
from kilnd.loop.scheduler import ThreadedScheduler, VirtualScheduler
from kilnd.loop.slack import Slack
from kilnd.operator.alarm_sets import alarm_names
from kilnd.operator.commands import (
    AlarmAck,
    CommandLimits,
    CommandLog,
    CommandQueue,
    ModeCommand,
    SpeedCommand,
    TuneCommand,
)
from kilnd.operator.tunables import tunables
from kilnd.runtime.backends import load_backend
from kilnd.runtime.outbox import Outbox
from kilnd.signals.publisher import Publisher
from kilnd.tasks.drive import DriveTask
from kilnd.tasks.sections import SectionTask
from kilnd.tasks.thermal import ThermalTask

if TYPE_CHECKING:
    from zenoh import Session

log = logging.getLogger("kilnd")


THERMAL_PHASE = 0.15  # of a drive period: the thermal grid's offset from the drive's


class DaemonError(Exception):
    """The daemon could not run: a task failed to start or its thread died."""


class Daemon:
    """One process, one thread per task. `publisher` is the bus (or a soft stand-in in tests)."""

    def __init__(
        self,
        cfg: KilndConfig,
        publisher: Publisher,
        clock: Clock | None = None,
        record: int = 0,
        session: Session | None = None,
    ) -> None:
        self.cfg = cfg
        self.clock = clock or MonotonicClock()
        self.publisher = publisher
        backend = load_backend(cfg)
        # The thermal task that fits the kiln: the lab's slices, or a production kiln's sections.
        drive_part = cfg.drive_part()
        thermal_part = cfg.thermal_part() if cfg.sections is None else cfg.sections_part()
        d_in, d_out, t_in = drive_part.inputs, drive_part.outputs, thermal_part.inputs
        # Commands over the bus, only with a real zenoh session: a queryable on {prefix}/cmd/**
        # feeds a bounded queue per task, drained at that task's cycle boundary.
        self.tunables = tunables(cfg)
        limits = CommandLimits(
            speed_max_rpm=cfg.drive.speed_max_rpm,
            alarm_names=alarm_names(cfg.alarms, d_in, t_in),
            tunables={n: t.check for n, t in self.tunables.items()},
        )
        with_bus = session is not None
        self.commands = CommandQueue(limits.queue_len) if with_bus else None
        self.thermal_commands = CommandQueue(limits.queue_len) if with_bus else None
        self.command_log = CommandLog() if with_bus else None
        self.drive = DriveTask(
            drive_part,
            backend.hardware("drive", d_in, d_out),
            publisher,
            commands=self.commands,
            command_log=self.command_log,
        )
        thermal_hw = backend.hardware("thermal", t_in, [])
        self.thermal: ThermalTask | SectionTask
        if isinstance(thermal_part, ThermalPart):
            self.thermal = ThermalTask(
                thermal_part, thermal_hw, publisher, commands=self.thermal_commands, command_log=self.command_log
            )
        else:
            self.thermal = SectionTask(
                thermal_part, thermal_hw, publisher, commands=self.thermal_commands, command_log=self.command_log
            )
        # The drive's safe state creeps while the kiln is hot: it reads the thermal task's hottest_c.
        self.drive.kiln = self.thermal
        self.backend = backend
        tasks = (self.drive, self.thermal)
        self._status = {t.name: publisher.declare(f"status/loop/{t.name}", "") for t in tasks}
        self._health = {t.name: (publisher.declare(f"status/devices/{t.name}", ""), t.hw) for t in tasks}
        loop = cfg.loop
        self.runners = [
            TaskRunner(
                t,
                self.clock,
                stats_interval=loop.stats_interval_s,
                warn_interval=loop.warn_interval_s,
                stats_sink=self._publish_stats,
                record=record,
                fifo_priority=rate.fifo_priority,
                cpu=rate.cpu,
                spin_s=rate.spin_us * 1e-6,
            )
            for t, rate in ((self.drive, loop.drive), (self.thermal, loop.thermal))
        ]
        # Real time only: the collector's timing, the status objects' own thread, locked memory.
        self.gc_monitor: GcMonitor | None = None
        self._outbox: Outbox | None = None
        self._memory: dict[str, object] = {}
        self._scheduler: ThreadedScheduler | VirtualScheduler | None = None
        self._stop = threading.Event()
        self.intake = None
        self._pending_mode: tuple[str, float] | None = None
        if session is not None:
            from kilnd.bus.intake import CommandIntake  # the only zenoh import, and only with a bus

            self.intake = CommandIntake(
                session,
                cfg.zenoh.prefix,
                limits,
                time.monotonic,
                queue=self.commands,
                route=self._route,
                gate=self._gate,
                on_queued=self._queued,
            )

    def _route(self, cmd: object) -> tuple:
        """The queues of the tasks that apply ``cmd``."""
        drive, thermal = self.commands, self.thermal_commands
        if isinstance(cmd, AlarmAck):
            if cmd.alarm == "all":
                return (drive, thermal)
            return (drive,) if cmd.alarm in self.drive.alarms.alarms else (thermal,)
        if isinstance(cmd, TuneCommand):
            return (drive,) if self.tunables[cmd.name].task == "drive" else (thermal,)
        return (drive,)

    def _gate(self, cmd: object) -> str | None:
        """Refuse what the drive's mode refuses. A mode command accepted a moment ago but not
        yet applied counts (a client sends mode manual, then a setpoint, back to back) for as
        long as the drive task takes to apply it."""
        modes = self.drive.modes
        now = time.monotonic()
        if isinstance(cmd, SpeedCommand):
            pending = self._pending_mode
            fresh = pending is not None and now - pending[1] < 10.0 * self.drive.period + 0.5
            return modes.refuse_speed(pending[0] if pending is not None and fresh else None)
        if isinstance(cmd, ModeCommand):
            return modes.refuse_mode(cmd.mode)
        return None

    def _queued(self, cmd: object) -> None:
        if isinstance(cmd, ModeCommand):
            self._pending_mode = (cmd.mode, time.monotonic())

    def _publish_stats(self, task: str, report: dict) -> None:
        """Loop statistics and device health, from the task's own thread at the stats interval:
        made there, sent from the outbox's thread in real time."""
        errors = getattr(self.publisher, "total_errors", None)  # puts the bus refused, all tasks
        if isinstance(errors, int):
            report["publish_errors"] = errors
        if self._memory:
            rt = {**report["rt"], **self._memory}
            rt["degraded"] = is_degraded(rt)
            report["rt"] = rt
        if self.gc_monitor is not None:
            report["gc"] = self.gc_monitor.take(task)
        handle, hw = self._health[task]
        devices = hw.health()
        out = [
            (self._status[task], report),
            (
                handle,
                {"task": task, "ok": all(v == "ok" for v in devices.values()), "devices": devices, "ts": report["ts"]},
            ),
        ]
        if task == "drive":
            out += self.drive.status_objects(report["ts"])
        put = self._outbox.put_json if self._outbox is not None else self.publisher.put_json
        for h, obj in out:
            put(h, obj)

    def run(self, duration: float | None = None) -> None:
        """Run until `duration` seconds have passed (of virtual time on a VirtualClock) or stop()."""
        if isinstance(self.clock, VirtualClock):
            if duration is None:
                raise ValueError("a virtual-time run needs a duration")
            self._scheduler = VirtualScheduler(self.runners, self.clock, still_clock=True)
            if self._stop.is_set():
                self._scheduler.request_stop()
            self._scheduler.run(duration)
            return
        loop = self.cfg.loop
        set_gil_switch_interval(loop.gil_switch_interval_s)
        # The thermal task's grid starts a little after the drive's: its cycle then begins when
        # a drive cycle has just ended instead of competing with it for the GIL.
        self.runners[1].phase_s = THERMAL_PHASE * self.drive.period
        if loop.mlockall:
            self._memory = lock_memory()
        self.gc_monitor = monitor = GcMonitor()
        monitor.install()
        self._outbox = Outbox(self.publisher)
        self._outbox.start()
        drive_runner = self.runners[0]
        # The thermal task steps aside for the drive between its phases, and collects garbage
        # in the drive's slack.
        drive_slack = Slack(
            lambda: None if drive_runner.grid is None else drive_runner.grid.deadline, self.drive.period
        )
        self.runners[1].yield_between = drive_slack.wait
        slack = None
        if loop.gc == "slack":
            slack = SlackCollector(drive_slack)
        gc_was_enabled = gc.isenabled()

        def before_run() -> None:
            # The heap is frozen after every task has started and before any loop runs, so the
            # collection it takes holds the GIL against nobody.
            freeze_heap()
            if slack is not None:
                gc.disable()  # from now on only the slack collector collects
            monitor.reset_totals()  # what the loops see, not start-up's collections

        sched = self._scheduler = ThreadedScheduler(
            self.runners,
            before_run=before_run,
            after_cycle={} if slack is None else {self.thermal.name: slack.after_cycle},
            on_thread_start=self.gc_monitor.watch,
        )
        try:
            self._run_threads(sched, duration)
        finally:
            if gc_was_enabled:
                gc.enable()
            self.gc_monitor.uninstall()
            self._outbox.close()
            if self._memory.get("mlockall") is True:
                unlock_memory()

    def _run_threads(self, sched: ThreadedScheduler, duration: float | None) -> None:
        sched.start()
        if not sched.failures:
            log.info(
                "kilnd running: drive %.0f Hz, thermal %.3g Hz, %d %s",
                1.0 / self.drive.period,
                1.0 / self.thermal.period,
                self.thermal.n,
                "slices" if isinstance(self.thermal, ThermalTask) else "sections",
            )
        deadline = None if duration is None else time.monotonic() + duration
        notify = Notifier()
        ready = False
        tick = 0.5 if notify.watchdog_s is None else min(0.5, notify.watchdog_s / 4)
        # Wait for a stop request, the duration, or a task thread that died. Meanwhile tell
        # systemd: READY once every task has had a healthy cycle, WATCHDOG only while each has
        # had one recently, so a hung loop stops the pings and systemd restarts the daemon.
        while not self._stop.is_set() and not sched.stop_event.is_set():
            healthy = self.healthy()
            if healthy and not ready:
                ready = notify.ready(f"running: {len(self.runners)} tasks")
            if healthy and notify.watchdog_s is not None:
                notify.watchdog()
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                break
            self._stop.wait(tick if left is None else min(tick, left))
        notify.stopping()
        notify.close()
        sched.request_stop()
        sched.join(timeout=15.0)
        if sched.failures:
            raise DaemonError(f"a task failed: {sched.failures[0]!r}") from sched.failures[0]

    def healthy(self) -> bool:
        """Every task finished a healthy cycle within 3 of its periods (+1 s for jitter)."""
        now = self.clock.now()
        return all(
            r.last_healthy is not None and now - r.last_healthy < 3.0 * r.task.period + 1.0 for r in self.runners
        )

    def close(self) -> None:
        """Stop taking commands (undeclare the queryable); the caller closes the session."""
        if self.intake is not None:
            self.intake.close()

    def stop(self) -> None:
        """Ask the loop to stop at the next cycle boundary; safe from a signal handler."""
        self._stop.set()
        if self._scheduler is not None:
            self._scheduler.request_stop()
