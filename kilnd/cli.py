"""The `kilnd` command: run, check-config, tail, sim-hardware, record, replay, estimate, plot,
dashboard, opcua.

A user's mistake (a bad config, a bus that cannot open) prints a clear message and exits 2;
only a bug shows a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import signal
import sys
import time

from kilnd.runtime.backends import BackendError
from kilnd.config import DEFAULT_CONFIG, load_or_report
from kilnd.config.checks import noise_gains
from kilnd.loop.logs import setup_logging

EXIT_USAGE = 2

log = logging.getLogger("kilnd")


def _check_config(args: argparse.Namespace) -> int:
    cfg = load_or_report(args.config)
    if cfg is None:
        return EXIT_USAGE
    rc = cfg.slice_rc()
    print(f"{args.config or DEFAULT_CONFIG}: ok — {rc.n} slices, backend '{cfg.backend.kind}', "
          f"drive {cfg.loop.drive.rate_hz:g} Hz, thermal {cfg.loop.thermal.rate_hz:g} Hz, "
          f"prefix '{cfg.zenoh.prefix}'")
    noise = noise_gains(cfg)
    for i in range(rc.n):
        print(f"  slice {i + 1}: R1={rc.r1[i]:.4g} R2={rc.r2[i]:.4g} R3={rc.r3[i]:.4g} K/W  "
              f"C1={rc.c1[i]:.4g} C2={rc.c2[i]:.4g} C3={rc.c3[i]:.4g} J/K  r_air={rc.r_air[i]:.4g} K/W  "
              f"R1*C2={rc.r1[i] * rc.c2[i]:.4g} s  noise gain T1 hat {noise['t1_hat'][i]:.3g} degC/degC, "
              f"q hat {noise['q_hat'][i]:.3g} W/degC")
    print(f"  drive: J_eq={cfg.drive.j_eq:.4g} kg m2, current limit {cfg.drive.current_limit_a:.3g} A, "
          f"noise gain torque hat {noise['torque_hat']:.3g} N m per rad/s")
    return 0


def _run(args: argparse.Namespace) -> int:
    cfg = load_or_report(args.config)
    if cfg is None:
        return EXIT_USAGE
    # Imported here so `kilnd check-config` and `kilnd tail` start without building a loop.
    from kilnd.bus.memory import MemoryPublisher
    from kilnd.bus.publisher import SignalPublisher
    from kilnd.bus.session import BusError, declare_alive, open_session
    from kilnd.runtime.daemon import Daemon, DaemonError
    from kilnd.loop.clock import VirtualClock

    if args.virtual and args.duration is None:
        print("kilnd run: --virtual needs --duration", file=sys.stderr)
        return EXIT_USAGE
    session = token = None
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
        return 1
    finally:
        # The tasks have written their safe outputs; leave the bus last so 'alive' goes away.
        daemon.close()
        if token is not None:
            token.undeclare()
        if session is not None:
            publisher.close()
            session.close()
    if args.no_bus:
        for key in sorted(publisher.latest):
            sample = publisher.latest[key]
            if "value" in sample and "quality" in sample:
                print(f"{key:40s} {sample['value']!s:>14} {sample['unit']:6s} {sample['quality']}")
    return 0


def _tail(argv: list[str]) -> int:
    from kilnd.tools.tail import main as tail_main

    return tail_main(argv)


def _sim_hardware(argv: list[str]) -> int:
    # Loaded by name: the core does not import the simulation (an import-linter contract).
    bench = importlib.import_module("sim_hardware.bench")
    setup_logging("INFO")
    return bench.main(argv)


_TOOLS = {"record": "kilnd.tools.record", "replay": "kilnd.tools.replay", "estimate": "kilnd.tools.estimate",
          "plot": "kilnd.tools.plot", "dashboard": "kilnd.apps.dashboard.server", "opcua": "kilnd.apps.opcua.gateway"}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="kilnd", description="Soft-PLC and virtual sensors for rotary kilns")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run the daemon (default config: the simulated lab kiln)")
    run.add_argument("config", nargs="?", default=None, help=f"TOML config (default {DEFAULT_CONFIG})")
    run.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    run.add_argument("--virtual", action="store_true",
                     help="run on virtual time, as fast as the CPU allows (needs --duration)")
    run.add_argument("--no-bus", action="store_true",
                     help="do not open Zenoh; print the last value of every signal at the end")
    run.set_defaults(func=_run)
    chk = sub.add_parser("check-config", help="validate a config file; print every error")
    chk.add_argument("config", nargs="?", default=None)
    chk.set_defaults(func=_check_config)
    sub.add_parser("tail", help="live table of signals on the bus (kilnd tail --help)", add_help=False)
    sub.add_parser("sim-hardware", add_help=False,
                   help="serve the simulated kiln over the real protocols (kilnd sim-hardware --help)")
    sub.add_parser("record", add_help=False, help="record bus signals to CSV (kilnd record --help)")
    sub.add_parser("replay", add_help=False,
                   help="run the configured observers on a recording (kilnd replay --help)")
    sub.add_parser("estimate", add_help=False,
                   help="identify slice R and C from a recording (kilnd estimate --help)")
    sub.add_parser("plot", add_help=False, help="PNG figures of a recording (kilnd plot --help)")
    sub.add_parser("dashboard", add_help=False,
                   help="live web dashboard of the bus (kilnd dashboard --help)")
    sub.add_parser("opcua", add_help=False,
                   help="OPC UA gateway of the bus for a DCS or historian (kilnd opcua --help)")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    # `tail` has its own parser; hand it the rest of the line untouched.
    if argv[:1] == ["tail"]:
        return _tail(argv[1:])
    if argv[:1] == ["sim-hardware"]:
        return _sim_hardware(argv[1:])
    if argv[:1] and argv[0] in _TOOLS:
        # Separate processes on the bus or on files; each has its own parser.
        setup_logging("INFO")
        return importlib.import_module(_TOOLS[argv[0]]).main(argv[1:])
    args = build_parser().parse_args(argv)
    setup_logging(args.log_level)
    try:
        return args.func(args)
    except BrokenPipeError:  # `kilnd check-config | head`: the reader left, nothing is wrong
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
