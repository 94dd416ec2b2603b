"""The bus's errors, importable without zenoh (so a tool can catch them before it opens one)."""

from __future__ import annotations

import re

__all__ = ["BusError", "zenoh_message"]

# zenoh's messages end in the Rust source location (" at /root/.cargo/.../config.rs:86.") and
# json5 errors are wrapped as 'Json5Err(Message { msg: "...", location: ... })': keep the message.
_RUST_LOCATION = re.compile(r"\s+at\s+\S+\.rs:\d+\.?")
_JSON5_MSG = re.compile(r'msg:\s*"(?P<msg>(?:[^"\\]|\\.)*)"')


class BusError(Exception):
    """The Zenoh bus could not be configured or reached; the message names the setting."""


def zenoh_message(exc: BaseException) -> str:
    """A zenoh error as a user reads it: the message, without the Rust source location."""
    text = str(exc)
    m = _JSON5_MSG.search(text)
    if m:
        text = m["msg"].replace('\\"', '"')
    text = _RUST_LOCATION.sub("", text).strip()
    return text or type(exc).__name__
