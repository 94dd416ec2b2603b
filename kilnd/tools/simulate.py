"""``kilnd simulate``: run the simulated kiln on virtual time and write a recording of it.

    kilnd simulate [CONFIG] --duration S --out REC.csv [--set TABLE.KEY=VALUE ...] [--full-rate]
                   [--only drive|thermal] [--t0 UNIX_S] [--force] [--no-progress]

The daemon itself runs (:class:`~kilnd.runtime.daemon.Daemon`: the config's tasks, observers and
drive control on the in-process ``sim`` backend, whatever backend CONFIG names) on a
:class:`~kilnd.loop.clock.VirtualClock`, as fast as the CPU allows, publishing into a
:class:`RecordingPublisher` instead of the bus. REC.csv is a recording in the format of
:mod:`kilnd.tools.csv_format`, so ``kilnd replay``, ``kilnd plot`` and ``kilnd estimate`` read it
like one ``kilnd record`` made, with more in it:

- every signal a task publishes, at the task's publish rate (``--full-rate``: every cycle of
  every task), with its quality and, for a Kalman filter's estimates, ``<signal>#std``;
- the simulation's ground truth under ``sim/`` (``zenoh.publish_sim_truth`` is forced on);
- the drive's raw input ``drive/encoder_count``, the count the drive task read in the cycle of
  the row, which the bus does not carry (the armature current, the drive's other input, is
  published as ``drive/armature_current``). With ``--full-rate`` a recording so has every input of
  every drive cycle, and ``kilnd replay`` replays the drive from it exactly; at the publish rate
  (50 Hz for the lab kiln) it has one cycle in 20, too few to replay the drive.

Axial profiles (a production kiln's ``shell/profile`` and ``thermal/profile/ti_hat``) go to
``REC.profiles.csv`` beside it, as ``kilnd record`` writes them (the payload's rounding, long
format: :mod:`kilnd.tools.profile_csv`); for such a config the warm-up that decides the columns
lasts two nominal revolutions, so that the section keys, first published at the first
revolution, are columns. Not recorded: JSON objects (``status/**``, ``alarms/**``): they are
states, not signals.

``--set TABLE.KEY=VALUE`` changes the config before it is validated
(:mod:`kilnd.config.overrides`); ``--only`` runs one task (the thermal plant and task do not
depend on the drive: a 9-hour heat-up takes under a minute without the 1 kHz drive, whose cycles
are most of a run's cost; with ``--only drive`` nothing tells the drive the kiln is cold, so its
safe state would treat it as hot). Timestamps: the first cycle is at ``--t0`` (Unix seconds, default
now); give it to make two runs' files byte for byte the same.
"""

from __future__ import annotations

import argparse
import bisect
import math
import os
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from kilnd.config import parse_config
from kilnd.config.overrides import OverrideError, load_config_with
from kilnd.config.root import KilndConfig
from kilnd.loop.clock import VirtualClock
from kilnd.loop.scheduler import VirtualScheduler
from kilnd.runtime.backends import BackendError
from kilnd.runtime.daemon import Daemon
from kilnd.signals.names import DRIVE_ENCODER
from kilnd.signals.profiles import Decimals, parse_profile, profile_payload
from kilnd.signals.publisher import put_each
from kilnd.signals.quality import LABELS
from kilnd.tools.common import EXIT_FAILED, Tool, ToolError, non_negative_float, positive_float, run
from kilnd.tools.csv_format import QUALITY_SUFFIX, STD_SUFFIX, TIME, _value_text, natural_key
from kilnd.tools.profile_csv import ProfileWriter, profiles_path
from kilnd.tools.progress import ProgressLine

__all__ = [
    "RecordingPublisher",
    "SimulationFailed",
    "SimulateResult",
    "build_parser",
    "main",
    "simulate",
    "simulation_config",
]

TASKS = ("drive", "thermal")
DRIVE_SPEED = "drive/speed"  # published every drive publish: the encoder count goes in its rows
_BLOCK_ROWS = 8192  # rows joined into one write
_LATE_ROWS = 1024  # rows kept back from a write, where a late sample's row may still go
_PROGRESS_ROWS = 2048  # rows between looks at the wall clock for the progress line
EXIT_INTERRUPTED = 130  # the shell's code for SIGINT


# ---------------------------------------------------------------------------------------------
# the publisher that writes the recording
# ---------------------------------------------------------------------------------------------
class RecordingPublisher:
    """A :class:`~kilnd.signals.publisher.Publisher` that writes what the tasks publish as a
    recording, one row per timestamp, for a single-threaded run on virtual time (samples come in
    time order: no reordering, no hold time).

    The columns are the signals put during the first ``warmup_s`` of timestamps (at least one
    publish of every task), in natural order, with ``<name>#std`` for those that came with a std
    (a Kalman filter's); a signal first put later is skipped with one notice (a CSV header cannot
    grow). ``put_json`` objects are not recorded; ``put_profile`` profiles go to the profiles
    file (``profiles``). ``record_with(anchor, name, read)`` adds a
    column ``name`` whose value ``read()`` gives ``(value, quality code)`` in every row that
    carries the signal ``anchor`` (declared already, or later by its task's start).

    Cost: a sample appends its value and quality to the row; a row is one ``str.format`` of a
    template made once per set of columns (a task's cycle fills the same ones every time), so
    the empty cells of a wide file cost nothing per row; lines are written in blocks of 8192."""

    def __init__(
        self,
        path: str | Path,
        *,
        warmup_s: float,
        overwrite: bool = False,
        on_notice: Callable[[str], None] = lambda msg: None,
        on_progress: Callable[[float], None] | None = None,
    ) -> None:
        self.path = str(path)
        self.profiles = ProfileWriter(profiles_path(path), overwrite=overwrite)  # made at the first
        self._file: TextIO = open(self.path, "w" if overwrite else "x", encoding="utf-8", newline="")
        self.warmup_s = warmup_s
        self._notice = on_notice
        self._progress = on_progress
        self.suffixes: list[str] = []
        self.columns: list[str] = []
        self.rows = 0
        self.skipped: dict[str, int] = {}
        self.closed = False
        self._after: list[tuple[int, Callable[[], tuple[float, int]]] | None] = []
        self._with: dict[str, tuple[str, Callable[[], tuple[float, int]]]] = {}
        self._ts: float | None = None
        self._t_first: float | None = None
        # The warm-up's samples, as they came: [(ts, [(handle, value, quality, std), ...]), ...]
        self._learning = True
        self._early: list[tuple[float, list[tuple[int, Any, str, Any]]]] = []
        # After it: each handle's value cell and std cell (-1: none); the row being filled as
        # the cells it fills (in the order filled) and their texts or values.
        self._col: list[int] = []
        self._std_col: list[int] = []
        self._width = 0
        self._pos: list[int] = [0]
        self._vals: list[Any] = []
        self._templates: dict[tuple[int, ...], str] = {}
        self._lines: list[str] = []
        self._line_ts: list[float] = []  # the t of each of _lines
        self._written_ts = -math.inf  # the last t on disk
        self._late: dict[float, list[tuple[int, Any, str, Any]]] = {}  # ts -> samples older than the row

    # -- the Publisher protocol --------------------------------------------------------------
    def declare(self, suffix: str, unit: str = "") -> int:
        handle = len(self.suffixes)
        self.suffixes.append(suffix)
        self._after.append(None)
        if suffix in self._with:
            name, read = self._with.pop(suffix)
            self._after[handle] = (self.declare(name), read)
        return handle

    def put_json(self, handle: int, obj: dict) -> bool:
        return True  # states (status/**, alarms/**), not signals

    def put_many(
        self,
        handles: list[int],
        values: list[float],
        qualities: list[str],
        ts: float,
        extras: dict[str, list[Any]] | None = None,
    ) -> int:
        return put_each(self.put, handles, values, qualities, ts, extras)

    def republish(self, handle: int, ts: float) -> bool:
        return True  # a state again: not recorded either

    def republish_many(self, handles: list[int], ts: float) -> list[int]:
        return []

    def wants(self, handle: int) -> bool:
        return True

    def put_profile(
        self,
        handle: int,
        positions_m: Any,
        values: Any,
        quality: Any,
        ts: float,
        revolution: int,
        decimals: Decimals = (None, None),
    ) -> bool:
        """A profile to the profiles file, as kilnd record would write its bus payload."""
        try:
            obj = profile_payload(positions_m, values, "", quality, ts, revolution, decimals)
            pos, vals, codes, _, ts, rev = parse_profile(obj)
        except ValueError as exc:
            self._skip(handle, f"not a profile ({exc})")
            return False
        return self.profiles.add(self.suffixes[handle], ts, rev, pos, vals, codes)

    def put(self, handle: int, value: Any, quality: str = "good", ts: float | None = None, **extra: Any) -> bool:
        if ts is not None and ts != self._ts:
            if self._ts is not None and ts < self._ts and not self._learning:
                # older than the row being filled (a revolution's time, before the cycle that
                # publishes it): a row of its own, put in time order when this one ends
                self._late.setdefault(ts, []).append((handle, value, quality, extra.get("std")))
                return True
            self._new_row(ts)
        if self._learning:
            self._early[-1][1].append((handle, value, quality, extra.get("std")))
        elif self._col[handle] < 0:
            self._skip(handle)
            return True
        else:
            self._cells(self._pos, self._vals, handle, value, quality, extra.get("std") if extra else None)
        after = self._after[handle]
        if after is not None:
            other, read = after
            v, q = read()
            self.put(other, v, LABELS[q], ts)
        return True

    def _cells(self, pos: list[int], vals: list[Any], handle: int, value: Any, quality: str, std: Any) -> None:
        j = self._col[handle]
        pos.append(j)
        pos.append(j + 1)
        if value.__class__ is float and value - value == 0.0:  # finite: str() of it is repr()
            vals.append(value)
            vals.append(quality)
        else:
            text, finite = _value_text(value)
            vals.append(text)
            vals.append(quality if finite else "bad")
        k = self._std_col[handle]
        if std is not None and k > 0:
            pos.append(k)
            vals.append(_value_text(std)[0])

    # -- extras --------------------------------------------------------------------------------
    def record_with(self, anchor: str, name: str, read: Callable[[], tuple[float, int]]) -> None:
        """Also record ``name`` (``read()`` = value, quality code) in each row that has ``anchor``."""
        if anchor in self.suffixes:
            self._after[self.suffixes.index(anchor)] = (self.declare(name), read)
        else:
            self._with[anchor] = (name, read)

    # -- rows ----------------------------------------------------------------------------------
    def _new_row(self, ts: float) -> None:
        if self._ts is not None and not self._learning:
            self._end_row()
        if self._t_first is None:
            self._t_first = ts
        self._ts = ts
        if self._learning:
            if ts - self._t_first < self.warmup_s:
                self._early.append((ts, []))
                return
            self._write_header()
        self._pos = [0]
        self._vals = [ts]

    def _end_row(self) -> None:
        if len(self._pos) > 1:  # else every sample of it was skipped
            self._lines.append(self._line(self._pos, self._vals))
            self._line_ts.append(self._vals[0])
            self.rows += 1
        if self._late:
            self._place_late()
        if self.rows % _PROGRESS_ROWS == 0:
            if len(self._lines) >= _BLOCK_ROWS:
                self._flush(keep=_LATE_ROWS)
            if self._progress is not None and self._ts is not None:
                self._progress(self._ts)

    def _line(self, pos: list[int], vals: list[Any]) -> str:
        key = tuple(pos)
        template = self._templates.get(key)
        if template is None:
            cells = [""] * self._width
            for k, p in enumerate(key):
                cells[p] = f"{{{k}}}"  # a later sample of one signal in a row wins
            template = ",".join(cells)
            if len(self._templates) < 256:
                self._templates[key] = template
        return template.format(*vals)

    def _place_late(self) -> None:
        """The late samples' rows, among the lines not yet written, in time order."""
        for ts in sorted(self._late):
            pos, vals = [0], [ts]
            for handle, value, quality, std in self._late[ts]:
                if self._col[handle] < 0:
                    self._skip(handle)
                else:
                    self._cells(pos, vals, handle, value, quality, std)
            i = bisect.bisect_right(self._line_ts, ts)
            if len(pos) == 1:
                continue
            if i == 0 and self._written_ts > ts:  # behind what is on disk already (not seen)
                self._skip(self._late[ts][0][0], "published too late for its row")
                continue
            self._lines.insert(i, self._line(pos, vals))
            self._line_ts.insert(i, ts)
            self.rows += 1
        self._late.clear()

    def _write_header(self) -> None:
        """The columns of the warm-up's signals; then its rows, as the fast path writes them."""
        seen = {h for _, row in self._early for h, *_ in row}
        with_std = {h for _, row in self._early for h, _, _, std in row if std is not None}
        names = sorted((self.suffixes[h] for h in seen), key=natural_key)
        index = {name: h for h, name in enumerate(self.suffixes) if h in seen}
        header = [TIME]
        self._col = [-1] * len(self.suffixes)
        self._std_col = [-1] * len(self.suffixes)
        for name in names:
            h = index[name]
            self._col[h] = len(header)
            header += [name, name + QUALITY_SUFFIX]
            if h in with_std:
                self._std_col[h] = len(header)
                header.append(name + STD_SUFFIX)
        self.columns = [c for c in header[1:] if not c.endswith(QUALITY_SUFFIX)]
        self._lines.append(",".join(header))
        self._line_ts.append(-math.inf)
        self._width = len(header)
        self._learning = False
        early, self._early = self._early, []
        early.sort(key=lambda row: row[0])  # a late sample's row came after newer ones
        after, self._after = self._after, [None] * len(self._after)  # the early rows hold those
        for ts, samples in early:
            self._pos, self._vals = [0], [ts]
            for h, value, quality, std in samples:
                self.put(h, value, quality, None, **({} if std is None else {"std": std}))
            self._end_row()
        self._after = after

    def _skip(self, handle: int, why: str = "first published after the header was written") -> None:
        name = self.suffixes[handle]
        n = self.skipped.get(name, 0)
        self.skipped[name] = n + 1
        if n == 0:
            self._notice(f"{name}: {why}; not recorded")

    def _flush(self, keep: int = 0) -> None:
        """Write the lines but the last ``keep`` (where a late row may still go)."""
        if len(self._lines) > keep:
            n = len(self._lines) - keep
            out = self._lines[:n]
            out.append("")  # the last line's newline
            self._file.write("\n".join(out))
            self._written_ts = self._line_ts[n - 1]
            del self._lines[:n], self._line_ts[:n]
        self.profiles.flush()

    def close(self) -> None:
        """Write the last row and everything pending; flush and fsync."""
        if self.closed:
            return
        try:
            if self._learning and self._early:
                self._write_header()
            elif self._ts is not None and not self._learning:
                self._end_row()
            self._flush()
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self.closed = True
            self._file.close()
            self.profiles.close()


# ---------------------------------------------------------------------------------------------
# the run
# ---------------------------------------------------------------------------------------------
class SimulationFailed(RuntimeError):
    """Cycles of a task raised (a bug: the log has the tracebacks); the recording is kept."""


@dataclass
class SimulateResult:
    out_path: str
    simulated_s: float
    wall_s: float
    rows: int
    columns: list[str]
    cycles: dict[str, int]
    notices: list[str] = field(default_factory=list)
    revolutions: int = 0  # profiles written to the profiles file (each profile's, summed)

    @property
    def speed(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.simulated_s / self.wall_s if self.wall_s > 0 else math.inf


def simulation_config(cfg: KilndConfig, full_rate: bool = False) -> KilndConfig:
    """The config a simulation runs: ``cfg`` on the in-process simulated kiln, publishing its
    ground truth (and every cycle with ``full_rate``), checked again as a config."""
    if cfg.sim is None:
        raise ToolError("the config has no [sim] table: there is no simulated kiln to run")
    data = cfg.model_dump()
    data["backend"]["kind"] = "sim"
    data["zenoh"]["publish_sim_truth"] = True
    if full_rate:
        for task in TASKS:
            data["loop"][task]["publish_hz"] = None
    return parse_config(data, "<simulation config>")


def _warmup(cfg: KilndConfig, tasks: Iterable[str]) -> float:
    """Long enough for every running task to have published once after the first row (a
    production kiln's thermal task: after its first revolution, within two nominal ones)."""
    loop = cfg.loop
    rates = {"drive": loop.drive, "thermal": loop.thermal}
    warmup = 1.5 * max(rates[t].publish_every / rates[t].rate_hz for t in tasks)
    if cfg.sections is not None and "thermal" in tasks:
        warmup = max(warmup, 2.0 * cfg.sections.nominal_revolution_s(cfg.drive.speed_ref_rpm))
    return warmup


def simulate(
    cfg: KilndConfig,
    duration: float,
    out_path: str | Path,
    *,
    full_rate: bool = False,
    only: str | None = None,
    t0: float | None = None,
    overwrite: bool = False,
    progress: TextIO | None = None,
    on_notice: Callable[[str], None] | None = None,
) -> SimulateResult:
    """Run ``cfg``'s kiln for ``duration`` s of virtual time and write the recording to
    ``out_path`` (see the module docstring). ``only``: "drive" or "thermal" runs that task alone.
    A progress line goes to ``progress`` when given. Raises ToolError for a user's mistake (no
    [sim] table, an existing file without ``overwrite``), SimulationFailed when cycles raised."""
    notices: list[str] = []

    def note(msg: str) -> None:
        notices.append(msg)
        if on_notice is not None:
            on_notice(msg)

    if cfg.backend.kind != "sim":
        note(f"backend '{cfg.backend.kind}' replaced by the in-process simulated kiln ('sim')")
    if cfg.sections is not None and only == "thermal":
        raise ToolError("--only thermal: a production kiln's scanner sees the kiln turn only with the drive running")
    run_cfg = simulation_config(cfg, full_rate)
    tasks = TASKS if only is None else (only,)
    t0 = time.time() if t0 is None else t0
    bar = ProgressLine(progress, "simulate", duration, every_s=0.5) if progress is not None else None
    try:
        pub = RecordingPublisher(
            out_path,
            warmup_s=_warmup(run_cfg, tasks),
            overwrite=overwrite,
            on_notice=note,
            on_progress=None if bar is None else (lambda ts: bar.update(ts - t0)),
        )
    except FileExistsError as exc:
        raise ToolError(f"{exc.filename or exc} exists (--force overwrites it)") from None
    wall0 = time.monotonic()
    clock = VirtualClock(start=0.0, wall_offset=t0)
    try:
        daemon = Daemon(run_cfg, pub, clock=clock)
    except (BackendError, ValueError) as exc:
        pub.close()
        Path(out_path).unlink()
        raise ToolError(f"the simulated kiln cannot run this config: {exc}") from None
    try:
        if "drive" in tasks:
            # The drive's raw input beside its published signals (the bus does not carry it).
            image = daemon.drive.image
            i = image.index(DRIVE_ENCODER)
            pub.record_with(DRIVE_SPEED, DRIVE_ENCODER, lambda: (image.value[i], image.quality[i]))
        runners = [r for r in daemon.runners if r.task.name in tasks]
        VirtualScheduler(runners, clock).run(duration)
    finally:
        pub.close()
        if bar is not None:
            bar.close()
    wall = time.monotonic() - wall0
    failed = {r.task.name: r.stats.errors for r in runners if r.stats.errors}
    if failed:
        raise SimulationFailed(f"cycles failed: {failed} (the log says why); {out_path} holds the run")
    if pub.rows == 0 and not pub.profiles.revolutions:
        Path(out_path).unlink()
        raise ToolError(f"nothing was published in {duration:g} s of simulated time: no recording written")
    return SimulateResult(
        str(out_path),
        duration,
        wall,
        pub.rows,
        pub.columns,
        {r.task.name: r.stats.cycles for r in runners},
        notices,
        pub.profiles.revolutions,
    )


# ---------------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="kilnd simulate",
        description="Run the simulated kiln (the config's tasks on the in-process 'sim' backend) on "
        "virtual time and write a recording of every signal and of the ground truth.",
    )
    p.add_argument(
        "config", nargs="?", default=None, metavar="CONFIG", help="TOML config (default: the shipped lab kiln)"
    )
    p.add_argument("--duration", "-d", type=positive_float, required=True, metavar="S", help="simulated seconds")
    p.add_argument("--out", "-o", required=True, metavar="REC.csv", help="the recording to write")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        dest="overrides",
        metavar="TABLE.KEY=VALUE",
        help="change a config value before it is checked, e.g. drive.speed_ramp_rpm_per_s=1000, "
        "thermal.slices[2].heat_share=0.2 (a TOML value; a bare word is a string; repeatable)",
    )
    p.add_argument("--full-rate", action="store_true", help="record every cycle of every task, not the publish rate")
    p.add_argument("--only", choices=TASKS, help="run one task only (a long thermal run without the 1 kHz drive)")
    p.add_argument(
        "--t0", type=non_negative_float, metavar="UNIX_S", help="timestamp of the first cycle (default: now)"
    )
    p.add_argument("--force", "-f", action="store_true", help="overwrite REC.csv if it exists")
    p.add_argument("--no-progress", action="store_true", help="no progress line")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run("kilnd simulate", lambda tool: _main(args, tool))


def _main(args: argparse.Namespace, tool: Tool) -> int:
    try:
        cfg = load_config_with(args.config, args.overrides)
    except OverrideError as exc:
        raise ToolError(exc.report()) from None
    stream = sys.stderr
    show = not args.no_progress and stream.isatty()
    try:
        result = simulate(
            cfg,
            args.duration,
            args.out,
            full_rate=args.full_rate,
            only=args.only,
            t0=args.t0,
            overwrite=args.force,
            progress=stream if show else None,
            on_notice=tool.note,
        )
    except KeyboardInterrupt:
        tool.say(f"interrupted; {args.out} holds what was simulated until then")
        return EXIT_INTERRUPTED
    except SimulationFailed as exc:
        tool.say(f"error: {exc}")
        return EXIT_FAILED
    cycles = ", ".join(f"{name} {n} cycles" for name, n in result.cycles.items())
    size = Path(result.out_path).stat().st_size
    tool.say(
        f"{_span(result.simulated_s)} simulated in {result.wall_s:.3g} s ({result.speed:.0f}x real time; {cycles}); "
        f"wrote {result.rows} rows of {len(result.columns)} signals ({size / 1e6:.3g} MB) to {result.out_path}"
        + (f", {result.revolutions} profiles to {profiles_path(result.out_path)}" if result.revolutions else "")
    )
    return 0


def _span(s: float) -> str:
    return f"{s:g} s" if s < 3600 else f"{s / 3600:.3g} h"
