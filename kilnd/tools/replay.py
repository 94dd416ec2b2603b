"""``kilnd replay``: run the configured observers on a recorded run, faster than real time.

    kilnd replay RECORDING [CONFIG] --out RESULT.csv [--plot FILE.png] [--column-map FILE.toml]

The daemon's own tasks do the work: a :class:`~kilnd.tasks.thermal.ThermalTask` (and a
:class:`~kilnd.tasks.drive.DriveTask` when the recording has the drive's inputs) on a
:class:`~kilnd.loop.scheduler.VirtualScheduler`, each with a :class:`RecordedHardware` that
fills its process image from the recording, publishing into a
:class:`~kilnd.bus.memory.MemoryPublisher` whose history becomes RESULT.csv (the recording
format of :mod:`kilnd.tools.csv_format`: ``t``, then ``thermal/slice/n/t1_hat``, ``q_hat``, ...
with their qualities).

Timing. A task runs at the recording's sample interval for it: the median time between rows
that carry its inputs, or the configured period when within 0.1 % of it (a copy of the config
with ``loop.<task>.rate_hz`` set to match, checked like any config: gains unstable at that
interval are refused). Its cycles lie on the grid
``t_first + k * interval`` of recording time, and RESULT.csv's ``t`` is that grid (within the
recording's timestamp jitter of the rows used). Each cycle takes the latest row that carries the
task's inputs at or before its time (half an interval of grace for jitter): a signal missing
from the recording, or an empty cell in that row, is BAD. A cycle with no new row (a gap in the
recording) holds the previous row, UNCERTAIN, for up to 1.5 intervals, then reads BAD; the
task's own hold policy (``thermal.max_hold_s``) then applies as it would live.

What matches the live run. The observers are deterministic given the same inputs and dt, so a
recording taken from the daemon's first cycle replays the live ``t1_hat``/``q_hat`` to within
the effect of dt: live, each cycle gets the *measured* period (jitter of a millisecond or so);
replay, the median. A recording that starts after the daemon did starts the observers later and
from other initial states, and differs from the live values until that transient has died out
(several time constants of the observer: hours with the lab kiln's gains). A task that published
every n-th cycle ran its observers n times more often than the rows show; replay can only step
at the rows.

Axial profiles. A point of kind ``shell_profile`` (a shell scanner's profile) is filled from the
recording's profiles file (``<name>.profiles.csv``, :mod:`kilnd.tools.profile_csv`): each
cycle gives the task's preallocated AxialProfile the latest recorded revolution at or before its
time, and the point's value is that revolution's counter, its quality the revolution's as a
whole (the worst label of the points with a value), its stamp the revolution's recorded time;
older than three revolution intervals, BAD. A config with ``[sections]`` (a production kiln)
replays its :class:`~kilnd.tasks.sections.SectionTask` on the recorded ``shell/profile`` (the
recording must have it) and writes the per-section ``ts``, ``ti_hat``, ``q_hat`` (``#std``) and
``thermal/bzt_hat``, one row per revolution; ``--plot`` is the lab's slices only.

The drive observes but does not control: its speed PI runs, but ``RecordedHardware.write``
drops the command, so the recorded plant never saw it; only the estimates (speed, motor speed,
load torque) are written. The bus carries no encoder count, so a recording made by
``kilnd record`` never has the drive's inputs and replays the thermal task only.
"""

from __future__ import annotations

import argparse
import copy
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from kilnd.bus.memory import MemoryPublisher
from kilnd.config import ConfigError, parse_config
from kilnd.config.root import KilndConfig
from kilnd.config.scanner import scanner_points
from kilnd.io.image import PROFILE_KIND
from kilnd.loop.clock import VirtualClock
from kilnd.loop.runner import TaskRunner
from kilnd.loop.scheduler import VirtualScheduler
from kilnd.signals.names import BZT_HAT, SIM_PREFIX, parse_slice_key, section_key, slice_key, slice_numbers, truth
from kilnd.signals.quality import Quality
from kilnd.tasks.drive import DriveTask
from kilnd.tasks.sections import SectionTask
from kilnd.tasks.thermal import ThermalTask
from kilnd.tools.common import Tool, ToolError, run
from kilnd.tools.csv_format import (
    STD_SUFFIX,
    Recording,
    RecordingWriter,
    read_recording,
)
from kilnd.tools.figures import PlotError, Sources, require_matplotlib, save, time_axis
from kilnd.tools.plot import Pyrometers, draw_t1, pyrometer_slices
from kilnd.tools.progress import ProgressLine, is_tty
from kilnd.tools.replay_hardware import NoHardware, RecordedHardware, ReplayPublisher

__all__ = [
    "ReplayError",
    "ReplayResult",
    "TaskReplay",
    "build_parser",
    "main",
    "plot_replay",
    "replay",
]

GOOD, UNCERTAIN, BAD = int(Quality.GOOD), int(Quality.UNCERTAIN), int(Quality.BAD)
DRIVE_OUTPUTS = ("drive/speed", "drive/motor_speed", "drive/torque_hat", "drive/kiln_torque_hat")
_DRAIN_EVERY = 2048  # cycles between moves of the publisher's history into RESULT.csv


class ReplayError(ToolError):
    """A replay that cannot be done as asked (a user's mistake); the message says why."""


# ---------------------------------------------------------------------------------------------
# planning: which tasks can run, at which interval
# ---------------------------------------------------------------------------------------------
@dataclass
class TaskReplay:
    """What one task's replay did."""

    name: str
    period_s: float
    first_t: float
    last_t: float
    outputs: list[str]
    rate_hz: float = 0.0  # 1 / period_s, or the configured rate itself when the period is its
    cycles: int = 0
    fresh: int = 0  # cycles that read a new row
    held: int = 0  # cycles that held the previous row (a gap of one row)
    empty: int = 0  # cycles with nothing to read (longer gaps): inputs bad


@dataclass
class ReplayResult:
    out_path: str
    plot_path: str | None
    tasks: dict[str, TaskReplay]
    signals: list[str]
    rows: int
    recorded_s: float
    wall_s: float
    notices: list[str] = field(default_factory=list)

    @property
    def speed(self) -> float:
        """Recorded seconds replayed per wall-clock second."""
        return self.recorded_s / self.wall_s if self.wall_s > 0 else math.inf


SNAP = 1e-3  # a recorded interval this close to the configured period is that period


def _interval(recording: Recording, signals: list[str], what: str, configured: float) -> tuple[float, float, float]:
    """(interval, first, last) of the rows carrying ``signals``. The interval is their median
    spacing, or the configured period when within 0.1 % of it: the recording was then made at
    the configured rate, and the difference is timestamp jitter and resolution (a float of Unix
    seconds resolves 0.24 us), which must not move a rate across a config check's limit."""
    mask = recording.rows_with(signals)
    t = recording.t[mask]
    period = recording.median_interval(signals)
    if period is None:
        raise ReplayError(
            f"{what}: the recording has {t.size} row(s) with its inputs; replay needs at least two at distinct times"
        )
    if abs(period - configured) <= SNAP * configured:
        period = configured
    return period, float(t[0]), float(t[-1])


def _rate(period: float, configured_hz: float) -> float:
    return configured_hz if period == 1.0 / configured_hz else 1.0 / period


def _plan_thermal(cfg: KilndConfig, rec: Recording, note: Callable[[str], None]) -> TaskReplay | None:
    points = cfg.thermal_points()
    n = len(cfg.thermal.slices)
    # What the configured observers use (T2, T3; and T4 for the Kalman filter), from the task.
    nodes = tuple(ThermalTask(cfg.thermal_part(), NoHardware(), MemoryPublisher()).nodes)
    runnable = [i for i in range(1, n + 1) if all(slice_key(i, node) in rec for node in nodes)]
    if not runnable:
        note(
            f"thermal: not run: the recording has no {', '.join(nodes)} of any configured slice "
            f"(thermal/slice/<n>/{nodes[0]}, ...), which the observers need"
        )
        return None
    for p in points:
        if p.signal in rec:
            continue
        parsed = parse_slice_key(p.signal)
        if parsed and parsed[1] in nodes:
            note(
                f"{p.signal}: not in the recording; slice {parsed[0]}'s observers do not run (its t1_hat "
                "and q_hat are left out of the result)"
            )
        else:
            note(f"{p.signal}: not in the recording; read as bad (the observers do not use it)")
    extra = [i for i in slice_numbers(s for s in rec.signals if not s.startswith(SIM_PREFIX)) if i > n]
    if extra:
        note(f"thermal: the recording has slices {extra[0]}..{extra[-1]}, the config only {n}; those are not replayed")
    present = [p.signal for p in points if p.signal in rec]
    period, first, last = _interval(rec, present, "thermal", 1.0 / cfg.loop.thermal.rate_hz)
    std = cfg.thermal.method == "kalman"
    outputs = [
        s
        for i in runnable
        for node in ("t1_hat", "q_hat")
        for s in ((slice_key(i, node), slice_key(i, node) + STD_SUFFIX) if std else (slice_key(i, node),))
    ]
    return TaskReplay("thermal", period, first, last, outputs, _rate(period, cfg.loop.thermal.rate_hz))


def _plan_sections(cfg: KilndConfig, rec: Recording, note: Callable[[str], None]) -> TaskReplay | None:
    """A production kiln's thermal task (the section task) from the recorded shell profile."""
    assert cfg.sections is not None
    points = cfg.thermal_points()
    profiles = [p.signal for p in points if p.kind == PROFILE_KIND]
    if not any(s in rec.profiles for s in profiles):
        note(
            f"thermal: not run: the recording has no {', '.join(profiles)} (its profiles file, "
            f"{Path(rec.path).stem}.profiles.csv), which the section observers need"
        )
        return None
    scalars = [p.signal for p in points if p.kind != PROFILE_KIND]
    for s in scalars:
        if s not in rec:
            note(f"{s}: not in the recording; read as bad")
    configured = 1.0 / cfg.loop.thermal.rate_hz
    present = [s for s in scalars if s in rec]
    revs = np.concatenate([rec.profiles[s].t for s in profiles if s in rec.profiles])
    if present:
        period, first, last = _interval(rec, present, "thermal", configured)
        first, last = min(first, float(revs.min())), max(last, float(revs.max()))
    else:  # profiles alone: the task runs at its configured rate over their span
        period, first, last = configured, float(revs.min()), float(revs.max())
    std = (STD_SUFFIX,) if cfg.sections.method == "kalman" else ()
    outputs = [
        section_key(n, node) + end
        for n in range(1, cfg.sections.n + 1)
        for node in ("ts", "ti_hat", "q_hat")
        for end in (("",) if node == "ts" else ("", *std))
    ]
    return TaskReplay("thermal", period, first, last, [*outputs, BZT_HAT], _rate(period, cfg.loop.thermal.rate_hz))


def _plan_drive(cfg: KilndConfig, rec: Recording, note: Callable[[str], None]) -> TaskReplay | None:
    inputs, _ = cfg.drive_points()
    missing = [p.signal for p in inputs if p.signal not in rec]
    if missing:
        note(
            f"drive: not run: the recording lacks {', '.join(missing)} (the drive task's inputs; the bus "
            "carries no encoder count, so a recording made by 'kilnd record' never has them)"
        )
        return None
    period, first, last = _interval(rec, [p.signal for p in inputs], "drive", 1.0 / cfg.loop.drive.rate_hz)
    outputs = list(DRIVE_OUTPUTS)
    if cfg.drive.torque_method == "kalman":
        outputs += [s + STD_SUFFIX for s in ("drive/torque_hat", "drive/kiln_torque_hat")]
    return TaskReplay("drive", period, first, last, outputs, _rate(period, cfg.loop.drive.rate_hz))


def _replay_config(
    cfg: KilndConfig, thermal: TaskReplay | None, drive: TaskReplay | None, note: Callable[[str], None]
) -> tuple[KilndConfig, TaskReplay | None]:
    """The config copy the tasks run with: loop rates from the recording, no sim truth."""
    data = cfg.model_dump()
    data["zenoh"]["publish_sim_truth"] = False
    # A recording's values repeat where it was rounded or held; that is not a frozen sensor.
    data["signals"].update(frozen_s=0.0, drive_frozen_s=0.0)
    if thermal is not None:
        data["loop"]["thermal"].update(rate_hz=thermal.rate_hz, publish_hz=None)
        try:
            base = parse_config(data, "<replay config>")
        except ConfigError as exc:
            raise ReplayError(
                f"the config cannot run the thermal task at the recording's sample interval "
                f"({thermal.period_s:.6g} s): " + "; ".join(exc.errors)
            ) from None
    else:
        base = cfg
    if drive is None:
        return base, None
    d = copy.deepcopy(data)
    rate = drive.rate_hz
    pub = d["loop"]["drive"].get("publish_hz")
    d["loop"]["drive"].update(rate_hz=rate, publish_hz=pub if pub is not None and pub <= rate else None)
    try:
        return parse_config(d, "<replay config>"), drive
    except ConfigError as exc:
        note(
            f"drive: not run: the config cannot run it at the recording's sample interval "
            f"({drive.period_s:.6g} s): " + "; ".join(exc.errors)
        )
        return base, None


# ---------------------------------------------------------------------------------------------
# progress
# ---------------------------------------------------------------------------------------------
# ---------------------------------------------------------------------------------------------
# replay
# ---------------------------------------------------------------------------------------------
def replay(
    cfg: KilndConfig,
    recording: Recording,
    out_path: str | Path,
    plot_path: str | Path | None = None,
    progress: bool = True,
    *,
    on_notice: Callable[[str], None] | None = None,
    stream: TextIO | None = None,
) -> ReplayResult:
    """Replay ``recording`` through the tasks ``cfg`` configures; write RESULT.csv (and a plot).

    Notices (a signal the recording lacks, a task not run) go to ``on_notice`` (default: one line
    each on ``stream``, stderr) and into the result. The progress bar is drawn on ``stream`` when
    ``progress`` and it is a terminal. Raises :class:`ReplayError` when nothing can be replayed
    or the config cannot run at the recording's interval."""
    stream = sys.stderr if stream is None else stream
    notices: list[str] = []

    def note(msg: str) -> None:
        notices.append(msg)
        if on_notice is not None:
            on_notice(msg)
        else:
            print(f"kilnd replay: notice: {msg}", file=stream)

    out_path = str(out_path)
    if plot_path is not None:
        _require_matplotlib()
    if recording.path != "<memory>" and Path(out_path).resolve() == Path(recording.path).resolve():
        raise ReplayError(f"--out {out_path} is the recording itself")
    if plot_path is not None and cfg.sections is not None:
        raise ReplayError("--plot draws a lab kiln's slices; a production kiln's replay has no plot")
    thermal = (_plan_thermal if cfg.sections is None else _plan_sections)(cfg, recording, note)
    drive = _plan_drive(cfg, recording, note)
    run_cfg, drive = _replay_config(cfg, thermal, drive, note)
    plans = [p for p in (thermal, drive) if p is not None]
    if not plans:
        raise ReplayError(f"nothing to replay: {recording.path} has the inputs of no configured task")

    t_start = min(p.first_t for p in plans)
    t_end = max(p.last_t for p in plans)
    clock = VirtualClock(start=0.0, wall_offset=t_start)
    signals = [s for p in plans for s in p.outputs]
    pub = ReplayPublisher(signals)
    # A task whose rows end earlier than another's keeps cycling on bad inputs: not written.
    until = {s: p.last_t + 0.5 * p.period_s for p in plans for s in p.outputs}
    bar = (
        ProgressLine(stream, "replay", t_end - t_start, every_s=0.1, speed="h/s")
        if progress and is_tty(stream)
        else None
    )
    writer = RecordingWriter(out_path, signals, hold_s=0.0)
    cycles = [0]

    history = pub.history
    assert history is not None

    def drain(before: float | None) -> None:
        series: dict[str, list[tuple[float, Any, str]]] = {}
        for key, hist in history.items():
            if hist:
                lim = until.get(key)
                if lim is not None:
                    series[key] = [(ts, v, q) for ts, v, q in hist if ts is not None and ts <= lim]
                hist.clear()
        writer.add_rows(series, before=before)  # a row at the current time may still get samples

    def on_read(rec_t: float) -> None:
        cycles[0] += 1
        if cycles[0] % _DRAIN_EVERY == 0:
            drain(before=rec_t)
        if bar is not None:
            bar.update(rec_t - t_start)

    runners: list[TaskRunner] = []
    hardware = {}
    for plan in plans:
        task: ThermalTask | SectionTask | DriveTask
        if plan.name == "thermal":
            hw = RecordedHardware(recording, run_cfg.thermal_points(), plan.period_s, t_start, on_read)
            if run_cfg.sections is None:
                task = ThermalTask(run_cfg.thermal_part(), hw, pub)
            else:
                task = SectionTask(run_cfg.sections_part(), hw, pub)
        else:
            inputs, _ = run_cfg.drive_points()
            hw = RecordedHardware(recording, inputs, plan.period_s, t_start, on_read)
            task = DriveTask(run_cfg.drive_part(), hw, pub)
        hardware[plan.name] = hw
        runners.append(
            # each task's grid starts at its own first recorded row
            TaskRunner(task, clock, phase_s=plan.first_t - t_start, stats_interval=math.inf, warn_interval=math.inf)
        )
    wall0 = time.monotonic()
    try:
        VirtualScheduler(runners, clock, still_clock=True).run(t_end - t_start + 0.5 * min(p.period_s for p in plans))
        drain(before=None)
    finally:
        writer.close()
        if bar is not None:
            bar.close(t_end - t_start)
    wall = time.monotonic() - wall0
    failed = [(r.task.name, r.stats.errors) for r in runners if r.stats.errors]
    if failed:
        raise RuntimeError(f"replay: cycles failed: {failed} (the log says why)")
    for plan, r in zip(plans, runners):
        hw = hardware[plan.name]
        plan.cycles, plan.fresh, plan.held, plan.empty = r.stats.cycles, hw.fresh, hw.held, hw.empty
    result = ReplayResult(
        out_path,
        None if plot_path is None else str(plot_path),
        {p.name: p for p in plans},
        signals,
        writer.rows,
        t_end - t_start,
        wall,
        notices,
    )
    if plot_path is not None:
        plot_replay(recording, read_recording(out_path), plot_path, pyrometers=pyrometer_slices(cfg))
    return result


# ---------------------------------------------------------------------------------------------
# plot
# ---------------------------------------------------------------------------------------------
def _require_matplotlib() -> None:
    try:
        require_matplotlib("--plot")
    except PlotError as exc:
        raise ReplayError(str(exc)) from None


def plot_replay(
    recording: Recording,
    result: Recording,
    path: str | Path,
    title: str | None = None,
    pyrometers: Pyrometers | None = None,
) -> None:
    """Per slice, measured T2 and T3, the observed T1 hat, the validation T1, the pyrometer aimed
    at the slice and the simulation's ground truth T1 where the recording has them, in degC
    (cf. the thesis's Figs 20-22; the figure of ``kilnd plot``'s t1.png, with the replay's T1
    hat). matplotlib is imported by the drawing only: it is an optional dependency."""
    _require_matplotlib()
    slices = slice_numbers(result.signals, ("t1_hat",))
    if not slices:
        raise ReplayError("nothing to plot: the replay computed no T1 hat")
    # The replay's T1 hat, not a live one the recording may also hold: the result comes first.
    src = Sources(result, recording)
    fig = draw_t1(src, time_axis(src), slices, pyrometers or {}, measured=True)
    save(fig, path, title or f"replay of {Path(recording.path).name}")


# ---------------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------------
def needed_signals(cfg: KilndConfig) -> set[str]:
    """The recording columns a replay with ``cfg`` can use (inputs, and what the plot shows)."""
    out = {p.signal for p in cfg.thermal_points()}
    out |= {p.signal for p in cfg.drive_points()[0]}
    out |= {p.signal for p in scanner_points(cfg.devices)}
    out |= {truth(slice_key(i, "t1")) for i in range(1, len(cfg.thermal.slices) + 1)}
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="kilnd replay",
        description="Run the configured observers on a recording, faster than real time, and write "
        "the virtual signals. The drive, when replayed, observes but does not control.",
    )
    p.add_argument(
        "recording",
        metavar="RECORDING",
        help="recording CSV (kilnd record's format), or the historian's database: "
        "postgresql://USER@HOST/DB?prefix=kiln/2&from=T0[&to=T1] (T: RFC 3339 or now(-1h))",
    )
    p.add_argument(
        "config", nargs="?", default=None, metavar="CONFIG", help="TOML config (default: the shipped lab kiln)"
    )
    p.add_argument("--out", "-o", required=True, metavar="RESULT.csv", help="where the virtual signals go")
    p.add_argument("--plot", metavar="FILE.png", help="draw measured vs observed per slice (needs matplotlib)")
    p.add_argument(
        "--column-map", metavar="FILE.toml", help='rename the recording\'s columns: "vendor name" = "kilnd name" pairs'
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run("kilnd replay", lambda tool: _main(args, tool))


def _main(args: argparse.Namespace, tool: Tool) -> int:
    cfg = tool.config(args.config)
    rec = tool.recording(args.recording, cfg, args.column_map, needed_signals(cfg))
    result = replay(cfg, rec, args.out, args.plot, progress=not args.no_progress)
    for name, tr in sorted(result.tasks.items()):
        gaps = f", {tr.held} held and {tr.empty} empty cycles (gaps)" if tr.held or tr.empty else ""
        tool.say(f"{name}: {tr.cycles} cycles at {tr.period_s:.6g} s{gaps}")
    tool.say(
        f"{result.recorded_s / 3600:.3g} h replayed in {result.wall_s:.3g} s "
        f"({result.speed / 3600:.3g} h/s); wrote {result.rows} rows of {len(result.signals)} signals to "
        f"{result.out_path}" + (f", plot {result.plot_path}" if result.plot_path else "")
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
