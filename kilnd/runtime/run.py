"""``kilnd run``: build the daemon from a config and run it until the duration or a signal."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import time

from kilnd.bus.errors import BusError
from kilnd.config import DEFAULT_CONFIG, ConfigError, load_config
from kilnd.runtime.backends import BackendError

__all__ = ["add_run_arguments", "run_daemon"]

EXIT_FAILED, EXIT_USAGE = 1, 2
log = logging.getLogger("kilnd")


def add_run_arguments(run: argparse.ArgumentParser) -> None:
    run.add_argument(
        "config",
        nargs="?",
        default=None,
        help=f"TOML config (default: the shipped simulated lab kiln, {DEFAULT_CONFIG.name})",
    )
    run.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    run.add_argument(
        "--virtual", action="store_true", help="run on virtual time, as fast as the CPU allows (needs --duration)"
    )
    run.add_argument(
        "--no-bus", action="store_true", help="do not open Zenoh; print the last value of every signal at the end"
    )


def run_daemon(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        print(exc.report(), file=sys.stderr)
        return EXIT_USAGE
    # Imported here so `kilnd check-config` and `kilnd tail` start without building a loop.
    from kilnd.bus.memory import MemoryPublisher
    from kilnd.bus.publisher import SignalPublisher
    from kilnd.bus.session import declare_alive, open_session
    from kilnd.loop.clock import VirtualClock
    from kilnd.runtime.daemon import Daemon, DaemonError

    if args.virtual and args.duration is None:
        print("kilnd run: --virtual needs --duration", file=sys.stderr)
        return EXIT_USAGE
    session = token = None
    publisher: MemoryPublisher | SignalPublisher
    try:
        if args.no_bus:
            publisher = MemoryPublisher()
        else:
            session = open_session(cfg.zenoh)
            publisher = SignalPublisher(session, cfg.zenoh.prefix)
            token = declare_alive(session, cfg.zenoh.prefix)
        # On virtual time the published timestamps still start from now.
        clock = VirtualClock(wall_offset=time.time()) if args.virtual else None
        daemon = Daemon(cfg, publisher, clock=clock, session=session)
    except (BusError, BackendError) as exc:
        print(f"kilnd run: {exc}", file=sys.stderr)
        if session is not None:
            session.close()
        return EXIT_USAGE

    def _on_signal(signum, frame):
        log.info("%s: stopping", signal.Signals(signum).name)
        daemon.stop()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    try:
        daemon.run(args.duration)
    except DaemonError as exc:
        print(f"kilnd run: {exc}", file=sys.stderr)
        return EXIT_FAILED
    finally:
        # The tasks have written their safe outputs; leave the bus last so 'alive' goes away.
        daemon.close()
        if token is not None:
            token.undeclare()
        if isinstance(publisher, SignalPublisher):
            publisher.close()
        if session is not None:
            session.close()
    if isinstance(publisher, MemoryPublisher):
        latest = publisher.latest
        for key in sorted(latest):
            sample = latest[key]
            if "value" in sample and "quality" in sample:
                print(f"{key:40s} {sample['value']!s:>14} {sample['unit']:6s} {sample['quality']}")
    return 0
