"""How the bus maps onto OPC UA: browse paths, NodeIds, engineering units, status codes.

Pure functions and tables (asyncua's ``ua`` types only), so the naming rules are testable and
documented in one place.

**Browse paths.** A signal key after the prefix becomes a path under ``Kiln(<prefix>)``: the
first chunk is a group (``thermal`` -> ``Thermal``, ``drive`` -> ``Drive``, ``burner`` ->
``Burner``, ``pyrometer`` -> ``Pyrometers``, ``shell`` -> ``Shell``, ``status`` -> ``Status``, ``alarms`` -> ``Alarms``,
``sim`` -> ``Simulation``, whose next chunk is a group again); a chunk followed by a number
merges with it, zero-padded to two digits (``slice/3`` -> ``Slice03``, ``pyrometer/1`` ->
``Pyrometer01``); every other chunk is CamelCased, keeping a trailing ``_hat`` (the estimate
mark): ``t1_hat`` -> ``T1_hat``, ``speed_ref`` -> ``SpeedRef``, ``kiln_torque_hat`` ->
``KilnTorque_hat``. So ``thermal/slice/3/t1_hat`` is ``Kiln(kiln/lab)/Thermal/Slice03/T1_hat``.

**NodeIds** are strings in the namespace :data:`NAMESPACE_URI`: the full bus key of the node
(``kiln/lab/thermal/slice/3/t1_hat``; a group node is the key of its chunks,
``kiln/lab/thermal/slice/3``), a property is ``<key>#<Property>``. They are stable across
gateway restarts, so a DCS may address nodes by NodeId before they first appear.
"""

from __future__ import annotations

import math
from datetime import UTC, datetime

from asyncua import ua

__all__ = [
    "NAMESPACE_URI",
    "GROUPS",
    "camel",
    "browse_path",
    "split_key",
    "node_id",
    "eu_information",
    "quality_status",
    "source_time",
    "STALE",
    "WAITING",
]

NAMESPACE_URI = "urn:kilnd:bus"

# First chunk after the prefix -> folder name. "pyrometer/<k>" gets a plural folder above the
# numbered pyrometers; the others hold their children directly.
GROUPS = {
    "thermal": "Thermal",
    "drive": "Drive",
    "burner": "Burner",
    "pyrometer": "Pyrometers",
    "shell": "Shell",
    "status": "Status",
    "alarms": "Alarms",
    "sim": "Simulation",
}
_PLURAL = {"pyrometer": "Pyrometer"}
# What the gateway treats as the start of a signal when it infers a prefix from a key.
_ROOTS = frozenset(GROUPS) - {"sim"}


def camel(chunk: str) -> str:
    """``speed_ref`` -> ``SpeedRef``; ``t1_hat`` -> ``T1_hat`` (the estimate mark is kept)."""
    hat = chunk.endswith("_hat") and len(chunk) > 4
    base = chunk[:-4] if hat else chunk
    name = "".join(p[:1].upper() + p[1:] for p in base.split("_") if p) or chunk
    return name + ("_hat" if hat else "")


def _numbered(name: str, number: str) -> str:
    return f"{name}{int(number):02d}"


def browse_path(signal: str) -> list[tuple[str, str]]:
    """``[(key, browse name), ...]`` from the kiln object down to the node of ``signal`` (a key
    after the prefix); each ``key`` is the signal-relative key of that node."""
    chunks = signal.split("/")
    out: list[tuple[str, str]] = []
    i, group_at = 0, 0
    while i < len(chunks):
        c = chunks[i]
        nxt = chunks[i + 1] if i + 1 < len(chunks) else None
        here = "/".join(chunks[: i + 1])
        if i == group_at and c in GROUPS:
            if c in _PLURAL and nxt is not None and nxt.isdigit():
                out.append((here, GROUPS[c]))
                out.append(("/".join(chunks[: i + 2]), _numbered(_PLURAL[c], nxt)))
                i += 2
                continue
            out.append((here, GROUPS[c]))
            if c == "sim":
                group_at = i + 1  # sim/<group>/...: the plant's own names, grouped alike
            i += 1
            continue
        if nxt is not None and nxt.isdigit():
            out.append(("/".join(chunks[: i + 2]), _numbered(camel(c), nxt)))
            i += 2
            continue
        out.append((here, camel(c)))
        i += 1
    return out


def split_key(key: str, prefix: str | None) -> tuple[str, str] | None:
    """(prefix, signal) of a bus key: with a known ``prefix``, the rest of the key; without one,
    the signal starts at the first known group chunk (``sim/`` counts when a group follows).
    None when the key is not under ``prefix`` or has no known group."""
    if prefix is not None:
        if key.startswith(prefix + "/") and len(key) > len(prefix) + 1:
            return prefix, key[len(prefix) + 1 :]
        return None
    chunks = key.split("/")
    for i, c in enumerate(chunks[:-1]):
        if i == 0:
            continue  # a kiln needs a prefix: a bare "drive/speed" is not one of ours
        if c in _ROOTS or (c == "sim" and chunks[i + 1] in _ROOTS):
            return "/".join(chunks[:i]), "/".join(chunks[i:])
    return None


def node_id(key: str, ns: int, prop: str | None = None) -> ua.NodeId:
    """The NodeId of a full bus key (prefix included), or of its property ``prop``."""
    return ua.NodeId(key if prop is None else f"{key}#{prop}", ns)


# --------------------------------------------------------------------------------------------
# engineering units (OPC 10000-8 §5.6.4.4: UNECE Recommendation 20 codes)
# --------------------------------------------------------------------------------------------
_CEFACT = "http://www.opcfoundation.org/UA/units/un/cefact"
# bus unit -> (UNECE common code, symbol, name)
_UNITS = {
    "degC": ("CEL", "°C", "degree Celsius"),
    "K": ("KEL", "K", "kelvin"),
    "W": ("WTT", "W", "watt"),
    "K/W": ("B21", "K/W", "kelvin per watt"),
    "J/K": ("JE", "J/K", "joule per kelvin"),
    "rpm": ("M46", "r/min", "revolution per minute"),
    "rad/s": ("2A", "rad/s", "radian per second"),
    "A": ("AMP", "A", "ampere"),
    "V": ("VLT", "V", "volt"),
    "N*m": ("NU", "N·m", "newton metre"),
    "s": ("SEC", "s", "second"),
    "Hz": ("HTZ", "Hz", "hertz"),
    "%": ("P1", "%", "percent"),
}


def _unit_id(code: str) -> int:
    """OPC 10000-8: the code's characters (at most 4) as the bytes of an Int32, first most
    significant: ``CEL`` -> 4408652."""
    uid = 0
    for ch in code:
        uid = (uid << 8) | ord(ch)
    return uid


def eu_information(unit: str) -> ua.EUInformation:
    """EUInformation of a bus unit; a unit without a UNECE code (``SLPM``: standard litres per
    minute has none) gets UnitId -1 and the bus spelling as its display name."""
    known = _UNITS.get(unit)
    if known is None:
        return ua.EUInformation(
            NamespaceUri="", UnitId=-1, DisplayName=ua.LocalizedText(unit), Description=ua.LocalizedText(unit)
        )
    code, symbol, name = known
    return ua.EUInformation(
        NamespaceUri=_CEFACT,
        UnitId=_unit_id(code),
        DisplayName=ua.LocalizedText(symbol),
        Description=ua.LocalizedText(name),
    )


# --------------------------------------------------------------------------------------------
# quality -> StatusCode, ts -> SourceTimestamp
# --------------------------------------------------------------------------------------------
# NAMUR NE 107 on the bus: bad = failure; uncertain = out of specification, function check or
# maintenance (and an observer that is settling or holding a bad input).
_QUALITY = {
    "good": ua.StatusCodes.Good,
    "uncertain": ua.StatusCodes.UncertainSensorNotAccurate,
    "bad": ua.StatusCodes.BadSensorFailure,
}
STALE = ua.StatusCodes.UncertainLastUsableValue  # the publisher went silent
WAITING = ua.StatusCodes.BadWaitingForInitialData  # a node made before its first value


def quality_status(quality: object) -> int:
    """The StatusCode of a bus quality; anything unknown is plain Bad."""
    return _QUALITY.get(quality, ua.StatusCodes.Bad) if isinstance(quality, str) else ua.StatusCodes.Bad


def source_time(ts: object) -> datetime | None:
    """A payload's ``ts`` (Unix seconds) as a UTC datetime; None when absent or not a time."""
    if isinstance(ts, bool) or not isinstance(ts, (int, float)) or not math.isfinite(ts):
        return None
    try:
        return datetime.fromtimestamp(ts, UTC)
    except (OverflowError, OSError, ValueError):
        return None
