"""Opening the Zenoh session from :class:`~kilnd.bus.settings.ZenohSettings`.

A user's mistake (a port in use, an unknown protocol, a bad raw json5 key, a client with no
router to reach) becomes a :class:`BusError` whose message names the setting, never a traceback.
"""

from __future__ import annotations

import json
import os
from typing import Any

import zenoh

from kilnd.bus.errors import BusError, zenoh_message
from kilnd.config.zenoh import ZenohSettings
from kilnd.signals.names import check_key

__all__ = ["build_config", "open_session", "declare_alive", "ALIVE_SUFFIX"]

ALIVE_SUFFIX = "status/alive"


def _insert(config: zenoh.Config, key: str, value: Any, setting: str) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except (zenoh.ZError, TypeError, ValueError) as exc:
        raise BusError(f"zenoh rejected {setting} = {value!r}: {zenoh_message(exc)}") from None


def build_config(settings: ZenohSettings) -> zenoh.Config:
    """Build the ``zenoh.Config``: the file, then the kilnd fields, then the raw json5 insertions."""
    if settings.config_file:
        path = settings.config_file
        if not os.path.isfile(path):
            raise BusError(f"zenoh.config_file {path!r}: no such file")
        try:
            config = zenoh.Config.from_file(path)
        except zenoh.ZError as exc:
            raise BusError(f"zenoh.config_file {path!r} is not a valid zenoh config: {zenoh_message(exc)}") from None
        # Override the file only with what the user wrote; pydantic records it in fields_set.
        explicit = settings.model_fields_set
    else:
        config = zenoh.Config()
        explicit = None  # apply everything

    def wanted(field: str) -> bool:
        return explicit is None or field in explicit

    if wanted("mode"):
        _insert(config, "mode", settings.mode, "zenoh.mode")
    if wanted("listen"):
        _insert(config, "listen/endpoints", list(settings.listen), "zenoh.listen")
    if wanted("connect"):
        _insert(config, "connect/endpoints", list(settings.connect), "zenoh.connect")
    if wanted("multicast_scouting"):
        _insert(config, "scouting/multicast/enabled", settings.multicast_scouting, "zenoh.multicast_scouting")
    for key, value in settings.json5.items():
        _insert(config, key, value, f"zenoh.json5[{key!r}]")
    return config


def _blame(settings: ZenohSettings, message: str) -> str:
    """Guess which setting an open() failure belongs to, from zenoh's message."""
    low = message.lower()
    for ep in settings.listen:
        if ep in message:
            return f"zenoh.listen endpoint {ep!r}"
    for ep in settings.connect:
        if ep in message:
            return f"zenoh.connect endpoint {ep!r}"
    if "listener" in low or "bound to" in low:
        return "zenoh.listen"
    if "connect" in low:
        return "zenoh.connect"
    if "unicast not supported" in low or "protocol" in low or "port" in low or "lookup address" in low:
        if settings.listen and not settings.connect:
            return "zenoh.listen"
        if settings.connect and not settings.listen:
            return "zenoh.connect"
        return "zenoh.listen / zenoh.connect"
    if settings.config_file:
        return f"zenoh.config_file {settings.config_file!r} / zenoh.json5"
    return "zenoh settings"


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a Zenoh session, or raise :class:`BusError` naming the setting at fault.

    In peer mode a ``connect`` endpoint that is not (yet) reachable is not an error: zenoh keeps
    retrying in the background. In client mode, no reachable router is an error at open.
    """
    config = build_config(settings)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        msg = zenoh_message(exc)
        raise BusError(f"cannot open the zenoh session ({_blame(settings, msg)}): {msg}") from None


def declare_alive(session: zenoh.Session, prefix: str) -> zenoh.LivelinessToken:
    """Declare the "daemon alive" liveliness token ``{prefix}/status/alive``.

    Keep the returned token referenced for as long as the daemon is alive; it disappears for
    everyone when it is undeclared, when the session closes, or when the process dies.
    """
    key = f"{check_key(prefix, 'prefix')}/{ALIVE_SUFFIX}"
    try:
        return session.liveliness().declare_token(key)
    except zenoh.ZError as exc:
        raise BusError(f"cannot declare the liveliness token {key!r}: {zenoh_message(exc)}") from None
