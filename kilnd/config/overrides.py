"""Config values from the command line: ``--set TABLE.KEY=VALUE``, applied to the file's data
before it is validated, so an override is checked exactly like the line it stands for.

    drive.speed_ramp_rpm_per_s=1000         a number
    thermal.method=kalman                   a bare word is a string
    sim.fuel_profile=[[0, 18], [3600, 25]]  any TOML value (arrays, inline tables, "strings")
    thermal.slices[2].heat_share=0.2        an entry of an array of tables (0-based, as in the
                                            config's error messages)

The value is a TOML literal; a bare word that is no TOML value (``kalman``, ``ambient``) is taken
as a string. A key the file does not have is added (a table is made for it on the way), and a
misspelt one is then refused by validation like a misspelt key in the file: ``thermal.methd:
unknown key``. The file is validated first, without the overrides: its own problems keep the
config's report. A problem the overrides then cause is reported in one line that names the
override (:class:`OverrideError`, a ConfigError).
"""

from __future__ import annotations

import copy
import re
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from kilnd.config.load import ConfigError, parse_config, read_config_data
from kilnd.config.root import KilndConfig

__all__ = ["Override", "OverrideError", "apply_overrides", "attribute", "load_config_with", "parse_override"]

_KEY = r"[A-Za-z0-9_-]+"
_PART = re.compile(rf"(?:^|\.)({_KEY})|\[(\d+)\]")
_PATH = re.compile(rf"^{_KEY}(?:\.{_KEY}|\[\d+\])*$")
_BARE_WORD = re.compile(r"^[A-Za-z_][A-Za-z0-9_.:/+-]*$")


class OverrideError(ConfigError):
    """A mistake in one or more ``--set`` values, reported in one line: ``--set KEY=VALUE:
    field.path: message`` for each (``errors`` holds them without the ``--set``)."""

    def __init__(self, errors: list[str]) -> None:
        super().__init__("--set", errors)

    def report(self) -> str:
        return "; ".join(f"--set {e}" for e in self.errors)


@dataclass(frozen=True)
class Override:
    text: str  # as given: "thermal.slices[2].heat_share=0.2"
    where: str  # the field path as the config's messages write it: "thermal.slices[2].heat_share"
    path: tuple[str | int, ...]
    value: object


def _value(text: str) -> object:
    try:
        doc = tomllib.loads(f"v = {text}")
        if len(doc) == 1:  # "1\nx = 2" is more than one value
            return doc["v"]
    except tomllib.TOMLDecodeError:
        pass
    if _BARE_WORD.match(text):
        return text
    raise ValueError(f"{text!r} is not a TOML value (a string with spaces or other signs needs quotes: 'key=\"a b\"')")


def parse_override(text: str) -> Override:
    """``KEY=VALUE`` into an :class:`Override`; ValueError with the reason if it is not one."""
    key, eq, raw = text.partition("=")
    key, raw = key.strip(), raw.strip()
    if not eq or not key:
        raise ValueError("expected TABLE.KEY=VALUE, e.g. drive.speed_ramp_rpm_per_s=1000")
    if not _PATH.match(key):
        raise ValueError(f"{key!r} is not a key path like thermal.method or thermal.slices[2].heat_share")
    if not raw:
        raise ValueError(f"{key}: no value after '='")
    path = tuple(name if name else int(index) for name, index in _PART.findall(key))
    return Override(text, key, path, _value(raw))


def _set(data: dict, ov: Override) -> None:
    node: object = data
    done = ""
    for k, part in enumerate(ov.path):
        last = k == len(ov.path) - 1
        if isinstance(part, int):
            if not isinstance(node, list):
                raise ValueError(f"{done} is not an array, so [{part}] names nothing")
            if part >= len(node):
                raise ValueError(f"{done}[{part}]: no such entry (the config has {len(node)}, numbered from 0)")
            if last:
                node[part] = ov.value
            else:
                node = node[part]
            done += f"[{part}]"
            continue
        if not isinstance(node, dict):
            raise ValueError(f"{done} is a value, not a table, so it has no key {part!r}")
        if last:
            node[part] = ov.value
        else:
            node = node.setdefault(part, {})
        done += ("." if done else "") + part


def apply_overrides(data: dict, overrides: Sequence[str]) -> tuple[dict, list[Override]]:
    """A copy of a config's data with each ``KEY=VALUE`` set, in order (a later one wins), and the
    parsed overrides. OverrideError names every override that cannot be applied."""
    out = copy.deepcopy(data)
    parsed, errors = [], []
    for text in overrides:
        try:
            ov = parse_override(text)
            _set(out, ov)
        except ValueError as exc:
            errors.append(f"{text}: {exc}")
            continue
        parsed.append(ov)
    if errors:
        raise OverrideError(errors)
    return out, parsed


def _concerns(error: str, where: str) -> bool:
    """Whether a 'field.path: message' line is about the field ``where`` (or a table around it,
    whose own check the new value may have failed)."""
    field = error.split(": ", 1)[0]
    return _inside(field, where) or _inside(where, field)


def _inside(path: str, table: str) -> bool:
    return path == table or path.startswith((table + ".", table + "["))


def attribute(exc: ConfigError, overrides: Sequence[Override]) -> OverrideError:
    """The one-line error of a config that was valid until ``overrides`` were applied: each
    problem with the override whose field it concerns (the last one that does), or with all of
    them when none does (a check across tables that they failed together)."""
    named = []
    for error in exc.errors:
        if error.startswith("(references between tables"):
            continue  # validation's footnote, not a problem
        ov = next((o for o in reversed(overrides) if _concerns(error, o.where)), None)
        who = ov.text if ov is not None else " ".join(o.text for o in overrides)
        named.append(f"{who}: {error}")
    return OverrideError(named)


def load_config_with(path: str | Path | None, overrides: Sequence[str] = ()) -> KilndConfig:
    """The validated config of ``path`` (default: the shipped lab kiln) with ``overrides``
    (``KEY=VALUE`` each) applied; ConfigError for the file's own problems, OverrideError (one
    line) for the problems the overrides make."""
    where, data = read_config_data(path)
    cfg = parse_config(data, where)
    if not overrides:
        return cfg
    changed, parsed = apply_overrides(data, overrides)
    try:
        return parse_config(changed, where)
    except ConfigError as exc:
        raise attribute(exc, parsed) from None
