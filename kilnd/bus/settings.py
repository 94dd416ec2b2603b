"""Bus settings of the client tools (tail, record, dashboard, opcua) from their command-line
options; the daemon's own are the config's ``[zenoh]`` table (:mod:`kilnd.config.zenoh`)."""

from __future__ import annotations

from typing import Any

from kilnd.config.zenoh import ZenohSettings

__all__ = ["ClientSettingsError", "DEFAULT_CONNECT", "client_settings"]

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"  # where the shipped lab-kiln config makes the daemon listen

_FLAGS = {
    "connect": "--connect",
    "listen": "--listen",
    "mode": "--mode",
    "prefix": "--prefix",
    "config_file": "--zenoh-config",
}


class ClientSettingsError(ValueError):
    """A bus option of a client tool is wrong; the message starts with the flag."""


def client_settings(
    *,
    mode: str | None = None,
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    scout: bool = False,
    config_file: str | None = None,
    prefix: str | None = None,
    default_connect: list[str] | None = None,
) -> ZenohSettings:
    """The ZenohSettings of a bus client (tail, record, dashboard, opcua) from its command-line
    options. Without ``--connect``, ``--listen`` or a zenoh config file it connects to
    ``default_connect`` (default: :data:`DEFAULT_CONNECT`). Multicast scouting is off unless
    asked for. Raises :class:`ClientSettingsError` naming the flag."""
    fields: dict[str, Any] = {}
    if mode:
        fields["mode"] = mode
    if connect:
        fields["connect"] = connect
    elif not config_file and not listen:
        fields["connect"] = default_connect or [DEFAULT_CONNECT]
    if listen:
        fields["listen"] = listen
    if not scout:
        fields["multicast_scouting"] = False
    if config_file:
        fields["config_file"] = config_file
    if prefix is not None:
        fields["prefix"] = prefix.strip("/")
    try:
        return ZenohSettings(**fields)
    except ValueError as exc:  # pydantic.ValidationError is a ValueError
        errors = exc.errors() if hasattr(exc, "errors") else []
        first = errors[0] if errors else None
        field = str(first["loc"][0]) if first and first["loc"] else ""
        raise ClientSettingsError(f"{_FLAGS.get(field, field)}: {first['msg'] if first else exc}") from None
