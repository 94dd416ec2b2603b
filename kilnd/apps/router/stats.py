"""The router's statistics object (``{prefix}/status/router``), from what its own session sees.

The ``eclipse-zenoh`` build has no message or byte counters (its admin space's metrics hold only
the build info), so the statistics are what can be counted: the sessions connected by kind
(client, peer, router), their links and addresses, and the kilns alive (the ``status/alive``
liveliness tokens under the watched key expression)::

    {"zid": "...", "listen": ["tcp/0.0.0.0:7447"], "uptime_s": 3600.2,
     "sessions": {"client": 3, "peer": 2, "router": 0}, "links": 5,
     "remotes": [{"zid": "...", "whatami": "peer", "links": ["tcp/10.1.2.3:51234"], "auth": "kiln-1"}],
     "kilns": ["kiln/1", "kiln/2"], "ts": 1765555200.0}
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

__all__ = ["ALIVE_SUFFIX", "kilns_alive", "router_stats"]

ALIVE_SUFFIX = "/status/alive"


def kilns_alive(token_keys: Iterable[str], own: str | None = None) -> list[str]:
    """The prefixes of the ``{prefix}/status/alive`` tokens (``own``, the router's, left out)."""
    out = {k[: -len(ALIVE_SUFFIX)] for k in token_keys if k.endswith(ALIVE_SUFFIX)}
    out.discard(own or "")
    return sorted(out)


def router_stats(
    zid: str,
    listen: list[str],
    uptime_s: float,
    transports: Iterable[tuple[str, str]],
    links: Iterable[tuple[str, str, str | None]],
    kilns: list[str],
    ts: float,
) -> dict[str, Any]:
    """``transports``: (zid, whatami) of each remote; ``links``: (zid, remote locator, auth id)."""
    sessions = {"client": 0, "peer": 0, "router": 0}
    remotes: dict[str, dict[str, Any]] = {}
    for rzid, whatami in transports:
        kind = whatami.lower()
        sessions[kind] = sessions.get(kind, 0) + 1
        remotes[rzid] = {"zid": rzid, "whatami": kind, "links": [], "auth": None}
    n_links = 0
    for rzid, remote, auth in links:
        n_links += 1
        r = remotes.setdefault(rzid, {"zid": rzid, "whatami": "?", "links": [], "auth": None})
        r["links"].append(remote)
        if auth:
            r["auth"] = auth
    return {
        "zid": zid,
        "listen": listen,
        "uptime_s": round(uptime_s, 3),
        "sessions": sessions,
        "links": n_links,
        "remotes": sorted(remotes.values(), key=lambda r: (r["whatami"], r["zid"])),
        "kilns": kilns,
        "ts": ts,
    }
