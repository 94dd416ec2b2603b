"""The ``kilnd`` command: one entry point for the daemon and every tool.

``kilnd run`` is the daemon (:mod:`kilnd.runtime.run`); every other subcommand is a module with
its own ``main(argv)`` and parser, loaded only when called so that a quick command starts fast.
A user's mistake (a bad config, a bus that cannot open) prints a clear message and exits 2;
only a bug shows a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# name -> (module with main(argv), one line of help)
COMMANDS: dict[str, tuple[str, str]] = {
    "check-config": ("kilnd.tools.check_config", "validate a config file; print every error"),
    "init": ("kilnd.tools.init", "write an editable copy of a shipped config for a site"),
    "tail": ("kilnd.tools.tail", "live table of the signals on the bus"),
    "record": ("kilnd.tools.record", "record bus signals to a CSV file"),
    "replay": ("kilnd.tools.replay", "run the configured observers on a recording"),
    "simulate": ("kilnd.tools.simulate", "run the simulated kiln on virtual time and record every signal"),
    "estimate": ("kilnd.tools.estimate", "identify slice R and C from a recording"),
    "tune": ("kilnd.tools.tune", "choose the observers' gains from a recording"),
    "plot": ("kilnd.tools.plot", "PNG figures of a recording"),
    "dashboard": ("kilnd.apps.dashboard.server", "live web dashboard of the bus"),
    "opcua": ("kilnd.apps.opcua.gateway", "OPC UA gateway of the bus for a DCS or historian"),
    "router": ("kilnd.apps.router.main", "Zenoh router for a plant: kiln PCs, historian and dashboards connect to it"),
    "historian": ("kilnd.apps.historian.main", "store every sample in PostgreSQL and answer history queries"),
    "sim-hardware": ("sim_hardware.bench", "serve the simulated kiln over the real wire protocols"),
}


def build_parser() -> argparse.ArgumentParser:
    from kilnd.runtime.run import add_run_arguments, run_daemon

    p = argparse.ArgumentParser(prog="kilnd", description="Soft-PLC and virtual sensors for rotary kilns")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    run = sub.add_parser("run", help="run the daemon (default config: the simulated lab kiln)")
    add_run_arguments(run)
    run.set_defaults(func=run_daemon)
    for name, (_, help_) in COMMANDS.items():
        sub.add_parser(name, add_help=False, help=f"{help_} (kilnd {name} --help)")
    return p


def main(argv: list[str] | None = None) -> int:
    from kilnd.loop.logs import setup_logging

    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] and argv[0] in COMMANDS:
        # Each has its own parser: hand it the rest of the line untouched. The simulation is
        # loaded by name (the core does not import it: an import-linter contract).
        setup_logging("INFO")
        return importlib.import_module(COMMANDS[argv[0]][0]).main(argv[1:])
    args = build_parser().parse_args(argv)
    setup_logging(args.log_level)
    try:
        return args.func(args)
    except BrokenPipeError:  # `kilnd run --no-bus | head`: the reader left, nothing is wrong
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
