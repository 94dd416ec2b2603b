"""The configs kilnd ships (package data ``kilnd.configs``): found by name from any directory,
installed from a wheel or run from a checkout."""

from __future__ import annotations

import importlib.resources
import tomllib
from pathlib import Path

__all__ = ["DEFAULT_EXAMPLE", "example_names", "example_path", "referenced_files"]

DEFAULT_EXAMPLE = "lab-kiln"


def _root() -> Path:
    # Installed unzipped (a wheel, or an editable checkout): a real directory.
    return Path(str(importlib.resources.files("kilnd.configs")))


def example_names() -> list[str]:
    """The shipped configs by name (the file name without .toml), sorted."""
    return sorted(p.stem for p in _root().glob("*.toml"))


def example_path(name: str = DEFAULT_EXAMPLE) -> Path:
    """The path of a shipped config, by name (``lab-kiln``) or file name (``lab-kiln.toml``)."""
    p = _root() / (name if name.endswith(".toml") else name + ".toml")
    if not p.is_file():
        raise FileNotFoundError(f"no shipped config named {name!r} (shipped: {', '.join(example_names())})")
    return p


def referenced_files(path: Path) -> list[Path]:
    """The files a config needs beside itself: the ``extends`` chain and the zenoh
    ``config_file``s, relative to the file that names them (in order, no repeats)."""
    out: list[Path] = []
    todo = [path]
    while todo:
        p = todo.pop(0)
        data = tomllib.loads(p.read_text(encoding="utf-8"))
        names = []
        if isinstance(data.get("extends"), str):
            names.append(data["extends"])
        zenoh = data.get("zenoh")
        if isinstance(zenoh, dict) and isinstance(zenoh.get("config_file"), str):
            names.append(zenoh["config_file"])
        for name in names:
            ref = (p.parent / name).resolve()
            if ref not in out and not Path(name).is_absolute():
                out.append(ref)
                if ref.suffix == ".toml":
                    todo.append(ref)
    return out
