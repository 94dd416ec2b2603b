"""The ``[zenoh]`` table of the daemon's config: how kilnd joins the Zenoh network.

Validation here is pure Python (no zenoh import) so that a config can be checked on a machine
without a network: the shapes are checked early with the field named, and whatever zenoh itself
rejects later (an unknown protocol, a port in use, a bad raw json5 key) is reported by
:func:`kilnd.bus.session.open_session` as a ``BusError`` that names the setting.
"""

from __future__ import annotations

import re
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, field_validator

from kilnd.signals.names import check_key

__all__ = ["ZenohSettings", "check_endpoint"]

# Endpoints: <protocol>/<address>[?<metadata>][#<config>] (zenoh's own wording). The address may
# itself begin with '/' (unixsock-stream//tmp/kilnd.sock, serial//dev/ttyUSB0).
_ENDPOINT = re.compile(r"^(?P<proto>[a-z][a-z0-9-]*)/(?P<addr>[^?#\s]+)(?:\?[^#\s]*)?(?:#\S*)?$")
# Protocols whose address is host:port; for these the port is checked here, because zenoh's own
# message for a bad port ("invalid port value") does not say which endpoint was wrong.
_HOST_PORT_PROTOCOLS = frozenset({"tcp", "udp", "tls", "quic", "ws"})
_HOST_PORT = re.compile(r"^(?P<host>\[[0-9A-Fa-f:.%\w]+\]|[^:\[\]]+):(?P<port>\d{1,5})$")


def check_endpoint(endpoint: str) -> str:
    """Return ``endpoint`` if it has the shape ``proto/address[?meta][#config]``, else ValueError."""
    m = _ENDPOINT.match(endpoint)
    if m is None:
        raise ValueError(f"endpoint {endpoint!r} must look like '<protocol>/<address>', e.g. 'tcp/127.0.0.1:7447'")
    if m["proto"] in _HOST_PORT_PROTOCOLS:
        hp = _HOST_PORT.match(m["addr"])
        if hp is None:
            raise ValueError(
                f"endpoint {endpoint!r}: a {m['proto']} address is host:port, "
                "e.g. 'tcp/127.0.0.1:7447' or 'tcp/[::1]:7447'"
            )
        if int(hp["port"]) > 65535:
            raise ValueError(f"endpoint {endpoint!r}: port {hp['port']} is out of range 0-65535")
    return endpoint


class ZenohSettings(BaseModel):
    """How kilnd joins the Zenoh network.

    ``config_file`` (a zenoh JSON5 config: TLS, mutual TLS, access control, ...) is loaded first;
    then the fields below, then the raw ``json5`` insertions (the most specific, so they win).
    With a ``config_file``, only the fields written explicitly in the kilnd config override it (a
    default ``mode = "peer"`` must not silently replace a file's ``mode: "client"``); without one,
    all fields are applied.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    mode: Literal["peer", "client", "router"] = "peer"
    prefix: str = "kiln/lab"
    listen: list[str] = []
    connect: list[str] = []
    multicast_scouting: bool = True
    config_file: str | None = None
    json5: dict[str, Any] = {}
    publish_sim_truth: bool = True

    @field_validator("prefix")
    @classmethod
    def _prefix(cls, v: str) -> str:
        return check_key(v, "prefix")

    @field_validator("listen", "connect")
    @classmethod
    def _endpoints(cls, v: list[str]) -> list[str]:
        for ep in v:
            check_endpoint(ep)
        return v

    @field_validator("json5")
    @classmethod
    def _json5_keys(cls, v: dict[str, Any]) -> dict[str, Any]:
        for key in v:
            if not key or key.startswith("/") or key.endswith("/") or "//" in key:
                raise ValueError(
                    f"json5 key {key!r} must be a zenoh config path like 'transport/link/tls/root_ca_certificate'"
                )
        return v
