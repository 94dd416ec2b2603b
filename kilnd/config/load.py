"""Read a TOML file into a validated KilndConfig; every problem becomes a ConfigError line."""

from __future__ import annotations

import tomllib
from pathlib import Path

from pydantic import ValidationError

from kilnd.config.examples import DEFAULT_EXAMPLE, example_path
from kilnd.config.root import KilndConfig
from kilnd.config.scanner import DEVICE_MODELS, SECURITY_PATHS

DEFAULT_CONFIG = example_path(DEFAULT_EXAMPLE)  # the simulated lab kiln, shipped as package data


class ConfigError(Exception):
    """A user's configuration mistake: `errors` holds one 'field.path: message' per problem."""

    def __init__(self, path: str, errors: list[str]) -> None:
        self.path = path
        self.errors = errors
        super().__init__(f"{path}: " + "; ".join(errors))

    def report(self) -> str:
        lines = [f"{self.path}: {len(self.errors)} error(s)"]
        lines += [f"  {e}" for e in self.errors]
        return "\n".join(lines)


def _loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        if part in DEVICE_MODELS:  # the tag pydantic puts in a [devices] entry's path
            continue
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def format_validation_error(exc: ValidationError) -> list[str]:
    lines = []
    for err in exc.errors(include_url=False):
        msg = err["msg"].removeprefix("Value error, ")
        loc = _loc(err["loc"])
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        elif err["type"] in ("union_tag_not_found", "union_tag_invalid"):  # a device's model
            loc += ".model"
            got = err.get("ctx", {}).get("tag")
            msg = (
                "missing" if got is None else f"{got!r} is not a known model"
            ) + f"; one of {', '.join(DEVICE_MODELS)}"
        lines.append(f"{loc}: {msg}")
    return lines


def parse_config(data: dict, path: str = "<config>") -> KilndConfig:
    try:
        cfg = KilndConfig.model_validate(data)
    except ValidationError as exc:
        lines = format_validation_error(exc)
        lines.append("(references between tables and observer gains are checked once these are fixed)")
        raise ConfigError(path, lines) from None
    problems = cfg.problems()
    if problems:
        raise ConfigError(path, problems)
    return cfg


def _read_toml(p: Path) -> dict:
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError(str(p), [f"cannot read file: {exc.strerror}"]) from None
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(str(p), [f"not UTF-8 text: {exc.reason}"]) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(p), [f"TOML syntax: {exc}"]) from None


def _merge(base: dict, over: dict) -> dict:
    """Tables merge key by key; any other value (arrays included) replaces the base's."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _read_with_extends(p: Path, seen: tuple[Path, ...] = ()) -> dict:
    """A file may start from another: `extends = "lab-kiln.toml"` (relative to the file)."""
    data = _read_toml(p)
    base = data.pop("extends", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise ConfigError(str(p), ["extends: must be a file name (a string)"])
    base_path = (p.parent / base).resolve()
    if base_path in seen or len(seen) > 8:
        raise ConfigError(str(p), [f"extends: '{base}' makes a loop of extends"])
    return _merge(_read_with_extends(base_path, seen + (p.resolve(),)), data)


def read_config_data(path: str | Path | None = None) -> tuple[str, dict]:
    """(path as named in messages, data) of a config file with its ``extends`` merged in, not
    yet validated (default: the shipped lab kiln)."""
    p = Path(path) if path is not None else DEFAULT_CONFIG
    data = _read_with_extends(p)
    # A zenoh config file named relative to this TOML file is found next to it, not in the cwd.
    zenoh_file = data.get("zenoh", {}).get("config_file") if isinstance(data.get("zenoh"), dict) else None
    if isinstance(zenoh_file, str) and not Path(zenoh_file).is_absolute():
        data["zenoh"]["config_file"] = str(p.resolve().parent / zenoh_file)
    _resolve_device_files(data, p.resolve().parent)
    return str(p), data


def _resolve_device_files(data: dict, folder: Path) -> None:
    """A scanner's certificate, key and password file named relative to the TOML file."""
    devices = data.get("devices")
    if not isinstance(devices, dict):
        return
    for dev in devices.values():
        if not isinstance(dev, dict):
            continue
        for key in SECURITY_PATHS:
            value = dev.get(key)
            if isinstance(value, str) and value and not Path(value).is_absolute():
                dev[key] = str(folder / value)


def load_config(path: str | Path | None = None) -> KilndConfig:
    where, data = read_config_data(path)
    return parse_config(data, where)
