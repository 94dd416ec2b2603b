"""The gateway's address space: nodes made as the bus shows them, values written as they come.

Under ``Objects`` one object per daemon, ``Kiln(<prefix>)``. A signal (a payload with a
``value``) becomes a ``BaseAnalogType`` Double variable at its browse path
(:func:`kilnd.apps.opcua.mapping.browse_path`) with an ``EngineeringUnits`` property; the payload's
other fields (``std`` of a Kalman estimate, ``excitation``, ``q_source`` of the estimator)
become properties named in CamelCase (``Std``, ``Excitation``, ``QSource``) with the value's
status and timestamps. A JSON object without a value (``status/...``) becomes an object whose
fields are variables named as in the JSON (nested objects nest; lists are JSON text). An alarm
(``alarms/<name>``) becomes an object ``Alarms/<name with '/' as '.'>`` with its fields and a
writable ``Acknowledge``. Nodes are made the first time their key is seen, with stable NodeIds
(the bus key), so nothing has to be configured twice.

Made with the kiln, before any sample: ``Drive/SpeedSetpoint`` and ``Drive/Mode`` (writable;
their read value is the daemon's ``status/drive`` setpoint and mode), ``Alarms/AcknowledgeAll``
(writable) and ``Status/Alive`` (the daemon's liveliness token). Each writable node has a
``LastResult`` property: the daemon's reason for the last write through it.

An axial profile (``shell/profile``, ``thermal/profile/ti_hat``: kilnd.signals.profiles'
payload) becomes an object of array variables (:mod:`kilnd.apps.opcua.profiles`).

A key silent for ``stale_s``, or for three of its own update intervals when it comes less often
(the production kiln's sections and profiles: once a revolution, 15-60 s), keeps its value with
UncertainLastUsableValue (bad stays bad).
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from typing import Any

from asyncua import Server, ua

from kilnd.apps.opcua.mapping import (
    STALE,
    WAITING,
    browse_path,
    camel,
    eu_information,
    node_id,
    quality_status,
    source_time,
    split_key,
)
from kilnd.apps.opcua.profiles import profile_nodes
from kilnd.bus.encoding import decode
from kilnd.signals.profiles import is_profile

__all__ = ["Space", "CommandNode", "WriteRefused"]

log = logging.getLogger(__name__)

VT = ua.VariantType
_RESERVED = ("value", "unit", "quality", "ts")
# Alarm fields whose type is known before their first non-null value.
_ALARM_TYPES = {
    "value": VT.Double,
    "limit": VT.Double,
    "since": VT.DateTime,
    "state": VT.String,
    "active": VT.Boolean,
    "acked": VT.Boolean,
    "latched": VT.Boolean,
    "severity": VT.String,
    "message": VT.String,
    "unit": VT.String,
    "name": VT.String,
}
_DATATYPE = {
    VT.Double: ua.ObjectIds.Double,
    VT.Boolean: ua.ObjectIds.Boolean,
    VT.String: ua.ObjectIds.String,
    VT.DateTime: ua.ObjectIds.DateTime,
    VT.Byte: ua.ObjectIds.Byte,
    VT.Int64: ua.ObjectIds.Int64,
}
_READ = ua.AccessLevel.CurrentRead.mask
_READ_WRITE = ua.AccessLevel.CurrentRead.mask | ua.AccessLevel.CurrentWrite.mask


class WriteRefused(Exception):
    """A written value the gateway refuses before asking the daemon (wrong type, not finite)."""

    def __init__(self, code: int, why: str) -> None:
        super().__init__(why)
        self.code = code


@dataclass(frozen=True)
class CommandNode:
    """A writable node: a write becomes the bus command ``{prefix}/cmd/{kind}``."""

    prefix: str
    kind: str  # "drive/speed", "drive/mode", "alarm/ack"
    label: str  # for the log, e.g. "Drive/SpeedSetpoint"
    vtype: ua.VariantType
    build: Callable[[Any], dict | None]  # written value -> command fields; None: nothing to send
    result_node: ua.NodeId  # its LastResult property
    echo: bool  # show the accepted value as the node's value


def _now() -> datetime:
    return datetime.now(UTC)


def _dv(variant: ua.Variant, code: int, ts: datetime | None) -> ua.DataValue:
    return ua.DataValue(variant, StatusCode=ua.StatusCode(code), SourceTimestamp=ts, ServerTimestamp=_now())


def _type_of(v: Any) -> ua.VariantType | None:
    if isinstance(v, bool):
        return VT.Boolean
    if isinstance(v, (int, float)):
        return VT.Double
    if isinstance(v, (str, list)):
        return VT.String
    return None


def _coerce(v: Any, vtype: ua.VariantType) -> tuple[ua.Variant, int]:
    """The value as a Variant of the node's type, and the status to go with a good source.
    A null number is NaN (asyncua has no null Double); a value of the wrong type is a null
    with BadTypeMismatch."""
    if vtype == VT.Double:
        if v is None:
            return ua.Variant(math.nan, VT.Double), ua.StatusCodes.Good
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return ua.Variant(float(v), VT.Double), ua.StatusCodes.Good
    elif vtype == VT.Boolean:
        if isinstance(v, bool):
            return ua.Variant(v, VT.Boolean), ua.StatusCodes.Good
    elif vtype == VT.String:
        if v is None or isinstance(v, str):
            return ua.Variant(v, VT.String), ua.StatusCodes.Good
        return ua.Variant(json.dumps(v), VT.String), ua.StatusCodes.Good
    elif vtype == VT.DateTime:
        if v is None:  # OPC UA's null DateTime is the earliest one (encoded as 0)
            return ua.Variant(ua.get_win_epoch(), VT.DateTime), ua.StatusCodes.Good
        t = source_time(v)
        if t is not None:
            return ua.Variant(t, VT.DateTime), ua.StatusCodes.Good
    return ua.Variant(None), ua.StatusCodes.BadTypeMismatch


def _float_arg(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise WriteRefused(ua.StatusCodes.BadTypeMismatch, f"expected a number, got {type(v).__name__}")
    if not math.isfinite(v):
        raise WriteRefused(ua.StatusCodes.BadOutOfRange, f"{v} is not a finite number")
    return float(v)


def _str_arg(v: Any) -> str:
    if not isinstance(v, str):
        raise WriteRefused(ua.StatusCodes.BadTypeMismatch, f"expected a string, got {type(v).__name__}")
    return v


def _bool_arg(v: Any) -> bool:
    if not isinstance(v, bool):
        raise WriteRefused(ua.StatusCodes.BadTypeMismatch, f"expected a boolean, got {type(v).__name__}")
    return v


class Space:
    def __init__(
        self,
        server: Server,
        ns: int,
        prefix: str | None,
        stale_s: float = 10.0,
        speed_max_rpm: float | None = None,
        site: str | None = None,
        max_nodes: int = 20_000,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.server = server
        self.ns = ns
        self.prefix = prefix
        self.stale_s = stale_s
        self.speed_max_rpm = speed_max_rpm
        self.site = site
        self.max_nodes = max_nodes
        self._clock = clock
        self._aspace = server.iserver.aspace
        self._nms = server.iserver.node_mgt_service
        self._made: dict[str, ua.VariantType | None] = {}  # node key -> its value type (None: object)
        self._units: dict[str, str] = {}
        self.kilns: set[str] = set()
        self.commands: dict[ua.NodeId, CommandNode] = {}
        # bus key -> (arrival, [(node, last DataValue)]), for the staleness sweep
        self._written: dict[str, tuple[float, list[tuple[ua.NodeId, ua.DataValue]]]] = {}
        self._stale: set[str] = set()
        self._interval: dict[str, float] = {}  # bus key -> its mean time between updates, s
        self._said: set[str] = set()
        # values of nodes made synchronously, written by flush_static() on the loop
        self._pending_static: list[tuple[ua.NodeId, ua.Variant]] = []
        self._pending_waiting: list[ua.NodeId] = []

    # -- node making ----------------------------------------------------------------------
    def _once(self, what: str, msg: str, *args: Any) -> None:
        if what not in self._said:
            self._said.add(what)
            log.warning(msg, *args)

    def _room(self) -> bool:
        if len(self._made) < self.max_nodes:
            return True
        self._once("full", "address space full (%d nodes): new keys are not shown", self.max_nodes)
        return False

    def _add(self, item: ua.AddNodesItem, key: str, vtype: ua.VariantType | None) -> None:
        res = self._nms.add_nodes([item])[0]
        if not res.StatusCode.is_good() and res.StatusCode.value != ua.StatusCodes.BadNodeIdExists:
            raise RuntimeError(f"cannot add node {key}: {res.StatusCode.name}")
        self._made[key] = vtype

    def _object(
        self, key: str, parent: ua.NodeId, name: str, description: str | None = None, organizes: bool = False
    ) -> ua.NodeId:
        nid = node_id(key, self.ns)
        if key in self._made:
            return nid
        item = ua.AddNodesItem()
        item.RequestedNewNodeId = nid
        item.BrowseName = ua.QualifiedName(name, self.ns)
        item.NodeClass = ua.NodeClass.Object
        item.ParentNodeId = parent
        item.ReferenceTypeId = ua.NodeId(ua.ObjectIds.Organizes if organizes else ua.ObjectIds.HasComponent)
        item.TypeDefinition = ua.NodeId(ua.ObjectIds.BaseObjectType)
        attrs = ua.ObjectAttributes()
        attrs.DisplayName = ua.LocalizedText(name)
        attrs.Description = ua.LocalizedText(description or name)
        attrs.EventNotifier = 0
        item.NodeAttributes = attrs
        self._add(item, key, None)
        return nid

    def _variable(
        self,
        key: str,
        parent: ua.NodeId,
        name: str,
        vtype: ua.VariantType,
        *,
        prop: bool = False,
        analog: bool = False,
        writable: bool = False,
        description: str | None = None,
        datatype: int | None = None,
        array: bool = False,
    ) -> ua.NodeId:
        nid = node_id(key, self.ns)
        if key in self._made:
            return nid
        item = ua.AddNodesItem()
        item.RequestedNewNodeId = nid
        item.BrowseName = ua.QualifiedName(name, 0 if prop and name in ("EngineeringUnits", "EURange") else self.ns)
        item.NodeClass = ua.NodeClass.Variable
        item.ParentNodeId = parent
        item.ReferenceTypeId = ua.NodeId(ua.ObjectIds.HasProperty if prop else ua.ObjectIds.HasComponent)
        item.TypeDefinition = ua.NodeId(
            ua.ObjectIds.PropertyType
            if prop
            else ua.ObjectIds.BaseAnalogType
            if analog
            else ua.ObjectIds.BaseDataVariableType
        )
        attrs = ua.VariableAttributes()
        attrs.DisplayName = ua.LocalizedText(name)
        attrs.Description = ua.LocalizedText(description or name)
        attrs.DataType = ua.NodeId(datatype if datatype is not None else _DATATYPE.get(vtype, vtype.value))
        attrs.ValueRank = ua.ValueRank.OneDimension if array else ua.ValueRank.Scalar
        if array:
            attrs.ArrayDimensions = [0]  # any length: a profile's point count may change
        attrs.AccessLevel = attrs.UserAccessLevel = _READ_WRITE if writable else _READ
        attrs.Historizing = False
        attrs.Value = ua.Variant()  # null until the first write: its type comes from DataType
        item.NodeAttributes = attrs
        self._add(item, key, vtype)
        return nid

    async def _write(self, nid: ua.NodeId, dv: ua.DataValue) -> None:
        status = await self._aspace.write_attribute_value(nid, ua.AttributeIds.Value, dv)
        if not status.is_good():
            self._once(f"write:{nid.Identifier}", "cannot update %s: %s", nid.Identifier, status.name)

    def _path(self, prefix: str, path: list[tuple[str, str]]) -> ua.NodeId:
        """Make the objects of ``path`` (signal-relative keys) under the kiln; the last one's id."""
        parent = self.kiln(prefix)
        for rel, name in path:
            parent = self._object(f"{prefix}/{rel}", parent, name)
        return parent

    # -- the kiln and its writable nodes ----------------------------------------------------
    def kiln(self, prefix: str) -> ua.NodeId:
        nid = node_id(prefix, self.ns)
        if prefix in self.kilns:
            return nid
        self.kilns.add(prefix)
        desc = f"kilnd daemon on the bus prefix {prefix}" + (f" ({self.site})" if self.site else "")
        self._object(prefix, ua.NodeId(ua.ObjectIds.ObjectsFolder), f"Kiln({prefix})", desc, organizes=True)
        drive = self._path(prefix, [("drive", "Drive")])
        alarms = self._path(prefix, [("alarms", "Alarms")])
        status = self._path(prefix, [("status", "Status")])
        self._pending_waiting.append(
            self._variable(
                f"{prefix}/status/alive",
                status,
                "Alive",
                VT.Boolean,
                description="the daemon's liveliness token is present",
            )
        )
        self._command(
            prefix,
            "drive/speed",
            drive,
            "SpeedSetpoint",
            VT.Double,
            lambda v: {"speed_rpm": _float_arg(v)},
            echo=True,
            analog=True,
            unit="rpm",
            description="kiln speed setpoint, rpm: a write is sent as cmd/drive/speed "
            "(the drive ramps to it); reads the daemon's setpoint",
        )
        self._command(
            prefix,
            "drive/mode",
            drive,
            "Mode",
            VT.String,
            lambda v: {"mode": _str_arg(v)},
            echo=True,
            description="drive mode auto|manual|creep|stop: a write is sent as cmd/drive/mode",
        )
        self._command(
            prefix,
            "alarm/ack",
            alarms,
            "AcknowledgeAll",
            VT.Boolean,
            lambda v: {"alarm": "all"} if _bool_arg(v) else None,
            echo=False,
            description="write true to acknowledge every alarm (cmd/alarm/ack all)",
        )
        return nid

    async def ensure_kiln(self, prefix: str) -> ua.NodeId:
        """The kiln object, made with its writable nodes and their initial values if new."""
        nid = self.kiln(prefix)
        if self._pending_static or self._pending_waiting:
            await self.flush_static()
        return nid

    def _command(
        self,
        prefix: str,
        kind: str,
        parent: ua.NodeId,
        name: str,
        vtype: ua.VariantType,
        build: Callable[[Any], dict | None],
        *,
        echo: bool,
        key: str | None = None,
        analog: bool = False,
        unit: str | None = None,
        description: str = "",
    ) -> ua.NodeId:
        key = key or f"{prefix}/cmd/{kind}"
        nid = self._variable(key, parent, name, vtype, writable=True, analog=analog, description=description)
        result = self._variable(
            f"{key}#LastResult",
            nid,
            "LastResult",
            VT.String,
            prop=True,
            description="the daemon's answer to the last write",
        )
        label = key[len(prefix) + 1 :] if key.startswith(prefix + "/") else key
        self.commands[nid] = CommandNode(prefix, kind, f"{name} ({label})", vtype, build, result, echo)
        if unit is not None:
            self._variable(
                f"{key}#EngineeringUnits",
                nid,
                "EngineeringUnits",
                VT.ExtensionObject,
                prop=True,
                datatype=ua.ObjectIds.EUInformation,
            )
            self._pending_static.append(
                (node_id(f"{key}#EngineeringUnits", self.ns), ua.Variant(eu_information(unit), VT.ExtensionObject))
            )
        if kind == "drive/speed" and self.speed_max_rpm is not None:
            self._variable(f"{key}#EURange", nid, "EURange", VT.ExtensionObject, prop=True, datatype=ua.ObjectIds.Range)
            self._pending_static.append(
                (
                    node_id(f"{key}#EURange", self.ns),
                    ua.Variant(ua.Range(0.0, float(self.speed_max_rpm)), VT.ExtensionObject),
                )
            )
        if vtype == VT.Boolean:
            self._pending_static.append((nid, ua.Variant(False, VT.Boolean)))
        else:
            self._pending_waiting.append(nid)
        return nid

    async def flush_static(self) -> None:
        """Write the constant values of nodes made synchronously (units, ranges, initial states)."""
        static, self._pending_static = self._pending_static, []
        waiting, self._pending_waiting = self._pending_waiting, []
        for nid, variant in static:
            await self._write(nid, _dv(variant, ua.StatusCodes.Good, None))
        for nid in waiting:
            await self._write(
                nid, ua.DataValue(ua.Variant(), StatusCode=ua.StatusCode(WAITING), ServerTimestamp=_now())
            )

    # -- samples ----------------------------------------------------------------------------
    async def apply(self, batch: dict[str, tuple[bytes, bool]]) -> None:
        for key, (payload, deleted) in batch.items():
            split = split_key(key, self.prefix)
            if split is None:
                self._once(
                    f"key:{key}", "%s: not a kilnd key under %s; not shown", key, self.prefix or "a known prefix"
                )
                continue
            prefix, signal = split
            if signal.startswith("cmd/"):
                continue
            if signal == "status/alive":  # a liveliness token: PUT = alive, DELETE = gone
                await self.ensure_kiln(prefix)
                await self._write(
                    node_id(key, self.ns), _dv(ua.Variant(not deleted, VT.Boolean), ua.StatusCodes.Good, _now())
                )
                continue
            if deleted or not self._room():
                continue
            try:
                obj = decode(payload)
            except ValueError as exc:
                self._once(f"payload:{key}", "%s: %s; not shown", key, exc)
                continue
            await self.ensure_kiln(prefix)
            if signal.startswith("alarms/") and len(signal) > 7:
                writes = await self._alarm(prefix, signal[7:], obj)
            elif is_profile(obj) and not signal.startswith("status/"):
                writes = await profile_nodes(self, prefix, signal, obj)
            elif "value" in obj and not signal.startswith("status/"):
                writes = await self._signal(prefix, signal, obj)
            else:
                writes = await self._fields(prefix, key, self._path(prefix, browse_path(signal)), obj, {})
                if signal == "status/drive":
                    writes += await self._drive_status(prefix, obj)
            self._arrived(key)
            self._written[key] = (self._clock(), writes)
            self._stale.discard(key)
        await self.flush_static()

    async def _signal(self, prefix: str, signal: str, obj: dict) -> list[tuple[ua.NodeId, ua.DataValue]]:
        key = f"{prefix}/{signal}"
        path = browse_path(signal)
        parent = self._path(prefix, path[:-1])
        nid = self._variable(key, parent, path[-1][1], VT.Double, analog=True)
        unit = obj.get("unit")
        if isinstance(unit, str) and self._units.get(key) != unit:
            self._units[key] = unit
            self._variable(
                f"{key}#EngineeringUnits",
                nid,
                "EngineeringUnits",
                VT.ExtensionObject,
                prop=True,
                datatype=ua.ObjectIds.EUInformation,
            )
            await self._write(
                node_id(f"{key}#EngineeringUnits", self.ns),
                _dv(ua.Variant(eu_information(unit), VT.ExtensionObject), ua.StatusCodes.Good, None),
            )
        code = quality_status(obj.get("quality"))
        ts = source_time(obj.get("ts"))
        value = obj.get("value")
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            dv = _dv(ua.Variant(float(value), VT.Double), code, ts)
        else:  # null (the bus sends NaN as null, quality bad) or not a number
            dv = _dv(ua.Variant(), code if ua.StatusCode(code).is_bad() else ua.StatusCodes.BadTypeMismatch, ts)
        await self._write(nid, dv)
        writes = [(nid, dv)]
        for field, v in obj.items():
            if field in _RESERVED:
                continue
            pkey = f"{key}#{camel(field)}"
            vtype = self._made.get(pkey) or _type_of(v)
            if vtype is None:
                continue
            pid = self._variable(pkey, nid, camel(field), vtype, prop=True)
            variant, ok = _coerce(v, vtype)
            pdv = _dv(variant, code if ok == ua.StatusCodes.Good else ok, ts)
            await self._write(pid, pdv)
            writes.append((pid, pdv))
        return writes

    async def _fields(
        self,
        prefix: str,
        key: str,
        parent: ua.NodeId,
        obj: dict,
        types: dict[str, ua.VariantType],
        ts: datetime | None = None,
        path: str = "",
    ) -> list[tuple[ua.NodeId, ua.DataValue]]:
        """The fields of a JSON object as variables under ``parent`` (nested objects nest)."""
        if not path:
            ts = source_time(obj.get("ts"))
        writes: list[tuple[ua.NodeId, ua.DataValue]] = []
        for field, v in obj.items():
            if not path and field == "ts":
                continue
            sub = f"{path}/{field}" if path else field
            fkey = f"{key}#{sub}"
            if isinstance(v, dict):
                if not self._room():
                    continue
                child = self._object(fkey, parent, field)
                writes += await self._fields(prefix, key, child, v, {}, ts, sub)
                continue
            vtype = self._made.get(fkey) or (types.get(field) if not path else None) or _type_of(v)
            if vtype is None or (fkey not in self._made and not self._room()):
                continue  # a null never seen with a value: made when it has one
            nid = self._variable(fkey, parent, field, vtype)
            variant, code = _coerce(v, vtype)
            dv = _dv(variant, code, ts)
            await self._write(nid, dv)
            writes.append((nid, dv))
        return writes

    async def _alarm(self, prefix: str, name: str, obj: dict) -> list[tuple[ua.NodeId, ua.DataValue]]:
        key = f"{prefix}/alarms/{name}"
        alarms = self._path(prefix, [("alarms", "Alarms")])
        nid = self._object(key, alarms, name.replace("/", "."), f"alarm {name}")
        if f"{key}#Acknowledge" not in self._made:
            self._command(
                prefix,
                "alarm/ack",
                nid,
                "Acknowledge",
                VT.Boolean,
                lambda v, n=name: {"alarm": n} if _bool_arg(v) else None,
                echo=False,
                key=f"{key}#Acknowledge",
                description=f"write true to acknowledge {name} (cmd/alarm/ack)",
            )
        return await self._fields(prefix, key, nid, obj, _ALARM_TYPES)

    async def _drive_status(self, prefix: str, obj: dict) -> list[tuple[ua.NodeId, ua.DataValue]]:
        """The daemon's setpoint and mode as the read values of the writable Drive nodes."""
        ts = source_time(obj.get("ts"))
        writes = []
        speed = obj.get("setpoint_rpm", obj.get("speed_target_rpm"))
        if isinstance(speed, (int, float)) and not isinstance(speed, bool):
            writes.append(
                (
                    node_id(f"{prefix}/cmd/drive/speed", self.ns),
                    _dv(ua.Variant(float(speed), VT.Double), ua.StatusCodes.Good, ts),
                )
            )
        if isinstance(obj.get("mode"), str):
            writes.append(
                (
                    node_id(f"{prefix}/cmd/drive/mode", self.ns),
                    _dv(ua.Variant(obj["mode"], VT.String), ua.StatusCodes.Good, ts),
                )
            )
        for nid, dv in writes:
            await self._write(nid, dv)
        return writes

    # -- writes' echoes and staleness --------------------------------------------------------
    async def show(self, nid: ua.NodeId, value: ua.Variant) -> None:
        await self._write(nid, _dv(value, ua.StatusCodes.Good, _now()))

    async def show_result(self, cmd: CommandNode, text: str) -> None:
        await self._write(cmd.result_node, _dv(ua.Variant(text, VT.String), ua.StatusCodes.Good, _now()))

    def _arrived(self, key: str) -> None:
        """Learn the key's update interval (a moving mean), so that a key published once a
        revolution is not called stale between two revolutions. An update after the key went
        stale (an outage) does not count, unless it is the key's first interval."""
        prev = self._written.get(key)
        if prev is None:
            return
        dt = self._clock() - prev[0]
        iv = self._interval.get(key)
        if iv is None:
            self._interval[key] = dt
        elif key not in self._stale:
            self._interval[key] = 0.8 * iv + 0.2 * dt

    def stale_after(self, key: str) -> float:
        """How long ``key`` may be silent before it is stale: ``stale_s``, or three of its own
        update intervals when it is updated less often (as the dashboard's page does)."""
        return max(self.stale_s, 3.0 * self._interval.get(key, 0.0))

    async def sweep(self) -> int:
        """Mark keys silent for longer than `stale_after` UncertainLastUsableValue; the number marked."""
        now = self._clock()
        marked = 0
        for key, (t, writes) in list(self._written.items()):
            if key in self._stale or now - t <= self.stale_after(key):
                continue
            self._stale.add(key)
            marked += 1
            for nid, dv in writes:
                if dv.StatusCode is not None and dv.StatusCode.is_bad():
                    continue
                await self._write(nid, replace(dv, StatusCode=ua.StatusCode(STALE), ServerTimestamp=_now()))
        return marked
