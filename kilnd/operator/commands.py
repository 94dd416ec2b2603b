"""Operator commands: parse, bound, rate-limit and queue them for the loop. Pure: no zenoh.

A command arrives as a JSON object on ``{prefix}/cmd/{kind}`` (``kind`` is the key after
``cmd/``). :func:`parse_command` turns (kind, payload) into a validated :data:`Command` or a
:class:`Rejection` with a reason; it never raises. Accepted commands go through a bounded
:class:`CommandQueue` (a full queue rejects, it never blocks nor overwrites) that the loop
drains at a cycle boundary.

Kinds: ``drive/speed`` -> :class:`SpeedCommand`, ``drive/mode`` -> :class:`ModeCommand`,
``alarm/ack`` -> :class:`AlarmAck`, ``tune`` -> :class:`TuneCommand`. A new kind is one more
model with a ``kind`` class variable, added to :data:`COMMAND_MODELS` (and to the ``Command``
union), plus its bounds check in :func:`_check_bounds`.
"""

from __future__ import annotations

import json
import math
import threading
from collections import deque
from collections.abc import Callable, Mapping, Sized
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

if TYPE_CHECKING:
    from kilnd.operator.alarms import AlarmBoard

__all__ = [
    "CommandLimits",
    "SpeedCommand",
    "ModeCommand",
    "AlarmAck",
    "TuneCommand",
    "MODES",
    "Command",
    "Rejection",
    "COMMAND_MODELS",
    "parse_command",
    "RateLimiter",
    "CommandQueue",
    "CommandLog",
    "MAX_PAYLOAD",
]

MAX_PAYLOAD = 1024  # bytes; a command is a small JSON object
_ID = Annotated[str, Field(min_length=1, max_length=64)]


MODES = ("auto", "manual", "creep", "stop")


@dataclass(frozen=True, slots=True)
class CommandLimits:
    """Bounds and rate limit of the command intake. The rate limit is a token bucket shared by
    every command kind: ``burst`` commands at once, then ``rate_per_s`` on average.

    ``alarm_names``: the alarms an ack may name (besides "all"). ``tunables``: name -> check of
    a proposed value, returning why it is refused or None (built from the config by
    :mod:`kilnd.operator.tunables`)."""

    speed_max_rpm: float = 5.0  # kiln rpm; drive.speed_max_rpm
    rate_per_s: float = 2.0
    burst: int = 5
    queue_len: int = 16
    alarm_names: frozenset[str] = frozenset()
    tunables: Mapping[str, Callable[[float], str | None]] = ()  # type: ignore[assignment]


class _CommandModel(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)
    kind: ClassVar[str]

    id: _ID  # chosen by the client, echoed in the reply and the logs


class SpeedCommand(_CommandModel):
    """``{prefix}/cmd/drive/speed``: ``{"id": "...", "speed_rpm": 1.95}`` (kiln rpm, 0 ..
    drive.speed_max_rpm). The drive ramps to it at drive.speed_ramp_rpm_per_s."""

    kind: ClassVar[str] = "drive/speed"
    speed_rpm: Annotated[float, Field(allow_inf_nan=False)]


class ModeCommand(_CommandModel):
    """``{prefix}/cmd/drive/mode``: ``{"id": "...", "mode": "manual"}``. auto: the configured
    speed program (speed_ref_profile / speed_ref_rpm); manual: the operator's speed setpoint;
    creep: drive.safe_state.creep_rpm; stop: ramp to zero and hold it there (an eccentric kiln
    left without torque rolls back).
    It also leaves the drive's safe state, once the cause is gone."""

    kind: ClassVar[str] = "drive/mode"
    mode: Literal["auto", "manual", "creep", "stop"]


class AlarmAck(_CommandModel):
    """``{prefix}/cmd/alarm/ack``: ``{"id": "...", "alarm": "bzt_high"}`` or ``"alarm": "all"``."""

    kind: ClassVar[str] = "alarm/ack"
    alarm: Annotated[str, Field(min_length=1, max_length=200)]


class TuneCommand(_CommandModel):
    """``{prefix}/cmd/tune``: ``{"id": "...", "name": "drive.speed_ramp_rpm_per_s", "value": 0.2}``;
    the names are listed in :mod:`kilnd.operator.tunables`."""

    kind: ClassVar[str] = "tune"
    name: Annotated[str, Field(min_length=1, max_length=100)]
    value: Annotated[float, Field(allow_inf_nan=False)]


Command = SpeedCommand | ModeCommand | AlarmAck | TuneCommand
COMMAND_MODELS: dict[str, type[_CommandModel]] = {m.kind: m for m in (SpeedCommand, ModeCommand, AlarmAck, TuneCommand)}


@dataclass(frozen=True, slots=True)
class Rejection:
    reason: str
    id: str | None = None  # the command's id, when it could be read


def _best_effort_id(payload: bytes) -> str | None:
    try:
        obj = json.loads(payload)
    except (ValueError, TypeError, RecursionError):
        return None
    if isinstance(obj, dict):
        cid = obj.get("id")
        if isinstance(cid, str) and 0 < len(cid) <= 64:
            return cid
    return None


def _reason(exc: ValidationError) -> str:
    err = exc.errors(include_url=False, include_input=False)[0]
    if err["type"] == "json_invalid":
        return "malformed JSON"
    loc = ".".join(str(p) for p in err["loc"])
    if err["type"] == "extra_forbidden":
        return f"{loc}: unknown field"
    if err["type"] == "missing":
        return f"{loc}: missing field"
    return f"{loc}: {err['msg']}" if loc else err["msg"]


def _check_bounds(cmd: _CommandModel, limits: CommandLimits) -> str | None:
    if isinstance(cmd, SpeedCommand):
        if not 0.0 <= cmd.speed_rpm <= limits.speed_max_rpm:
            return f"speed_rpm: {cmd.speed_rpm} out of bounds 0 .. {limits.speed_max_rpm} rpm"
    elif isinstance(cmd, AlarmAck):
        if cmd.alarm != "all" and cmd.alarm not in limits.alarm_names:
            return f"alarm: no alarm named {cmd.alarm!r}"
    elif isinstance(cmd, TuneCommand):
        check = limits.tunables.get(cmd.name) if limits.tunables else None
        if check is None:
            known = ", ".join(sorted(limits.tunables)) if limits.tunables else "none"
            return f"name: {cmd.name!r} is not tunable; tunable: {known}"
        return check(cmd.value)
    return None


def parse_command(
    key_suffix: str,
    payload: bytes | None,
    limits: CommandLimits,
    limiter: RateLimiter | None = None,
    now: float = 0.0,
) -> Command | Rejection:
    """Validate one command; never raises. ``key_suffix`` is the key after ``{prefix}/cmd/``.

    Every arrival takes a token from ``limiter`` (when given) before it is parsed, malformed or
    not, so a flood costs the daemon at most the limiter's rate of parses and log lines.
    """
    try:
        if limiter is not None and not limiter.allow(now):
            return Rejection(
                "rate-limited", _best_effort_id(payload) if payload and len(payload) <= MAX_PAYLOAD else None
            )
        model = COMMAND_MODELS.get(key_suffix)
        if model is None:
            return Rejection(
                f"unknown command key cmd/{key_suffix}; known: " + ", ".join(f"cmd/{k}" for k in COMMAND_MODELS)
            )
        if not payload:
            return Rejection("empty payload: expected a JSON object")
        if len(payload) > MAX_PAYLOAD:
            return Rejection(f"payload too large ({len(payload)} > {MAX_PAYLOAD} bytes)")
        try:
            cmd = model.model_validate_json(payload)
        except ValidationError as exc:
            return Rejection(_reason(exc), _best_effort_id(payload))
        why = _check_bounds(cmd, limits)
        if why is not None:
            return Rejection(why, cmd.id)
        return cmd  # type: ignore[return-value]
    except Exception as exc:  # defensive: a bug here must not escape into zenoh's thread
        return Rejection(f"internal error while parsing: {type(exc).__name__}")


class RateLimiter:
    """Token bucket: at most ``burst + rate * (t1 - t0)`` allowed in any window [t0, t1].

    Pure: the caller passes ``now`` (monotonic seconds). Time going backwards refills nothing.
    Not thread-safe on its own; the intake calls it under its lock.
    """

    __slots__ = ("rate", "burst", "_tokens", "_last")

    def __init__(self, rate_per_s: float, burst: int) -> None:
        if not (rate_per_s >= 0 and math.isfinite(rate_per_s)) or burst < 1:
            raise ValueError("RateLimiter needs rate_per_s >= 0 and burst >= 1")
        self.rate = float(rate_per_s)
        self.burst = float(burst)
        self._tokens = float(burst)
        self._last: float | None = None

    def allow(self, now: float) -> bool:
        if self._last is None:
            self._last = now
        elif now > self._last:
            self._tokens = min(self.burst, self._tokens + (now - self._last) * self.rate)
            self._last = now
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False


class CommandQueue:
    """Bounded multi-producer (zenoh threads) / single-consumer (the loop) command channel.

    ``put`` never blocks and returns False when full (nothing is overwritten); ``drain`` on an
    empty queue takes no lock and allocates nothing. ``pending`` is true while commands wait (the
    queue itself: a loop tests it without a call).
    """

    __slots__ = ("maxlen", "_q", "_lock", "pending")

    def __init__(self, maxlen: int = 16) -> None:
        if maxlen < 1:
            raise ValueError("CommandQueue needs maxlen >= 1")
        self.maxlen = maxlen
        self._q: deque = deque(maxlen=maxlen)
        self.pending: Sized = self._q  # len() of a deque is atomic
        self._lock = threading.Lock()

    def put(self, cmd: object) -> bool:
        with self._lock:
            if len(self._q) >= self.maxlen:
                return False
            self._q.append(cmd)
            return True

    def drain(self, max_n: int) -> tuple | list:
        """Up to ``max_n`` oldest commands, oldest first; ``()`` when there are none."""
        if not self._q:  # len() of a deque is atomic: the loop's common case costs nothing
            return ()
        with self._lock:
            n = min(max_n, len(self._q))
            return [self._q.popleft() for _ in range(n)]

    def __len__(self) -> int:
        return len(self._q)


class CommandLog:
    """What the tasks did with the commands they drained: applied, or refused and why (the mode
    changed between intake and cycle). Written by the task threads, published as
    ``status/commands`` by the drive task."""

    __slots__ = ("count", "refused", "last", "_lock")

    def __init__(self) -> None:
        self.count = 0
        self.refused = 0
        self.last: dict | None = None
        self._lock = threading.Lock()

    def record(self, cmd: BaseModel, refused: str | None) -> None:
        entry = {
            "kind": getattr(cmd, "kind", "?"),
            **cmd.model_dump(),
            "result": "applied" if refused is None else "refused",
            "reason": refused,
        }
        with self._lock:
            self.last = entry
            self.count += 1
            self.refused += refused is not None

    def status(self, wall: float) -> dict:
        with self._lock:
            return {"last": self.last, "applied": self.count - self.refused, "refused": self.refused, "ts": wall}


def apply_ack_or_tune(
    cmd: object,
    alarms: AlarmBoard,
    tune: Callable[[str, float], str | None],
    command_log: CommandLog | None,
) -> None:
    """A thermal-side task's share of the operator's commands: an alarm acknowledgement and a
    tunable (``tune`` returns why it refused, None when it took it), each logged; an ack of
    all is logged by the drive task, which gets it too; any other command is not its."""
    why = None
    if isinstance(cmd, AlarmAck):
        alarms.ack(cmd.alarm)
        if cmd.alarm == "all":
            return
    elif isinstance(cmd, TuneCommand):
        why = tune(cmd.name, cmd.value)
    else:
        return
    if command_log is not None:
        command_log.record(cmd, why)
