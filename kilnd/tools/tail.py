"""``kilnd tail``: watch the signals on the bus.

    kilnd tail [KEYEXPR] [--connect EP ...] [--mode peer|client] [--scout]
               [--once] [--count N] [--duration S] [--raw] [--lines] [--zenoh-config FILE]
               [--since AGE|TIME]

On a terminal: a live table, one row per key (key, value, unit, quality, age, update rate),
redrawn in place at ~4 Hz with ANSI escapes; liveliness tokens (``*/status/alive``) show as
ALIVE / GONE. Not on a terminal (a pipe, a test), or with ``--lines``: one line per sample,
``key value unit quality [name=value ...]``; with ``--raw``: ``key <the JSON payload>``.
``--once`` prints one snapshot of the table after ``--duration`` (default 1 s) and exits.

Status objects under ``*/status/loop/*`` are summarised as
``cycles=N overruns=N lat_max=... compute_mean=...``, from kilnd's loop report::

    {"cycles": 1234, "overruns": 0, "latency_us": {"min":..,"mean":..,"max":..},
     "compute_us": {"min":..,"mean":..,"max":..}, ...}

An axial profile (``shell/profile``, ``thermal/profile/ti_hat``: the payload of
:mod:`kilnd.signals.profiles`) is one row too: the hottest point and where as its value, its
unit, its quality as a whole (:mod:`kilnd.tools.profile_view`), and after the rate the point
count, min and mean, the revolution and the points per quality; ``--lines`` prints the same on
one line, ``--raw`` the payload itself (one line of JSON).

Unsuffixed groups are seconds (``"latency": {"max": 8.5e-5}``); flat names (``latency_max_us``)
and a ``"phases": {"compute": {...}}`` nesting are understood too.

``--since 10m`` (or an RFC 3339 time) first asks the plant's historian for the history of KEYEXPR
since then (a ``KEYEXPR?_time=[...]`` query, see ``kilnd historian``) and shows it, then the live
samples; a live sample the history already showed is not shown twice.

Threading: zenoh delivers samples on its own thread; the callback only stores the bytes under a
lock (and wakes the main thread). Decoding and printing happen in the main thread.
"""

from __future__ import annotations

import argparse
import collections
import math
import os
import re
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any, TextIO, TypeGuard

from kilnd.bus.encoding import decode
from kilnd.signals.profiles import is_profile
from kilnd.tools.common import (
    DEFAULT_KEYEXPR,
    Tool,
    ToolError,
    add_bus_options,
    bus_settings,
    check_keyexpr,
    positive_float,
    positive_int,
    run,
)

__all__ = ["main", "build_parser"]

REFRESH_S = 0.25  # table redraw period (~4 Hz)
_RATE_WINDOW = 16  # arrival times kept per key for the update rate
_LINE_BACKLOG = 100_000  # samples buffered for the printer before the oldest are dropped
_STATUS_LOOP = re.compile(r"(^|/)status/loop(/|$)")


# --------------------------------------------------------------------------------------------
# collection (runs on zenoh's thread: keep it short)
# --------------------------------------------------------------------------------------------
class _Row:
    __slots__ = ("key", "payload", "deleted", "count", "times", "last")

    def __init__(self, key: str) -> None:
        self.key = key
        self.payload = b""
        self.deleted = False
        self.count = 0
        self.times: collections.deque[float] = collections.deque(maxlen=_RATE_WINDOW)
        self.last = 0.0


class _Collector:
    def __init__(
        self, keep_lines: bool, wake_on_sample: bool = True, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.cond = threading.Condition()
        self.wake_on_sample = wake_on_sample or keep_lines
        self.rows: dict[str, _Row] = {}
        self.alive: dict[str, tuple[bool, float]] = {}
        self.lines: collections.deque[tuple[str, bytes, bool]] | None = collections.deque() if keep_lines else None
        self.dropped = 0
        self.total = 0
        self._clock = clock

    def on_sample(self, sample: Any) -> None:
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        deleted = sample.kind == _DELETE
        now = self._clock()
        with self.cond:
            row = self.rows.get(key)
            if row is None:
                row = self.rows[key] = _Row(key)
            row.payload = payload
            row.deleted = deleted
            row.count += 1
            row.times.append(now)
            row.last = now
            self.total += 1
            if self.lines is not None:
                if len(self.lines) >= _LINE_BACKLOG:
                    self.lines.popleft()
                    self.dropped += 1
                self.lines.append((key, payload, deleted))
            if self.wake_on_sample:
                self.cond.notify()

    def on_alive(self, sample: Any) -> None:
        key = str(sample.key_expr)
        with self.cond:
            self.alive[key] = (sample.kind != _DELETE, self._clock())
            self.cond.notify()


_DELETE: Any = None  # zenoh.SampleKind.DELETE, bound in main() (keeps `import kilnd.tools.tail` light)


# --------------------------------------------------------------------------------------------
# formatting (main thread)
# --------------------------------------------------------------------------------------------
def _fmt_num(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return f"{v:.6g}" if math.isfinite(v) else str(v)
    return str(v)


def _fmt_duration(s: float | None) -> str:
    if s is None:
        return "?"
    a = abs(s)
    if a < 1e-3:
        return f"{s * 1e6:.1f}us"
    if a < 1.0:
        return f"{s * 1e3:.2f}ms"
    return f"{s:.3f}s"


_SCALES = (("", 1.0), ("_s", 1.0), ("_ms", 1e-3), ("_us", 1e-6), ("_ns", 1e-9))


def _isnum(v: Any) -> TypeGuard[float]:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _lookup(obj: dict[str, Any], group: str, stat: str) -> float | None:
    """A duration in s from ``obj[group][stat]``, ``obj[f"{group}_us"][stat]`` (kilnd's loop
    report), ``obj["phases"][group][stat]`` or flat ``obj[f"{group}_{stat}_us"]``; unit suffixes
    ``_s``/``_ms``/``_us``/``_ns`` on either name scale the value."""
    phases = obj.get("phases")
    parents = (obj, phases) if isinstance(phases, dict) else (obj,)
    for gsuf, gscale in _SCALES:
        for parent in parents:
            container = parent.get(group + gsuf)
            if isinstance(container, dict):
                for ssuf, sscale in _SCALES:
                    v = container.get(stat + ssuf)
                    if _isnum(v):
                        return v * gscale * sscale
    for suffix, scale in _SCALES:
        v = obj.get(f"{group}_{stat}{suffix}")
        if _isnum(v):
            return v * scale
    return None


def _first(obj: dict[str, Any], *names: str) -> Any:
    for n in names:
        if n in obj:
            return obj[n]
    return None


def status_summary(obj: dict[str, Any]) -> str:
    """Compact text for a loop-statistics object."""
    cycles = _first(obj, "cycles", "cycle_count", "count")
    overruns = _first(obj, "overruns", "overruns_total", "overrun_count")
    lat = _lookup(obj, "latency", "max")
    if lat is None:
        lat = _lookup(obj, "wake_latency", "max")
    comp = _lookup(obj, "compute", "mean")
    parts = [
        f"cycles={_fmt_num(cycles)}",
        f"overruns={_fmt_num(overruns)}",
        f"lat_max={_fmt_duration(lat)}",
        f"compute_mean={_fmt_duration(comp)}",
    ]
    # Percentiles where the report has them (kilnd's since its loop statistics kept histograms).
    for group, name in (("latency", "lat"), ("busy", "busy")):
        p99 = _lookup(obj, group, "p99")
        if p99 is not None:
            parts.append(f"{name}_p99={_fmt_duration(p99)}")
    return " ".join(parts)


def _scalars(obj: dict[str, Any], skip: tuple[str, ...] = ()) -> str:
    return " ".join(
        f"{k}={_fmt_num(v)}"
        for k, v in obj.items()
        if k not in skip and (v is None or isinstance(v, (int, float, str)))
    )


class _View:
    """What one payload shows: value text, unit, quality, extras (``trail``: shown whole after
    the rate, as a profile's details are)."""

    __slots__ = ("value", "unit", "quality", "extra", "status", "trail")

    def __init__(
        self, value: str, unit: str = "", quality: str = "", extra: str = "", status: bool = False, trail: str = ""
    ) -> None:
        self.value, self.unit, self.quality, self.extra, self.status = value, unit, quality, extra, status
        self.trail = trail


def _profile_view(obj: dict[str, Any]) -> _View:
    from kilnd.tools.profile_view import summarise

    try:
        s = summarise(obj)
    except ValueError as exc:
        return _View(f"<malformed profile: {exc}>", status=True)
    return _View(s.value_text(), s.unit, s.quality, trail=s.details())


def _view(key: str, payload: bytes, deleted: bool) -> _View:
    if deleted:
        return _View("<deleted>")
    try:
        obj = decode(payload)
    except ValueError:
        text = payload[:40].decode("utf-8", "replace").replace("\n", " ")
        return _View(f"<non-JSON {len(payload)} B: {text!r}>")
    if _STATUS_LOOP.search(key):
        return _View(status_summary(obj), status=True)
    if is_profile(obj):
        return _profile_view(obj)
    if "value" not in obj:
        return _View(_scalars(obj), status=True)
    unit = obj.get("unit")
    quality = obj.get("quality")
    return _View(
        _fmt_num(obj.get("value")),
        unit if isinstance(unit, str) else "",
        quality if isinstance(quality, str) else "?",
        _scalars(obj, ("value", "unit", "quality", "ts")),
    )


def format_line(key: str, payload: bytes, deleted: bool = False) -> str:
    """One line of the non-TTY output: ``key value unit quality [name=value ...]``."""
    v = _view(key, payload, deleted)
    if v.status or not v.quality:
        return f"{key} {v.value}"
    line = f"{key} {v.value} {v.unit or '-'} {v.quality}"
    extra = " ".join(x for x in (v.extra, v.trail) if x)
    return f"{line} {extra}" if extra else line


def _rate(row: _Row) -> float | None:
    t = row.times
    if len(t) < 2 or t[-1] <= t[0]:
        return None
    return (len(t) - 1) / (t[-1] - t[0])


_COLORS = {"good": "32", "uncertain": "33", "bad": "31", "ALIVE": "32", "GONE": "31"}


def render_table(col: _Collector, keyexpr: str, now: float, ansi: bool, max_rows: int | None = None) -> list[str]:
    """The table as lines (caller holds no lock: it takes a snapshot)."""
    with col.cond:
        rows = [(r.key, r.payload, r.deleted, r.last, _rate(r)) for r in col.rows.values()]
        alive = dict(col.alive)
        total = col.total
    # (cells, is_status, is_stale, trail); a status summary and a trail are printed after the rate
    body: list[tuple[tuple[str, ...], bool, bool, str]] = []
    for key, payload, deleted, last, rate in sorted(rows):
        v = _view(key, payload, deleted)
        age = now - last
        value = v.value if not v.extra else f"{v.value}  ({v.extra})"
        cells = (key, value, v.unit, v.quality, f"{age:.1f}", "" if rate is None else f"{rate:.2f}")
        body.append((cells, v.status, rate is not None and age > max(3.0 / rate, 2.0), v.trail))
    for key, (is_alive, since) in sorted(alive.items()):
        body.append(((key, "", "", "ALIVE" if is_alive else "GONE", f"{now - since:.1f}", ""), False, False, ""))
    header = ("KEY", "VALUE", "UNIT", "QUALITY", "AGE s", "RATE Hz")
    widths = [
        max([len(header[i])] + [len(c[i]) for c, st, _, _ in body if not (st and 1 <= i <= 3)])
        for i in range(len(header))
    ]
    widths[1] = min(widths[1], 40)
    span = widths[1] + widths[2] + widths[3] + 4

    def fmt(r: tuple[str, ...], status: bool = False, dim: bool = False, trail: str = "") -> str:
        if status:  # age and rate stay aligned; the summary trails the row
            cells = [r[0].ljust(widths[0]), "".ljust(span - 4)]
        else:
            value = r[1][: widths[1]]
            numeric = value == "null" or value.lstrip("-")[:1].isdigit()
            cells = [
                r[0].ljust(widths[0]),
                value.rjust(widths[1]) if numeric else value.ljust(widths[1]),
                r[2].ljust(widths[2]),
                r[3].ljust(widths[3]),
            ]
            if ansi and r[3] in _COLORS:
                cells[3] = f"\x1b[{_COLORS[r[3]]}m{cells[3]}\x1b[0m"
        cells += [r[4].rjust(widths[4]), r[5].rjust(widths[5])]
        if status:
            cells.append(r[1])
        if trail:
            cells.append(trail)
        line = "  ".join(cells).rstrip()
        return f"\x1b[2m{line}\x1b[0m" if ansi and dim else line

    title = f"kilnd tail {keyexpr}   {len(rows)} keys, {total} samples"
    if ansi:
        title += "   (Ctrl-C to quit)"
    out = [title, fmt(header)]
    lines = [fmt(cells, status, stale, trail) for cells, status, stale, trail in body]
    if max_rows is not None and len(lines) > max_rows:
        hidden = len(lines) - max_rows + 1
        lines = lines[: max_rows - 1] + [f"... {hidden} more keys"]
    return out + lines


# --------------------------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------------------------
def build_parser(prog: str = "kilnd tail") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description="Watch kilnd signals on the Zenoh bus.")
    p.add_argument(
        "keyexpr",
        nargs="?",
        default=DEFAULT_KEYEXPR,
        metavar="KEYEXPR",
        help=f"key expression to subscribe to (default {DEFAULT_KEYEXPR})",
    )
    add_bus_options(p)
    p.add_argument(
        "--once", action="store_true", help="print one snapshot of the table after --duration (default 1 s) and exit"
    )
    p.add_argument("--count", "-n", type=positive_int, metavar="N", help="exit after N samples")
    p.add_argument("--duration", "-d", type=positive_float, metavar="S", help="exit after S seconds")
    p.add_argument("--raw", action="store_true", help="print 'key <JSON payload>' per sample")
    p.add_argument("--lines", action="store_true", help="one line per sample even on a terminal")
    p.add_argument(
        "--since",
        metavar="AGE|TIME",
        help="first the history since AGE ago (10m, 2h) or TIME (RFC 3339), from the historian; then live",
    )
    return p


class _Out:
    """stdout that turns a closed pipe (`kilnd tail | head`) into a clean stop."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self.broken = False

    def write(self, text: str, flush: bool = True) -> None:
        if self.broken:
            return
        try:
            self.stream.write(text)
            if flush:
                self.stream.flush()
        except BrokenPipeError:
            self.broken = True
            try:  # keep the interpreter's final flush from raising again
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, self.stream.fileno())
            except (OSError, ValueError, AttributeError):
                pass


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run("kilnd tail", lambda tool: _main(args, tool))


def _main(args: argparse.Namespace, tool: Tool) -> int:
    out = _Out(sys.stdout)
    import zenoh

    from kilnd.bus.session import open_session

    global _DELETE
    _DELETE = zenoh.SampleKind.DELETE
    check_keyexpr(args.keyexpr)
    settings = bus_settings(args)
    tty = out.stream.isatty() if hasattr(out.stream, "isatty") else False
    line_mode = (args.raw or args.lines or not tty) and not args.once
    ansi = tty and not args.once and not line_mode and not os.environ.get("NO_COLOR")
    duration = args.duration if args.duration is not None else (1.0 if args.once else None)
    since = _since(args.since) if args.since else None

    session = open_session(settings)

    col = _Collector(keep_lines=line_mode, wake_on_sample=args.count is not None)
    subs = []
    old_term = None
    printed = 0
    try:
        subs.append(session.declare_subscriber(args.keyexpr, col.on_sample))
        if not line_mode:
            subs.append(session.liveliness().declare_subscriber(args.keyexpr, col.on_alive, history=True))
        if since is not None:  # subscribed first: what arrives meanwhile waits in the collector
            printed = _history(session, args, since, col, out, tool, line_mode)
        if threading.current_thread() is threading.main_thread():

            def _term(signum: int, frame: Any) -> None:
                raise KeyboardInterrupt

            old_term = signal.signal(signal.SIGTERM, _term)
        if line_mode:
            _run_lines(col, out, args, duration, printed)
        else:
            _run_table(col, out, args, duration, ansi)
    except KeyboardInterrupt:
        pass
    finally:
        if ansi:
            out.write("\x1b[?25h")  # cursor back
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
        for s in subs:
            try:
                s.undeclare()
            except Exception:
                pass
        session.close()
    if col.dropped:
        tool.say(f"{col.dropped} samples dropped (output too slow)")
    return 0


def _run_lines(col: _Collector, out: _Out, args: argparse.Namespace, duration: float | None, printed: int = 0) -> None:
    assert col.lines is not None
    deadline = None if duration is None else time.monotonic() + duration
    while not out.broken:
        timeout = 0.5 if deadline is None else max(0.0, deadline - time.monotonic())
        with col.cond:
            if not col.lines:
                col.cond.wait(timeout)
            batch = list(col.lines)
            col.lines.clear()
        if args.count is not None and printed >= args.count:
            return
        if batch:
            if args.count is not None:
                batch = batch[: args.count - printed]
            if args.raw:
                text = "".join(f"{k} {p.decode('utf-8', 'replace')}\n" for k, p, _ in batch)
            else:
                text = "".join(format_line(k, p, d) + "\n" for k, p, d in batch)
            out.write(text)
            printed += len(batch)
            if args.count is not None and printed >= args.count:
                return
        if deadline is not None and time.monotonic() >= deadline:
            return


def _run_table(col: _Collector, out: _Out, args: argparse.Namespace, duration: float | None, ansi: bool) -> None:
    start = time.monotonic()
    deadline = None if duration is None else start + duration
    if ansi:
        out.write("\x1b[?25l\x1b[2J\x1b[H")  # hide cursor, clear, home
    next_draw = start
    while not out.broken:
        now = time.monotonic()
        done = (deadline is not None and now >= deadline) or (args.count is not None and col.total >= args.count)
        if ansi and (now >= next_draw or done):
            height = shutil.get_terminal_size((120, 40)).lines
            lines = render_table(col, args.keyexpr, now, ansi=True, max_rows=max(height - 3, 1))
            out.write("\x1b[H" + "".join(f"{ln}\x1b[K\n" for ln in lines) + "\x1b[J")
            next_draw = now + REFRESH_S
        if done:
            break
        wake = next_draw if ansi else now + REFRESH_S
        if deadline is not None:
            wake = min(wake, deadline)
        with col.cond:
            # wake early only to check --count; redraws stay on the ~4 Hz grid
            col.cond.wait(max(0.0, wake - time.monotonic()))
    if not ansi:
        out.write("".join(ln + "\n" for ln in render_table(col, args.keyexpr, time.monotonic(), ansi=False)))


# --------------------------------------------------------------------------------------------
# --since: the history first (the startup path of a tail that looks back)
# --------------------------------------------------------------------------------------------
HISTORY_TIMEOUT_S = 15.0


def _since(text: str) -> str:
    """The start of the ``_time`` range: ``now(-600s)`` for an age, the instant as given for a time."""
    from kilnd.bus.time_range import TimeRangeError, parse_duration, parse_instant

    try:
        age = parse_duration(text)
    except TimeRangeError:
        try:
            parse_instant(text, 0.0)
        except TimeRangeError:
            raise ToolError(
                f"--since {text!r}: give an age (10m, 2h, 90s) or an RFC 3339 time (2025-03-01T06:00:00Z)"
            ) from None
        return text
    if age <= 0:
        raise ToolError(f"--since {text!r}: give a positive age, e.g. 10m")
    return f"now(-{age!r}s)"


def _history(
    session: Any, args: argparse.Namespace, since: str, col: _Collector, out: _Out, tool: Tool, line_mode: bool
) -> int:
    """Show the history of ``args.keyexpr`` since ``since`` (lines printed, or rows of the table);
    then drop the live samples that arrived meanwhile and the history already holds. Returns the
    lines printed."""
    import zenoh

    from kilnd.bus.errors import zenoh_message

    selector = f"{args.keyexpr}?_time=[{since}..]"
    last_ts: dict[str, float] = {}
    latest: dict[str, bytes] = {}
    printed = 0
    errors: list[str] = []
    try:
        replies = session.get(selector, consolidation=zenoh.ConsolidationMode.NONE, timeout=HISTORY_TIMEOUT_S)
        for reply in replies:
            if reply.ok is None:
                errors.append(reply.err.payload.to_bytes().decode("utf-8", "replace"))
                continue
            key, payload = str(reply.ok.key_expr), reply.ok.payload.to_bytes()
            ts = _payload_ts(payload)
            if ts is not None:
                last_ts[key] = max(ts, last_ts.get(key, ts))
            latest[key] = payload
            if line_mode and (args.count is None or printed < args.count):
                out.write(
                    f"{key} {payload.decode('utf-8', 'replace')}\n" if args.raw else format_line(key, payload) + "\n"
                )
                printed += 1
    except zenoh.ZError as exc:
        errors.append(f"history query failed: {zenoh_message(exc)}")
    for e in errors:
        tool.note(e if e != "Timeout" else f"the history query timed out after {HISTORY_TIMEOUT_S:g} s")
    if not latest and not errors:
        tool.note(f"no history for {selector} (is a kilnd historian answering on {args.keyexpr}?)")
    now_wall, now_mono = time.time(), time.monotonic()
    with col.cond:
        if col.lines is not None:  # live samples the history already showed
            kept = [x for x in col.lines if not _already(x[0], x[1], last_ts)]
            col.lines.clear()
            col.lines.extend(kept)
        for key, payload in latest.items():  # the table: the newest of each key, aged by its ts
            if key in col.rows:
                continue
            row = col.rows[key] = _Row(key)
            row.payload = payload
            ts = last_ts.get(key)
            row.last = now_mono - (now_wall - ts if ts is not None else 0.0)
    return printed


def _payload_ts(payload: bytes) -> float | None:
    try:
        ts = decode(payload).get("ts")
    except ValueError:
        return None
    return float(ts) if _isnum(ts) else None


def _already(key: str, payload: bytes, last_ts: dict[str, float]) -> bool:
    last = last_ts.get(key)
    if last is None:
        return False
    ts = _payload_ts(payload)
    return ts is not None and ts <= last


if __name__ == "__main__":
    sys.exit(main())
