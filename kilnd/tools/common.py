"""What every command-line tool shares: exit codes, messages, argument types, the bus options,
loading a config and a recording, and turning a user's mistake into a clear message and exit 2.

A tool's ``main(argv)`` parses its arguments and hands its body to :func:`run`::

    def main(argv=None) -> int:
        args = build_parser().parse_args(argv)
        return run("kilnd plot", lambda tool: _plot(args, tool))

Inside the body a user's mistake is raised (a :class:`ToolError`, a ``ConfigError``, a
``RecordingError``, a bus error, an ``OSError`` on a file) and :func:`run` prints it as
``kilnd plot: error: ...`` and returns :data:`EXIT_USAGE`; only a bug shows a traceback.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from kilnd.bus.errors import BusError, zenoh_message
from kilnd.bus.settings import DEFAULT_CONNECT, ClientSettingsError, client_settings
from kilnd.config.load import ConfigError, load_config
from kilnd.tools.csv_format import Recording, RecordingError, load_column_map, read_recording

if TYPE_CHECKING:
    from kilnd.config.root import KilndConfig
    from kilnd.config.zenoh import ZenohSettings

__all__ = [
    "DEFAULT_KEYEXPR",
    "EXIT_FAILED",
    "EXIT_USAGE",
    "Tool",
    "ToolError",
    "add_bus_options",
    "bus_settings",
    "check_keyexpr",
    "column_map",
    "fraction",
    "load_recording",
    "non_negative_float",
    "positive_float",
    "positive_int",
    "run",
]

EXIT_FAILED = 1  # a task that could not start or died (its log says why)
EXIT_USAGE = 2  # a user's mistake: a config, a file, a bus setting, an argument
DEFAULT_KEYEXPR = "kiln/**"


class ToolError(Exception):
    """A user's mistake that a tool reports in one line and exits 2 for."""


class Tool:
    """A tool's voice on stderr: ``kilnd plot: notice: ...``."""

    def __init__(self, prog: str, err: TextIO | None = None) -> None:
        self.prog = prog
        self.err = err or sys.stderr

    def say(self, msg: str) -> None:
        self.err.write(f"{self.prog}: {msg}\n")
        self.err.flush()

    def note(self, msg: str) -> None:
        self.say(f"notice: {msg}")

    def config(self, path: str | Path | None) -> KilndConfig:
        """The validated config (default: the shipped lab kiln); ConfigError on a mistake."""
        return load_config(path)

    def recording(
        self,
        path: str,
        cfg: KilndConfig | None,
        column_map_file: str | None = None,
        columns: Iterable[str] | Callable[[str], bool] | None = None,
    ) -> Recording:
        """The recording of a CSV file or a ``postgresql://`` source (:func:`load_recording`)."""
        return load_recording(path, cfg, column_map_file, columns, self.note)


def run(prog: str, body: Callable[[Tool], int | None], err: TextIO | None = None) -> int:
    """Run a tool's body; a user's mistake becomes one message and :data:`EXIT_USAGE`."""
    tool = Tool(prog, err)
    try:
        return body(tool) or 0
    except ConfigError as exc:
        tool.err.write(exc.report() + "\n")
    except (ToolError, RecordingError, ClientSettingsError, BusError) as exc:
        tool.say(f"error: {exc}")
    except BrokenPipeError:  # `kilnd ... | head`: the reader left, nothing is wrong
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:
        where = exc.filename if exc.filename is not None else ""
        tool.say(f"error: {where}{': ' if where else ''}{exc.strerror or exc}")
    return EXIT_USAGE


def column_map(cfg: KilndConfig | None, column_map_file: str | None) -> dict[str, str] | None:
    """The column map of a ``--column-map FILE``, else the config's ``[recording] columns``."""
    if column_map_file:
        return load_column_map(column_map_file)
    return (cfg.recording.columns or None) if cfg is not None else None


def load_recording(
    path: str,
    cfg: KilndConfig | None,
    column_map_file: str | None = None,
    columns: Iterable[str] | Callable[[str], bool] | None = None,
    note: Callable[[str], None] = lambda msg: None,
) -> Recording:
    """A recording from ``path``: a CSV file, read through ``column_map_file`` (else the config's
    ``[recording] columns``), or the historian's database for a ``postgresql://...?prefix=P&from=T0``
    URL (:mod:`kilnd.tools.pg_source`; its keys are kilnd's names, so no column map). ``columns``
    (kilnd names, or a predicate on them) reads only those signals; each notice of the reader
    goes to ``note``."""
    from kilnd.tools.pg_source import is_pg_source

    if is_pg_source(path):
        from kilnd.tools.pg_source import read_pg_recording

        if column_map_file:
            note(f"--column-map {column_map_file} ignored: a database source has kilnd's own signal names")
        rec = read_pg_recording(path, columns)
    else:
        cmap = column_map(cfg, column_map_file)
        wanted = _header_columns(path, cmap, columns) if callable(columns) else columns
        rec = read_recording(path, cmap, columns=None if wanted is None else set(wanted))
    for msg in rec.notices:
        note(msg)
    return rec


def _header_columns(path: str, cmap: dict[str, str] | None, keep: Callable[[str], bool]) -> set[str] | None:
    """The header's columns (after the map) that ``keep`` keeps; None when the header cannot be
    read here (read_recording then says why, naming the line)."""
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            header = next(csv.reader(f))
    except (OSError, UnicodeDecodeError, csv.Error, StopIteration):
        return None
    names = ((cmap or {}).get(h.strip(), h.strip()) for h in header)
    return {n for n in names if keep(n)}


# ---------------------------------------------------------------------------------------------
# argument types
# ---------------------------------------------------------------------------------------------
def _number(convert: Callable[[str], float], ok: Callable[[float], bool], what: str) -> Callable[[str], float]:
    """An argparse type: ``convert`` the text, then refuse it unless ``ok`` (message: ``what``)."""

    def parse(s: str) -> float:
        try:
            x = convert(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what}, got {s}") from None
        if not ok(x):
            raise argparse.ArgumentTypeError(f"must be {what}, got {s}")
        return x

    return parse


positive_int = _number(int, lambda n: n > 0, "a positive integer")
positive_float = _number(float, lambda x: x > 0 and math.isfinite(x), "a positive number")
non_negative_float = _number(float, lambda x: x >= 0 and math.isfinite(x), "a number >= 0")
fraction = _number(float, lambda x: 0 < x < 1, "between 0 and 1 (e.g. 0.05 for 5 %)")


# ---------------------------------------------------------------------------------------------
# the bus
# ---------------------------------------------------------------------------------------------
def add_bus_options(
    p: argparse.ArgumentParser,
    *,
    listen: bool = False,
    prefix: str | None = None,
    modes: tuple[str, ...] = ("peer", "client"),
) -> None:
    """The bus options of a client tool: --connect, --mode, --scout, --zenoh-config, and
    --listen and --prefix where the tool takes them (``prefix`` is the help text)."""
    p.add_argument(
        "--connect",
        "-e",
        action="append",
        default=[],
        metavar="EP",
        help="zenoh endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable; default "
        f"{DEFAULT_CONNECT}, where a local kilnd listens{', unless --listen is given' if listen else ''})",
    )
    if listen:
        p.add_argument(
            "--listen",
            "-l",
            action="append",
            default=[],
            metavar="EP",
            dest="zenoh_listen",
            help="zenoh endpoint to listen on, for a daemon configured to connect to it (repeatable)",
        )
    p.add_argument("--mode", choices=modes, default=None, help="zenoh mode (default peer)")
    p.add_argument(
        "--scout",
        action="store_true",
        help="also find peers by multicast scouting (off by default: it sends UDP multicast on every interface)",
    )
    p.add_argument(
        "--zenoh-config",
        "-c",
        metavar="FILE",
        help="zenoh JSON5 config file (TLS, access control); the options above override it",
    )
    if prefix is not None:
        p.add_argument("--prefix", metavar="P", help=prefix)


def bus_settings(args: argparse.Namespace) -> ZenohSettings:
    """The ZenohSettings of the options :func:`add_bus_options` added (ClientSettingsError)."""
    return client_settings(
        mode=args.mode,
        connect=args.connect,
        listen=getattr(args, "zenoh_listen", None),
        scout=args.scout,
        config_file=args.zenoh_config,
        prefix=getattr(args, "prefix", None),
    )


def check_keyexpr(keyexpr: str) -> str:
    """``keyexpr`` if zenoh accepts it as a key expression, else ToolError."""
    import zenoh

    try:
        zenoh.KeyExpr(keyexpr)
    except zenoh.ZError as exc:
        raise ToolError(f"bad key expression {keyexpr!r}: {zenoh_message(exc)}") from None
    return keyexpr
