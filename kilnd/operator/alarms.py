"""Alarms with on-delay, deadband and latching, in the states of ISA-18.2. Pure: no bus.

    normal --(condition for delay_s)--> unack --ack--> acked --(clears)--> normal
                                          |                                  ^
                                          +--(clears, latched)--> rtn_unack --ack--+
A non-latched alarm that clears goes straight back to normal, acknowledged or not. A high alarm's
condition is ``value > limit`` while inactive and ``value > limit - deadband`` while active, so a
value hovering at the limit does not chatter. An update with no information (NaN) keeps the
state and restarts nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

NORMAL, UNACK, ACKED, RTN_UNACK = "normal", "unack", "acked", "rtn_unack"


@dataclass(slots=True)
class Alarm:
    name: str
    message: str
    unit: str = ""
    limit: float | None = None  # None: a boolean (sensor) alarm
    deadband: float = 0.0
    delay_s: float = 0.0
    latch: bool = True
    severity: str = "alarm"
    state: str = NORMAL
    active: bool = False
    value: float | None = None
    since: float | None = None  # when it last went active (the caller's clock)
    _pending: float | None = None  # when the condition first held, for the on-delay
    changed: bool = True  # since the last publish
    # Active or its on-delay running: an update with a false condition (a value at or below the
    # limit) changes nothing else while this is False, so a loop may skip the call then.
    watching: bool = False

    def update_value(self, value: float, t: float) -> None:
        if not math.isfinite(value):
            return
        self.value = value
        assert self.limit is not None
        threshold = self.limit - self.deadband if self.active else self.limit
        self._update(value > threshold, t)

    def update_condition(self, condition: bool, t: float) -> None:
        self._update(condition, t)

    def _update(self, condition: bool, t: float) -> None:
        if condition and not self.active:
            if self._pending is None:
                self._pending = t
            if t - self._pending >= self.delay_s:
                self.active = True
                self.since = t
                self.state = UNACK if self.state in (NORMAL, RTN_UNACK) else self.state
                self.changed = True
        elif not condition:
            self._pending = None
            if self.active:
                self.active = False
                if self.state == ACKED or not self.latch:
                    self.state = NORMAL
                else:
                    self.state = RTN_UNACK
                self.changed = True
        self.watching = self.active or self._pending is not None

    def ack(self) -> bool:
        """Acknowledge; True if that changed the state (acking a normal alarm does nothing)."""
        if self.state == UNACK:
            self.state = ACKED
        elif self.state == RTN_UNACK:
            self.state = NORMAL
        else:
            return False
        self.changed = True
        return True

    def to_json(self, wall_since: float | None, ts: float) -> dict:
        v = self.value
        return {
            "name": self.name,
            "state": self.state,
            "active": self.active,
            "acked": self.state in (NORMAL, ACKED),
            "latched": self.latch,
            "severity": self.severity,
            "message": self.message,
            "value": v if v is not None and math.isfinite(v) else None,
            "limit": self.limit,
            "unit": self.unit,
            "since": wall_since,
            "ts": ts,
        }


class AlarmBoard:
    """A task's alarms, by name; publishes each on change and all of them every ``republish_s``."""

    def __init__(self, alarms: list[Alarm], republish_s: float = 1.0) -> None:
        self.alarms = {a.name: a for a in alarms}
        if len(self.alarms) != len(alarms):
            raise ValueError("alarm names must be unique")
        self._list = list(self.alarms.values())
        self.republish_s = republish_s
        self._next_all = -math.inf

    def ack(self, name: str) -> list[str]:
        """Acknowledge one alarm, or every one with name "all"; the names whose state changed."""
        if name == "all":
            return [a.name for a in self.alarms.values() if a.ack()]
        a = self.alarms.get(name)
        return [name] if a is not None and a.ack() else []

    def round_due(self, t: float) -> bool:
        """True when every alarm is to be published now (every ``republish_s``), and the next
        round is then counted from ``t``; else only the changed ones are."""
        if t >= self._next_all:
            self._next_all = t + self.republish_s
            return True
        return False

    def publish(self, t: float, emit) -> None:
        """Call ``emit(alarm)`` for each alarm to publish now: the changed ones, and all of them
        every ``republish_s``. Allocates nothing when nothing is due."""
        every = self.round_due(t)
        for a in self._list:
            if every or a.changed:
                a.changed = False
                emit(a)

    def __iter__(self):
        return iter(self._list)

    def __len__(self) -> int:
        return len(self._list)
