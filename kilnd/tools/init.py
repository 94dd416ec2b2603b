"""``kilnd init [--example NAME] DIR``: write an editable copy of a shipped config for a site,
with the files it needs beside it (the config it extends, its zenoh config files)."""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from kilnd.config.examples import DEFAULT_EXAMPLE, example_names, example_path, referenced_files
from kilnd.tools.common import Tool, ToolError, run

__all__ = ["build_parser", "main"]


def build_parser(prog: str = "kilnd init") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Write an editable copy of a shipped config (and the "
        "files it refers to) into DIR, to adapt for a site.",
    )
    p.add_argument("dir", metavar="DIR", help="where to write (created if missing)")
    p.add_argument(
        "--example",
        default=DEFAULT_EXAMPLE,
        metavar="NAME",
        help=f"which shipped config: {', '.join(example_names())} (default {DEFAULT_EXAMPLE})",
    )
    p.add_argument("--force", "-f", action="store_true", help="overwrite files that exist")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run("kilnd init", lambda tool: _main(args, tool))


def _main(args: argparse.Namespace, tool: Tool) -> int:
    try:
        src = example_path(args.example)
    except FileNotFoundError as exc:
        raise ToolError(str(exc)) from None
    root = src.parent
    files = [src] + referenced_files(src)
    dest = Path(args.dir)
    targets = [(f, dest / f.relative_to(root)) for f in files]
    existing = [str(t) for _, t in targets if t.exists()]
    if existing and not args.force:
        raise ToolError(f"{', '.join(existing)} exist(s) already (--force overwrites)")
    for f, t in targets:
        t.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(f, t)
    main_file = targets[0][1]
    others = ", ".join(str(t) for _, t in targets[1:])
    tool.say(f"wrote {main_file}" + (f" (with {others})" if others else ""))
    tool.say(f"edit it, then check it with: kilnd check-config {main_file}")
    return 0
