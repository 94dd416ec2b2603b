"""``kilnd record``: subscribe on the bus and write the signals to a recording file.

    kilnd record OUT.csv [KEYEXPR] [--connect EP ...] [--listen EP ...] [--mode peer|client]
                 [--scout] [--zenoh-config FILE] [--prefix P] [--duration S] [--warmup S] [--force]

A separate process from the daemon, so the loop never touches the disk. It subscribes to KEYEXPR
(default ``kiln/**``), strips the daemon's prefix from each key (given with ``--prefix``, or
inferred from the first signal as the part before the first known signal root: ``thermal/``,
``drive/``, ``burner/``, ``pyrometer/``, ``status/``, or ``sim/`` followed by one of those), and
writes the samples with :class:`kilnd.tools.csv_format.RecordingWriter`: one row per ``ts`` (a cycle),
the columns learnt during a warm-up of ``--warmup`` seconds (2.5; a signal first seen later is
skipped with a notice), flushed at least every 0.5 s, so that a recorder killed even with
SIGKILL loses at most about the last second. SIGINT and SIGTERM stop it cleanly: the rows still
open are written, the file is flushed and fsynced.

Axial profiles (``shell/profile``, ``thermal/profile/ti_hat``) go to ``OUT.profiles.csv`` beside
the recording, in long format, one row per point and revolution (:mod:`kilnd.tools.profile_csv`);
they need no warm-up: a profile arriving every 30 s is recorded whenever it first comes.

Skipped: ``status/**`` objects (loop statistics, device health: not signals), payloads that are
not kilnd signals (no ``value`` or ``ts``), and keys under another prefix than the first one
seen (one daemon per file; each is named once on stderr). The ``std`` a Kalman filter publishes
with a value is recorded as ``<signal>#std``.

Connection options are those of ``kilnd tail``: by default the recorder connects to
``tcp/127.0.0.1:7447``, where the lab config's daemon listens. ``--listen EP`` makes it listen
instead (and connect only where told): a daemon whose ``zenoh.connect`` names that endpoint then
finds the recorder already subscribed when it starts, so the recording holds the daemon's very
first cycle, which a replay that is to reproduce the live run needs.
"""

from __future__ import annotations

import argparse
import collections
import math
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from kilnd.bus.encoding import QUALITIES, decode
from kilnd.signals.profiles import is_profile, parse_profile
from kilnd.tools.common import (
    DEFAULT_KEYEXPR,
    Tool,
    ToolError,
    add_bus_options,
    bus_settings,
    check_keyexpr,
    non_negative_float,
    positive_float,
    run,
)
from kilnd.tools.csv_format import STD_SUFFIX, RecordingWriter
from kilnd.tools.profile_csv import ProfileWriter, profiles_path

__all__ = ["ROOTS", "SampleSink", "build_parser", "main", "split_key"]

ROOTS = ("thermal", "drive", "burner", "pyrometer", "shell", "status")  # signal roots after the prefix
SIM_ROOT = "sim"  # ground truth: sim/<one of ROOTS but status>/...
_POLL_S = 0.05  # the main loop's period: decode, write due rows, flush when due
_QUIET_WARN_S = 5.0  # say so once if nothing has arrived after this long


def split_key(key: str) -> tuple[str, str] | None:
    """(prefix, signal) of a kilnd key: the signal begins at the first known root; ``sim/``
    counts only when followed by a root (so ``plant/sim/kiln1/thermal/...`` has the prefix
    ``plant/sim/kiln1``). None if the key has no known root."""
    chunks = key.split("/")
    for i, c in enumerate(chunks[:-1]):
        if c in ROOTS or (
            c == SIM_ROOT and chunks[i + 1] in ROOTS and chunks[i + 1] != "status" and i + 2 < len(chunks)
        ):
            return "/".join(chunks[:i]), "/".join(chunks[i:])
    return None


class SampleSink:
    """Turns bus samples (key, payload bytes) into writer samples; not thread-safe (the main
    thread alone calls it). Every kind of thing it skips is said once through ``note``."""

    def __init__(
        self,
        writer: RecordingWriter,
        prefix: str | None = None,
        note: Callable[[str], None] = lambda msg: None,
        profiles: ProfileWriter | None = None,
    ) -> None:
        self.writer = writer
        self.profiles = profiles
        self.prefix = None if prefix is None else prefix.strip("/")
        self.note = note
        self.samples = 0
        self.revolutions = 0
        self.status = 0
        self.skipped = 0
        self._said: set[str] = set()

    def _once(self, what: str, msg: str) -> None:
        self.skipped += 1
        if what not in self._said:
            self._said.add(what)
            self.note(msg)

    def _signal_of(self, key: str) -> str | None:
        if self.prefix is not None:
            if self.prefix == "":
                signal_ = key
            elif key.startswith(self.prefix + "/"):
                signal_ = key[len(self.prefix) + 1 :]
            else:
                split = split_key(key)
                other = split[0] if split else key
                self._once(
                    f"prefix:{other}",
                    f"{key}: not under the prefix {self.prefix!r}; skipped (one "
                    f"daemon per file: record {other}/** separately)",
                )
                return None
            return signal_
        split = split_key(key)
        if split is None:
            self._once(f"key:{key}", f"{key}: not a kilnd signal (no known root such as thermal/ or drive/); skipped")
            return None
        self.prefix = split[0]
        self.note(f"prefix {self.prefix!r} (inferred from {key})")
        return split[1]

    def handle(self, key: str, payload: bytes) -> bool:
        """Record one sample; False if it was skipped."""
        signal_ = self._signal_of(key)
        if signal_ is None:
            return False
        if signal_.startswith("status/") or signal_ == "status":
            self.status += 1
            return False
        try:
            obj = decode(payload)
        except ValueError as exc:
            self._once(f"payload:{signal_}", f"{signal_}: {exc}; skipped")
            return False
        if is_profile(obj):
            return self._profile(signal_, obj)
        if "value" not in obj:
            self._once(f"payload:{signal_}", f"{signal_}: not a signal sample (no 'value'); skipped")
            return False
        ts = obj.get("ts")
        if isinstance(ts, bool) or not isinstance(ts, (int, float)) or not math.isfinite(ts):
            self._once(f"ts:{signal_}", f"{signal_}: sample without a valid 'ts' ({ts!r}); skipped")
            return False
        value = obj["value"]
        if value is not None and (isinstance(value, str) or not isinstance(value, (int, float))):
            self._once(f"value:{signal_}", f"{signal_}: value {value!r} is not a number; skipped")
            return False
        quality = obj.get("quality", "good")
        if quality not in QUALITIES:
            self._once(
                f"quality:{signal_}", f"{signal_}: quality {quality!r} is not good/uncertain/bad; recorded as bad"
            )
            quality = "bad"
        if not self.writer.add(signal_, ts, value, quality):
            return False
        std = obj.get("std")
        if isinstance(std, (int, float)) and not isinstance(std, bool):
            self.writer.add(signal_ + STD_SUFFIX, ts, std, quality)
        self.samples += 1
        return True

    def _profile(self, signal_: str, obj: dict) -> bool:
        if self.profiles is None:
            self._once(f"profile:{signal_}", f"{signal_}: an axial profile, and no profiles file; skipped")
            return False
        try:
            pos, vals, codes, _unit, ts, rev = parse_profile(obj)
        except ValueError as exc:
            self._once(f"profile:{signal_}", f"{signal_}: {exc}; skipped")
            return False
        if not self.profiles.add(signal_, ts, rev, pos, vals, codes):
            return False
        self.revolutions += 1
        return True


def build_parser(prog: str = "kilnd record") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Record kilnd signals from the Zenoh bus to a CSV "
        "file (the format kilnd replay and kilnd estimate read).",
    )
    p.add_argument("out", metavar="OUT.csv", help="the recording to write")
    p.add_argument(
        "keyexpr",
        nargs="?",
        default=DEFAULT_KEYEXPR,
        metavar="KEYEXPR",
        help=f"key expression to subscribe to (default {DEFAULT_KEYEXPR})",
    )
    add_bus_options(
        p, listen=True, prefix="the daemon's key prefix, stripped from the column names (default: inferred)"
    )
    p.add_argument("--duration", "-d", type=positive_float, metavar="S", help="stop after S seconds")
    p.add_argument(
        "--warmup",
        type=non_negative_float,
        default=2.5,
        metavar="S",
        help="seconds of arrivals that decide the columns (default 2.5)",
    )
    p.add_argument("--force", "-f", action="store_true", help="overwrite OUT.csv if it exists")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run("kilnd record", lambda tool: _main(args, tool))


def _main(args: argparse.Namespace, tool: Tool) -> int:
    import zenoh

    from kilnd.bus.session import open_session

    def note(msg: str) -> None:
        tool.say(msg)

    check_keyexpr(args.keyexpr)
    settings = bus_settings(args)
    try:  # first: it only checks (or, with --force, removes a stale one); made at the first profile
        profiles = ProfileWriter(profiles_path(args.out), overwrite=args.force)
    except FileExistsError:
        raise ToolError(f"{profiles_path(args.out)} exists (--force overwrites it)") from None
    except OSError as exc:
        raise ToolError(f"{profiles_path(args.out)}: {exc.strerror}") from None
    try:
        writer = RecordingWriter(
            args.out, None, warmup_s=args.warmup, fsync_interval_s=10.0, overwrite=args.force, on_notice=tool.note
        )
    except FileExistsError:
        raise ToolError(f"{args.out} exists (--force overwrites it)") from None
    except OSError as exc:
        raise ToolError(f"{args.out}: {exc.strerror}") from None
    sink = SampleSink(writer, args.prefix, note=tool.note, profiles=profiles)
    try:
        session = open_session(settings)
    except BaseException:
        writer.close()
        profiles.close()
        raise

    # Zenoh's thread only appends (deque.append is atomic); decoding and writing are this thread's.
    inbox: collections.deque[tuple[str, bytes]] = collections.deque()
    delete = zenoh.SampleKind.DELETE

    def on_sample(sample: Any) -> None:
        if sample.kind != delete:
            inbox.append((str(sample.key_expr), sample.payload.to_bytes()))

    stop = threading.Event()
    old = {}
    if threading.current_thread() is threading.main_thread():

        def _stop(signum: int, frame: Any) -> None:
            stop.set()

        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, _stop)
    sub = None
    start = time.monotonic()
    deadline = None if args.duration is None else start + args.duration
    warned_quiet = False
    try:
        sub = session.declare_subscriber(args.keyexpr, on_sample)
        parts = [f"listening on {e}" for e in settings.listen] + [f"connecting to {e}" for e in settings.connect]
        where = ", ".join(parts) or "endpoints from the zenoh config"
        note(f"recording {args.keyexpr} to {args.out} ({where}); Ctrl-C stops")
        while not stop.is_set():
            while inbox:
                key, payload = inbox.popleft()
                sink.handle(key, payload)
            writer.tick()
            profiles.tick()
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                break
            if not warned_quiet and sink.samples + sink.revolutions == 0 and now - start > _QUIET_WARN_S:
                warned_quiet = True
                note(
                    f"notice: nothing received in {_QUIET_WARN_S:g} s (is the daemon running and "
                    "reachable? see --connect / --listen)"
                )
            stop.wait(_POLL_S if deadline is None else max(0.0, min(_POLL_S, deadline - now)))
    finally:
        if sub is not None:
            try:
                sub.undeclare()
            except Exception:
                pass
        session.close()
        while inbox:
            key, payload = inbox.popleft()
            sink.handle(key, payload)
        if sink.revolutions and writer.columns is None and not writer.rows:
            writer.emit()  # profiles alone: a header-only recording beside its profiles file
        writer.close()
        profiles.close()
        for sig, handler in old.items():
            signal.signal(sig, handler)
    cols = len(writer.columns or [])
    extra = []
    if writer.skipped:
        extra.append(
            f"{sum(writer.skipped.values())} samples of {len(writer.skipped)} late-appearing signal(s) skipped"
        )
    if writer.late:
        extra.append(f"{writer.late} late samples dropped")
    if profiles.late:
        extra.append(f"{profiles.late} late revolutions dropped")
    if sink.revolutions:
        extra.append(f"{profiles.revolutions} revolutions ({profiles.points} points) to {profiles.path}")
    note(
        f"wrote {writer.rows} rows of {cols} signals ({sink.samples} samples) to {args.out}"
        + (f"; {'; '.join(extra)}" if extra else "")
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
