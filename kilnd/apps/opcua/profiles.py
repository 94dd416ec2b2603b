"""An axial profile on OPC UA: one object of array variables per profile key.

``shell/profile`` becomes ``Kiln(<prefix>)/Shell/Profile`` (NodeId: the bus key), with

    Positions   Double[]  m from the kiln's inlet (EngineeringUnits m)
    Values      Double[]  one per position, NaN where there is none (EngineeringUnits: the
                          payload's unit); its StatusCode is the profile's quality as a whole
                          (kilnd.tools.profile_view: the worst label among the points with a
                          value, bad when none has one)
    Quality     Byte[]    per point: 0 good, 1 uncertain, 2 bad
    Revolution  Int64     the scanner's revolution counter
    Time        DateTime  the payload's ts

each with the payload's ``ts`` as SourceTimestamp, so one revolution is one consistent set. The
NodeIds of the variables are ``<key>#Positions``, ``<key>#Values``, ...; the arrays have
ValueRank 1 and any length (a scanner's observed span may change the count).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from asyncua import ua

from kilnd.apps.opcua.mapping import browse_path, eu_information, quality_status, source_time
from kilnd.signals.profiles import parse_profile
from kilnd.tools.profile_view import overall_quality

if TYPE_CHECKING:
    from kilnd.apps.opcua.space import Space

__all__ = ["FIELDS", "profile_nodes"]

VT = ua.VariantType
FIELDS = ("Positions", "Values", "Quality", "Revolution", "Time")


async def profile_nodes(
    space: Space, prefix: str, signal: str, obj: dict[str, Any]
) -> list[tuple[ua.NodeId, ua.DataValue]]:
    """Make (the first time) and write the nodes of one profile sample; the writes made."""
    from kilnd.apps.opcua.space import _dv

    key = f"{prefix}/{signal}"
    try:
        pos, vals, codes, unit, ts, rev = parse_profile(obj)
    except ValueError as exc:
        space._once(f"payload:{key}", "%s: %s; not shown", key, exc)
        return []
    path = browse_path(signal)
    parent = space._path(prefix, path[:-1])
    nid = space._object(key, parent, path[-1][1], f"axial profile {signal}, one sample per revolution")
    made = f"{key}#Values" in space._made
    ids = {
        name: space._variable(
            f"{key}#{name}",
            nid,
            name,
            vtype,
            array=array,
            analog=name in ("Positions", "Values"),
            description=desc,
        )
        for name, vtype, array, desc in (
            ("Positions", VT.Double, True, "axial positions, m from the kiln's inlet"),
            ("Values", VT.Double, True, "one value per position; NaN where there is none"),
            ("Quality", VT.Byte, True, "per point: 0 good, 1 uncertain, 2 bad"),
            ("Revolution", VT.Int64, False, "the revolution counter"),
            ("Time", VT.DateTime, False, "the time of the revolution"),
        )
    }
    if not made:
        for field, u in (("Positions", "m"), ("Values", unit)):
            eu = space._variable(
                f"{key}#{field}#EngineeringUnits",
                ids[field],
                "EngineeringUnits",
                VT.ExtensionObject,
                prop=True,
                datatype=ua.ObjectIds.EUInformation,
            )
            await space._write(eu, _dv(ua.Variant(eu_information(u), VT.ExtensionObject), ua.StatusCodes.Good, None))
    single = obj.get("quality") if isinstance(obj.get("quality"), str) else None
    code = quality_status(overall_quality(vals, codes, single))
    when = source_time(ts)
    writes = [
        (ids["Positions"], _dv(ua.Variant(pos.tolist(), VT.Double), ua.StatusCodes.Good, when)),
        (ids["Values"], _dv(ua.Variant(vals.tolist(), VT.Double), code, when)),
        (
            ids["Quality"],
            _dv(ua.Variant(np.asarray(codes, dtype=np.uint8).tolist(), VT.Byte), ua.StatusCodes.Good, when),
        ),
        (ids["Revolution"], _dv(ua.Variant(int(rev), VT.Int64), ua.StatusCodes.Good, when)),
        (
            ids["Time"],
            _dv(
                ua.Variant(when, VT.DateTime) if when else ua.Variant(),
                ua.StatusCodes.Good if when else ua.StatusCodes.Bad,
                when,
            ),
        ),
    ]
    for nid_, dv in writes:
        await space._write(nid_, dv)
    return writes
